"""scripts/table3.py --ray: the grid's runs as Ray tasks on a local Ray (2 CPUs, a run on each),
with tiny budgets. The same rows as without Ray; a run whose worker is killed is retried and
resumes its checkpoint; a run that fails on its own fails once, with its message, and the others
go on; without Ray installed, --ray says which extra to install."""

import importlib.util
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
import torch

ROOT = Path(__file__).resolve().parents[2]
TINY = ["--encoder=small", "--buffer-size=2000", "--learning-starts=40", "--batch-size=8", "--max-steps=15",
        "--log-every=20", "--eval-episodes=0", "--eval-every=0", "--progress=false", "--torch-threads=1",
        "--num-envs=1", "--vector=sync", "--save-replay=false"]
EVAL = ["--episodes", "1", "--eval-max-steps", "5", "--weights", "online"]
RAY = ["--ray", "--ray-cpus", "2", "--cpus-per-run", "1"]  # a Ray started in the command, a run on each CPU
pytestmark = pytest.mark.xdist_group("ray")  # one local Ray cluster at a time under pytest -n
needs_ray = pytest.mark.skipif(importlib.util.find_spec("ray") is None,
                               reason='Ray is an optional extra: pip install -e ".[ray]" (scripts/setup.sh does)')


def command(*args, runs, results):
    return [sys.executable, "scripts/table3.py", "--runs-dir", str(runs), "--results", str(results), "--prefix", "t",
            *EVAL, *[f"--train-arg={a}" for a in TINY], *args]


def env(**extra):
    out = dict(os.environ, MUJOCO_GL=os.environ.get("MUJOCO_GL", "egl"), **extra)
    out.pop("RAY_ADDRESS", None)  # always the Ray the command starts
    return out


def table3(*args, runs, results, timeout=300, **extra):
    return subprocess.run(command(*args, runs=runs, results=results), cwd=ROOT, env=env(**extra),
                          capture_output=True, text=True, timeout=timeout)


def attempts(run: Path) -> int:
    """How many times table3 started a process of this run under Ray (its log has a line for each)."""
    log = run / "table3.log"
    return sum(line.startswith("=== table3:") and "scripts/train.py" in line
               for line in log.read_text().splitlines()) if log.exists() else 0


def _pids_of(needle: list[str]) -> list[int]:
    found = []
    for entry in Path("/proc").iterdir():
        if entry.name.isdigit():
            try:
                argv = (entry / "cmdline").read_bytes().decode(errors="replace").split("\0")
            except OSError:
                continue
            if all(n in argv for n in needle):
                found.append(int(entry.name))
    return found


def _ppid(pid: int) -> int:
    stat = Path(f"/proc/{pid}/stat").read_text()
    return int(stat.rsplit(")", 1)[1].split()[1])


@needs_ray
def test_ray_grid_writes_the_same_rows_as_without_ray_and_a_rerun_trains_nothing(tmp_path):
    grid = ["--models", "ours,rnn", "--pickup-steps", "150", "--place-slice-steps", "100"]
    # the same grid without Ray at the same time, in folders of its own (one process at a time)
    plain = subprocess.Popen(command(*grid, runs=tmp_path / "runs", results=tmp_path / "rows"), cwd=ROOT, env=env(),
                             stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        on_ray = table3(*grid, *RAY, runs=tmp_path / "ray_runs", results=tmp_path / "ray_rows")
        out, err = plain.communicate(timeout=300)
    finally:
        if plain.poll() is None:
            plain.kill()
            plain.wait()
    assert on_ray.returncode == 0, on_ray.stdout[-3000:] + on_ray.stderr[-3000:]
    assert "table3: on a Ray started here: 1 node(s), 2 CPUs" in on_ray.stdout
    assert plain.returncode == 0, out[-3000:] + err[-3000:]

    names = sorted(p.name for p in (tmp_path / "rows").iterdir())
    assert names == ["t_ours.json", "t_rnn.json"]
    assert sorted(p.name for p in (tmp_path / "ray_rows").iterdir()) == names
    for name in names:  # training settings, counters, results and machine: all alike
        assert json.loads((tmp_path / "ray_rows" / name).read_text()) == json.loads((tmp_path / "rows" / name).read_text())
    for model in ("ours", "rnn"):
        assert attempts(tmp_path / "ray_runs" / f"t_{model}") == 1
    table_of = {where: (tmp_path / where / "t_table3.md").read_text() for where in ("ray_runs", "runs")}
    assert table_of["ray_runs"] == table_of["runs"] and "RNN baseline (250 env steps)" in table_of["runs"]

    again = table3(*grid, *RAY, runs=tmp_path / "ray_runs", results=tmp_path / "ray_rows")
    assert again.returncode == 0, again.stdout[-3000:] + again.stderr[-3000:]
    for model in ("ours", "rnn"):  # the rerun's lines in the run's log: a resume that trains nothing, no evaluation
        rerun = (tmp_path / "ray_runs" / f"t_{model}" / "table3.log").read_text().rsplit("=== table3:", 1)[1]
        assert "scripts/train.py" in rerun.splitlines()[0] and "--resume" in rerun.splitlines()[0]
        assert "evaluation reused" in rerun and "scripts/evaluate.py" not in rerun, rerun
    for model in ("ours", "rnn"):
        c = torch.load(tmp_path / "ray_runs" / f"t_{model}" / "checkpoint.pt", map_location="cpu",
                       weights_only=True)["counters"]
        assert c["env_steps"] == 250  # resumed finished: trained no further
    assert (tmp_path / "ray_runs" / "t_table3.md").read_text() == table_of["runs"]


@needs_ray
def test_ray_retries_a_killed_run_from_its_checkpoint_while_a_failing_run_fails_once(tmp_path):
    runs, results = tmp_path / "runs", tmp_path / "rows"
    (runs / "t_rnn").mkdir(parents=True)
    (runs / "t_rnn" / "checkpoint.pt").write_bytes(b"not a checkpoint")  # rnn fails on its own when resumed
    cmd = command("--models", "ours,rnn", "--pickup-steps", "700", "--place-slice-steps", "100",
                  "--train-arg=--save-every=100", *RAY, runs=runs, results=results)
    proc = subprocess.Popen(cmd, cwd=ROOT, env=env(), stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        ckpt = runs / "t_ours" / "checkpoint.pt"
        deadline = time.time() + 120
        while not ckpt.exists() and time.time() < deadline and proc.poll() is None:
            time.sleep(0.1)
        assert ckpt.exists(), proc.communicate()[1][-3000:] if proc.poll() is not None else "no checkpoint yet"
        (trainer,) = _pids_of(["--run-name", "t_ours", "--runs-dir", str(runs)])
        worker = _ppid(trainer)
        assert "ray" in Path(f"/proc/{worker}/cmdline").read_bytes().decode(errors="replace").lower()
        os.kill(worker, signal.SIGKILL)  # the Ray worker running ours dies mid-training
        deadline = time.time() + 10  # and its train.py with it: no orphan trains on beside the retry
        while Path(f"/proc/{trainer}").exists() and time.time() < deadline:
            time.sleep(0.1)
        assert not Path(f"/proc/{trainer}").exists() or "Z" in Path(f"/proc/{trainer}/stat").read_text().split()[2]
        out, err = proc.communicate(timeout=240)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    assert proc.returncode == 1, out[-3000:] + err[-3000:]  # rnn failed; ours is done
    assert "Traceback" not in err, err[-3000:]
    saved = torch.load(runs / "t_ours" / "checkpoint.pt", map_location="cpu", weights_only=True)
    assert saved["counters"]["env_steps"] == 800 and saved["counters"]["stage"] == 1
    starts = [m["env_steps"] for m in saved["machines"]]  # one record per start and resume
    assert len(starts) == 2 and starts[0] == 0 and starts[1] >= 100, starts  # resumed, not from scratch
    assert attempts(runs / "t_ours") == 2 and "resumed from" in (runs / "t_ours" / "table3.log").read_text()
    assert (results / "t_ours.json").is_file() and not (results / "t_rnn.json").exists()
    assert attempts(runs / "t_rnn") == 1  # its own failure: not retried
    assert "t_rnn: failed: training rnn failed (exit status 1)" in err and "is corrupt, truncated or not a checkpoint" in err
    assert "1 of 2 runs did not finish" in err and "(incomplete: not written)" in out
    assert not (runs / "t_table3.md").exists()


@needs_ray
def test_ray_ctrl_c_stops_the_sweep_and_each_run_saves_a_checkpoint(tmp_path):
    # a Ctrl-C at a terminal: SIGINT to the command's whole process group (the Ray it started is in it)
    runs = tmp_path / "runs"
    cmd = command("--models", "ours", "--pickup-steps", "1000000", "--place-slice-steps", "100", *RAY,
                  runs=runs, results=tmp_path / "rows")
    proc = subprocess.Popen(cmd, cwd=ROOT, env=env(), stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            start_new_session=True)
    try:
        metrics = runs / "t_ours" / "metrics.csv"
        deadline = time.time() + 120
        while time.time() < deadline and proc.poll() is None:
            if metrics.exists() and len(metrics.read_text().splitlines()) > 5:
                break
            time.sleep(0.2)
        assert proc.poll() is None, proc.communicate()[1][-3000:]
        os.killpg(proc.pid, signal.SIGINT)
        out, err = proc.communicate(timeout=120)
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait()
    assert proc.returncode == 130, out[-3000:] + err[-3000:]
    assert "table3: interrupted; every run saved a checkpoint" in err and "Traceback" not in err, err[-3000:]
    log = (runs / "t_ours" / "table3.log").read_text()
    assert "Ctrl-C: saving a checkpoint" in log and "interrupted: run=t_ours" in log, log[-3000:]
    c = torch.load(runs / "t_ours" / "checkpoint.pt", map_location="cpu", weights_only=True)["counters"]
    assert c["stage"] == 0 and 0 < c["env_steps"] < 1000000
    assert not _pids_of(["--run-name", "t_ours", "--runs-dir", str(runs)])  # nothing left running


@needs_ray
def test_ray_a_bad_train_arg_fails_each_run_once_with_its_message(tmp_path):
    runs = tmp_path / "runs"
    res = table3("--models", "ours,rnn", "--pickup-steps", "50", "--place-slice-steps", "50",
                 "--train-arg=--word-dropout=1.5", *RAY, runs=runs, results=tmp_path / "rows", timeout=180)
    assert res.returncode == 1 and "Traceback" not in res.stderr, res.stdout[-3000:] + res.stderr[-3000:]
    for model in ("ours", "rnn"):  # both tried, once each, and each failure shown with train.py's message
        assert attempts(runs / f"t_{model}") == 1
        assert f"t_{model}: failed: training {model} failed (exit status 1):" in res.stderr
    assert res.stderr.count("--word-dropout must be in [0, 1), got 1.5") >= 2, res.stderr[-3000:]
    assert "2 of 2 runs did not finish" in res.stderr


def test_without_ray_installed_ray_names_the_extra_and_the_rest_works(tmp_path):
    shim = tmp_path / "shim"
    shim.mkdir()
    (shim / "ray.py").write_text("raise ModuleNotFoundError(\"No module named 'ray'\", name='ray')\n")
    no_ray = {"PYTHONPATH": str(shim)}
    args = ("--models", "ours", "--pickup-steps", "5", "--place-slice-steps", "5", "--dry-run")
    res = table3(*args, "--ray", runs=tmp_path / "runs", results=tmp_path / "rows", timeout=60, **no_ray)
    assert res.returncode == 2 and "Traceback" not in res.stderr, res.stderr[-2000:]
    assert '--ray needs Ray, an optional extra of this project: pip install -e ".[ray]"' in res.stderr
    plain = table3(*args, runs=tmp_path / "runs", results=tmp_path / "rows", timeout=60, **no_ray)
    assert plain.returncode == 0 and "scripts/train.py" in plain.stdout, plain.stderr[-2000:]


def _table3_module():
    sys.path.insert(0, str(ROOT / "scripts"))
    import table3

    return table3


@pytest.mark.parametrize("extra, says", [
    (["--cpus-per-run", "1"], "--cpus-per-run: only with --ray"),
    (["--ray", "--cpus-per-run", "0"], "--cpus-per-run must be above 0"),
    (["--ray", "localhost:6379", "--ray-cpus", "2"], "--ray-cpus and --ray-gpus size a Ray started here"),
    (["--seeds", "1,2"], "--seeds with several seeds needs --results"),
    (["--seeds", "1,x"], "--seeds takes a comma-separated list"),
    (["--seeds", "1,1", "--results", "rows"], "--seeds lists a seed twice"),
    (["--seeds", "1,2", "--seed", "3"], "give --seed or --seeds, not both"),
])
def test_table3_refuses_bad_ray_and_seeds_arguments(tmp_path, capsys, extra, says):
    with pytest.raises(SystemExit) as stop:
        _table3_module().main(["--runs-dir", str(tmp_path), "--pickup-steps", "5", "--place-slice-steps", "5",
                               "--dry-run", *extra])
    assert stop.value.code == 2 and says in capsys.readouterr().err


def test_seeds_make_a_grid_named_as_docs_table3_names_its_rows(tmp_path, capsys):
    assert _table3_module().main(["--runs-dir", str(tmp_path), "--prefix", "t3", "--models", "ours,rnn",
                                  "--seeds", "1,2,3", "--results", str(tmp_path / "rows"), "--pickup-steps", "5",
                                  "--place-slice-steps", "5", "--dry-run"]) == 0
    runs = [(line.split("--run-name ")[1].split()[0], line.split("--seed ")[1].split()[0])
            for line in capsys.readouterr().out.splitlines()]
    assert runs == [("t3_ours", "1"), ("t3_rnn", "1"), ("t3s2_ours", "2"), ("t3s2_rnn", "2"),
                    ("t3s3_ours", "3"), ("t3s3_rnn", "3")]
    assert not list(tmp_path.iterdir())


def test_a_seeds_grid_takes_each_seeds_kept_rows_and_prints_the_pooled_table(tmp_path, capfd):
    """Rows kept for seeds 1 and 2 (t3, t3s2) whose run folders are gone: the grid trains nothing,
    prints each seed's table and the two pooled by table3_seeds.py (the mean and its standard error)."""
    table3 = _table3_module()
    rows, runs = tmp_path / "rows", tmp_path / "runs"
    rows.mkdir()
    budgets = ["--pickup-steps", "150", "--place-slice-steps", "100"]
    for seed, prefix, success in ((1, "t3", 0.25), (2, "t3s2", 0.75)):
        # as table3.py keeps a row: its training settings, and the run's counters under the evaluation's settings
        train = {"model": "ours", "pickup_steps": 150, "place_slice_steps": 100, "seed": seed, "train_arg": TINY,
                 "train_defaults": table3.train_defaults()}
        stamp = {"env_steps": 250, "updates": 13, "stage": 1, "stage_steps": 100, "episodes": 1, "seed": 1234,
                 "max_steps": 5}
        results = {c: {"success": success, "per_task": {}, "outcomes": {}} for c in table3.COLUMNS}
        (rows / f"{prefix}_ours.json").write_text(json.dumps({"train": train, "stamp": stamp, "label": "ours",
                                                              "results": results, "machines": []}))
    assert table3.main(["--runs-dir", str(runs), "--prefix", "t3", "--models", "ours", "--seeds", "1,2",
                        "--results", str(rows), *budgets, *EVAL, *[f"--train-arg={a}" for a in TINY]]) == 0
    out = capfd.readouterr().out
    assert out.count("rows reused from") == 2 and "scripts/train.py" not in out
    assert "--seed 1" in (runs / "t3_table3.md").read_text() and "--seed 2" in (runs / "t3s2_table3.md").read_text()
    pooled = (runs / "t3_table3_seeds.md").read_text()
    assert "| (c) ours: additive, cross-modal attention | online | 1,2 | 0.50 ± 0.25 |" in pooled, pooled
    assert pooled in out
