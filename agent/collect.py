"""The trainer's envs and what it does with their steps: vector envs for collection, evaluation
envs, replay writes (a step that ended on a physics error taken back), the records of such
episodes for ``scripts/replay_episode.py``, and the greedy evaluation run during training."""

from __future__ import annotations

import functools
import json
import multiprocessing
import signal
from pathlib import Path

import gymnasium as gym
import numpy as np

from agent.obs import ObsEncoder, to_tensors
from agent.replay import ReplayBuffer

ENV_ID = "kitchen_mj/Kitchen-v0"


def env_thunk(split: str, tasks, max_steps: int, ignore_sigint: bool, name_swap: float = 0.0,
              pickup_share: float | None = None, task_swap: float = 0.0, landmark_swap: float = 0.0):
    """One kitchen env of ``split`` over ``tasks`` (a group name, a list, or None: all of the
    split's), wrapped by ``PickupNameSwap`` where renaming or a pickup share applies."""
    # Ctrl-C is for the learner, which saves and then closes the workers. (AsyncVectorEnv also
    # calls this thunk once in the learner itself, for the spaces.)
    if ignore_sigint and multiprocessing.parent_process() is not None:
        signal.signal(signal.SIGINT, signal.SIG_IGN)
    import kitchen_mj  # noqa: F401  (registers the env id)
    from kitchen_mj.envs import PickupNameSwap

    kwargs = {"max_steps": max_steps} if max_steps > 0 else {}
    env = gym.make(ENV_ID, split=split, tasks=tasks, **kwargs)
    # Renaming changes only the episodes of its kind: a stage without any runs as if it were off.
    choices = env.unwrapped.core.choices
    pickups = any(t.kind == "pickup" for t in choices)
    seen = any(t.tag == "seen" for t in choices)
    if pickup_share is not None or ((name_swap > 0 or landmark_swap > 0) and pickups) or (task_swap > 0 and seen):
        return PickupNameSwap(env, name_swap, pickup_share=pickup_share, task_p=task_swap, landmark_p=landmark_swap)
    return env


def stage_tasks(stage: str, pickup_share: float) -> tuple[object, float | None]:
    """The task types a stage's training envs draw from, and the share of pickups among them: the
    place/slice stage with a pickup share draws from every training type (pickups included)."""
    if stage == "place_slice" and pickup_share > 0:
        return None, pickup_share
    return stage, None


def make_envs(cfg, stage: str) -> gym.vector.VectorEnv:
    """The training envs of a stage (``name_swap``, ``task_swap``, ``landmark_swap`` and ``pickup_share`` apply to
    these only)."""
    tasks, share = stage_tasks(stage, cfg.pickup_share)
    if cfg.vector == "sync":
        fns = [functools.partial(env_thunk, "train", tasks, cfg.max_steps, False, cfg.name_swap, share,
                                 cfg.task_swap, cfg.landmark_swap)] * cfg.num_envs
        return gym.vector.SyncVectorEnv(fns, autoreset_mode=gym.vector.AutoresetMode.NEXT_STEP)
    fns = [functools.partial(env_thunk, "train", tasks, cfg.max_steps, True, cfg.name_swap, share,
                             cfg.task_swap, cfg.landmark_swap)] * cfg.num_envs
    # shared_memory=False: gymnasium 1.4 reads a Text space out of shared memory only once, at
    # construction, so with shared memory every batched instruction would stay blank
    # (tests/kitchen_mj/test_vector_env.py shows it). Pipes carry the real instruction.
    return gym.vector.AsyncVectorEnv(fns, context="spawn", shared_memory=False,
                                     autoreset_mode=gym.vector.AutoresetMode.NEXT_STEP)


def make_eval_env(cfg, split: str, tasks) -> gym.Env:
    """The evaluation env of a split, in the learner's process: never renamed, whatever
    ``name_swap`` or ``task_swap`` say, so each split is evaluated on its own descriptions."""
    return env_thunk(split, tasks, cfg.max_steps, False, name_swap=0.0)


def physics_error(info: dict, i: int) -> str:
    """Env ``i``'s physics error in a vector env's batched ``info`` ("" when none)."""
    if "physics_error" not in info or not info["_physics_error"][i]:
        return ""
    return str(info["physics_error"][i])


def store_step(rb: ReplayBuffer, obs_b: dict, actions, reward, terminated, truncated, info: dict,
               envs=None) -> None:
    """Store one vector step (of the replay's streams ``envs``, default all). A step that ended
    its episode on a physics error is taken back (``ReplayBuffer.drop_last``): what it returned
    shows a broken world, so the episode's last transition is the step before, bootstrapping from
    the observation the failed step acted on."""
    rb.add(obs_b, actions, reward, terminated, truncated, envs=envs)
    errors = [i for i in range(len(terminated)) if physics_error(info, i)] if "physics_error" in info else []
    if errors:
        rb.drop_last(errors if envs is None else np.asarray(envs)[errors])


def record_physics_error(path: Path, env_steps: int, info: dict, i: int) -> bool:
    """Append env ``i``'s episode that ended on a physics error, from a vector env's batched
    ``info``, to ``path`` as one JSON line that ``scripts/replay_episode.py`` replays:
    ``{"env_steps", "error", "record"}``. Returns False (and writes nothing) when the info holds
    no error or no episode record for that env."""
    error = physics_error(info, i)
    if not error or "episode_record" not in info or not info["_episode_record"][i]:
        return False
    line = json.dumps({"env_steps": int(env_steps), "error": error, "record": json.loads(info["episode_record"][i])})
    with open(path, "a") as f:
        f.write(line + "\n")
    return True


def with_mask(obs_b: dict, info: dict, use: bool) -> dict:
    """Model inputs plus the env's action mask (batched or single), when the run uses it."""
    if use:
        mask = np.asarray(info["action_mask"], np.bool_)
        obs_b["action_mask"] = mask.reshape(len(obs_b["objects"]), -1)
    return obs_b


def evaluate(learner, encoder: ObsEncoder, env: gym.Env, episodes: int, epsilon: float, seed: int,
             stop=lambda: False, use_mask: bool = True, averaged: bool = False) -> dict[str, float]:
    """Success rate and mean return of the (epsilon-)greedy policy over fixed-seed episodes
    (``averaged``: of the learner's averaged weights). The network sees the frames (a frozen
    encoder runs inside it), as ``scripts/evaluate.py`` does."""
    rng = np.random.default_rng(seed)
    successes, returns = [], []
    for ep in range(episodes):
        obs, info = env.reset(seed=seed + ep)
        done, ret = False, 0.0
        while not done and not stop():
            action = learner.act(to_tensors(with_mask(encoder(obs), info, use_mask), learner.device), epsilon, rng,
                                 averaged=averaged)[0]
            obs, reward, terminated, truncated, info = env.step(int(action))
            ret += float(reward)
            done = terminated or truncated
        if not done:
            break
        successes.append(bool(info.get("success", False)))
        returns.append(ret)
    return {"success_rate": float(np.mean(successes)) if successes else float("nan"),
            "episode_return": float(np.mean(returns)) if returns else float("nan"), "episodes": len(successes)}
