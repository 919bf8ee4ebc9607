"""scripts/probe_encoder.py: per-object linear probes of a frozen encoder's features (real frames,
real simulator labels, the shipped encoder)."""

from __future__ import annotations

import importlib.util
import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np

os.environ.setdefault("MUJOCO_GL", "egl")

from agent.perception import collect_frames  # noqa: E402
from kitchen_mj.sim import MIN_PIXELS  # noqa: E402

ROOT = Path(__file__).resolve().parents[2]
SCRIPT = ROOT / "scripts" / "probe_encoder.py"
_spec = importlib.util.spec_from_file_location("probe_encoder_script", SCRIPT)
probe_encoder = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(probe_encoder)


def test_average_precision_ranks_positives():
    ap = probe_encoder.average_precision
    y = np.array([True, False, True, False])
    assert ap(np.array([4.0, 3.0, 2.0, 1.0]), y) == (1 + 2 / 3) / 2
    assert ap(np.array([1.0, 2.0, 3.0, 4.0]), y) == (1 / 2 + 2 / 4) / 2
    assert ap(np.array([4.0, 1.0, 3.0, 2.0]), y) == 1.0
    assert ap(np.zeros(3), np.zeros(3, bool)) is None
    s = probe_encoder.scores(np.array([1.0, -1.0, 1.0, 1.0]), y)
    assert s["recall"] == 1.0 and s["precision"] == 2 / 3 and abs(s["f1"] - 0.8) < 1e-12


def test_the_extra_labels_agree_with_the_segmentation():
    """Pixels are counted where the object is visible (at least MIN_PIXELS) and nowhere else;
    what is in reach is in view; the labels the pretraining uses are the same with or without."""
    rgb, labels = collect_frames(120, seed=3, expert_share=1.0, expert_noise=0.0, extra=True)
    px, vis, reach = labels["pixels"], labels["visible"], labels["reach"]
    assert (px[vis] >= MIN_PIXELS).all() and (px[~vis] < MIN_PIXELS).all()
    assert not (reach & ~vis).any() and reach.any()
    rgb2, plain = collect_frames(120, seed=3, expert_share=1.0, expert_noise=0.0)
    assert np.array_equal(rgb, rgb2) and set(plain) == set(labels) - {"pixels", "reach"}
    assert all(np.array_equal(plain[k], labels[k]) for k in plain)


def test_the_probe_runs_on_the_shipped_encoder_and_the_untrained_stack(tmp_path):
    out = tmp_path / "probe.json"
    proc = subprocess.run([sys.executable, str(SCRIPT), "--frames", "400", "--epochs", "3", "--encoder-weights",
                           "weights/encoder.pt,untrained", "--json", str(out)], capture_output=True, text=True,
                          cwd=ROOT, timeout=600)
    assert proc.returncode == 0, proc.stderr
    d = json.loads(out.read_text())
    assert d["frames"] == 400 and d["test_frames"] == 80
    assert set(d["encoders"]) == {"weights/encoder.pt", "untrained"}
    assert "digest" in d["encoders"]["weights/encoder.pt"]["what"]
    for row in d["encoders"].values():
        assert set(row["objects"]) == set(d["objects"]) and "knife" in row["objects"]
        for target in ("visible", "reach"):
            assert 0.0 <= row[f"{target}_mean_ap"] <= 1.0 and 0.5 < row[f"{target}_pair_accuracy"] <= 1.0
    assert 0.0 < d["objects"]["counter"]["visible_share"] <= 1.0
    assert "knife" in proc.stdout and "average precision" in proc.stdout


def test_bad_arguments_are_refused_with_what_is_accepted(tmp_path):
    for extra, words in ((["--frames", "10"], "--frames must be >= 100"),
                         (["--epochs", "0"], "--epochs must be >= 1")):
        proc = subprocess.run([sys.executable, str(SCRIPT), *extra], capture_output=True, text=True, cwd=ROOT,
                              timeout=300)
        assert proc.returncode == 2 and words in proc.stderr, proc.stderr
    missing = tmp_path / "nothing.pt"
    proc = subprocess.run([sys.executable, str(SCRIPT), "--encoder-weights", str(missing)], capture_output=True,
                          text=True, cwd=ROOT, timeout=300)
    assert proc.returncode == 2 and str(missing) in proc.stderr, proc.stderr
