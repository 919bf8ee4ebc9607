"""All five rows of the paper's Table 3 in one command: train every model through the same
curriculum and budget, evaluate each, and print the table.

    MUJOCO_GL=egl python scripts/table3.py --pickup-steps 350000 --place-slice-steps 600000
    MUJOCO_GL=egl python scripts/table3.py ... --models ours,rnn --train-arg=--encoder=small
    MUJOCO_GL=egl python scripts/table3.py ... --dry-run          # the commands, nothing run

Each model trains in its own ``scripts/train.py`` process as ``runs/<prefix>_<model>``, with
``--curriculum pickup,place_slice`` and the same budgets, seed and extra ``--train-arg`` s, so
the rows differ only in ``--model``. Every row trains from the reward alone: train.py's pickup
stage without its supervised grounding term (``--pickup-settings`` with ``grounding_loss`` left
out), which only the models with cross-modal attention could take; a resumed run keeps the
settings it began with. A rerun of the same command continues where it stopped:
a run with a checkpoint is resumed (a finished one trains no further), and an evaluation is
reused while its checkpoint's counters and the evaluation settings are unchanged. Ctrl-C stops the training in
progress with a save. Each final checkpoint is evaluated by ``scripts/evaluate.py`` (greedy,
fixed seeds); the table goes to stdout and to ``runs/<prefix>_table3.md``, the per-task results
to ``runs/<prefix>_<model>/table3_eval.json``. ``--references`` adds the expert and random rows.
Each model gets a second row, of the moving average of its online weights that train.py keeps by
default (``--average-horizon``; ``table3_eval_averaged.json``); ``--weights online`` or
``--weights averaged`` keeps one.

``--results DIR`` also keeps each row's results in ``DIR/<prefix>_<model>[_averaged].json``, with
the training settings (model, budgets, seed, ``--train-arg`` s, train.py's defaults) and the run's counters: a folder
to commit, so that rows trained in different sessions make one table. A model whose run folder
is gone is then not trained again when DIR holds its rows for the same training and evaluation
settings; delete its files to train it again.

``--seeds 1,2,3`` makes a grid of the models and several training seeds in one command: seed 1's
runs and rows are named with ``--prefix`` and every other seed s's with ``<prefix>s<s>`` (as
``docs/table3/`` names its rows: t3, t3s2, t3s3); each seed gets its table, and with ``--results``
the rows of all of them are pooled by ``scripts/table3_seeds.py`` at the end.

``--ray [ADDRESS]`` runs each (model, seed) of the grid, its training then its evaluation, as one
Ray task with ``--cpus-per-run`` CPUs and ``--gpus-per-run`` GPUs (train.py is then given
``--device auto``), on a Ray started here (the default) or on the running cluster at ADDRESS (or
``RAY_ADDRESS``); the runs folder and ``--results`` must be on storage every node shares
(docs/ray.md). A run whose worker dies is retried from its last checkpoint (``--max-retries``); one
that fails on its own (a bad argument) is not, and the other runs go on. Ray is an optional extra:
``pip install -e ".[ray]"``.
"""

from __future__ import annotations

import argparse
import collections
import dataclasses
import json
import os
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from agent.files import replace_text  # noqa: E402
from agent.interrupt import ctrl_c_interrupts  # noqa: E402
from agent.models import MODEL_NAMES  # noqa: E402

ROW_NAMES = {  # the paper's names for the rows
    "no_cross_modal": "(a) additive, no cross-modal attention",
    "full": "(b) full Q_int, cross-modal attention",
    "ours": "(c) ours: additive, cross-modal attention",
    "rnn": "RNN baseline",
    "gated_attention": "Gated-Attention baseline",
}
COLUMNS = ("seen tasks / seen desc", "seen tasks / unseen desc", "unseen tasks obj-obj", "unseen tasks task-obj",
           "pickup / seen desc", "pickup / unseen desc")


def parse_models(text: str) -> list[str]:
    models = [m.strip() for m in text.split(",") if m.strip()]
    bad = [m for m in models if m not in MODEL_NAMES]
    if not models or bad:
        raise ValueError(f"--models takes a comma-separated list from {', '.join(MODEL_NAMES)}; got {text!r}")
    if len(set(models)) != len(models):
        raise ValueError(f"--models lists a model twice: {text!r}")
    return models


def parse_seeds(text: str) -> list[int]:
    try:
        seeds = [int(s) for s in text.split(",") if s.strip()]
    except ValueError:
        seeds = []
    if not seeds or any(s < 0 for s in seeds):
        raise ValueError(f"--seeds takes a comma-separated list of training seeds (integers >= 0), e.g. 1,2,3; got {text!r}")
    if len(set(seeds)) != len(seeds):
        raise ValueError(f"--seeds lists a seed twice: {text!r}")
    return seeds


def seed_prefix(prefix: str, seed: int) -> str:
    """The prefix of one seed's runs and rows in a ``--seeds`` grid: ``prefix`` for seed 1 (the
    default ``--seed``), ``<prefix>s<seed>`` for any other, as docs/table3/ names them (t3, t3s2,
    t3s3), so that a grid of seeds 2,3 takes the rows kept for those seeds, not seed 1's."""
    return prefix if seed == 1 else f"{prefix}s{seed}"


def train_command(args, model: str, seed: int | None = None, prefix: str | None = None,
                  extra: tuple[str, ...] | list[str] = ()) -> list[str]:
    """train.py's command line for one run (``--seed`` and ``--prefix`` unless given); ``--resume``
    when the run has a checkpoint, so a command made again after a stop continues it. ``extra``
    goes before the ``--train-arg`` s, which therefore win."""
    seed = args.seed if seed is None else seed
    prefix = args.prefix if prefix is None else prefix
    run_dir = Path(args.runs_dir) / f"{prefix}_{model}"
    resuming = (run_dir / "checkpoint.pt").exists()
    own = [] if resuming else reward_only(args.train_arg)  # a resumed run keeps the settings it began with
    cmd = [sys.executable, str(ROOT / "scripts" / "train.py"), "--run-name", run_dir.name,
           "--runs-dir", str(args.runs_dir), "--model", model, "--curriculum", "pickup,place_slice",
           "--pickup-steps", str(args.pickup_steps), "--place-slice-steps", str(args.place_slice_steps),
           "--seed", str(seed), *extra, *own, *args.train_arg]
    if resuming:
        cmd.append("--resume")
    return cmd


def train_defaults() -> dict:
    """Every default of the trainer's settings (``agent.config.TrainConfig``; no torch), and the
    modes' presets. Part of a kept row's training settings: a row is reused only under the defaults
    it was trained with, so changing a default retrains instead of reusing stale rows."""
    from agent.config import MODE_PRESETS, TrainConfig

    return {**dataclasses.asdict(TrainConfig()), "mode_presets": MODE_PRESETS}


def comparable(train: dict) -> dict:
    """A kept row's training settings as they are compared with another's: a train.py setting
    added after the row was kept, and so missing from its ``train_defaults``, counts with the value
    its run trained with (``agent.config.ABSENT_FROM_OLDER_CHECKPOINTS``), so rows of before and
    after a new setting whose default keeps the old behaviour are still one table."""
    from agent.config import ABSENT_FROM_OLDER_CHECKPOINTS

    defaults = train.get("train_defaults")
    if not isinstance(defaults, dict):
        return train
    return {**train, "train_defaults": {**ABSENT_FROM_OLDER_CHECKPOINTS, **defaults}}


def _last_given(train_args: list[str], name: str) -> str | None:
    """The value of the last ``--name`` in ``train_args`` (``--name=value`` or ``--name value``), as
    argparse reads them, or None."""
    value = None
    for i, arg in enumerate(train_args):
        if arg.startswith(f"--{name}="):
            value = arg.split("=", 1)[1]
        elif arg == f"--{name}" and i + 1 < len(train_args):
            value = train_args[i + 1]
    return value


def averaging(train_args: list[str]) -> bool:
    """Whether train.py, given these extra arguments, keeps a moving average of the weights (the
    last --average-horizon wins, as in argparse; without one, the default of the --mode given)."""
    from agent.config import MODE_PRESETS, TrainConfig

    mode = _last_given(train_args, "mode") or TrainConfig.mode
    horizon = _last_given(train_args, "average-horizon")
    if horizon is None:
        horizon = str(MODE_PRESETS.get(mode, {}).get("average_horizon", TrainConfig.average_horizon))
    return horizon.strip() not in ("0", "")


def reward_only(train_args: list[str]) -> list[str]:
    """What keeps every row's training reward-only, as the paper's Table 3 compares the models: the
    pickup stage's settings of the --mode given without train.py's supervised grounding term, which only
    models with cross-modal attention could take; nothing when ``train_args`` set --pickup-settings."""
    from agent.config import MODE_PRESETS, TrainConfig, without_grounding

    if _last_given(train_args, "pickup-settings") is not None:
        return []
    mode = _last_given(train_args, "mode") or TrainConfig.mode
    settings = MODE_PRESETS.get(mode, {}).get("pickup_settings", TrainConfig.pickup_settings)
    kept = without_grounding(settings)
    return [] if kept == settings else [f"--pickup-settings={kept}"]


def run_to_the_end(cmd: list[str]) -> tuple[int, bool]:
    """Run a training process to its end: (exit status, whether Ctrl-C came). On Ctrl-C (or a
    ``kill -INT`` of this process alone) this passes the SIGINT on to train.py, which saves
    before it exits, and keeps waiting instead of killing it the way ``subprocess.run`` would.
    (A Ctrl-C at the terminal reaches train.py as well; it takes the copy that follows within a
    second for the same Ctrl-C.)"""
    proc = subprocess.Popen(cmd, cwd=ROOT)
    interrupted = False
    while True:
        try:
            return proc.wait(), interrupted
        except KeyboardInterrupt:
            interrupted = True
            proc.send_signal(signal.SIGINT)


def trained_state(ckpt: Path) -> tuple[dict, list[dict]]:
    """A checkpoint's counters that identify its trained state for reusing its evaluation (a
    finished run that is resumed saves its file again, unchanged), and the machines its run trained
    on (train.py keeps one per start and resume: the env steps it began at, the CPU, the torch
    build, the device, whether the CNN ran in bfloat16, the transitions its replay began with);
    no machines for checkpoints from before they were kept."""
    import torch

    saved = torch.load(ckpt, map_location="cpu", weights_only=True)
    counters = {k: saved["counters"][k] for k in ("env_steps", "updates", "episodes", "stage", "stage_steps")}
    return counters, list(saved.get("machines", []))


def refilled_resumes(machines: list[dict], env_steps: int) -> list[int]:
    """The env steps of each resume that began with an empty replay (no replay file, or one that
    did not match) and trained on before the run's ``env_steps``: a row's reader should know that
    this part learned from a refilled buffer."""
    return [m["env_steps"] for m in machines if 0 < m["env_steps"] < env_steps and m.get("replay") == 0]


def evaluate(args, label: str, policy_args: list[str], cache: Path, stamp: dict,
             runner: "GuardedRunner | None" = None) -> tuple[str, dict]:
    """evaluate.py's (label, results) for one policy, reused from ``cache`` while ``stamp`` matches.
    With a ``runner`` (under Ray) its process runs there: RunFailed when it fails, KeyboardInterrupt
    when it was interrupted."""
    if cache.exists():
        try:
            saved = json.loads(cache.read_text())
            if saved.get("stamp") == stamp:
                print(f"table3: {label}: evaluation reused from {cache}", flush=True)
                return saved["label"], saved["results"]
        except (json.JSONDecodeError, KeyError, AttributeError):
            pass  # unreadable: evaluate again
    # Names of this process alone: another table3 evaluating the same run at once (the averaged
    # weights in a second command) writes its own files; the last to finish replaces the cache.
    out = cache.with_name(f"{cache.name}.{os.getpid()}.tmp")
    cmd = [sys.executable, str(ROOT / "scripts" / "evaluate.py"), *policy_args, "--episodes", str(args.episodes),
           "--seed", str(args.eval_seed), "--max-steps", str(args.eval_max_steps), "--json", str(out)]
    print("table3: " + " ".join(cmd), flush=True)
    if runner is None:
        subprocess.run(cmd, check=True, cwd=ROOT)
    else:
        returncode, interrupted = runner.run(cmd)
        if interrupted or returncode == 130:
            raise KeyboardInterrupt
        if returncode != 0:
            raise RunFailed(f"evaluating {label} failed (exit status {returncode}):\n{runner.tail()}")
    results = json.loads(out.read_text())
    (label_in_file,) = results  # one policy per call
    replace_text(cache, json.dumps({"stamp": stamp, "label": label_in_file, "results": results[label_in_file]}, indent=1))
    out.unlink()
    return label_in_file, results[label_in_file]


def result_path(results_dir: Path, name: str, weights: str) -> Path:
    """Where ``--results`` keeps one row: ``<prefix>_<model>.json``, ``..._averaged.json``."""
    return results_dir / (f"{name}.json" if weights == "online" else f"{name}_{weights}.json")


def kept_rows(results_dir: Path | None, name: str, weights: list[str], train_stamp: dict,
              eval_stamp: dict) -> list[tuple[str, dict, dict]] | None:
    """The rows of ``--results`` for one model, [(label, results, counters)] in ``weights`` order,
    if every one is there for these training and evaluation settings; else None."""
    if results_dir is None:
        return None
    rows = []
    for w in weights:
        try:
            saved = json.loads(result_path(results_dir, name, w).read_text())
            stamp = saved["stamp"]
            if comparable(saved["train"]) != comparable(train_stamp) or {k: stamp.get(k) for k in eval_stamp} != eval_stamp:
                return None
            rows.append((saved["label"], saved["results"], {k: v for k, v in stamp.items() if k not in eval_stamp}))
        except (OSError, json.JSONDecodeError, KeyError, TypeError, AttributeError):
            return None
    return rows


def keep_row(results_dir: Path, name: str, weights: str, train_stamp: dict, cache: Path,
             machines: list[dict]) -> None:
    """Copy one evaluation cache into ``--results``, with the training settings and the machines
    it trained on (a record only: rows are reused and pooled by their settings, not by machine)."""
    saved = json.loads(cache.read_text())
    path = result_path(results_dir, name, weights)
    replace_text(path, json.dumps({"train": train_stamp, **saved, "machines": machines}, indent=1) + "\n")


def row_label(model: str, counters: dict, weights: str) -> str:
    return (f"{ROW_NAMES[model]} ({counters['env_steps']} env steps"
            + ("" if weights == "online" else f", {weights} weights") + ")")


def table(rows: list[tuple[str, dict]], args, seed: int | None = None) -> str:
    seed = args.seed if seed is None else seed
    lines = [f"Table 3 for kitchen_mj: greedy success, {args.episodes} episodes per task type and column "
             f"(evaluation seed {args.eval_seed}, at most {args.eval_max_steps} steps); every model trained with --pickup-steps {args.pickup_steps} "
             f"--place-slice-steps {args.place_slice_steps} --seed {seed}"
             + (f" {' '.join(args.train_arg)}" if args.train_arg else ""), "",
             "| model | " + " | ".join(COLUMNS) + " |", "|---|" + "---|" * len(COLUMNS)]
    for label, res in rows:
        lines.append(f"| {label} | " + " | ".join(f"{res[c]['success']:.2f}" for c in COLUMNS) + " |")
    return "\n".join(lines) + "\n"


# --------------------------------------------------------------------------- one run of the grid
class RunFailed(Exception):
    """A run's process failed on its own (a nonzero exit status: a bad argument, a bad file): shown
    once, not retried."""


class RunKilled(Exception):
    """A run's process was killed by a signal this script did not send (the OOM killer, a kill):
    under Ray the task is retried, from the run's last checkpoint."""


def run_job(args, job: dict, weights: list[str], eval_stamp: dict, results_dir: Path | None,
            runner: "GuardedRunner | None" = None) -> dict:
    """Train one (model, seed) of the grid to the end of its budgets (resuming its checkpoint), evaluate
    its weights and keep its rows in ``results_dir``. Returns {"status": "done" | "interrupted" |
    "failed", "rows": [(label, results)], "notes": [...], "message": ...}. Without a ``runner`` the
    processes run in this terminal, as table3.py always ran them; with one (a Ray task), there."""
    model, seed, prefix, label = job["model"], job["seed"], job["prefix"], job["label"]
    ckpt = Path(args.runs_dir) / f"{prefix}_{model}" / "checkpoint.pt"
    cmd = train_command(args, model, seed, prefix, job.get("extra", ()))  # made now: a retry resumes
    print(f"table3: {label}: " + " ".join(cmd), flush=True)
    if runner is None:
        returncode, interrupted = run_to_the_end(cmd)
    else:
        returncode, interrupted = runner.run(cmd)
    if interrupted or returncode == 130:  # 130: train.py stopped on its own Ctrl-C, after saving
        return {"status": "interrupted", "rows": [], "notes": [],
                "message": f"interrupted while training {label}; its run saved a checkpoint"}
    if returncode != 0:
        said = f":\n{runner.tail()}" if runner is not None else "; see its output above"
        return {"status": "failed", "rows": [], "notes": [],
                "message": f"training {label} failed (exit status {returncode}){said}"}
    counters, machines = trained_state(ckpt)
    notes = [f"{label}: note: its run resumed at {at} env steps without its replay; it trained on from a refilled "
             "buffer" for at in refilled_resumes(machines, counters["env_steps"])]
    for note in notes if runner is None else ():  # under Ray, the command prints them when the task is done
        print(f"table3: {note}", flush=True)
    rows = []
    for w in weights:
        cache = ckpt.parent / ("table3_eval.json" if w == "online" else f"table3_eval_{w}.json")
        _, res = evaluate(args, label, ["--checkpoint", str(ckpt), "--weights", w], cache,
                          {**counters, **eval_stamp}, runner)
        if results_dir is not None:
            keep_row(results_dir, f"{prefix}_{model}", w, job["train_stamp"], cache, machines)
        rows.append((row_label(model, counters, w), res))
    return {"status": "done", "rows": rows, "notes": notes, "message": f"{label}: done ({counters['env_steps']} env steps)"}


# ------------------------------------------------------------------------------ runs under Ray
# Started between the Ray worker and a run's process: on Linux the process gets SIGKILL when the
# worker that started it dies (PR_SET_PDEATHSIG = 1; it survives the exec), so a retry never races an
# orphan that trains on. A parent already gone by then (argv[1] is its pid) ends it at once. A Ray
# worker's main thread blocks SIGINT, and a child inherits that mask through the exec: unblocked
# here, or the SIGINT passed on at a Ctrl-C would never reach train.py.
_DIE_WITH_PARENT = ("import ctypes, os, signal, sys\n"
                    "signal.pthread_sigmask(signal.SIG_SETMASK, [])\n"
                    "signal.signal(signal.SIGINT, signal.SIG_DFL)\n"
                    "try:\n"
                    "    ctypes.CDLL(None, use_errno=True).prctl(1, signal.SIGKILL, 0, 0, 0)\n"
                    "except (AttributeError, OSError):\n"
                    "    pass\n"
                    "if os.getppid() != int(sys.argv[1]):\n"
                    "    os._exit(137)\n"
                    "os.execv(sys.argv[2], sys.argv[2:])\n")
TAIL_LINES = 25


class Tee:
    """A text stream that writes to ``stream`` and appends to the file ``path`` (a run's own log, on
    the shared storage: what Ray forwards to the driver can lose its last lines at shutdown)."""

    def __init__(self, stream, path: Path):
        self.stream, self.file = stream, open(path, "a", encoding="utf-8", errors="replace")
        self.lock = threading.Lock()

    def write(self, text: str) -> int:
        with self.lock:
            self.file.write(text)
            self.file.flush()
            return self.stream.write(text)

    def flush(self) -> None:
        self.stream.flush()

    def close(self) -> None:
        self.file.close()


class GuardedRunner:
    """Runs one run's processes (train.py, then evaluate.py) inside a Ray task. Each dies with the
    worker (``_DIE_WITH_PARENT``), holds the run's lock (``lock_fd``: an orphan left anyway keeps a
    retry waiting) and runs in a session of its own, so that the only SIGINT it gets is the one
    passed on when the task is cancelled (Ctrl-C of the sweep), which it takes to save and stop. Its
    output goes to ``sys.stdout`` (the worker's log, which Ray shows at the driver), each line after
    ``[name]``; the last lines are kept for the error message."""

    def __init__(self, name: str, lock_fd: int | None = None):
        self.name, self.lock_fd = name, lock_fd
        self._tail: collections.deque = collections.deque(maxlen=TAIL_LINES)

    def tail(self) -> str:
        return "".join(self._tail).rstrip("\n") or "(no output)"

    def run(self, cmd: list[str]) -> tuple[int, bool]:
        """(exit status, whether this task was interrupted); RunKilled when a signal from elsewhere
        ended the process."""
        self._tail.clear()
        out = sys.stdout
        print(f"=== table3: {time.strftime('%Y-%m-%d %H:%M:%S')} on {os.uname().nodename}: {' '.join(cmd)}",
              file=out, flush=True)
        proc = subprocess.Popen([sys.executable, "-c", _DIE_WITH_PARENT, str(os.getpid()), *cmd], cwd=ROOT,
                                stdin=subprocess.DEVNULL, stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
                                text=True, errors="replace", bufsize=1, start_new_session=True,
                                pass_fds=() if self.lock_fd is None else (self.lock_fd,))

        def pump():
            for line in proc.stdout:
                self._tail.append(line)
                out.write(f"[{self.name}] {line}")
                out.flush()

        reader = threading.Thread(target=pump, daemon=True)
        reader.start()
        interrupted = False
        while True:
            try:  # polled: Ray's cancel raises KeyboardInterrupt between bytecodes, not inside a wait
                returncode = proc.wait(timeout=0.5)
                break
            except subprocess.TimeoutExpired:
                continue
            except KeyboardInterrupt:  # the sweep's Ctrl-C (ray.cancel): pass it on once, wait for the save
                if not interrupted:
                    interrupted = True
                    proc.send_signal(signal.SIGINT)
        reader.join(timeout=10)
        if returncode < 0 and not interrupted:
            raise RunKilled(f"{self.name}: {cmd[1] if len(cmd) > 1 else cmd[0]} was killed by signal {-returncode}")
        return returncode, interrupted


def _lock_run(path: Path, name: str) -> int:
    """An exclusive lock on ``path`` (flock), held while this task runs the run: a second sweep of the
    same run, or an orphan of a dead worker that still runs, makes it wait (its process ends)."""
    import fcntl

    fd = os.open(path, os.O_RDWR | os.O_CREAT, 0o644)
    said = False
    while True:
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
            return fd
        except BlockingIOError:
            if not said:
                print(f"table3: {name}: waiting for another process that holds {path} (another sweep of the same "
                      "run, or the leftover of a dead worker)", flush=True)
                said = True
            time.sleep(1.0)


def ray_run(args, job: dict, weights: list[str], eval_stamp: dict, results_dir: Path | None) -> dict:
    """One (model, seed) of the grid as a Ray task: :func:`run_job` with its processes guarded. A
    RunKilled goes up to Ray, which retries the task (``retry_exceptions``), as it does when the worker
    itself dies; the retry makes train.py's command again, with ``--resume``."""
    name = f"{job['prefix']}_{job['model']}"
    run_dir = Path(args.runs_dir) / name
    run_dir.mkdir(parents=True, exist_ok=True)
    lock = _lock_run(run_dir / ".table3.lock", name)
    stdout, sys.stdout = sys.stdout, Tee(sys.stdout, run_dir / "table3.log")
    try:
        if (run_dir / "checkpoint.pt").exists():
            print(f"table3: {name}: resuming its checkpoint, on {os.uname().nodename}", flush=True)
        return run_job(args, job, weights, eval_stamp, results_dir, GuardedRunner(name, lock))
    except KeyboardInterrupt:
        return {"status": "interrupted", "rows": [], "notes": [], "message": f"{job['label']}: interrupted"}
    except RunFailed as e:
        return {"status": "failed", "rows": [], "notes": [], "message": str(e)}
    finally:
        sys.stdout.close()
        sys.stdout = stdout
        os.close(lock)


def ray_reference(args, policy: str, cache: Path, eval_stamp: dict) -> dict:
    """The expert's or the random policy's row, evaluated in a Ray task."""
    stdout, sys.stdout = sys.stdout, Tee(sys.stdout, cache.with_name(cache.name + ".log"))
    try:
        label, res = evaluate(args, policy, ["--policy", policy], cache, eval_stamp, GuardedRunner(policy))
    except KeyboardInterrupt:
        return {"status": "interrupted", "rows": [], "message": f"{policy}: interrupted"}
    except RunFailed as e:
        return {"status": "failed", "rows": [], "message": str(e)}
    finally:
        sys.stdout.close()
        sys.stdout = stdout
    return {"status": "done", "rows": [(label, res)], "message": f"{policy}: done"}


RAY_MISSING = ('--ray needs Ray, an optional extra of this project: pip install -e ".[ray]" '
               '(or pip install "ray>={}")')
RAY_LEAST = "2.40"


def import_ray():
    """The ray module; ImportError with what to install when it is missing."""
    try:
        import ray
    except ImportError as e:
        raise ImportError(RAY_MISSING.format(RAY_LEAST) + f" [{type(e).__name__}: {e}]") from None
    return ray


def start_ray(ray, args) -> str:
    """ray.init for ``--ray``: the cluster at ADDRESS (or RAY_ADDRESS), else a Ray of this machine
    started here. Returns a line that says which."""
    address = args.ray or os.environ.get("RAY_ADDRESS") or None
    if address:
        ray.init(address=address)
        where = f"the Ray cluster at {address}"
    else:
        ray.init(address="local", num_cpus=args.ray_cpus, num_gpus=args.ray_gpus, include_dashboard=False)
        where = "a Ray started here"
    total = ray.cluster_resources()
    nodes = [n.get("Resources", {}) for n in ray.nodes() if n.get("Alive")]
    line = (f"{where}: {len(nodes)} node(s), {total.get('CPU', 0):g} CPUs, {total.get('GPU', 0):g} GPUs; each run takes "
            f"{args.cpus_per_run:g} CPUs and {args.gpus_per_run:g} GPUs")
    for what, need in (("CPU", args.cpus_per_run), ("GPU", args.gpus_per_run)):
        if need > 0 and not any(n.get(what, 0) >= need for n in nodes):
            line += (f"\ntable3: warning: no node of the cluster has {need:g} {what}s yet: the runs wait until "
                     "one joins")
    return line


def run_on_ray(args, jobs: list[dict], references: list[tuple[str, Path]], weights: list[str], eval_stamp: dict,
               results_dir: Path | None) -> tuple[dict, dict, bool]:
    """Every job and reference as a Ray task at once; ({run name: outcome}, {policy: outcome},
    whether Ctrl-C stopped the sweep). A Ctrl-C cancels every task, which passes it on to its
    train.py (which saves) and waits until each has stopped; a second one stops at once."""
    if not jobs and not references:  # every row kept: nothing to run
        return {}, {}, False
    ray = import_ray()
    if __name__ != "__main__":  # imported as a module (e.g. by a test): Ray ships its functions by value,
        ray.cloudpickle.register_pickle_by_value(sys.modules[__name__])  # as for a script
    print("table3: on " + start_ray(ray, args), flush=True)
    remote_run, remote_ref = ray.remote(ray_run), ray.remote(ray_reference)
    faults = {"max_retries": args.max_retries, "retry_exceptions": [RunKilled]}
    tasks = {}
    try:
        for job in jobs:
            name = f"{job['prefix']}_{job['model']}"
            task = remote_run.options(name=name, num_cpus=args.cpus_per_run, num_gpus=args.gpus_per_run, **faults)
            tasks[task.remote(args, job, weights, eval_stamp, results_dir)] = ("run", name)
        for policy, cache in references:
            task = remote_ref.options(name=policy, num_cpus=args.cpus_per_run, **faults)
            tasks[task.remote(args, policy, cache, eval_stamp)] = ("reference", policy)
        outcomes = {"run": {}, "reference": {}}
        pending = list(tasks)
        try:
            while pending:
                done, pending = ray.wait(pending, num_returns=1, timeout=1.0)
                for ref in done:
                    kind, name = tasks[ref]
                    out = _outcome(ray, ref, name, args.max_retries)
                    outcomes[kind][name] = out
                    for note in out.get("notes", []):
                        print(f"table3: {note}", flush=True)
                    print(f"table3: {out['message']}" if out["status"] == "done" else
                          f"table3: {name}: {out['status']}: {out['message']}", flush=True,
                          file=sys.stdout if out["status"] == "done" else sys.stderr)
        except KeyboardInterrupt:
            print("table3: Ctrl-C: stopping the sweep; every run in progress saves a checkpoint first, the runs not "
                  "started are not started (Ctrl-C again to stop at once, losing what each trained since its last save)",
                  file=sys.stderr, flush=True)
            for ref in pending:
                ray.cancel(ref)
            try:
                while pending:
                    _, pending = ray.wait(pending, num_returns=len(pending), timeout=1.0)
            except KeyboardInterrupt:
                for ref in pending:
                    ray.cancel(ref, force=True)
            return outcomes["run"], outcomes["reference"], True
        return outcomes["run"], outcomes["reference"], False
    finally:
        time.sleep(1.0)  # Ray forwards the workers' output from their log files: give it their last lines
        ray.shutdown()


def _outcome(ray, ref, name: str, retries: int) -> dict:
    """A finished task's outcome; a task that Ray gave up on (its worker died more than ``retries``
    times, or it raised) as a failure with Ray's message."""
    try:
        return ray.get(ref)
    except ray.exceptions.RayTaskError as e:  # raised in the task: RunKilled past its retries, or a bug
        cause = e.cause if getattr(e, "cause", None) is not None else e
        return {"status": "failed", "rows": [], "notes": [],
                "message": f"{type(cause).__name__}: {cause}"
                + (f" (after {retries} retries)" if type(cause).__name__ == "RunKilled" else "")}
    except ray.exceptions.RayError as e:  # the worker or its node died past the retries, ...
        first = str(e).strip().splitlines()[0] if str(e).strip() else ""
        return {"status": "failed", "rows": [], "notes": [],
                "message": f"{type(e).__name__} after {retries} retries: {first}"}


def main(argv=None) -> int:
    ctrl_c_interrupts()  # also when started as a `&` job, which inherits SIGINT ignored
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--models", default=",".join(MODEL_NAMES), help="comma-separated rows to train and evaluate")
    ap.add_argument("--pickup-steps", type=int, required=True, help="env steps of every model's pickup stage")
    ap.add_argument("--place-slice-steps", type=int, required=True, help="env steps of every model's place/slice stage")
    ap.add_argument("--seed", type=int, default=None, help="training seed, the same for every model (default 1)")
    ap.add_argument("--seeds", default=None,
                    help="a grid of training seeds, comma-separated (e.g. 1,2,3): every model with each; seed 1's runs "
                         "are <prefix>_<model>, seed s's <prefix>s<s>_<model>; with --results the seeds' rows are "
                         "pooled at the end (scripts/table3_seeds.py)")
    ap.add_argument("--prefix", default="table3", help="runs are named <prefix>_<model>")
    ap.add_argument("--runs-dir", default="runs")
    ap.add_argument("--train-arg", action="append", default=[],
                    help="an extra scripts/train.py argument for every model, e.g. --train-arg=--encoder=small (repeatable)")
    ap.add_argument("--episodes", type=int, default=10, help="evaluation episodes per task type and column")
    ap.add_argument("--eval-seed", type=int, default=1234)
    ap.add_argument("--eval-max-steps", type=int, default=100, help="step limit of an evaluation episode")
    ap.add_argument("--weights", default="auto",
                    help="which weights of each model to evaluate, comma-separated, a row each: online | averaged "
                         "(the moving average kept with train.py's --average-horizon, on by default) | auto "
                         "(both where the runs keep an average, else online)")
    ap.add_argument("--results", default=None,
                    help="also keep each row's results in this folder (to commit); a model whose run folder is "
                         "gone is taken from there instead of trained again, if its settings match")
    ap.add_argument("--references", action="store_true", help="also evaluate the expert and random policies")
    ap.add_argument("--dry-run", action="store_true", help="print the training commands and stop")
    ray_opts = ap.add_argument_group("Ray (pip install -e \".[ray]\"; docs/ray.md)")
    ray_opts.add_argument("--ray", nargs="?", const="", default=None, metavar="ADDRESS",
                          help="run every (model, seed) as a Ray task: on the cluster at ADDRESS (or RAY_ADDRESS), "
                               "else on a Ray started here")
    ray_opts.add_argument("--cpus-per-run", type=float, default=None,
                          help="CPUs each run asks Ray for (default 2: train.py's learner and its env workers)")
    ray_opts.add_argument("--gpus-per-run", type=float, default=None,
                          help="GPUs each run asks Ray for (default 0); above 0, train.py gets --device auto")
    ray_opts.add_argument("--max-retries", type=int, default=None,
                          help="times a run whose worker or process dies is retried from its last checkpoint (default 3)")
    ray_opts.add_argument("--ray-cpus", type=int, default=None,
                          help="CPUs of the Ray started here (default: all of this machine's)")
    ray_opts.add_argument("--ray-gpus", type=int, default=None,
                          help="GPUs of the Ray started here (default: those it finds)")
    args = ap.parse_args(argv)
    if args.seed is not None and args.seeds is not None:
        ap.error("give --seed or --seeds, not both")
    try:
        seeds = parse_seeds(args.seeds) if args.seeds is not None else [1 if args.seed is None else args.seed]
    except ValueError as e:
        ap.error(str(e))
    if args.seed is None:
        args.seed = seeds[0]
    grid = [(seed, seed_prefix(args.prefix, seed) if args.seeds is not None else args.prefix) for seed in seeds]
    try:
        models = parse_models(args.models)
    except ValueError as e:
        ap.error(str(e))
    for name in ("pickup_steps", "place_slice_steps", "episodes", "eval_max_steps"):
        if getattr(args, name) < 1:
            ap.error(f"--{name.replace('_', '-')} must be at least 1, got {getattr(args, name)}")
    if args.eval_seed < 0:
        ap.error(f"--eval-seed must be a non-negative integer, got {args.eval_seed}")
    if not args.prefix or "/" in args.prefix or args.prefix in (".", ".."):
        ap.error(f"--prefix must be a plain name (runs are <runs-dir>/<prefix>_<model>), got {args.prefix!r}")
    options = set(train_defaults()) - {"mode_presets"}
    for i, extra in enumerate(args.train_arg):
        if not extra.startswith("--"):  # the value of the option before it (--train-arg=--seed --train-arg=3)
            if i > 0 and args.train_arg[i - 1].startswith("--") and "=" not in args.train_arg[i - 1]:
                continue
            ap.error(f"--train-arg {extra!r}: not a train.py option; give each as --train-arg=--name=value")
        name = extra[2:].split("=")[0]
        if name.replace("-", "_") not in options:
            ap.error(f"--train-arg {extra!r}: train.py has no option --{name} (see python scripts/train.py --help)")
        if name in ("model", "run-name", "runs-dir", "curriculum", "pickup-steps", "place-slice-steps", "seed",
                    "resume"):
            ap.error(f"--train-arg {extra!r}: table3.py sets that option itself")
    for flag, folder in (("--runs-dir", args.runs_dir), ("--results", args.results)):
        if folder is not None and Path(folder).exists() and not Path(folder).is_dir():
            ap.error(f"{flag} {folder} is a file, not a folder")
    if len(seeds) > 1 and args.results is None:
        ap.error("--seeds with several seeds needs --results DIR: the pooled table is made from the rows kept there")
    ray_only = {"--cpus-per-run": args.cpus_per_run, "--gpus-per-run": args.gpus_per_run,
                "--max-retries": args.max_retries, "--ray-cpus": args.ray_cpus, "--ray-gpus": args.ray_gpus}
    if args.ray is None and any(v is not None for v in ray_only.values()):
        ap.error(f"{', '.join(f for f, v in ray_only.items() if v is not None)}: only with --ray")
    for name, default in (("cpus_per_run", 2.0), ("gpus_per_run", 0.0), ("max_retries", 3)):
        if getattr(args, name) is None:
            setattr(args, name, default)
    if args.ray is not None:
        for flag, value, least in (("--cpus-per-run", args.cpus_per_run, 0.0), ("--gpus-per-run", args.gpus_per_run, 0.0),
                                   ("--max-retries", args.max_retries, 0), ("--ray-cpus", args.ray_cpus, 1),
                                   ("--ray-gpus", args.ray_gpus, 0)):
            if value is not None and (value < least or (flag == "--cpus-per-run" and value == 0)):
                ap.error(f"{flag} must be {'above' if flag == '--cpus-per-run' else 'at least'} {least:g}, got {value:g}")
        if (args.ray or os.environ.get("RAY_ADDRESS")) and (args.ray_cpus is not None or args.ray_gpus is not None):
            ap.error("--ray-cpus and --ray-gpus size a Ray started here; a running cluster has its own")
        try:
            import_ray()
        except ImportError as e:
            ap.error(str(e))

    from agent.policy import parse_weights

    try:
        weights = parse_weights(args.weights) or (["online", "averaged"] if averaging(args.train_arg) else ["online"])
    except ValueError as e:
        ap.error(str(e))
    if "averaged" in weights and not averaging(args.train_arg):
        ap.error("--weights averaged needs runs that keep an average: add --train-arg=--average-horizon=N (N >= 4)")

    implicit = []  # what a run under Ray is given besides the --train-arg s (which win): no progress bar in
    if args.ray is not None:  # the logs, and the GPU Ray gives it (CUDA_VISIBLE_DEVICES) when it asks for one
        if _last_given(args.train_arg, "progress") is None:
            implicit += ["--progress", "false"]
        if args.gpus_per_run > 0 and _last_given(args.train_arg, "device") is None:
            implicit += ["--device", "auto"]
        # the workers' working folder is not this one: every path absolute (and on storage they share)
        args.runs_dir = str(Path(args.runs_dir).resolve())
        args.results = None if args.results is None else str(Path(args.results).resolve())
    if args.dry_run:
        for seed, prefix in grid:
            for model in models:
                print(" ".join(train_command(args, model, seed, prefix, implicit)))
        return 0
    eval_stamp = {"episodes": args.episodes, "seed": args.eval_seed, "max_steps": args.eval_max_steps}
    results_dir = Path(args.results) if args.results else None
    for flag, folder in (("--runs-dir", Path(args.runs_dir)), ("--results", results_dir)):
        try:
            if folder is not None:
                folder.mkdir(parents=True, exist_ok=True)
        except OSError as e:
            ap.error(f"{flag} {folder}: cannot make the folder: {e.strerror or e}")
    defaults = train_defaults()
    several = len(grid) > 1
    table_rows: dict[str, list] = {prefix: [] for _, prefix in grid}  # per seed: model -> rows, in order
    jobs = []
    for seed, prefix in grid:
        for model in models:
            name = f"{prefix}_{model}"
            train_stamp = {"model": model, "pickup_steps": args.pickup_steps, "place_slice_steps": args.place_slice_steps,
                           "seed": seed, "train_arg": list(args.train_arg), "train_defaults": defaults}
            label = f"{model}, seed {seed}" if several else model
            kept = None if (Path(args.runs_dir) / name / "checkpoint.pt").exists() else \
                kept_rows(results_dir, name, weights, train_stamp, eval_stamp)
            if kept is not None:
                print(f"table3: {label}: rows reused from {results_dir} (its run folder is not here; delete "
                      f"{results_dir}/{name}*.json to train it again)", flush=True)
                table_rows[prefix].append((name, [(row_label(model, counters, w), res)
                                                  for w, (_, res, counters) in zip(weights, kept)]))
                continue
            table_rows[prefix].append((name, None))  # filled in when it is done
            jobs.append({"model": model, "seed": seed, "prefix": prefix, "label": label, "train_stamp": train_stamp,
                         "extra": list(implicit)})
    references = []
    if args.references:
        for policy in ("expert", "random"):
            references.append((policy, results_dir / f"{args.prefix}_{policy}.json" if results_dir is not None
                               else Path(args.runs_dir) / f"{args.prefix}_{policy}_eval.json"))

    if args.ray is not None:
        runs, refs, interrupted = run_on_ray(args, jobs, references, weights, eval_stamp, results_dir)
        if interrupted:
            print("table3: interrupted; every run saved a checkpoint where it stopped (or keeps its last one). Rerun "
                  "the same command to continue.", file=sys.stderr)
            return 130
    else:
        runs, refs = {}, {}
        for job in jobs:
            out = run_job(args, job, weights, eval_stamp, results_dir)
            runs[f"{job['prefix']}_{job['model']}"] = out
            if out["status"] == "interrupted":
                print(f"table3: {out['message']}. Rerun the same command to continue.", file=sys.stderr)
                return 130
            if out["status"] == "failed":
                print(f"table3: {out['message']}", file=sys.stderr)
        for policy, cache in references:
            label, res = evaluate(args, policy, ["--policy", policy], cache, eval_stamp)
            refs[policy] = {"status": "done", "rows": [(label, res)], "message": ""}

    failed = {name: out for name, out in {**runs, **refs}.items() if out["status"] != "done"}
    reference_rows = [row for policy, _ in references if refs.get(policy, {}).get("status") == "done"
                      for row in refs[policy]["rows"]]
    for seed, prefix in grid:
        rows = [row for name, kept in table_rows[prefix]
                for row in (kept if kept is not None else runs.get(name, {}).get("rows", []))]
        text = table(rows + reference_rows, args, seed)
        if failed:
            print("\n" + text + "(incomplete: not written)")
            continue
        out = Path(args.runs_dir) / f"{prefix}_table3.md"
        replace_text(out, text)
        print("\n" + text + f"\n(written to {out})")
    if failed:
        print(f"\ntable3: {len(failed)} of {len(jobs) + len(references)} runs did not finish:", file=sys.stderr)
        for name, out in failed.items():
            print(f"  {name}: {out['status']}: {out['message']}", file=sys.stderr)
        print("Rerun the same command to retry them; the others are reused.", file=sys.stderr)
        return 1
    if several:
        out = Path(args.runs_dir) / f"{args.prefix}_table3_seeds.md"
        cmd = [sys.executable, str(ROOT / "scripts" / "table3_seeds.py"), str(results_dir),
               "--prefixes", ",".join(prefix for _, prefix in grid), "--out", str(out)]
        print("\ntable3: " + " ".join(cmd), flush=True)
        pooled = subprocess.run(cmd, cwd=ROOT)
        if pooled.returncode != 0:
            print("table3: the pooled table failed (above); every seed's rows are kept", file=sys.stderr)
            return 1
        print(f"(written to {out})")
    return 0


if __name__ == "__main__":
    try:
        sys.exit(main())
    except KeyboardInterrupt:  # outside a training (which saves, above): an evaluation, kept only when done
        print("table3: interrupted; the runs trained so far and the evaluations finished are kept, an evaluation "
              "cut short is not. Rerun the same command to continue.", file=sys.stderr)
        sys.exit(130)
