"""scripts/export_weights.py: a training checkpoint shipped for evaluation, and the shipped weights
under weights/ evaluated as a user on a fresh clone would (real models, real env)."""

from __future__ import annotations

import dataclasses
import json
import os
import subprocess
import sys
from pathlib import Path

import pytest
import torch

os.environ.setdefault("MUJOCO_GL", "egl")

from agent.checkpoint import capture_rng, load_checkpoint, save_checkpoint  # noqa: E402
from agent.dqn import DoubleDQN  # noqa: E402
from agent.models import AttentionQNet, ModelConfig  # noqa: E402
from agent.policy import GreedyPolicy  # noqa: E402
from kitchen_mj import NUM_OBJECTS, suite  # noqa: E402
from kitchen_mj.language import default_vocabulary  # noqa: E402

ROOT = Path(__file__).resolve().parents[2]
SHIPPED = sorted(p for p in (ROOT / "weights").glob("*.pt") if p.name != "encoder.pt")


def _training_checkpoint(tmp_path) -> tuple[Path, DoubleDQN]:
    torch.manual_seed(0)
    cfg = ModelConfig("ours", num_objects=NUM_OBJECTS, vocab_size=len(default_vocabulary()), encoder="small")
    learner = DoubleDQN(cfg, average_horizon=8)
    with torch.no_grad():
        for p in learner.averaged.parameters():
            p.add_(torch.randn_like(p))  # unlike the online net's
    path = tmp_path / "checkpoint.pt"
    save_checkpoint(path, {"learner": learner.state_dict(), "counters": {"env_steps": 1234, "updates": 5},
                           "epsilon": 0.05, "rng": capture_rng(), "config": {"env_mask": True, "mode": "frozen"},
                           "model_config": dataclasses.asdict(cfg)})
    return path, learner


def _run(*args):
    return subprocess.run([sys.executable, "scripts/export_weights.py", *map(str, args)], cwd=ROOT,
                          capture_output=True, text=True, timeout=300)


def test_export_keeps_the_acting_weights_and_drops_the_rest(tmp_path):
    src, learner = _training_checkpoint(tmp_path)
    row = tmp_path / "eval.json"
    row.write_text(json.dumps({"ours (online)": {"pickup / seen desc": {"success": 0.5, "per_task": {}}}}))
    row2 = tmp_path / "table3_eval_averaged.json"  # table3.py's row: a file per weights row, with its stamp
    row2.write_text(json.dumps({"stamp": {"env_steps": 1234, "episodes": 10}, "label": "ours (averaged)",
                                "results": {"pickup / seen desc": {"success": 0.75, "per_task": {}}}}))
    out = tmp_path / "ours.pt"
    res = _run(src, "--out", out, "--row", row, "--row", row2, "--command", "scripts/train.py --seed 1")
    assert res.returncode == 0, res.stderr[-2000:]
    data = load_checkpoint(out)
    assert set(data["learner"]) == {"online", "averaged"} and data["rng"] == {} and data["shipped"] is True
    assert out.stat().st_size < 0.7 * src.stat().st_size  # two nets of three: no target net, no optimiser
    for weights, net in (("online", learner.online), ("averaged", learner.averaged)):
        policy = GreedyPolicy.from_checkpoint(out, weights=weights)
        acting = policy.model.state_dict()
        assert all(torch.equal(acting[k], v) for k, v in net.state_dict().items()), weights
    record = json.loads((tmp_path / "ours.pt.json").read_text())
    assert record["env_steps"] == 1234 and record["weights"] == ["online", "averaged"]
    assert record["command"] == "scripts/train.py --seed 1" and record["mode"] == "frozen"
    assert record["table3_row"] == {"ours (online)": {"pickup / seen desc": 0.5},
                                    "ours (averaged)": {"pickup / seen desc": 0.75}}
    import hashlib
    assert record["sha256"] == hashlib.sha256(out.read_bytes()).hexdigest()
    # nor resumed: train.py names what it is
    run = tmp_path / "runs" / "shipped"
    run.mkdir(parents=True)
    (run / "checkpoint.pt").write_bytes(out.read_bytes())
    res = subprocess.run([sys.executable, "scripts/train.py", "--resume", "--run-name", "shipped", "--runs-dir",
                          str(tmp_path / "runs")], cwd=ROOT, capture_output=True, text=True, timeout=300)
    assert res.returncode != 0 and "is shipped weights" in res.stderr, res.stderr[-2000:]
    # a shipped file is not exported again, and a bad row file is named
    again = _run(out, "--out", tmp_path / "again.pt")
    assert again.returncode != 0 and "already a shipped file" in again.stderr
    bad = tmp_path / "bad.json"
    bad.write_text("[1, 2]")
    res = _run(src, "--out", tmp_path / "x.pt", "--row", bad)
    assert res.returncode != 0 and "bad.json is neither an evaluate.py --json file" in res.stderr
    assert not (tmp_path / "x.pt").exists()
    res = _run(src, "--out", tmp_path / "x.pt", "--row", row, "--row", row)  # one row given twice
    assert res.returncode != 0 and "repeats the row(s) 'ours (online)'" in res.stderr, res.stderr[-2000:]
    assert not (tmp_path / "x.pt").exists()


@pytest.mark.parametrize("path", SHIPPED, ids=[p.name for p in SHIPPED])
def test_shipped_weights_evaluate_and_act_on_a_fresh_clone(path, tmp_path):
    record = json.loads(path.with_name(path.name + ".json").read_text())
    import hashlib
    assert hashlib.sha256(path.read_bytes()).hexdigest() == record["sha256"], "the file is not the one its record names"
    lines = tmp_path / "lines.jsonl"
    lines.write_text(json.dumps({"task": "pickup apple", "instruction": "pick up the apple"}) + "\n")
    res = subprocess.run([sys.executable, "scripts/evaluate.py", "--checkpoint", str(path), "--instructions",
                          str(lines), "--episodes", "2", "--max-steps", "30", "--json", str(tmp_path / "r.json")],
                         cwd=ROOT, capture_output=True, text=True, timeout=600)
    assert res.returncode == 0, res.stderr[-2000:]
    assert json.loads((tmp_path / "r.json").read_text())
    policy = GreedyPolicy.from_checkpoint(path, weights=record["weights"][-1])
    env = suite.load("place apple in plate", seed=0, max_steps=5)
    step = env.reset()
    while not step.last():
        step = env.step(policy.act(step.observation, env.last_info))
    att = policy.last_attention
    if not isinstance(policy.model, AttentionQNet):  # the baselines: one encoding of the whole description
        assert att["text"] is None and att["objects"] is None, att
    else:  # the current subgoal's weights over the words, and over the objects where the model has them
        assert att["text"] is not None and abs(float(att["text"].sum()) - 1.0) < 1e-4, att
        assert (att["objects"] is not None) == policy.model.cross_modal, att
