"""The scripted expert solves every registered task type and earns the full reward (STYLE.md:
an expert that "solves" a task while the reward says otherwise is a failed test)."""

from __future__ import annotations

import re
import subprocess
import sys

import numpy as np
import pytest

import kitchen_mj
from kitchen_mj.core import RewardConfig
from kitchen_mj.suite import DEFAULT_SPLIT

SEEDS = (0, 1, 2)
TASK_NAMES = [t.name for t in kitchen_mj.TASKS]


def split_of(task: str) -> str:
    return DEFAULT_SPLIT[kitchen_mj.get_task(task).tag]


def test_registry_has_35_task_types():
    assert len(TASK_NAMES) == 35 == len(set(TASK_NAMES))


@pytest.mark.parametrize("seed", SEEDS)
@pytest.mark.parametrize("task", TASK_NAMES)
def test_expert_solves_and_earns_full_reward(task, seed, make_core, make_expert, expert_episode, rewards):
    core = make_core(split_of(task))
    obs0 = core.reset(np.random.default_rng(seed), task=task)
    assert core.task.name == task
    assert obs0["subgoals_done"] == 0
    expert = make_expert(core)
    episode = expert_episode(core, expert)
    t = kitchen_mj.get_task(task)
    obs, r, term, trunc, info = episode[-1]
    steps = len(episode)
    assert term and not trunc, f"{task}: expert did not finish ({steps} steps, last reason {info.get('reason')!r})"
    assert steps == core.steps
    assert info["success"] is True
    assert info["task"] == task
    assert obs["subgoals_done"] == t.num_subgoals
    # terminated on the success step, and only there
    for _, _, te, tr, inf in episode[:-1]:
        assert not te and not tr and not inf["success"]
    total = sum(e[1] for e in episode)
    expected = t.num_subgoals * rewards.subgoal + rewards.success + steps * rewards.step
    assert total == pytest.approx(expected, abs=1e-9)
    # each step pays the step cost, plus one subgoal reward exactly when a new subgoal is reached
    best = 0
    for o, rew, te, _, _ in episode:
        new = max(int(o["subgoals_done"]) - best, 0)
        best = max(best, int(o["subgoals_done"]))
        want = rewards.step + new * rewards.subgoal + (rewards.success if te else 0.0)
        assert rew == pytest.approx(want, abs=1e-12)


@pytest.mark.parametrize("task", ["pickup bread", "place spoon in pot", "slice lettuce with knife"])
def test_reward_magnitudes_are_configuration(task, make_core, make_expert, expert_episode):
    cfg = RewardConfig(subgoal=2.5, success=10.0, step=-0.25)
    core = make_core(split_of(task), rewards=cfg)
    core.reset(np.random.default_rng(7), task=task)
    episode = expert_episode(core, make_expert(core))
    assert episode[-1][2] and episode[-1][4]["success"]
    n = kitchen_mj.get_task(task).num_subgoals
    total = sum(e[1] for e in episode)
    assert total == pytest.approx(n * 2.5 + 10.0 - 0.25 * len(episode), abs=1e-9)


def test_expert_cli_obj_obj():
    proc = subprocess.run([sys.executable, "-m", "kitchen_mj.expert", "--split", "obj_obj", "--episodes", "2"],
                          capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stderr
    lines = proc.stdout.splitlines()
    header = lines[0].split()
    assert "success" in header and "random" in header, lines[0]
    want = [t.name for t in kitchen_mj.TASKS if t.tag == "obj_obj"]
    rows = {}
    for line in lines[1:]:
        m = re.match(r"^(\w+(?: \w+)*?)\s+(obj_obj)\s+(\S+)\s+(\S+)\s+(\S+)\s+(\S+)\s+(\S+)\s*$", line)
        if m:
            rows[m.group(1)] = m.groups()[2:]
    assert sorted(rows) == sorted(want), proc.stdout
    for name, (success, steps, max_steps, ret, rand) in rows.items():
        assert success == "1.00", f"{name}: {proc.stdout}"
        assert 0 < float(steps) <= int(max_steps) <= 100
        assert 0.0 <= float(rand) <= 1.0
    assert re.search(r"expert success over 5 task types: 1\.000", proc.stdout), proc.stdout


def test_the_pose_graph_of_a_held_pot_makes_room_for_what_it_carries():
    """The expert's moves while it holds a pot with a knife leaning out of it are the sim's own:
    its pose graph for that world leaves out the moves the knife alone would block."""
    from kitchen_mj.expert import Expert
    from kitchen_mj.world import NUM_NAV, action_index

    core = kitchen_mj.KitchenCore(split="train")
    core.reset(np.random.default_rng(2), task="place knife in pot")
    sim, expert = core.sim, Expert(core)
    pot = kitchen_mj.object_by_name("pot").id
    empty = expert.neighbours(pot)  # the pot held empty
    for interaction, name in (("pickup", "knife"), ("place", "pot"), ("pickup", "pot")):
        a = action_index(interaction, name)
        for q in expert.poses:
            sim.set_pose(q)
            if sim.action_mask()[a]:
                break
        assert sim.step(a).ok
    assert sim.held == pot and list(sim.carried) == [kitchen_mj.object_by_name("knife").id]
    graph = expert.neighbours(pot)
    want = {q: [(a, n) for a in range(NUM_NAV) for n, why in [sim.next_pose(q, a, pot)] if not why]
            for q in expert.poses}
    assert graph == want and graph != empty
    assert sum(map(len, graph.values())) < sum(map(len, empty.values()))
    core.close()
