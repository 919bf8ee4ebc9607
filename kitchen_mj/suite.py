"""dm_control-style suite: ``kitchen_mj.suite.load(task, split=..., seed=...)`` -> dm_env.Environment.

A thin shell over KitchenCore (the same core as the gymnasium env): the same observations,
action indices, rewards and episode ends. The viewer-free evaluation runs on this.
"""

from __future__ import annotations

import dm_env
import numpy as np
from dm_env import specs

from kitchen_mj import tasks as tasks_mod
from kitchen_mj.core import MAX_SUBGOALS, KitchenCore, RewardConfig
from kitchen_mj.sim import KitchenSim
from kitchen_mj.world import MAX_VISIBLE, NUM_ACTIONS, NUM_OBJECTS

ALL_TASKS: tuple[str, ...] = tuple(t.name for t in tasks_mod.TASKS)
TASKS_BY_TAG = {tag: tuple(t.name for t in tasks_mod.TASKS if t.tag == tag) for tag in tasks_mod.TAGS}
DEFAULT_SPLIT = {"pickup": "train", "seen": "train", "obj_obj": "obj_obj", "task_obj": "task_obj"}


def load(task: str, split: str | None = None, seed: int | None = None, max_steps: int = 100,
         rewards: RewardConfig = RewardConfig(), frame_cache: int = 4096,
         instruction: str | None = None, sim: KitchenSim | None = None) -> "KitchenDmEnv":
    """One task type, with descriptions of `split` (default: "train" for trained types, the
    type's own held-out split for unseen types), or every episode described by `instruction`
    (any text: a user's own description of the task). `sim`: a KitchenSim to run on, kept and
    closed by the caller (``KitchenCore``'s ``sim``): envs of many task types, loaded one after
    another over one sim, give the episodes that fresh envs give, without building a renderer
    each."""
    t = tasks_mod.get_task(task)
    split = DEFAULT_SPLIT[t.tag] if split is None else split
    if instruction is not None and not isinstance(instruction, str):
        raise TypeError(f"instruction must be a str or None; got {type(instruction).__name__}")
    core = KitchenCore(split=split, task=t.name, max_steps=max_steps, rewards=rewards, frame_cache=frame_cache,
                       sim=sim)
    return KitchenDmEnv(core, seed, instruction=instruction)


class KitchenDmEnv(dm_env.Environment):
    def __init__(self, core: KitchenCore, seed: int | None = None, instruction: str | None = None):
        self.core = core
        self._rng = np.random.default_rng(seed)
        self._needs_reset = True
        self.instruction = instruction
        self.last_info: dict = {}

    def reset(self) -> dm_env.TimeStep:
        obs = self.core.reset(self._rng, instruction=self.instruction)
        self._needs_reset = False
        self.last_info = self.core.info()
        return dm_env.restart(self._convert(obs))

    def step(self, action) -> dm_env.TimeStep:
        if self._needs_reset:
            return self.reset()
        obs, reward, terminated, truncated, info = self.core.step(action)
        self.last_info = info
        obs = self._convert(obs)
        if terminated:
            self._needs_reset = True
            return dm_env.termination(reward, obs)
        if truncated:
            self._needs_reset = True
            return dm_env.truncation(reward, obs)
        return dm_env.transition(reward, obs)

    @staticmethod
    def _convert(obs: dict) -> dict:
        obs = dict(obs)
        obs["instruction"] = np.array(obs["instruction"], dtype=object)
        return obs

    def observation_spec(self):
        return {
            "rgb": specs.BoundedArray((84, 84, 3), np.uint8, 0, 255, name="rgb"),
            "objects": specs.BoundedArray((MAX_VISIBLE,), np.int64, 0, NUM_OBJECTS, name="objects"),
            "instruction": specs.StringArray((), name="instruction"),
            "subgoals_done": specs.BoundedArray((), np.int64, 0, MAX_SUBGOALS, name="subgoals_done"),
        }

    def action_spec(self):
        return specs.DiscreteArray(NUM_ACTIONS, dtype=np.int64, name="action")

    def reward_spec(self):
        return specs.Array((), np.float64, name="reward")

    def close(self):
        self.core.close()
