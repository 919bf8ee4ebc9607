"""Shared fixtures: cores and experts built once per session (a KitchenCore compiles the scene and
opens a renderer, ~0.3 s). Every test resets what it uses, so sharing keeps tests independent."""

from __future__ import annotations

import os

os.environ.setdefault("MUJOCO_GL", "egl")  # before anything imports mujoco

import types

import numpy as np
import pytest

import kitchen_mj  # noqa: F401  (registers kitchen_mj/Kitchen-v0)
from kitchen_mj import tasks as tasks_mod
from kitchen_mj.core import KitchenCore, RewardConfig
from kitchen_mj.expert import Expert


@pytest.fixture(scope="session")
def make_core():
    """make_core(split="train", **kwargs) -> a KitchenCore shared by every test asking the same."""
    made: dict = {}

    def get(split: str = "train", **kwargs) -> KitchenCore:
        key = (split, tuple(sorted(kwargs.items())))
        if key not in made:
            made[key] = KitchenCore(split=split, **kwargs)
        return made[key]

    yield get
    for c in made.values():
        c.close()


@pytest.fixture(scope="session")
def make_expert():
    """make_expert(core, task=None) -> an Expert on `core`; with `task` (a name or a TaskType) the
    expert pursues that task's subgoals whatever the core's own task is (a navigator for tests)."""
    made: dict = {}

    def get(core: KitchenCore, task=None) -> Expert:
        if task is None:
            key = (id(core), None)
            if key not in made:
                made[key] = Expert(core)
        else:
            t = tasks_mod.get_task(task) if isinstance(task, str) else task
            key = (id(core), t)
            if key not in made:
                made[key] = Expert(types.SimpleNamespace(sim=core.sim, task=t))
        e = made[key]
        e.reset()
        return e

    return get


@pytest.fixture(scope="session")
def rewards() -> RewardConfig:
    return RewardConfig()


def run_expert(core: KitchenCore, expert: Expert, max_steps: int = 200):
    """Step `core` with `expert` until the episode ends; returns the list of transitions."""
    out = []
    for _ in range(max_steps):
        obs, r, term, trunc, info = core.step(expert.act())
        out.append((obs, r, term, trunc, info))
        if term or trunc:
            break
    return out


@pytest.fixture(scope="session")
def expert_episode():
    return run_expert


def random_masked_action(rng: np.random.Generator, mask: np.ndarray) -> int:
    return int(rng.choice(np.flatnonzero(mask)))


@pytest.fixture(scope="session")
def masked_action():
    return random_masked_action
