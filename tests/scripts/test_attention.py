"""The attention pictures (scripts/plot_attention.py, the paper's Fig. 3 and 5) and the attention
overlay of scripts/export_video.py, from a real (untrained) checkpoint of model (c)."""

from __future__ import annotations

import dataclasses
import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import torch

os.environ.setdefault("MUJOCO_GL", "egl")

from agent.checkpoint import capture_rng, save_checkpoint  # noqa: E402
from agent.dqn import DoubleDQN  # noqa: E402
from agent.models import ModelConfig  # noqa: E402
from kitchen_mj import NUM_OBJECTS  # noqa: E402
from kitchen_mj.language import default_vocabulary  # noqa: E402

ROOT = Path(__file__).resolve().parents[2]


def _checkpoint(tmp_path: Path, name: str = "ours") -> Path:
    torch.manual_seed(0)
    cfg = ModelConfig(name, num_objects=NUM_OBJECTS, vocab_size=len(default_vocabulary()), encoder="small",
                      text_encoder="bigru")
    learner = DoubleDQN(cfg, average_horizon=8)
    path = tmp_path / f"{name}.pt"
    save_checkpoint(path, {"learner": learner.state_dict(), "counters": {"env_steps": 5, "updates": 0},
                           "epsilon": 0.05, "rng": capture_rng(), "config": {"env_mask": True},
                           "model_config": dataclasses.asdict(cfg)})
    return path


def _run(*args, timeout=300):
    return subprocess.run([sys.executable, *args], cwd=ROOT, capture_output=True, text=True, timeout=timeout,
                          env=dict(os.environ, MUJOCO_GL=os.environ.get("MUJOCO_GL", "egl")))


def test_plot_attention_draws_both_figures_from_weights_that_sum_to_one(tmp_path):
    import cv2

    ckpt = _checkpoint(tmp_path)
    words, episodes, out = tmp_path / "w.png", tmp_path / "e.png", tmp_path / "a.json"
    res = _run("scripts/plot_attention.py", "--checkpoint", str(ckpt), "--words-out", str(words), "--episodes-out",
               str(episodes), "--json", str(out), "--max-steps", "12")
    assert res.returncode == 0, res.stderr[-2000:]
    for png in (words, episodes):
        img = cv2.imread(str(png))
        assert img is not None and img.std() > 5
    data = json.loads(out.read_text())
    assert len(data["pickup"]) == 20 and {r["split"] for r in data["pickup"]} == {"train", "unseen_desc"}
    for r in data["pickup"]:  # one weight per word the model reads, summing to 1
        assert len(r["attention"]) == len(r["words"]) and sum(r["attention"]) == pytest.approx(1, abs=1e-5)
    assert [ep["task"] for ep in data["episodes"]] == ["place apple in plate", "slice bread with knife"]
    for ep in data["episodes"]:
        assert len(ep["subgoal_attention"]) == 2
        assert all(sum(w) == pytest.approx(1, abs=1e-5) for w in ep["subgoal_attention"])
        seen = [s["objects"] for s in ep["steps"] if s["objects"]]
        assert seen and all(sum(o.values()) == pytest.approx(1, abs=1e-5) and "no object" in o for o in seen)
    # a model without subgoal attention is refused with a message
    rnn = _checkpoint(tmp_path, "rnn")
    res = _run("scripts/plot_attention.py", "--checkpoint", str(rnn), "--words-out", str(words),
               "--episodes-out", str(episodes))
    assert res.returncode == 2 and "has no subgoal attention" in res.stderr


def test_export_video_shows_the_checkpoints_attention_on_its_frames(tmp_path):
    import imageio.v2 as imageio

    ckpt = _checkpoint(tmp_path)
    frames = {}
    for mode in ("on", "off"):
        out = tmp_path / f"{mode}.mp4"
        res = _run("scripts/export_video.py", "--task", "pickup apple", "--policy", "checkpoint", "--checkpoint",
                   str(ckpt), "--max-steps", "6", "--attention", mode, "--out", str(out))
        assert res.returncode == 0, res.stderr[-2000:]
        frames[mode] = [f.astype(np.int16) for f in imageio.get_reader(str(out), format="FFMPEG").iter_data()]
    on, off = frames["on"], frames["off"]
    assert len(on) == len(off)
    assert on[0].shape[0] > off[0].shape[0]  # the overlay's rows (the attended object, the shaded words)
    # the video camera's half of the views is the same episode in both; the text below differs
    right = slice(360, 840)
    assert np.abs(on[1][:360, right] - off[1][:360, right]).mean() < 3
    panel = on[1][360:]  # the text: the most attended word on an orange box, which the plain video lacks
    orange = (panel[..., 0] > 200) & (panel[..., 1] > 100) & (panel[..., 1] < 180) & (panel[..., 2] < 80)
    plain = off[1][360:]
    assert orange.sum() > 50
    assert ((plain[..., 0] > 200) & (plain[..., 1] > 100) & (plain[..., 1] < 180) & (plain[..., 2] < 80)).sum() == 0
