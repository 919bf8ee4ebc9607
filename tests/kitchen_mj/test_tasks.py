"""The task registry, and reward / success semantics on the real sim: wrong interactions earn
nothing, each subgoal pays once, success is read from the physical state."""

from __future__ import annotations

from collections import Counter

import mujoco
import numpy as np
import pytest

import kitchen_mj
from kitchen_mj import language, suite, tasks as tasks_mod
from kitchen_mj.tasks import TaskType
from kitchen_mj.world import CUTTER, PICKUP, RECEPTACLE, SLICEABLE, action_index, object_by_name

TASK_NAMES = [t.name for t in kitchen_mj.TASKS]
ID = {o.name: o.id for o in kitchen_mj.OBJECTS}


def drive(core, navigator, stop, limit=150):
    """Step `core` with `navigator`'s actions until stop(action_name) is true after a step;
    returns every (action_name, reward, obs, info)."""
    out = []
    for _ in range(limit):
        obs, r, term, trunc, info = core.step(navigator.act())
        out.append((info["action"], r, obs, info))
        if stop(info["action"]) or term or trunc:
            return out
    raise AssertionError(f"navigator did not reach its goal in {limit} steps: {out[-5:]}")


def check_nav_only(steps, rewards):
    for name, r, obs, info in steps[:-1]:
        assert r == pytest.approx(rewards.step, abs=1e-12), name
        assert obs["subgoals_done"] == 0


# ------------------------------------------------------------------ registry

def test_registry_tags_and_kinds():
    tags = Counter(t.tag for t in kitchen_mj.TASKS)
    assert tags == {"pickup": 10, "seen": 15, "obj_obj": 5, "task_obj": 5}
    kinds = Counter(t.kind for t in kitchen_mj.TASKS)
    assert kinds == {"pickup": 10, "place": 15, "slice": 10}
    assert tuple(TASK_NAMES) == suite.ALL_TASKS
    assert set(TASK_NAMES) == set(language.TASK_TYPES)


@pytest.mark.parametrize("task", TASK_NAMES)
def test_task_row_is_consistent(task):
    t = kitchen_mj.get_task(task)
    assert t.name == task and t is tasks_mod.TASKS_BY_NAME[task]
    assert t.num_subgoals == (1 if t.kind == "pickup" else 2) == len(t.subgoals)
    x = object_by_name(t.obj)
    if t.kind == "pickup":
        assert t.target is None and x.has(PICKUP)
        assert t.subgoals == (("pickup", t.obj),)
    elif t.kind == "place":
        assert x.has(PICKUP) and object_by_name(t.target).has(RECEPTACLE)
        assert t.subgoals == (("pickup", t.obj), ("place", t.target))
    else:
        assert x.has(SLICEABLE) and object_by_name(t.target).has(CUTTER)
        assert t.subgoals == (("pickup", t.target), ("slice", t.obj))
    for b, o in t.subgoals:
        action_index(b, o)  # a real action
    ds = language.descriptions(task=task)
    assert len(ds) == 5
    want = ({"train": 4, "unseen_desc": 1} if t.tag in ("pickup", "seen") else {t.tag: 5})
    assert Counter(d.split for d in ds) == want


def test_get_task_unknown_lists_names():
    with pytest.raises(ValueError) as e:
        kitchen_mj.get_task("juggle apple")
    assert all(n in str(e.value) for n in TASK_NAMES)


@pytest.mark.parametrize("split,tags", [("train", {"pickup", "seen"}), ("unseen_desc", {"pickup", "seen"}),
                                        ("obj_obj", {"obj_obj"}), ("task_obj", {"task_obj"})])
def test_select_by_split(split, tags):
    rows = tasks_mod.select(split)
    assert {t.tag for t in rows} == tags
    assert len(rows) == sum(t.tag in tags for t in kitchen_mj.TASKS)


def test_select_groups_and_lists():
    assert {t.tag for t in tasks_mod.select("train", "pickup")} == {"pickup"}
    assert {t.tag for t in tasks_mod.select("train", "place_slice")} == {"seen"}
    assert [t.name for t in tasks_mod.select("train", ["pickup apple", "place apple in pot"])] == \
        ["pickup apple", "place apple in pot"]
    with pytest.raises(ValueError, match="no descriptions in split 'train'"):
        tasks_mod.select("train", ["place potato in plate"])  # a held-out type in the train split
    with pytest.raises(ValueError, match="place_slice"):
        tasks_mod.select("train", "bogus")
    with pytest.raises(ValueError, match="no task of group"):
        tasks_mod.select("obj_obj", "pickup")


@pytest.mark.parametrize("task", TASK_NAMES)
def test_no_progress_at_reset(task, make_core):
    core = make_core("train")
    for seed in (0, 1):
        obs = core.reset(np.random.default_rng(seed), task=task)
        assert obs["subgoals_done"] == 0
        assert core.task.progress(core.sim) == 0 and not core.task.success(core.sim)
        assert core.sim.held == 0


# ------------------------------------------------------------------ reward semantics

@pytest.mark.parametrize("seed", [0, 5])
def test_wrong_object_earns_nothing(seed, make_core, make_expert, rewards):
    core = make_core("train")
    core.reset(np.random.default_rng(seed), task="place apple in plate")
    nav = make_expert(core, "pickup spoon")
    steps = drive(core, nav, lambda a: a == "pickup(spoon)")
    check_nav_only(steps, rewards)
    name, r, obs, info = steps[-1]
    assert name == "pickup(spoon)" and info["action_ok"] and core.sim.held == ID["spoon"]
    assert r == pytest.approx(rewards.step, abs=1e-12)
    assert obs["subgoals_done"] == 0 and info["subgoals_best"] == 0 and not info["success"]


def test_wrong_cutter_earns_nothing(make_core, make_expert, rewards):
    core = make_core("train")
    core.reset(np.random.default_rng(3), task="slice apple with knife")
    steps = drive(core, make_expert(core, "slice apple with butterknife"), lambda a: a == "slice(apple)")
    check_nav_only(steps, rewards)  # picking up the butterknife is not the knife subgoal
    name, r, obs, info = steps[-1]
    assert info["action_ok"] and core.sim.sliced_with[ID["apple"]] == ID["butterknife"]
    assert r == pytest.approx(rewards.step, abs=1e-12)
    assert obs["subgoals_done"] == 0 and not info["success"]


def test_wrong_receptacle_takes_the_pickup_back(make_core, make_expert, rewards):
    core = make_core("train")
    core.reset(np.random.default_rng(4), task="place apple in plate")
    steps = drive(core, make_expert(core, "place apple in pot"), lambda a: a == "place(pot)")
    pays = [(n, r) for n, r, _, _ in steps if r != pytest.approx(rewards.step, abs=1e-12)]
    # the pickup pays; putting the apple in the wrong receptacle undoes it, and takes it back
    assert pays == [("pickup(apple)", pytest.approx(rewards.step + rewards.subgoal, abs=1e-12)),
                    ("place(pot)", pytest.approx(rewards.step - rewards.subgoal, abs=1e-12))]
    name, r, obs, info = steps[-1]
    assert core.sim.is_in(ID["apple"], ID["pot"])
    assert obs["subgoals_done"] == 0 and info["subgoals_best"] == 1
    assert not info["success"] and not steps[-1][3].get("physics_error")


def _drop_and_redo(core, make_expert):
    first = drive(core, make_expert(core, "pickup apple"), lambda a: a == "pickup(apple)")
    on_counter = TaskType("place apple in counter", "place", "apple", "counter", "seen")
    first += drive(core, make_expert(core, on_counter), lambda a: a == "place(counter)")
    # the task's own expert now picks the apple up again and places it in the plate
    return first, drive(core, make_expert(core), lambda a: False)


def test_an_undone_subgoal_takes_its_reward_back(make_core, make_expert, rewards):
    """The subgoal rewards always sum to subgoal x N_sg, the count the agent observes: putting the
    object down again costs the pickup's reward, picking it up again pays it again."""
    core = make_core("train")
    core.reset(np.random.default_rng(0), task="place apple in plate")
    first, rest = _drop_and_redo(core, make_expert)
    picks = [s for s in first if s[0] == "pickup(apple)"]
    assert len(picks) == 1 and picks[0][1] == pytest.approx(rewards.step + rewards.subgoal, abs=1e-12)
    assert picks[0][2]["subgoals_done"] == 1
    assert first[-1][1] == pytest.approx(rewards.step - rewards.subgoal, abs=1e-12)  # put down: taken back
    assert first[-1][2]["subgoals_done"] == 0 and core.sim.held == 0 and first[-1][3]["subgoals_best"] == 1
    again = [s for s in rest if s[0] == "pickup(apple)"]
    assert len(again) == 1 and again[0][1] == pytest.approx(rewards.step + rewards.subgoal, abs=1e-12)
    assert again[0][2]["subgoals_done"] == 1 and again[0][3]["subgoals_best"] == 1
    assert rest[-1][0] == "place(plate)" and rest[-1][3]["success"]
    assert rest[-1][1] == pytest.approx(rewards.step + rewards.subgoal + rewards.success, abs=1e-12)
    total = sum(s[1] for s in first + rest)
    assert total == pytest.approx(2 * rewards.subgoal + rewards.success + core.steps * rewards.step, abs=1e-9)
    net = 0.0
    for name, r, obs, info in first + rest:  # at every step, the subgoal rewards so far = subgoal x N_sg
        net += r - rewards.step - (rewards.success if info["success"] else 0.0)
        assert net == pytest.approx(rewards.subgoal * int(obs["subgoals_done"]), abs=1e-9), name


def test_without_undo_each_subgoal_pays_once(make_core, make_expert, rewards):
    """RewardConfig(undo=False), the rewards of env version 1: the pickup pays the first time only,
    and putting the object down costs only the step."""
    import dataclasses

    core = make_core("train")
    core.rewards = dataclasses.replace(core.rewards, undo=False)
    core.reset(np.random.default_rng(0), task="place apple in plate")
    first, rest = _drop_and_redo(core, make_expert)
    assert first[-1][1] == pytest.approx(rewards.step, abs=1e-12) and first[-1][2]["subgoals_done"] == 0
    again = [s for s in rest if s[0] == "pickup(apple)"]
    assert len(again) == 1 and again[0][1] == pytest.approx(rewards.step, abs=1e-12)
    assert rest[-1][3]["success"]
    total = sum(s[1] for s in first + rest)
    assert total == pytest.approx(2 * rewards.subgoal + rewards.success + core.steps * rewards.step, abs=1e-9)


# ------------------------------------------------------------------ success from physical state

def _solve(core, expert, episode, task, seed):
    core.reset(np.random.default_rng(seed), task=task)
    out = episode(core, expert(core))
    assert out[-1][2] and out[-1][4]["success"]
    return out


def test_place_success_is_the_object_resting_in_the_receptacle(make_core, make_expert, expert_episode):
    core = make_core("train")
    _solve(core, make_expert, expert_episode, "place apple in plate", 2)
    sim, t = core.sim, core.task
    apple, plate = ID["apple"], ID["plate"]
    assert sim.held == 0 and sim.is_in(apple, plate)
    s = sim.regions[plate]
    local = sim.data.site_xmat[s].reshape(3, 3).T @ (sim.object_position(apple) - sim.data.site_xpos[s])
    assert np.all(np.abs(local) <= sim.model.site_size[s])
    assert np.abs(sim.data.qvel).max() < 0.05  # at rest
    # lift the apple out by hand: the task is no longer done; put it back: done again
    adr = sim.qadr[sim.obj_body[apple]]
    before = sim.data.qpos[adr:adr + 3].copy()
    sim.data.qpos[adr + 2] += 0.4
    mujoco.mj_forward(sim.model, sim.data)
    assert not t.success(sim) and t.progress(sim) == 0
    sim.data.qpos[adr:adr + 3] = before
    mujoco.mj_forward(sim.model, sim.data)
    assert t.success(sim)


def test_place_success_needs_no_action_history(make_core):
    core = make_core("train")
    core.reset(np.random.default_rng(0), task="place potato in pan")
    sim = core.sim
    potato, pan = ID["potato"], ID["pan"]
    assert sim.history == () and not core.task.success(sim)
    s = sim.regions[pan]
    adr = sim.qadr[sim.obj_body[potato]]
    sim.data.qpos[adr:adr + 3] = sim.data.site_xpos[s]
    mujoco.mj_forward(sim.model, sim.data)
    assert sim.is_in(potato, pan) and core.task.progress(sim) == 2 and core.task.success(sim)


def test_slice_success_is_the_sliced_state(make_core, make_expert, expert_episode):
    core = make_core("train")
    _solve(core, make_expert, expert_episode, "slice bread with knife", 1)
    sim = core.sim
    bread = ID["bread"]
    assert sim.sliced[bread] and sim.sliced_with[bread] == ID["knife"] and sim.held == ID["knife"]
    assert sim.obj_body[bread] == sim.sliced_body[bread]
    # the same physical state does not satisfy the same slice with the other cutter
    other = kitchen_mj.get_task("slice bread with butterknife")
    assert other.progress(sim) == 0


@pytest.mark.parametrize("receptacle", ["sink", "trashcan", "counter", "table"])
@pytest.mark.parametrize("obj", ["apple", "spoon"])
def test_placed_object_rests_in_receptacle(obj, receptacle, make_core, make_expert):
    """place(r) succeeding must leave the object `is_in` r (counter and table are surfaces)."""
    core = make_core("train")
    core.reset(np.random.default_rng(0), task="place apple in plate")
    task = TaskType(f"place {obj} in {receptacle}", "place", obj, receptacle, "seen")
    drive(core, make_expert(core, f"pickup {obj}"), lambda a: a == f"pickup({obj})")
    steps = drive(core, make_expert(core, task), lambda a: a == f"place({receptacle})")
    assert steps[-1][3]["action_ok"] and not steps[-1][3].get("physics_error")
    sim = core.sim
    p = sim.object_position(ID[obj])
    assert sim.is_in(ID[obj], ID[receptacle]), f"{obj} placed on {receptacle} rests at {p}, outside its region"
