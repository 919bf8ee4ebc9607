"""scripts/probe_grounding.py: the Q-value probe of instruction use and of the named object
(real models, real env, the shipped weights)."""

from __future__ import annotations

import importlib.util
import json
import os
import subprocess
import sys
from pathlib import Path

import torch

os.environ.setdefault("MUJOCO_GL", "egl")

from agent.models import ModelConfig, build_model  # noqa: E402
from agent.policy import GreedyPolicy  # noqa: E402
from kitchen_mj import NUM_OBJECTS  # noqa: E402
from kitchen_mj.language import default_vocabulary  # noqa: E402

ROOT = Path(__file__).resolve().parents[2]
_spec = importlib.util.spec_from_file_location("probe_grounding_script", ROOT / "scripts" / "probe_grounding.py")
probe_grounding = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(probe_grounding)


def test_a_policy_blind_to_its_instruction_takes_the_same_action_under_every_other_one():
    torch.manual_seed(0)
    cfg = ModelConfig("gated_attention", num_objects=NUM_OBJECTS, vocab_size=len(default_vocabulary()),
                      encoder="small")
    model = build_model(cfg)
    with torch.no_grad():
        model.gate.weight.zero_()  # the gate is sigmoid(bias) whatever the instruction says
    policy = GreedyPolicy(model, cfg, {"config": {"env_mask": True}})
    task_types = [t for t in probe_grounding.task_set(["seen"])][:3]
    frames = probe_grounding.expert_frames(task_types, episodes=1, seed=0)
    out = probe_grounding.probe(policy, task_types, probe_grounding.instructions_for(task_types), frames)
    assert out["frames"] == len(frames) > 0
    assert out["same_action_under_another_instruction"] == 1.0


def test_the_shipped_agent_uses_its_instruction_and_ranks_the_named_object_first(tmp_path):
    out = tmp_path / "probe.json"
    proc = subprocess.run([sys.executable, str(ROOT / "scripts" / "probe_grounding.py"), "--checkpoint",
                           str(ROOT / "weights" / "ours.pt"), "--episodes", "1", "--json", str(out)],
                          capture_output=True, text=True, cwd=ROOT, timeout=600)
    assert proc.returncode == 0, proc.stderr
    assert "| policy | same action under another instruction |" in proc.stdout
    (row,) = json.loads(out.read_text()).values()
    assert row["named_object_frames"] >= 5
    assert row["named_object_first"] >= 0.8  # measured 1.00 (47 frames at --episodes 4)
    assert row["same_action_under_another_instruction"] <= 0.7  # measured 0.50


def test_bad_arguments_are_refused_with_what_is_accepted(tmp_path):
    script = str(ROOT / "scripts" / "probe_grounding.py")
    for extra, words in ((["--tags", "seen,kitchen"], "--tags takes tags from pickup, seen, obj_obj, task_obj"),
                         (["--episodes", "0"], "--episodes must be an integer >= 1"),
                         (["--weights", "best"], "--weights must be online, averaged or auto")):
        proc = subprocess.run([sys.executable, script, "--checkpoint", str(ROOT / "weights" / "ours.pt"), *extra],
                              capture_output=True, text=True, cwd=ROOT, timeout=300)
        assert proc.returncode == 2 and words in proc.stderr, proc.stderr
    missing = tmp_path / "nothing.pt"
    proc = subprocess.run([sys.executable, script, "--checkpoint", str(missing)], capture_output=True, text=True,
                          cwd=ROOT, timeout=300)
    assert proc.returncode == 2 and str(missing) in proc.stderr, proc.stderr
