"""One episode's logic over KitchenSim: task and instruction sampling, reward, termination.

Both adapters (the gymnasium env and the dm_control-style suite) are thin shells over
``KitchenCore``; no game logic lives in them.
"""

from __future__ import annotations

import dataclasses
import json

import numpy as np

from kitchen_mj import language, tasks as tasks_mod
from kitchen_mj.sim import KitchenSim
from kitchen_mj.world import MAX_VISIBLE, NUM_ACTIONS, describe_action

MAX_INSTRUCTION_CHARS = 512
MAX_SUBGOALS = 2


# The version of the env's rewards and observation, for files trained on it (a training run resumes
# only on the version it was trained on). 1: each subgoal paid once, undoing it cost nothing;
# 2 (2026-12-18): an undone subgoal takes its reward back (RewardConfig.undo). The observation is
# the same in both.
ENV_VERSION = 2


@dataclasses.dataclass(frozen=True)
class RewardConfig:
    """Reward magnitudes (the paper gives the scheme, not the numbers; these are ours)."""

    subgoal: float = 1.0  # each correct object interaction (a subgoal reached)
    success: float = 5.0  # on top, when the task is done
    step: float = -0.01  # every step
    # An undone subgoal (the object put down again before the task is done) takes its reward back,
    # and reaching it again pays again: the subgoal rewards then always sum to subgoal x N_sg, the
    # count the agent observes, as the paper has the agent know N_sg from its rewards. False: each
    # subgoal pays the first time only (env version 1), and the state after a drop looks like a
    # fresh start whose pickup pays though it will not -- an incentive to put things down.
    undo: bool = True


def check_action(action) -> int:
    """The action as an int, or ValueError naming the valid range. Bools and floats are refused."""
    a = action
    if isinstance(a, np.ndarray) and a.shape == ():
        a = a[()]
    if isinstance(a, (bool, np.bool_)) or not isinstance(a, (int, np.integer)):
        raise ValueError(f"action must be an integer in [0, {NUM_ACTIONS - 1}]; got {action!r} "
                         f"of type {type(action).__name__}")
    if not 0 <= int(a) < NUM_ACTIONS:
        raise ValueError(f"action must be an integer in [0, {NUM_ACTIONS - 1}]; got {int(a)}")
    return int(a)


class KitchenCore:
    """Samples a task type of `split` (and of `tasks`, if given) and one of its descriptions per
    episode; steps the sim; pays the reward; ends on success or at `max_steps`."""

    def __init__(self, split: str = "train", task: str | None = None, tasks=None, max_steps: int = 100,
                 rewards: RewardConfig = RewardConfig(), frame_cache: int = 4096, width: int = 84, height: int = 84,
                 sim: KitchenSim | None = None):
        """``sim``: a KitchenSim to run on instead of a new one (then ``frame_cache``, ``width`` and
        ``height`` are the sim's own). The caller keeps it and closes it; ``close()`` leaves it open.
        Every reset restores the canonical kitchen, so one sim serves any number of cores in turn
        (an evaluation over every task type builds one renderer instead of one per type); cores
        that share a sim must not be stepped interleaved."""
        if sim is not None and not isinstance(sim, KitchenSim):
            raise TypeError(f"sim must be a KitchenSim or None; got {type(sim).__name__}")
        if task is not None:
            tasks = [task]
        self.split = split
        self.choices = tasks_mod.select(split, tasks)
        self.descriptions = {t.name: language.descriptions(split=split, task=t.name) for t in self.choices}
        if isinstance(max_steps, bool) or not isinstance(max_steps, (int, np.integer)) or max_steps < 1:
            raise ValueError(f"max_steps must be a positive integer; got {max_steps!r}")
        self.max_steps = int(max_steps)
        self.rewards = rewards
        self._owns_sim = sim is None
        self.sim = KitchenSim(width=width, height=height, frame_cache=frame_cache) if sim is None else sim
        self.task: tasks_mod.TaskType | None = None
        self.instruction = ""
        self.steps = 0
        self.best = 0  # the most subgoals reached at once this episode
        self.progress = 0  # the subgoals the physical state satisfies now
        self.done = True
        self._start: dict = {}  # what reset() was given, to replay the episode (episode_record)
        self.actions: list[int] = []

    def reset(self, rng: np.random.Generator, task: str | None = None, instruction: str | None = None) -> dict:
        """A new episode of ``task`` (any task type; default: one of this core's, drawn from rng),
        described by ``instruction`` (default: one of the task's descriptions in this core's
        split, drawn from rng, or, for a task with none there such as an unseen task asked of a
        train core, one of its ``home_split``'s). Bad arguments raise before anything changes."""
        start = {"rng_state": rng.bit_generator.state, "task": task, "instruction": instruction}
        if instruction is not None and not isinstance(instruction, str):
            raise TypeError(f"instruction must be a str; got {type(instruction).__name__}")
        if task is not None:
            t = tasks_mod.get_task(task)
        else:
            t = self.choices[rng.integers(len(self.choices))]
        if instruction is None:
            ds = self.descriptions.get(t.name) or language.descriptions(split=self.split, task=t.name) \
                or language.descriptions(split=t.home_split, task=t.name)
            instruction = ds[rng.integers(len(ds))].text
        self._start = start
        self.actions = []
        self.task = t
        self.instruction = language.sanitize(instruction, MAX_INSTRUCTION_CHARS)
        self.sim.reset(rng)
        self.steps = 0
        self.best = 0  # the most subgoals reached at once in this episode
        self.progress = 0  # the subgoals the physical state satisfies (the observation's N_sg)
        self.done = False
        self.last = None
        return self.observation()

    def step(self, action) -> tuple[dict, float, bool, bool, dict]:
        a = check_action(action)
        if self.done:
            raise RuntimeError("the episode is over: call reset() first")
        res = self.sim.step(a)
        self.actions.append(a)
        self.steps += 1
        progress = self.task.progress(self.sim)
        reward = self.rewards.step
        if self.rewards.undo:
            reward += self.rewards.subgoal * (progress - self.progress)
        elif progress > self.best:
            reward += self.rewards.subgoal * (progress - self.best)
        self.progress = progress
        self.best = max(self.best, progress)
        success = progress == self.task.num_subgoals
        if success:
            reward += self.rewards.success
        terminated = success
        truncated = not terminated and (self.steps >= self.max_steps or bool(res.physics_error))
        self.done = terminated or truncated
        self.last = res
        info = self.info(a, res, success)
        return self.observation(), float(reward), terminated, truncated, info

    def observation(self) -> dict:
        f = self.sim.frame()
        ids = self.sim.visible_in_reach()
        objects = np.zeros(MAX_VISIBLE, dtype=np.int64)
        objects[:len(ids)] = ids
        return {
            "rgb": f.rgb.copy(),
            "objects": objects,
            "instruction": self.instruction,
            # N_sg: the subgoals the physical state satisfies (with RewardConfig.undo, the net
            # count of the subgoal rewards so far)
            "subgoals_done": np.int64(self.progress),
        }

    def info(self, a: int | None = None, res=None, success: bool = False) -> dict:
        info = {
            "action_mask": self.sim.action_mask(),
            "task": self.task.name,
            "success": bool(success),
            "subgoals_best": self.best,  # the most reached at once in this episode
        }
        if res is not None:
            info.update(action=describe_action(a), action_ok=res.ok, reason=res.reason)
            if res.physics_error:
                info["physics_error"] = res.physics_error
                info["episode_record"] = json.dumps(self.episode_record())
        return info

    def episode_record(self) -> dict:
        """What reproduces this episode so far, step for step (the sim is deterministic): the
        reset's RNG state and arguments, the split, and the actions taken. JSON-serialisable;
        ``replay`` runs it again. The env puts it, as a JSON string, in the info of a step that
        ended in a physics error."""
        if not self._start:
            raise RuntimeError("no episode yet: call reset() first")
        return {"split": self.split, "tasks": [t.name for t in self.choices], "max_steps": self.max_steps,
                **self._start, "actions": list(self.actions)}

    @classmethod
    def replay(cls, record: dict | str, **kwargs) -> tuple["KitchenCore", list[tuple]]:
        """A new core that re-ran ``record`` (from ``episode_record``, or its JSON): returns it
        and each step's (obs, reward, terminated, truncated, info)."""
        rec = json.loads(record) if isinstance(record, str) else record
        missing = [k for k in ("split", "tasks", "rng_state", "actions") if k not in rec]
        if missing:
            raise ValueError(f"not an episode record: missing {', '.join(missing)}")
        core = cls(split=rec["split"], tasks=rec["tasks"], max_steps=rec.get("max_steps", 100), **kwargs)
        rng = np.random.default_rng()
        rng.bit_generator.state = rec["rng_state"]
        core.reset(rng, task=rec.get("task"), instruction=rec.get("instruction"))
        return core, [core.step(a) for a in rec["actions"]]

    def close(self):
        if self._owns_sim:
            self.sim.close()
