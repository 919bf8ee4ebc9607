"""scripts/bench_learning.py: a real (tiny) training through train.py, stopped by its step budget
or by the wall-clock budget, then evaluate.py on its checkpoint."""

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest
import torch

from agent import machine
from sigint_helpers import interrupt_once_training, start_ignoring_sigint  # tests/

ROOT = Path(__file__).resolve().parents[2]
SCRIPT = ROOT / "scripts" / "bench_learning.py"
TINY = ["--train-arg=--buffer-size=2000", "--train-arg=--learning-starts=40", "--train-arg=--batch-size=8",
        "--train-arg=--max-steps=15", "--train-arg=--torch-threads=1", "--train-arg=--eval-every=0",
        "--train-arg=--average-horizon=8", "--train-arg=--num-envs=2", "--episodes", "1", "--eval-max-steps", "10"]


def _bench(args, timeout=600):
    env = dict(os.environ, MUJOCO_GL=os.environ.get("MUJOCO_GL", "egl"))
    return subprocess.run([sys.executable, str(SCRIPT), *args], cwd=ROOT, env=env, capture_output=True,
                          text=True, timeout=timeout)


def _bench_report(tmp_path, name, args):
    """Run the benchmark into tmp_path/name with --json; (completed process, report)."""
    out = tmp_path / f"{name}.json"
    r = _bench([*args, "--runs-dir", str(tmp_path), "--run-name", name, "--json", str(out), *TINY])
    assert r.returncode == 0, r.stderr[-3000:]
    return r, json.loads(out.read_text())


PICKUP = {"pickup / seen desc", "pickup / unseen desc"}
TASKS = {"pickup / seen desc": 10, "pickup / unseen desc": 10, "seen tasks / seen desc": 15,
         "seen tasks / unseen desc": 15, "unseen tasks obj-obj": 5, "unseen tasks task-obj": 5}


def _check_report(report, ended, columns=PICKUP):
    assert report["ended"] == ended and report["env_steps"] > 0 and report["wall_s"] > 0
    assert report["machine"] == machine.record()  # the CPU that gave the figures
    assert set(report["success"]) == {"online", "averaged"}  # the run keeps an average
    assert report["mode"] == "frozen" and report["encoder_weights"]["digest"]  # train.py's default mode
    for weights, row in report["success"].items():
        assert set(row) == set(columns)
        for column, value in row.items():
            assert 0.0 <= value <= 1.0
            if column in report["targets"]:
                assert report["met"][weights][column] == (value >= report["targets"][column])
            # one success rate per task type of the column, whose mean is the column's
            tasks = report["per_task"][weights][column]
            assert len(tasks) == TASKS[column]
            assert value == pytest.approx(sum(tasks.values()) / len(tasks))


def test_a_run_that_reaches_its_step_budget_is_evaluated(tmp_path):
    r, report = _bench_report(tmp_path, "b", ["--minutes", "10", "--pickup-steps", "120"])
    _check_report(report, "reached its budgets")
    assert report["env_steps"] >= 120
    counters = torch.load(tmp_path / "b" / "checkpoint.pt", map_location="cpu", weights_only=True)["counters"]
    assert counters["env_steps"] == report["env_steps"]
    assert "pickup held-out" in r.stdout and "online" in r.stdout and "averaged" in r.stdout
    assert machine.describe() in r.stdout
    # a second benchmark into the same run folder is refused, and the first run is left as it was
    again = _bench(["--minutes", "1", "--runs-dir", str(tmp_path), "--run-name", "b", *TINY])
    assert again.returncode != 0 and "exists" in again.stderr and str(tmp_path / "b") in again.stderr
    assert (tmp_path / "b" / "checkpoint.pt").is_file()


def test_the_full_curriculum_is_evaluated_in_every_column(tmp_path):
    r, report = _bench_report(tmp_path, "f", ["--stage", "full", "--minutes", "10", "--pickup-steps", "60",
                                              "--place-slice-steps", "60"])
    _check_report(report, "reached its budgets", columns=set(TASKS))
    assert report["stage"] == "full" and report["pickup_steps"] == 60 and report["place_slice_steps"] == 60
    assert set(report["targets"]) == {"seen tasks / seen desc", "seen tasks / unseen desc", "pickup / seen desc",
                                      "pickup / unseen desc"}
    assert "obj-obj" in r.stdout and "reported" in r.stdout


def test_the_time_limit_stops_the_training_with_a_save(tmp_path):
    r, report = _bench_report(tmp_path, "t", ["--minutes", "0.5", "--pickup-steps", "1000000"])
    _check_report(report, "time limit")
    assert report["env_steps"] < 1_000_000 and report["wall_s"] >= 30
    assert "Ctrl-C: saving a checkpoint" in r.stderr


def test_ctrl_c_on_the_benchmark_stops_the_training_with_a_save_and_evaluates_it(tmp_path):
    # started as a `&` job of a script is (SIGINT ignored), and signalled alone, as `kill -INT <pid>`
    out = tmp_path / "c.json"
    env = dict(os.environ, MUJOCO_GL=os.environ.get("MUJOCO_GL", "egl"))
    proc = start_ignoring_sigint([sys.executable, str(SCRIPT), "--minutes", "10", "--pickup-steps", "1000000",
                                  "--runs-dir", str(tmp_path), "--run-name", "c", "--json", str(out),
                                  "--train-arg=--log-every=20", *TINY], cwd=ROOT, env=env)
    stdout, stderr = interrupt_once_training(proc, tmp_path / "c" / "metrics.csv", timeout=300)
    assert proc.returncode == 0, stderr[-3000:]
    assert stderr.count("Ctrl-C: saving a checkpoint") == 1, stderr[-3000:]
    report = json.loads(out.read_text())
    _check_report(report, "Ctrl-C")
    assert report["env_steps"] < 1_000_000 and report["wall_s"] < 300


@pytest.mark.parametrize("bad, message", [(["--minutes", "0"], "--minutes must be a positive"),
                                          (["--minutes", "nan"], "--minutes must be a positive"),
                                          (["--episodes", "0"], "must be positive")])
def test_bad_arguments_are_refused(bad, message, tmp_path):
    r = _bench([*bad, "--runs-dir", str(tmp_path)], timeout=60)
    assert r.returncode == 2 and message in r.stderr, r.stderr
    assert not any(tmp_path.iterdir())
