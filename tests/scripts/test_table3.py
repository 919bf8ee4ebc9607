"""scripts/table3.py end to end: two models trained through both curriculum stages with tiny
budgets, evaluated, tabulated; a rerun trains nothing more and reuses the evaluations."""

import os
import re
import subprocess
import sys
from pathlib import Path

import torch

from agent import machine

ROOT = Path(__file__).resolve().parents[2]
TINY = ["--encoder=small", "--buffer-size=2000", "--learning-starts=40", "--batch-size=8", "--max-steps=15",
        "--log-every=20", "--eval-episodes=0", "--progress=false", "--torch-threads=1", "--num-envs=2"]


def table3(*args, runs, timeout=600):
    env = dict(os.environ, MUJOCO_GL=os.environ.get("MUJOCO_GL", "egl"))
    cmd = [sys.executable, "scripts/table3.py", "--runs-dir", str(runs), "--prefix", "t", *args]
    return subprocess.run(cmd, cwd=ROOT, env=env, capture_output=True, text=True, timeout=timeout)


def test_table3_trains_evaluates_and_resumes(tmp_path):
    args = ["--models", "ours,rnn", "--pickup-steps", "60", "--place-slice-steps", "60", "--episodes", "1",
            "--eval-max-steps", "4", "--weights", "online,averaged", "--train-arg=--average-horizon=8",
            *[f"--train-arg={a}" for a in TINY]]
    first = table3(*args, runs=tmp_path)
    assert first.returncode == 0, first.stdout[-3000:] + first.stderr[-3000:]
    counters = {}
    for model in ("ours", "rnn"):
        ckpt = torch.load(tmp_path / f"t_{model}" / "checkpoint.pt", map_location="cpu", weights_only=True)
        counters[model] = ckpt["counters"]
        assert ckpt["config"]["model"] == model and ckpt["config"]["encoder"] == "small"
        assert counters[model]["stage"] == 1 and counters[model]["env_steps"] >= 120
        assert (tmp_path / f"t_{model}" / "table3_eval.json").exists()
        assert (tmp_path / f"t_{model}" / "table3_eval_averaged.json").exists()
    text = (tmp_path / "t_table3.md").read_text()
    rows = [line for line in text.splitlines() if line.startswith("| (c) ours") or line.startswith("| RNN")]
    assert len(rows) == 4 and sum("averaged weights" in row for row in rows) == 2, text
    for row in rows:
        values = [float(v) for v in re.findall(r"\| (\d\.\d\d)", row)]
        assert len(values) == 6 and all(0.0 <= v <= 1.0 for v in values), row
    assert "--pickup-steps 60 --place-slice-steps 60" in text

    (tmp_path / "t_ours" / "replay.npz").unlink()  # resumed without its replay, but with nothing left to train
    again = table3(*args, runs=tmp_path)
    assert again.returncode == 0, again.stdout[-3000:] + again.stderr[-3000:]
    assert again.stdout.count("evaluation reused") == 4
    assert "without its replay" not in again.stdout
    for model in ("ours", "rnn"):
        ckpt = torch.load(tmp_path / f"t_{model}" / "checkpoint.pt", map_location="cpu", weights_only=True)
        assert ckpt["counters"]["env_steps"] == counters[model]["env_steps"]
    assert (tmp_path / "t_table3.md").read_text() == text


def test_table3_passes_ctrl_c_on_to_the_training_which_saves(tmp_path):
    # started as a `&` job of a script is (SIGINT ignored), and signalled alone, as `kill -INT <pid>`
    from sigint_helpers import interrupt_once_training, start_ignoring_sigint

    env = dict(os.environ, MUJOCO_GL=os.environ.get("MUJOCO_GL", "egl"))
    cmd = [sys.executable, "scripts/table3.py", "--runs-dir", str(tmp_path), "--prefix", "t", "--models", "ours",
           "--pickup-steps", "1000000", "--place-slice-steps", "60", *[f"--train-arg={a}" for a in TINY]]
    proc = start_ignoring_sigint(cmd, cwd=ROOT, env=env)
    out, err = interrupt_once_training(proc, tmp_path / "t_ours" / "metrics.csv", timeout=90)
    assert proc.returncode == 130, out[-3000:] + err[-3000:]
    assert "interrupted: run=t_ours" in out and "table3: interrupted while training ours" in err, out + err
    assert "Traceback" not in err, err[-3000:]
    c = torch.load(tmp_path / "t_ours" / "checkpoint.pt", map_location="cpu", weights_only=True)["counters"]
    assert c["stage"] == 0 and 0 < c["env_steps"] < 1000000


def test_table3_interrupted_while_evaluating_keeps_the_run_and_no_part_of_the_evaluation(tmp_path):
    import signal
    import time

    env = dict(os.environ, MUJOCO_GL=os.environ.get("MUJOCO_GL", "egl"))
    cmd = [sys.executable, "scripts/table3.py", "--runs-dir", str(tmp_path), "--prefix", "t", "--models", "ours",
           "--pickup-steps", "60", "--place-slice-steps", "60", "--episodes", "20", "--weights", "online",
           *[f"--train-arg={a}" for a in TINY]]
    proc = subprocess.Popen(cmd, cwd=ROOT, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_IGN))
    try:
        for line in proc.stdout:
            if "scripts/evaluate.py" in line:  # the training is done and its evaluation has started
                break
        time.sleep(3.0)
        assert proc.poll() is None, proc.communicate()[1][-3000:]
        proc.send_signal(signal.SIGINT)
        out, err = proc.communicate(timeout=60)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    assert proc.returncode == 130 and "Traceback" not in err, err[-3000:]
    assert "table3: interrupted; the runs trained so far" in err, err[-3000:]
    run = tmp_path / "t_ours"
    assert (run / "checkpoint.pt").is_file()
    assert not [p.name for p in run.iterdir() if p.name.startswith("table3_eval")]  # nothing half-done kept
    assert not (tmp_path / "t_table3.md").exists()


def test_table3_results_folder_keeps_rows_whose_runs_are_gone(tmp_path):
    import json
    import shutil

    sys.path.insert(0, str(ROOT / "scripts"))
    import table3 as table3_mod

    results = tmp_path / "results"
    args = ["--models", "rnn", "--pickup-steps", "60", "--place-slice-steps", "60", "--episodes", "1",
            "--eval-max-steps", "4", "--train-arg=--average-horizon=8", "--results", str(results),
            *[f"--train-arg={a}" for a in TINY]]
    first = table3(*args, runs=tmp_path / "runs")
    assert first.returncode == 0, first.stdout[-3000:] + first.stderr[-3000:]
    assert sorted(p.name for p in results.iterdir()) == ["t_rnn.json", "t_rnn_averaged.json"]
    kept = json.loads((results / "t_rnn.json").read_text())
    assert kept["train"] == {"model": "rnn", "pickup_steps": 60, "place_slice_steps": 60, "seed": 1,
                             "train_arg": ["--average-horizon=8", *TINY],
                             "train_defaults": table3_mod.train_defaults()}
    assert kept["stamp"]["env_steps"] >= 120 and kept["stamp"]["episodes"] == 1
    # the machine it trained on, as the run's checkpoint keeps it (one start, no resume)
    ckpt = torch.load(tmp_path / "runs" / "t_rnn" / "checkpoint.pt", map_location="cpu", weights_only=True)
    assert kept["machines"] == ckpt["machines"] and len(kept["machines"]) == 1
    assert kept["machines"][0]["env_steps"] == 0 and kept["machines"][0]["cpu"] == machine.cpu_model()
    text = (tmp_path / "runs" / "t_table3.md").read_text()

    shutil.rmtree(tmp_path / "runs" / "t_rnn")  # a later session: this run's folder is gone
    again = table3(*args, runs=tmp_path / "runs")
    assert again.returncode == 0, again.stdout[-3000:] + again.stderr[-3000:]
    assert "rnn: rows reused from" in again.stdout and not (tmp_path / "runs" / "t_rnn").exists()
    assert "scripts/train.py" not in again.stdout and "scripts/evaluate.py" not in again.stdout
    assert (tmp_path / "runs" / "t_table3.md").read_text() == text

    # Other training or evaluation settings do not take the kept rows.
    train_stamp, eval_stamp = kept["train"], {"episodes": 1, "seed": 1234, "max_steps": 4}
    assert table3_mod.kept_rows(results, "t_rnn", ["online", "averaged"], train_stamp, eval_stamp)
    assert table3_mod.kept_rows(results, "t_rnn", ["online"], {**train_stamp, "seed": 2}, eval_stamp) is None
    assert table3_mod.kept_rows(results, "t_rnn", ["online"], train_stamp, {**eval_stamp, "episodes": 2}) is None
    assert table3_mod.kept_rows(results, "t_full", ["online"], {**train_stamp, "model": "full"}, eval_stamp) is None
    defaults = train_stamp["train_defaults"]
    changed = {**defaults, "learning_rate": 2 * defaults["learning_rate"]}  # a default of train.py changed since
    assert table3_mod.kept_rows(results, "t_rnn", ["online"], {**train_stamp, "train_defaults": changed},
                                eval_stamp) is None
    (results / "t_rnn_averaged.json").write_text("{not json")
    assert table3_mod.kept_rows(results, "t_rnn", ["online", "averaged"], train_stamp, eval_stamp) is None


def test_two_table3_commands_evaluating_one_run_at_once_both_finish(tmp_path):
    # The campaign's way: a second command evaluates the averaged weights while the first goes on.
    # Here both evaluate the same finished run at once and must both end with the same row.
    base = ["--models", "rnn", "--pickup-steps", "60", "--place-slice-steps", "60", "--episodes", "2",
            "--eval-max-steps", "4", "--train-arg=--average-horizon=8", *[f"--train-arg={a}" for a in TINY]]
    trained = table3(*base, "--weights", "online", runs=tmp_path)
    assert trained.returncode == 0, trained.stdout[-3000:] + trained.stderr[-3000:]
    env = dict(os.environ, MUJOCO_GL=os.environ.get("MUJOCO_GL", "egl"))
    cmd = [sys.executable, "scripts/table3.py", "--runs-dir", str(tmp_path), "--prefix", "t", *base,
           "--weights", "averaged"]
    procs = [subprocess.Popen(cmd, cwd=ROOT, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
             for _ in range(2)]
    rows = []
    for p in procs:
        out, err = p.communicate(timeout=600)
        assert p.returncode == 0 and "Traceback" not in err, out[-3000:] + err[-3000:]
        rows.append([line for line in out.splitlines() if line.startswith("| RNN") and "averaged weights" in line])
    assert rows[0] and rows[0] == rows[1], rows
    run = tmp_path / "t_rnn"
    assert sorted(p.name for p in run.iterdir() if p.name.startswith("table3_eval")) == [
        "table3_eval.json", "table3_eval_averaged.json"]  # no file of either process left behind


def test_refilled_resumes_names_the_parts_that_trained_from_an_empty_replay():
    sys.path.insert(0, str(ROOT / "scripts"))
    import table3 as table3_mod

    record = machine.record()
    machines = [{"env_steps": 0, **record, "replay": 0},  # a start: empty, as every start is
                {"env_steps": 100, **record, "replay": 95},  # resumed with its replay
                {"env_steps": 150, **record, "replay": 0},  # resumed without it, and trained on
                {"env_steps": 300, **record, "replay": 0},  # resumed finished: nothing trained after
                {"env_steps": 200, **record}]  # a record from before the replay was kept
    assert table3_mod.refilled_resumes(machines, 300) == [150]
    assert table3_mod.refilled_resumes([], 300) == []


def test_table3_refuses_bad_arguments(tmp_path):
    bad = table3("--models", "ours,foo", "--pickup-steps", "5", "--place-slice-steps", "5", runs=tmp_path)
    assert bad.returncode == 2 and "from ours, no_cross_modal, full, rnn, gated_attention" in bad.stderr
    own = table3("--pickup-steps", "5", "--place-slice-steps", "5", "--train-arg=--model=rnn", runs=tmp_path)
    assert own.returncode == 2 and "sets that option itself" in own.stderr
    zero = table3("--pickup-steps", "0", "--place-slice-steps", "5", runs=tmp_path)
    assert zero.returncode == 2 and "--pickup-steps must be at least 1" in zero.stderr
    weights = table3("--pickup-steps", "5", "--place-slice-steps", "5", "--weights", "online,target", runs=tmp_path)
    assert weights.returncode == 2 and "--weights takes online and averaged" in weights.stderr
    unkept = table3("--pickup-steps", "5", "--place-slice-steps", "5", "--weights", "averaged",
                    "--train-arg=--average-horizon=0", runs=tmp_path)
    assert unkept.returncode == 2 and "add --train-arg=--average-horizon=N" in unkept.stderr
    # mistakes that would only have shown after training, or trained something else
    steps = ("--pickup-steps", "5", "--place-slice-steps", "5", "--dry-run")
    (tmp_path / "afile").write_text("")
    for extra, says in ((["--train-arg=--mod=rnn"], "train.py has no option --mod"),  # not read as --model
                        (["--train-arg=--seed", "--train-arg=3"], "sets that option itself"),
                        (["--train-arg=small"], "not a train.py option"),
                        (["--prefix", "a/b"], "--prefix must be a plain name"),
                        (["--eval-seed", "-1"], "--eval-seed must be a non-negative integer"),
                        (["--results", str(tmp_path / "afile")], "is a file, not a folder")):
        res = table3(*steps, *extra, runs=tmp_path)
        assert res.returncode == 2 and says in res.stderr, (extra, res.stderr[-1500:])
    (tmp_path / "afile").unlink()
    split = table3(*steps, "--train-arg=--encoder", "--train-arg=small", runs=tmp_path)  # a value on its own
    assert split.returncode == 0 and "--encoder small" in split.stdout, split.stderr[-1500:]
    dry = table3("--pickup-steps", "5", "--place-slice-steps", "5", "--dry-run", runs=tmp_path)
    assert dry.returncode == 0 and dry.stdout.count("scripts/train.py") == 5 and not list(tmp_path.iterdir())


def test_every_table3_row_trains_from_the_reward_alone(tmp_path):
    """train.py's default pickup stage has a supervised grounding term that only models with
    cross-modal attention can take: table3.py leaves it out of every row, so that the rows differ
    in the model only; a --pickup-settings of the user's, or the end-to-end mode (which has none), is left as it is."""
    steps = ("--pickup-steps", "5", "--place-slice-steps", "5", "--dry-run")
    dry = table3(*steps, runs=tmp_path)
    lines = dry.stdout.strip().splitlines()
    assert dry.returncode == 0 and len(lines) == 5, dry.stderr[-1500:]
    assert all(line.count("--pickup-settings") == 1 and "--pickup-settings=replay_ratio=0.125" in line for line in lines)
    assert not any("grounding" in line for line in lines)
    e2e = table3(*steps, "--train-arg=--mode=end_to_end", runs=tmp_path)
    assert e2e.returncode == 0 and "--pickup-settings" not in e2e.stdout
    own = table3(*steps, "--train-arg=--pickup-settings=replay_ratio=0.25", runs=tmp_path)
    assert own.returncode == 0 and all(line.count("--pickup-settings") == 1 for line in own.stdout.strip().splitlines())
    assert "--pickup-settings=replay_ratio=0.25" in own.stdout
    # a run that has a checkpoint resumes with the settings it began with: nothing added
    (tmp_path / "t_rnn").mkdir()
    (tmp_path / "t_rnn" / "checkpoint.pt").write_bytes(b"")
    lines = table3(*steps, runs=tmp_path).stdout.strip().splitlines()
    rnn = [line for line in lines if "--model rnn" in line]
    assert len(lines) == 5 and len(rnn) == 1 and rnn[0].endswith("--resume") and "--pickup-settings" not in rnn[0]
    assert all("--pickup-settings=replay_ratio=0.125" in line for line in lines if line not in rnn)
    # what train.py then trains for (c), parsed as it parses it
    from agent import config

    cfg, given = config.parse_args(["--model", "ours", "--pickup-settings=replay_ratio=0.125"])
    assert config.stage_config(cfg, "pickup").grounding_loss == 0.0 and config.stage_config(cfg, "pickup").replay_ratio == 0.125


def test_table3_reads_train_py_defaults_and_the_last_average_horizon_given():
    import dataclasses
    import importlib.util

    from agent.config import MODE_PRESETS, TrainConfig

    spec = importlib.util.spec_from_file_location("table3_under_test", ROOT / "scripts" / "table3.py")
    table3_mod = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = table3_mod  # dataclasses resolve string annotations through sys.modules
    spec.loader.exec_module(table3_mod)
    # every default, as the trainer's dataclass has it, and the modes' presets
    assert table3_mod.train_defaults() == {**{f.name: f.default for f in dataclasses.fields(TrainConfig)},
                                           "mode_presets": MODE_PRESETS}
    assert table3_mod.averaging([]) == (TrainConfig().average_horizon != 0)
    assert not table3_mod.averaging(["--average-horizon=8", "--average-horizon", "0"])
    assert table3_mod.averaging(["--average-horizon=0", "--average-horizon=16"])
    assert table3_mod.averaging(["--mode=end_to_end"]) == (MODE_PRESETS["end_to_end"]["average_horizon"] != 0)
