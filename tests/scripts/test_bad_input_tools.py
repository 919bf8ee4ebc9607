"""Bad input to the tool scripts (replay_episode, table3_seeds, bench_env, bench_update,
bench_learning, build_assets) is refused with a clear message on stderr and a non-zero exit, no
traceback, and nothing written or overwritten. Each case fails before any simulation or training."""

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

ROOT = Path(__file__).resolve().parents[2]
ROWS = ROOT / "docs" / "table3"
# a train.py argument that does not exist: were a benchmark to start its training after all, the
# training would stop at once instead of running
NO_TRAINING = "--train-arg=--no-such-train-py-argument"


def script(name, *args, timeout=120):
    env = {k: v for k, v in os.environ.items() if k != "PYOPENGL_PLATFORM"}
    env.setdefault("MUJOCO_GL", "egl")
    return subprocess.run([sys.executable, f"scripts/{name}", *map(str, args)], cwd=ROOT, env=env,
                          capture_output=True, text=True, timeout=timeout)


def refused(res, *words, code=None):
    assert res.returncode != 0 if code is None else res.returncode == code, (res.returncode, res.stdout, res.stderr)
    assert "Traceback" not in res.stderr, res.stderr
    for w in words:
        assert w in res.stderr, (w, res.stderr)


# --- replay_episode.py ---------------------------------------------------------------------------

def _record(**change):
    """An episode record as KitchenCore.episode_record writes it (no actions: nothing to step)."""
    rec = {"split": "train", "tasks": ["pickup knife"], "max_steps": 100,
           "rng_state": np.random.default_rng(0).bit_generator.state, "task": None, "instruction": None,
           "actions": []}
    rec.update(change)
    return rec


def test_replay_refuses_a_binary_file(tmp_path):
    path = tmp_path / "physics_errors.jsonl"
    path.write_bytes(b"\x80\x81\xff\x00\x9c")
    refused(script("replay_episode.py", path), str(path), "not a text file")


@pytest.mark.parametrize("record, words", [
    (1, ["is of type int"]),
    ([1, 2], ["is of type list"]),
    ("not json", ["not JSON"]),
    (_record(rng_state={"bit_generator": "MT19937", "state": {}}), ["rng_state", "PCG64"]),
    (_record(rng_state={"bit_generator": "PCG64"}), ["rng_state", "PCG64"]),
    (_record(rng_state=7), ["rng_state", "PCG64"]),
    (_record(actions=3), ['"actions"']),
    (_record(actions=[1, "x"]), ["action 1"]),
    (_record(split=["train"]), ['"split"']),
    (_record(tasks=5), ['"tasks"']),
])
def test_replay_refuses_a_record_it_cannot_replay_naming_file_and_line(tmp_path, record, words):
    path = tmp_path / "physics_errors.jsonl"
    # a good record first: the bad one is found before anything is replayed
    path.write_text(json.dumps({"env_steps": 1, "error": "", "record": _record()}) + "\n\n"
                    + json.dumps({"env_steps": 2, "error": "x", "record": record}) + "\n")
    res = script("replay_episode.py", path)
    refused(res, f"{path}:3", *words)
    assert res.stdout == ""


def test_replay_refuses_a_record_whose_task_is_not_a_name(tmp_path):
    path = tmp_path / "physics_errors.jsonl"
    path.write_text(json.dumps({"record": _record(task=["pickup knife"])}) + "\n")
    refused(script("replay_episode.py", path), f"{path}:1", '"task"')


@pytest.mark.parametrize("index", [[], ["--index", "0"]])
def test_replay_says_an_empty_file_holds_no_records(tmp_path, index):
    path = tmp_path / "physics_errors.jsonl"
    path.write_text("\n  \n")
    res = script("replay_episode.py", path, *index)
    refused(res, str(path), "holds no records")
    assert "0..-1" not in res.stderr


# --- table3_seeds.py -----------------------------------------------------------------------------

@pytest.mark.parametrize("where", ["folder", "no folder", "proc"])
def test_table3_seeds_checks_out_before_work_and_leaves_no_part(tmp_path, where):
    if where == "folder":
        out = tmp_path / "outdir"
        out.mkdir()
        words = [str(out), "is a folder"]
    elif where == "no folder":
        out = tmp_path / "nope" / "t.md"
        words = [str(out), "does not exist"]
    else:
        if not Path("/proc/self").is_dir():
            pytest.skip("no /proc here")
        out = Path("/proc/table3_seeds_test.md")
        words = [str(out), "cannot write"]
    res = script("table3_seeds.py", ROWS, "--prefixes", "t3", "--out", out)
    refused(res, *words, code=2)
    assert res.stdout == ""
    assert sorted(p.name for p in tmp_path.rglob("*")) == (["outdir"] if where == "folder" else [])


@pytest.mark.parametrize("change, words", [
    (lambda row: row.update(stamp=[1, 2]), ['"stamp"', "list"]),
    (lambda row: row["train"].update(train_arg=5), ["train_arg", "5"]),
    (lambda row: row["train"].update(train_arg="--encoder=small"), ["train_arg"]),
    (lambda row: row["train"].update(seed=[1]), ["train.seed"]),
])
def test_table3_seeds_refuses_malformed_rows_naming_the_file(tmp_path, change, words):
    rows = tmp_path / "rows"
    rows.mkdir()
    row = json.loads((ROWS / "t3s2_ours.json").read_text())
    change(row)
    (rows / "t3s2_ours.json").write_text(json.dumps(row))
    out = tmp_path / "table.md"
    out.write_text("an earlier table\n")
    res = script("table3_seeds.py", rows, "--out", out)
    refused(res, str(rows / "t3s2_ours.json"), *words, code=2)
    assert out.read_text() == "an earlier table\n" and sorted(p.name for p in tmp_path.glob("table.md*")) == ["table.md"]


# --- bench_env.py, bench_update.py ---------------------------------------------------------------

@pytest.mark.parametrize("args, words", [
    (["--repeats", "0"], ["--repeats", ">= 1"]),
    (["--steps", "0"], ["--steps", ">= 1"]),
    (["--vector", "a"], ["--vector", "'a'"]),
    (["--vector", "1,,2"], ["--vector", "'1,,2'"]),
    (["--vector", "2,0", "--steps", "1", "--repeats", "1"], ["--vector", "each >= 1"]),
])
def test_bench_env_validates_its_arguments_up_front(args, words):
    res = script("bench_env.py", *args, timeout=60)
    refused(res, *words, code=2)
    assert res.stdout == ""


@pytest.mark.parametrize("flag", ["--threads", "--updates", "--rounds", "--batch-size"])
def test_bench_update_refuses_counts_below_one(flag):
    res = script("bench_update.py", flag, "0", "--rows", "cnn", timeout=120)
    refused(res, f"{flag} takes a whole number >= 1; got 0", code=2)
    assert res.stdout == ""


def test_bench_update_refuses_a_negative_grounding_weight():
    res = script("bench_update.py", "--rows", "frozen", "--grounding-loss", "-1", timeout=120)
    refused(res, "--grounding-loss takes a weight >= 0", "got -1.0", code=2)
    assert res.stdout == ""


# --- bench_learning.py ---------------------------------------------------------------------------

@pytest.mark.parametrize("args, words", [
    (["--eval-seed", "-1"], ["--eval-seed", "-1"]),
    (["--eval-max-steps", "0"], ["--eval-max-steps", "got 0"]),
])
def test_bench_learning_checks_the_evaluation_settings_before_training(tmp_path, args, words):
    runs = tmp_path / "runs"
    res = script("bench_learning.py", *args, "--runs-dir", runs, "--minutes", "0.05", NO_TRAINING, timeout=120)
    refused(res, *words, code=2)
    assert "train.py" not in res.stdout and not runs.exists()


@pytest.mark.parametrize("where", ["no folder", "folder", "proc"])
def test_bench_learning_checks_json_is_writable_before_training(tmp_path, where):
    runs = tmp_path / "runs"
    if where == "no folder":
        path, words = tmp_path / "nope" / "report.json", ["does not exist"]
    elif where == "folder":
        path, words = tmp_path / "report", ["is a folder"]
        path.mkdir()
    else:
        if not Path("/proc/self").is_dir():
            pytest.skip("no /proc here")
        path, words = Path("/proc/bench_learning_test.json"), ["cannot write"]
    res = script("bench_learning.py", "--json", path, "--runs-dir", runs, "--minutes", "0.05", NO_TRAINING,
                 timeout=120)
    refused(res, "--json", str(path), *words)
    assert "train.py" not in res.stdout and not runs.exists()
    assert sorted(p.name for p in tmp_path.rglob("*")) == (["report"] if where == "folder" else [])


# --- build_assets.py -----------------------------------------------------------------------------

def test_build_assets_refuses_an_out_that_is_a_file_or_cannot_be_made(tmp_path):
    file = tmp_path / "file"
    file.write_text("keep me\n")
    refused(script("build_assets.py", "--out", file, "-q"), str(file), "is not a folder")
    refused(script("build_assets.py", "--out", file / "assets", "-q"), str(file / "assets"), "cannot make")
    assert file.read_text() == "keep me\n" and sorted(p.name for p in tmp_path.iterdir()) == ["file"]
    if Path("/proc/self").is_dir():
        refused(script("build_assets.py", "--out", "/proc/build_assets_test", "-q"), "/proc/build_assets_test",
                "cannot make")
