"""scripts/evaluate.py's episode outcomes and epsilon-greedy checkpoint policies, on the real env."""

from __future__ import annotations

import importlib.util
import json
import os
import signal
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import torch

os.environ.setdefault("MUJOCO_GL", "egl")

from agent.models import ModelConfig, build_model  # noqa: E402
from agent.policy import GreedyPolicy  # noqa: E402
from kitchen_mj import NAV_ACTIONS, NUM_OBJECTS, suite  # noqa: E402
from kitchen_mj.expert import Expert  # noqa: E402
from kitchen_mj.language import default_vocabulary  # noqa: E402

ROOT = Path(__file__).resolve().parents[2]
_spec = importlib.util.spec_from_file_location("evaluate_script", ROOT / "scripts" / "evaluate.py")
evaluate = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(evaluate)

TURN_LEFT, TURN_RIGHT = NAV_ACTIONS.index("turn_left"), NAV_ACTIONS.index("turn_right")


def test_episode_outcomes_success_repeat_and_timeout():
    env = suite.load("pickup knife", seed=3, max_steps=4)
    turns = iter([TURN_LEFT, TURN_RIGHT] * 2)  # back where it started after two steps
    assert evaluate.run_episode(env, lambda obs, info: next(turns)) == ("repeat", 4)
    # turning one way for 3 steps reaches 3 new headings (the turn step is under 120 degrees)
    env = suite.load("pickup knife", seed=3, max_steps=3)
    assert evaluate.run_episode(env, lambda obs, info: TURN_LEFT) == ("timeout", 3)
    env = suite.load("pickup knife", seed=3, max_steps=100)
    env.reset()
    expert = Expert(env.core)
    trace = {}
    outcome, steps = evaluate.run_episode(env, lambda obs, info: expert.act(), trace)
    assert outcome == "success" and 0 < steps < 100
    assert trace == {"subgoals": 1, "done": ["pickup(knife)"]}  # navigation is not listed
    # a two-subgoal task stopped after its first: one subgoal done, the pickup the only interaction
    env = suite.load("place knife in pot", seed=3, max_steps=60)
    expert, picked = Expert(env.core), []

    def act(obs, info):  # the expert up to its first interaction (the pickup), then turns on the spot
        if picked:
            return TURN_LEFT
        a = expert.act()
        if a >= len(NAV_ACTIONS):
            picked.append(a)
        return a
    expert.reset()
    trace = {}
    outcome, _ = evaluate.run_episode(env, act, trace)
    assert outcome in ("repeat", "timeout") and trace == {"subgoals": 1, "done": ["pickup(knife)"]}


def test_folded_traces():
    assert evaluate.folded([]) == "nothing"
    assert evaluate.folded(["pickup(knife)"]) == "pickup(knife)"
    loop = ["pickup(knife)", "place(counter)"] * 12
    assert evaluate.folded(["pickup(spoon)", *loop, "slice(apple)"]) == \
        "pickup(spoon) > [pickup(knife) > place(counter)] x12 > slice(apple)"
    assert evaluate.folded(["turn_on(toaster)"] * 3 + ["pickup(pot)"]) == "[turn_on(toaster)] x3 > pickup(pot)"


def test_unfolded_undoes_folded():
    rng = np.random.default_rng(0)
    names = ["pickup(knife)", "place(counter)", "turn_on(toaster)", "slice(apple)", "toggle_off(coffee_machine)"]
    for _ in range(200):
        done = [names[i] for i in rng.integers(0, 3 if rng.random() < 0.5 else 5, size=rng.integers(0, 40))]
        assert evaluate.unfolded(evaluate.folded(done)) == done
    with pytest.raises(ValueError, match="not a trace of interactions"):
        evaluate.unfolded("pickup(knife) > jump")


def test_failure_kinds_of_place_slice_and_pickup_traces():
    kind = evaluate.failure_kind
    assert kind("place apple in plate", []) == "no pickup"
    assert kind("place apple in plate", ["turn_on(toaster)"]) == "no pickup"
    assert kind("place apple in plate", ["pickup(spoon)", "place(plate)", "pickup(apple)"]) == "another object"
    assert kind("place apple in plate", ["pickup(apple)", "turn_on(toaster)", "turn_off(toaster)"]) == "no second step"
    assert kind("place apple in plate", ["pickup(apple)", "place(pot)", "pickup(apple)", "place(plate)"]) \
        == "another target"
    assert kind("place apple in plate", ["pickup(apple)", "place(plate)", "pickup(apple)"]) == "other"  # undone
    assert kind("place knife in plate", ["pickup(knife)", "slice(apple)", "place(plate)"]) == "other verb"
    # slice X with Y: the cutter Y first, then X
    assert kind("slice apple with knife", ["pickup(apple)"]) == "another object"
    assert kind("slice apple with knife", ["pickup(knife)", "toggle_on(coffee_machine)"]) == "no second step"
    assert kind("slice apple with knife", ["pickup(knife)", "place(counter)"]) == "other verb"
    assert kind("slice apple with knife", ["pickup(knife)", "slice(tomato)", "slice(apple)"]) == "another target"
    assert kind("pickup tomato", ["pickup(potato)", "place(table)"]) == "another object"
    counts = evaluate.failure_kinds({"pickup tomato": [{"done": "[pickup(potato) > place(table)] x4"},
                                                       {"done": "nothing"}]})
    assert list(counts) == list(evaluate.FAILURE_KINDS) and counts["another object"] == 1 \
        and counts["no pickup"] == 1 and sum(counts.values()) == 2


def _policy(epsilon: float, seed: int = 0) -> GreedyPolicy:
    torch.manual_seed(0)
    cfg = ModelConfig("ours", num_objects=NUM_OBJECTS, vocab_size=len(default_vocabulary()), encoder="small")
    return GreedyPolicy(build_model(cfg), cfg, {"config": {"env_mask": True}}, epsilon=epsilon, seed=seed)


def _actions(policy: GreedyPolicy, steps: int = 12) -> list[tuple[int, bool]]:
    env = suite.load("place knife in pot", seed=5, max_steps=steps)
    ts, out = env.reset(), []
    while not ts.last():
        obs = {**ts.observation, "instruction": str(ts.observation["instruction"])}
        a = policy.act(obs, env.last_info)
        out.append((a, bool(env.last_info["action_mask"][a]) or a < len(NAV_ACTIONS)))
        ts = env.step(a)
    return out


def test_epsilon_greedy_checkpoint_policy_acts_within_its_valid_actions_and_is_seeded():
    greedy = [_actions(_policy(0.0)) for _ in range(2)]
    assert greedy[0] == greedy[1]
    random_a, random_b, other = (_actions(_policy(1.0, seed)) for seed in (1, 1, 2))
    assert random_a == random_b and random_a != other  # seeded draws
    assert all(ok for _, ok in random_a + other)  # the env's mask and the objects in view
    assert len({a for a, _ in random_a + other}) > 2
    with pytest.raises(ValueError, match=r"epsilon must be in \[0, 1\]; got 1.5"):
        _policy(1.5)


def test_evaluate_failures_table_and_json_outcomes(tmp_path):
    out_json = tmp_path / "res.json"
    res = subprocess.run(
        [sys.executable, "scripts/evaluate.py", "--policy", "random", "--policy", "expert", "--episodes", "1",
         "--max-steps", "20", "--tags", "pickup", "--failures", "--json", str(out_json)],
        cwd=ROOT, capture_output=True, text=True, timeout=300)
    assert res.returncode == 0, res.stderr
    assert "How the episodes ended" in res.stdout and "Failed episodes by subgoals done" in res.stdout
    assert "Failed episodes by what went wrong" in res.stdout
    data = json.loads(out_json.read_text())
    for label, columns in data.items():
        for col, r in columns.items():
            assert set(r["outcomes"]) == set(evaluate.OUTCOMES)
            assert sum(r["outcomes"].values()) == len(r["per_task"])  # one episode per task type
            assert r["outcomes"]["success"] / len(r["per_task"]) == pytest.approx(r["success"])
            # one trace per failed episode, under its task type
            assert sum(map(len, r["failed"].values())) == len(r["per_task"]) - r["outcomes"]["success"]
            assert all(r["per_task"][task] < 1.0 for task in r["failed"])
            for trace in (tr for trs in r["failed"].values() for tr in trs):
                assert trace["subgoals"] == 0 and isinstance(trace["done"], str)  # pickups: not done
    assert all(r["outcomes"]["success"] == len(r["per_task"]) for r in data["expert (privileged)"].values())
    bad = subprocess.run([sys.executable, "scripts/evaluate.py", "--policy", "random", "--epsilon", "2"],
                         cwd=ROOT, capture_output=True, text=True, timeout=120)
    assert bad.returncode != 0 and "--epsilon must be in [0, 1]; got 2.0" in bad.stderr
    assert np.isfinite([r["success"] for c in data.values() for r in c.values()]).all()
    assert not list(tmp_path.glob("*.tmp"))  # the JSON went through a temporary file


def test_evaluate_refuses_bad_counts_and_an_unwritable_json_before_evaluating(tmp_path):
    (tmp_path / "kept.json").write_text("{}")
    for extra, says in ((["--episodes", "0"], "--episodes must be an integer >= 1; got 0"),
                        (["--max-steps", "0"], "--max-steps must be an integer >= 1; got 0"),
                        (["--seed", "-1"], "--seed must be an integer >= 0; got -1"),
                        (["--json", str(tmp_path)], "it is a folder"),
                        (["--json", "/proc/kitchen_mj/x.json"], "cannot write /proc/kitchen_mj/x.json")):
        res = subprocess.run([sys.executable, "scripts/evaluate.py", "--policy", "random", "--tags", "pickup",
                              *extra], cwd=ROOT, capture_output=True, text=True, timeout=120)
        assert res.returncode == 2 and says in res.stderr, (extra, res.stderr[-1500:])
        assert "pickup /" not in res.stderr  # refused before any column was evaluated
    assert (tmp_path / "kept.json").read_text() == "{}" and sorted(p.name for p in tmp_path.iterdir()) == ["kept.json"]


def _ignore_sigint():  # as a `&` job of a non-interactive shell starts: SIGINT ignored, inherited
    signal.signal(signal.SIGINT, signal.SIG_IGN)


def test_evaluate_stops_on_ctrl_c_even_when_started_with_sigint_ignored(tmp_path):
    out_json = tmp_path / "res.json"
    out_json.write_text("the previous results")
    proc = subprocess.Popen([sys.executable, "scripts/evaluate.py", "--policy", "random", "--episodes", "1",
                             "--max-steps", "100", "--json", str(out_json)], cwd=ROOT, stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True, preexec_fn=_ignore_sigint)
    try:
        first = proc.stderr.readline()  # the first of six columns is done: midway through the evaluation
        assert first.startswith("  random") and ": seen tasks / seen desc: " in first, first + proc.stderr.read()[-3000:]
        proc.send_signal(signal.SIGINT)
        stdout, stderr = proc.communicate(timeout=60)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    assert proc.returncode == 130, stderr[-3000:]
    assert "Traceback" not in stderr and f"interrupted; wrote nothing ({out_json} is as it was)" in stderr, stderr
    assert "Table 3" not in stdout
    assert out_json.read_text() == "the previous results" and [p.name for p in tmp_path.iterdir()] == ["res.json"]


def _checkpoint(tmp_path, average_horizon: int) -> tuple[Path, "DoubleDQN"]:
    import dataclasses

    from agent.checkpoint import capture_rng, save_checkpoint
    from agent.dqn import DoubleDQN

    torch.manual_seed(0)
    cfg = ModelConfig("ours", num_objects=NUM_OBJECTS, vocab_size=len(default_vocabulary()), encoder="small")
    learner = DoubleDQN(cfg, average_horizon=average_horizon)
    if learner.averaged is not None:
        with torch.no_grad():
            for p in learner.averaged.parameters():
                p.add_(torch.randn_like(p))  # weights unlike the online net's
    path = tmp_path / f"avg{average_horizon}.pt"
    save_checkpoint(path, {"learner": learner.state_dict(), "counters": {"env_steps": 7, "updates": 0},
                           "epsilon": 0.05, "rng": capture_rng(), "config": {"env_mask": True},
                           "model_config": dataclasses.asdict(cfg)})
    return path, learner


def test_checkpoint_policy_loads_the_weights_asked_for(tmp_path):
    path, learner = _checkpoint(tmp_path, average_horizon=8)
    for weights, net in (("online", learner.online), ("averaged", learner.averaged)):
        policy = GreedyPolicy.from_checkpoint(path, weights=weights)
        assert policy.meta["weights"] == weights
        for a, b in zip(policy.model.state_dict().values(), net.state_dict().values()):
            assert torch.equal(a, b)
    with pytest.raises(ValueError, match="weights must be one of online, averaged; got 'target'"):
        GreedyPolicy.from_checkpoint(path, weights="target")
    plain, _ = _checkpoint(tmp_path, average_horizon=0)
    with pytest.raises(ValueError, match="has no averaged weights .*--average-horizon"):
        GreedyPolicy.from_checkpoint(plain, weights="averaged")


def test_evaluate_weights_rows_and_errors(tmp_path):
    """By default a checkpoint gets a row per weights it holds; --weights picks; bad requests fail
    with a message."""
    path, _ = _checkpoint(tmp_path, average_horizon=8)
    plain, _ = _checkpoint(tmp_path, average_horizon=0)
    common = [sys.executable, "scripts/evaluate.py", "--episodes", "1", "--max-steps", "3", "--tags", "pickup"]

    def labels(*args) -> list[str]:
        out_json = tmp_path / "res.json"
        res = subprocess.run([*common, *args, "--json", str(out_json)], cwd=ROOT, capture_output=True, text=True,
                             timeout=300)
        assert res.returncode == 0, res.stderr
        return list(json.loads(out_json.read_text()))

    row = "ours (small encoder, 7 env steps"
    assert labels("--checkpoint", str(path), "--checkpoint", str(plain)) == [
        f"{row})", f"{row}, averaged weights)", f"{row}) [{plain}]"]  # same model and steps: the file tells
    assert labels("--checkpoint", str(path), "--weights", "averaged") == [f"{row}, averaged weights)"]
    for bad, message in ((["--checkpoint", str(plain), "--weights", "averaged"], "has no averaged weights"),
                         (["--checkpoint", str(path), "--weights", "target"],
                          "--weights takes online and averaged, or auto; got 'target'"),
                         (["--checkpoint", str(tmp_path / "none.pt")], "none.pt: no such file")):
        proc = subprocess.run([*common, *bad], cwd=ROOT, capture_output=True, text=True, timeout=120)
        assert proc.returncode != 0 and message in proc.stderr, proc.stderr[-1500:]


def test_export_video_of_a_checkpoint_picks_its_weights(tmp_path):
    path, _ = _checkpoint(tmp_path, average_horizon=8)
    plain, _ = _checkpoint(tmp_path, average_horizon=0)
    common = [sys.executable, "scripts/export_video.py", "--task", "pickup apple", "--policy", "checkpoint",
              "--max-steps", "3", "--fps", "1"]
    # auto takes the averaged weights where the run kept them, else the online ones
    for k, (ckpt, weights, acted) in enumerate(((path, "averaged", "averaged"), (path, "online", "online"),
                                                 (path, "auto", "averaged"), (plain, "auto", "online"))):
        out = tmp_path / f"{k}.mp4"
        res = subprocess.run([*common, "--checkpoint", str(ckpt), "--weights", weights, "--out", str(out)],
                             cwd=ROOT, capture_output=True, text=True, timeout=300)
        assert res.returncode == 0, res.stderr[-2000:]
        assert f"'pickup apple' by checkpoint ({acted} weights)" in res.stdout, (weights, res.stdout)
        assert out.stat().st_size > 1000
    # and the net that acts holds those weights (the core is only the expert's)
    spec = importlib.util.spec_from_file_location("export_video_script", ROOT / "scripts" / "export_video.py")
    export_video = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(export_video)
    _, learner = _checkpoint(tmp_path, average_horizon=8)  # the same seed and noise: the same weights
    for ckpt, weights, net in ((path, "auto", learner.averaged), (path, "online", learner.online)):
        _, act, label, _ = export_video.make_policy("checkpoint", None, np.random.default_rng(0), str(ckpt), weights)
        acting = act.__self__.model.state_dict()
        assert all(torch.equal(acting[k], v) for k, v in net.state_dict().items()), (weights, label)
    bad = subprocess.run([*common, "--checkpoint", str(plain), "--weights", "averaged", "--out",
                          str(tmp_path / "x.mp4")], cwd=ROOT, capture_output=True, text=True, timeout=300)
    assert bad.returncode != 0 and "has no averaged weights" in bad.stderr, bad.stderr[-2000:]


def test_evaluate_instructions_runs_each_line_and_refuses_bad_lines_by_number(tmp_path):
    """--instructions: every line's task described by its own text (any text), from the same seeds
    for every line; success per line, per task type and per split, printed and in --json. A file
    with bad lines is refused, each named by its number, before anything runs."""
    env = suite.load("pickup apple", seed=3, instruction="Fetch me that shiny red thing, please!")
    assert str(env.reset().observation["instruction"]) == "Fetch me that shiny red thing, please!"
    env.close()
    path, _ = _checkpoint(tmp_path, average_horizon=0)
    good = tmp_path / "mine.jsonl"
    good.write_text("\n".join(json.dumps(x) for x in (
        {"task": "pickup apple", "instruction": "grab the apple"},
        {"task": "pickup apple", "instruction": "grab the apple"},  # the same line again: the same episodes
        {"task": "place knife in pot", "instruction": "zzz qqq"},  # words the agent never saw
    )) + "\n\n")
    out_json = tmp_path / "res.json"
    res = subprocess.run([sys.executable, "scripts/evaluate.py", "--checkpoint", str(path), "--instructions", str(good),
                          "--episodes", "2", "--max-steps", "6", "--json", str(out_json)], cwd=ROOT,
                         capture_output=True, text=True, timeout=300)
    assert res.returncode == 0, res.stderr[-2000:]
    (label,) = json.loads(out_json.read_text())
    r = json.loads(out_json.read_text())[label]
    assert [x["line"] for x in r["lines"]] == [1, 2, 3]
    assert r["lines"][0]["outcomes"] == r["lines"][1]["outcomes"] and sum(r["lines"][0]["outcomes"].values()) == 2
    assert set(r["per_task"]) == {"pickup apple", "place knife in pot"} and set(r["per_split"]) == {"pickup", "task_obj"}
    assert r["per_task"]["pickup apple"] == pytest.approx(r["lines"][0]["success"])
    assert "| 3 | place knife in pot | zzz qqq |" in res.stdout
    bad = tmp_path / "bad.jsonl"
    bad.write_text('{"task": "pickup apple"}\nnot json\n{"task": "pickup unicorn", "instruction": "x"}\n'
                   '{"task": "pickup apple", "instruction": 3}\n{"task": "pickup apple", "instruction": "ok"}\n')
    out_json.unlink()
    res = subprocess.run([sys.executable, "scripts/evaluate.py", "--checkpoint", str(path), "--instructions", str(bad),
                          "--json", str(out_json)], cwd=ROOT, capture_output=True, text=True, timeout=120)
    assert res.returncode == 2 and not out_json.exists()
    for says in ("line 1: no 'instruction'", "line 2: not JSON", "line 3: unknown task 'pickup unicorn'",
                 "line 4: the instruction must be a string"):
        assert says in res.stderr, res.stderr[-2000:]
    assert "line 5" not in res.stderr
