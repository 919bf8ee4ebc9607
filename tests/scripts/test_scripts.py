"""The user-facing scripts, run as a user would: in a subprocess, headless, with tiny budgets."""

import os
import subprocess
import sys
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[2]


def run(*args, timeout=300):
    env = {k: v for k, v in os.environ.items() if k != "PYOPENGL_PLATFORM"}
    env.setdefault("MUJOCO_GL", "egl")
    out = subprocess.run([sys.executable, *args], cwd=ROOT, env=env, capture_output=True, text=True, timeout=timeout)
    assert out.returncode == 0, out.stdout + out.stderr
    return out.stdout


def test_export_video_writes_an_mp4_of_an_expert_episode(tmp_path):
    import imageio.v2 as imageio

    path = tmp_path / "ep.mp4"
    out = run("scripts/export_video.py", "--task", "pickup knife", "--policy", "expert", "--out", str(path))
    assert "success 1/1" in out
    frames = list(imageio.get_reader(str(path), format="FFMPEG").iter_data())
    assert len(frames) >= 5
    h, w, _ = frames[0].shape
    assert w >= 480 + 360 and h >= 360 and h % 16 == 0 and w % 16 == 0
    assert np.std(frames[0]) > 10


def test_export_video_with_osmesa_and_a_random_policy(tmp_path):
    path = tmp_path / "ep.mp4"
    env_out = subprocess.run(
        [sys.executable, "scripts/export_video.py", "--task", "slice bread with knife", "--policy", "random",
         "--max-steps", "6", "--out", str(path)], cwd=ROOT, capture_output=True, text=True, timeout=300,
        env={**{k: v for k, v in os.environ.items() if k != "PYOPENGL_PLATFORM"}, "MUJOCO_GL": "osmesa"})
    assert env_out.returncode == 0, env_out.stderr
    assert path.stat().st_size > 1000


def test_evaluate_prints_table_3():
    out = run("scripts/evaluate.py", "--policy", "random", "--episodes", "1", "--max-steps", "5")
    assert "| model | seen tasks / seen desc | seen tasks / unseen desc | unseen tasks obj-obj |" in out
    assert "| random (valid actions) |" in out


def test_make_pictures_writes_both_pictures(tmp_path):
    out = run("scripts/make_pictures.py")
    assert "kitchen.png" in out and "egocentric_strip.png" in out
