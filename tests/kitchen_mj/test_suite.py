"""The dm_control-style suite: dm_env's own conformance tests, specs, determinism, and that it is
the same core as the gymnasium env."""

from __future__ import annotations

import dm_env
import gymnasium
import numpy as np
import pytest
from absl.testing import absltest
from dm_env import test_utils

import kitchen_mj
from kitchen_mj import language, suite, tasks as tasks_mod
from kitchen_mj.expert import Expert
from kitchen_mj.world import NUM_ACTIONS

# one representative task type per tag, for the (costlier) conformance suite
REPRESENTATIVE = {tag: names[len(names) // 2] for tag, names in suite.TASKS_BY_TAG.items()}


class _KitchenConformance(test_utils.EnvironmentTestMixin):
    """dm_env's conformance tests; the action sequence is the expert's, so episodes really end
    (and the FIRST-after-LAST contract is exercised), padded with fixed actions after the end."""

    task: str

    def make_object_under_test(self):
        return suite.load(self.task, seed=0)

    def make_action_sequence(self):
        env = self.environment
        expert = Expert(env.core)
        ended = 0
        for _ in range(150):
            if env.core.done:
                if env.core.task is not None and env.core.steps:
                    ended += 1
                expert.reset()
                yield np.int64(4)  # ignored: the env resets
            else:
                yield np.int64(expert.act())
        assert ended >= 1, "the expert's action sequence never ended an episode"


for _tag, _task in REPRESENTATIVE.items():
    _name = f"TestDmEnvConformance_{_tag}"
    globals()[_name] = type(_name, (_KitchenConformance, absltest.TestCase), {"task": _task})
del _tag, _task, _name


def validate(env, timestep):
    for k, spec in env.observation_spec().items():
        spec.validate(timestep.observation[k])
    if not timestep.first():
        env.reward_spec().validate(timestep.reward)
        env.discount_spec().validate(timestep.discount)


@pytest.mark.parametrize("task", suite.ALL_TASKS)
def test_load_every_task(task):
    env = suite.load(task, seed=1)
    try:
        t = kitchen_mj.get_task(task)
        assert env.core.task is None and env.core.choices == (t,)
        assert env.action_spec().num_values == NUM_ACTIONS and env.action_spec().dtype == np.int64
        assert set(env.observation_spec()) == {"rgb", "objects", "instruction", "subgoals_done"}
        ts = env.reset()
        assert ts.first() and env.core.task is t
        validate(env, ts)
        own = {d.text for d in language.descriptions(split=suite.DEFAULT_SPLIT[t.tag], task=task)}
        assert str(ts.observation["instruction"]) in own
        rng = np.random.default_rng(0)
        for _ in range(5):
            ts = env.step(np.int64(rng.choice(np.flatnonzero(env.last_info["action_mask"]))))
            assert not ts.first()
            validate(env, ts)
            assert env.last_info["action_ok"]
            if ts.last():
                break
    finally:
        env.close()


def test_all_tasks_is_the_registry():
    assert suite.ALL_TASKS == tuple(t.name for t in kitchen_mj.TASKS)
    assert sorted(n for names in suite.TASKS_BY_TAG.values() for n in names) == sorted(suite.ALL_TASKS)


def test_load_unknown_task_or_split():
    with pytest.raises(ValueError, match="pickup apple"):
        suite.load("juggle apple")
    with pytest.raises(ValueError, match="train"):
        suite.load("pickup apple", split="nope")
    with pytest.raises(ValueError):
        suite.load("place knife in pot", split="train")  # a held-out type has no train descriptions


def _run(env, actions_seed: int, steps: int):
    rng = np.random.default_rng(actions_seed)
    out = [(env.reset(), None)]
    for _ in range(steps):
        ts = env.step(np.int64(rng.choice(np.flatnonzero(env.last_info["action_mask"]))))
        out.append((ts, {k: (v.copy() if isinstance(v, np.ndarray) else v) for k, v in env.last_info.items()}))
        if ts.last():
            out.append((env.reset(), None))
    return out


def _same_timestep(a: dm_env.TimeStep, b: dm_env.TimeStep):
    assert a.step_type == b.step_type and a.reward == b.reward and a.discount == b.discount
    for k in a.observation:
        x, y = np.asarray(a.observation[k]), np.asarray(b.observation[k])
        assert x.dtype == y.dtype and x.shape == y.shape, k
        if x.dtype == object:
            assert x.item() == y.item(), k
        else:
            assert x.tobytes() == y.tobytes(), k


@pytest.mark.parametrize("task", ["place apple in pot", "slice lettuce with butterknife"])
def test_same_seed_same_actions_identical(task):
    a, b = suite.load(task, seed=42), suite.load(task, seed=42)
    try:
        ra, rb = _run(a, 3, 40), _run(b, 3, 40)
    finally:
        a.close()
        b.close()
    assert len(ra) == len(rb)
    for x, y in zip(ra, rb):
        (tx, ix), (ty, iy) = x, y
        _same_timestep(tx, ty)
        if ix is not None:
            assert ix.keys() == iy.keys() and np.array_equal(ix["action_mask"], iy["action_mask"])
            assert all(ix[k] == iy[k] for k in ix if k != "action_mask")


def _expert_then_random(env, seed: int, steps: int):
    """An expert episode (it moves, slices and switches things), then random valid actions."""
    out, expert = [(env.reset(), None)], Expert(env.core)
    expert.reset()
    while not out[-1][0].last():
        out.append((env.step(expert.act()), dict(env.last_info)))
    return out + _run(env, seed, steps)


def test_envs_loaded_in_turn_over_one_sim_give_the_episodes_of_fresh_envs():
    # what scripts/evaluate.py does: one KitchenSim (one renderer) for every task type in turn,
    # each env's episodes the same as those of an env of its own after what the others changed
    from kitchen_mj.sim import KitchenSim

    tasks = ["slice lettuce with butterknife", "place apple in pot", "pickup knife", "place apple in pot"]
    shared = KitchenSim()
    try:
        for k, task in enumerate(tasks):
            own, over_shared = suite.load(task, seed=7 + k), suite.load(task, seed=7 + k, sim=shared)
            try:
                a, b = _expert_then_random(own, k, 40), _expert_then_random(over_shared, k, 40)
            finally:
                own.close()
                over_shared.close()  # leaves the shared sim open: its caller closes it
            assert over_shared.core.sim is shared and len(a) == len(b)
            assert any(i is not None and i["success"] for _, i in a)  # the expert did the task
            for (ta, ia), (tb, ib) in zip(a, b):
                _same_timestep(ta, tb)
                if ia is not None:
                    assert np.array_equal(ia["action_mask"], ib["action_mask"])
                    assert all(np.array_equal(ia[key], ib[key]) for key in ia if key != "action_mask")
        assert shared.frame().rgb.shape == (84, 84, 3)  # still open after every env's close()
    finally:
        shared.close()
    with pytest.raises(TypeError, match="sim must be a KitchenSim or None; got str"):
        suite.load("pickup knife", sim="a sim")


def test_start_varies_with_seed():
    starts = set()
    for seed in range(6):
        env = suite.load("pickup apple", seed=seed)
        try:
            ts = env.reset()
            starts.add((env.core.sim.pose, ts.observation["rgb"].tobytes()))
        finally:
            env.close()
    assert len(starts) >= 3


def test_termination_and_truncation():
    env = suite.load("pickup bread", seed=0, max_steps=3)
    try:
        env.reset()
        steps = [env.step(np.int64(4)) for _ in range(3)]
        assert [s.step_type for s in steps] == [dm_env.StepType.MID] * 2 + [dm_env.StepType.LAST]
        assert steps[-1].discount == 1.0  # a time limit is a truncation, not a terminal state
        assert env.step(np.int64(4)).first()
    finally:
        env.close()
    env = suite.load("pickup bread", seed=0)
    try:
        env.reset()
        expert = Expert(env.core)
        total, ts = 0.0, None
        while ts is None or not ts.last():
            ts = env.step(np.int64(expert.act()))
            total += ts.reward
        r = env.core.rewards
        assert ts.discount == 0.0 and env.last_info["success"]
        assert total == pytest.approx(r.subgoal + r.success + env.core.steps * r.step, abs=1e-9)
    finally:
        env.close()


@pytest.mark.parametrize("action", [True, 1.5, -1, NUM_ACTIONS, "3", None], ids=repr)
def test_bad_action_raises_and_changes_nothing(action):
    env = suite.load("pickup apple", seed=0)
    try:
        env.reset()
        qpos, pose, steps = env.core.sim.data.qpos.copy(), env.core.sim.pose, env.core.steps
        with pytest.raises(ValueError, match=f"0, {NUM_ACTIONS - 1}"):
            env.step(action)
        assert np.array_equal(env.core.sim.data.qpos, qpos) and env.core.sim.pose == pose
        assert env.core.steps == steps
    finally:
        env.close()


@pytest.mark.parametrize("task", ["pickup tomato", "place spoon in pot"])
def test_suite_and_gymnasium_are_one_core(task):
    """Same task, seed and actions: the two adapters give the same observations and rewards."""
    split = suite.DEFAULT_SPLIT[kitchen_mj.get_task(task).tag]
    d = suite.load(task, seed=9)
    g = gymnasium.make(kitchen_mj.ENV_ID, task=task, split=split)
    try:
        ts = d.reset()
        obs, info = g.reset(seed=9)
        rng = np.random.default_rng(1)
        for _ in range(30):
            assert str(ts.observation["instruction"]) == obs["instruction"]
            for k in ("rgb", "objects", "subgoals_done"):
                assert np.asarray(ts.observation[k]).tobytes() == np.asarray(obs[k]).tobytes(), k
            assert np.array_equal(d.last_info["action_mask"], info["action_mask"])
            if ts.last():
                break
            a = int(rng.choice(np.flatnonzero(info["action_mask"])))
            ts = d.step(np.int64(a))
            obs, r, term, trunc, info = g.step(a)
            assert ts.reward == r and ts.last() == (term or trunc)
    finally:
        d.close()
        g.close()


def test_split_tags_cover_default_splits():
    for tag, split in suite.DEFAULT_SPLIT.items():
        assert tag in tasks_mod.SPLIT_TAGS[split]
