"""Benchmark learning: model (c)'s pickup stage within a wall-clock budget, then its greedy
success on training and on held-out descriptions, against the targets (0.9 / 0.85; the paper
reports 0.90 / 0.92).

    MUJOCO_GL=egl python scripts/bench_learning.py                       # 30 minutes, small encoder
    MUJOCO_GL=egl python scripts/bench_learning.py --minutes 60 --encoder nature
    # the setting that met both targets here in 60 minutes (two seeds; README, "The agent"); the
    # two renaming arguments are train.py's defaults since, and spelled out to keep the record:
    MUJOCO_GL=egl OMP_NUM_THREADS=1 python scripts/bench_learning.py --minutes 60 --pickup-steps 450000 \
        --train-arg=--torch-threads=1 --train-arg=--name-swap=0.8 --train-arg=--word-dropout=0
    # its control without renaming (train.py's defaults before commit 22487b0):
    MUJOCO_GL=egl OMP_NUM_THREADS=1 python scripts/bench_learning.py --minutes 60 --pickup-steps 450000 \
        --train-arg=--torch-threads=1 --train-arg=--name-swap=0 --train-arg=--word-dropout=0.2

It runs ``scripts/train.py --curriculum pickup`` in a subprocess, sends it Ctrl-C (SIGINT: train.py
saves, then exits) when the minutes are up, counted from its launch, and evaluates the checkpoint
with ``scripts/evaluate.py --tags pickup`` (fixed-seed episodes; the online and the averaged weights
where the run keeps an average). A run that reaches ``--pickup-steps`` first ends by itself.
``--pickup-steps`` is a training setting too, not only a cap: epsilon anneals over a tenth of it.
Ctrl-C on the benchmark stops the training early (it saves) and still evaluates what it has.
"""

from __future__ import annotations

import argparse
import json
import math
import signal
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from agent import machine  # noqa: E402
from agent.checkpoint import CheckpointWriteError, atomic_write, check_writable  # noqa: E402
from agent.interrupt import ctrl_c_interrupts  # noqa: E402

TARGETS = {"pickup / seen desc": 0.9, "pickup / unseen desc": 0.85}  # issue #4; the paper: 0.90 / 0.92
NAMES = {"pickup / seen desc": "training desc", "pickup / unseen desc": "held-out desc"}
# train.py arguments of the benchmark's runs (before --train-arg): the settings of the README's
# measured pickup runs, without saving the replay
TRAIN_ARGS = ["--learning-starts", "5000", "--eval-every", "50000", "--save-every", "25000",
              "--save-replay", "false", "--progress", "false"]


def parse_args(argv=None) -> argparse.Namespace:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--minutes", type=float, default=30.0, help="wall-clock budget of the training, from its launch")
    p.add_argument("--model", default="ours", help="Q-network (train.py --model)")
    p.add_argument("--encoder", default="small", help="nature (the paper's) | small")
    p.add_argument("--seed", type=int, default=1, help="training seed")
    p.add_argument("--pickup-steps", type=int, default=180_000,
                   help="env-step budget of the pickup stage (epsilon anneals over a tenth of it)")
    p.add_argument("--run-name", default="", help="run folder under --runs-dir (default bench_learning_<model>_<encoder>_s<seed>)")
    p.add_argument("--runs-dir", default="runs")
    p.add_argument("--train-arg", action="append", default=[],
                   help="an extra train.py argument, e.g. --train-arg=--torch-threads=1 (repeatable)")
    p.add_argument("--episodes", type=int, default=10, help="evaluation episodes per pickup task type")
    p.add_argument("--eval-seed", type=int, default=1234)
    p.add_argument("--eval-max-steps", type=int, default=100, help="step limit of an evaluation episode")
    p.add_argument("--json", default="", help="also write the figures here, with each pickup task type's success rate per column and weights (per_task)")
    args = p.parse_args(argv)
    if not (math.isfinite(args.minutes) and args.minutes > 0):
        p.error(f"--minutes must be a positive number of minutes; got {args.minutes}")
    if args.pickup_steps <= 0 or args.episodes <= 0:
        p.error(f"--pickup-steps and --episodes must be positive; got {args.pickup_steps} and {args.episodes}")
    if args.eval_seed < 0:
        p.error(f"--eval-seed must be a whole number >= 0 (a numpy seed); got {args.eval_seed}")
    if args.eval_max_steps <= 0:
        p.error(f"--eval-max-steps must be a positive number of steps; got {args.eval_max_steps}")
    args.run_name = args.run_name or f"bench_learning_{args.model}_{args.encoder}_s{args.seed}"
    return args


def check_json(path: Path, run_dir: Path) -> str | None:
    """Why the report cannot be written to ``path``, or None: checked before the training, leaving
    nothing. A report in the run folder, which the training makes, is left to the end."""
    if not path.is_dir() and path.parent.resolve() == run_dir.resolve():
        return None
    try:
        check_writable(path)
    except CheckpointWriteError as e:
        return f"--json: {e}"
    return None


def write_json(path: Path, report: dict) -> None:
    """``report`` into ``path`` through a temporary file and a rename (no half-written report)."""
    data = json.dumps(report, indent=1).encode()
    atomic_write(path, lambda f: f.write(data), keep_prev=False)


def train_command(args) -> list[str]:
    return [sys.executable, str(ROOT / "scripts" / "train.py"), "--run-name", args.run_name,
            "--runs-dir", args.runs_dir, "--model", args.model, "--encoder", args.encoder, "--seed", str(args.seed),
            "--curriculum", "pickup", "--pickup-steps", str(args.pickup_steps), *TRAIN_ARGS, *args.train_arg]


def train_for(cmd: list[str], seconds: float) -> tuple[int, str, float]:
    """Run the training until it ends or ``seconds`` have passed since its launch, then Ctrl-C it
    and wait for its save: (exit status, how it ended, wall seconds)."""
    start = time.monotonic()
    proc = subprocess.Popen(cmd, cwd=ROOT)
    how = "reached --pickup-steps"
    while True:
        try:
            if how == "reached --pickup-steps":
                try:
                    status = proc.wait(timeout=max(start + seconds - time.monotonic(), 0.01))
                except subprocess.TimeoutExpired:
                    how = "time limit"
                    proc.send_signal(signal.SIGINT)  # train.py saves, then exits
                    continue
            else:
                status = proc.wait()
            return status, how, time.monotonic() - start
        except KeyboardInterrupt:  # passed on: train.py saves and exits (a copy of a Ctrl-C that
            how = "Ctrl-C"           # reached it too, within a second, it takes for the same one)
            proc.send_signal(signal.SIGINT)


def main(argv=None) -> int:
    ctrl_c_interrupts()  # also when started as a `&` job, which inherits SIGINT ignored
    args = parse_args(argv)
    run_dir = ROOT / args.runs_dir / args.run_name  # train.py runs in ROOT; an absolute --runs-dir stays as given
    if run_dir.exists():
        raise SystemExit(f"bench_learning: {run_dir} exists; a benchmark trains from scratch: pass another "
                         f"--run-name, or remove that folder")
    problem = check_json(Path(args.json), run_dir) if args.json else None
    if problem:
        raise SystemExit(f"bench_learning: {problem}")
    cmd = train_command(args)
    print("bench_learning: " + " ".join(cmd), flush=True)
    status, how, wall = train_for(cmd, args.minutes * 60.0)
    ckpt = run_dir / "checkpoint.pt"
    if status not in (0, 130) or not ckpt.is_file():
        raise SystemExit(f"bench_learning: train.py exited with status {status} ({how}) "
                         f"{'and' if ckpt.is_file() else 'without'} a checkpoint at {ckpt}; see its output above")

    import torch

    counters = torch.load(ckpt, map_location="cpu", weights_only=True)["counters"]
    out = run_dir / "bench_learning_eval.json"
    subprocess.run([sys.executable, str(ROOT / "scripts" / "evaluate.py"), "--checkpoint", str(ckpt), "--tags", "pickup",
                    "--weights", "auto", "--episodes", str(args.episodes), "--seed", str(args.eval_seed),
                    "--max-steps", str(args.eval_max_steps), "--json", str(out)], check=True, cwd=ROOT)
    results = json.loads(out.read_text())
    weights = {label: "averaged" if "averaged weights" in label else "online" for label in results}
    rows = {weights[label]: {c: r[c]["success"] for c in TARGETS} for label, r in results.items()}
    per_task = {weights[label]: {c: r[c]["per_task"] for c in TARGETS} for label, r in results.items()}
    steps = int(counters["env_steps"])
    report = {"model": args.model, "encoder": args.encoder, "seed": args.seed, "minutes": args.minutes,
              "pickup_steps": args.pickup_steps, "train_args": [*TRAIN_ARGS, *args.train_arg], "ended": how,
              "wall_s": wall, "env_steps": steps, "env_steps_per_s": steps / max(wall, 1e-9),
              "episodes": args.episodes, "eval_seed": args.eval_seed, "eval_max_steps": args.eval_max_steps, "targets": TARGETS, "success": rows,
              "met": {w: {c: v >= TARGETS[c] for c, v in r.items()} for w, r in rows.items()},
              "per_task": per_task, "machine": machine.record()}
    print(f"\nbench_learning: model={args.model} encoder={args.encoder} seed={args.seed} budget={args.minutes:g} min "
          f"({how}): {steps:,} env steps in {wall / 60:.1f} min ({report['env_steps_per_s']:.1f} env steps/s, "
          f"start-up and evaluations included); greedy, {args.episodes} episodes per pickup task type")
    print(f"  {machine.describe()}")
    print(f"  {'weights':10s} " + " ".join(f"{NAMES[c]:>15s}" for c in TARGETS))
    for w, r in rows.items():
        print(f"  {w:10s} " + " ".join(f"{r[c]:11.2f} {'met' if r[c] >= TARGETS[c] else '   '}" for c in TARGETS))
    print(f"  {'target':10s} " + " ".join(f"{'>= ' + format(TARGETS[c], '.2f'):>11s}    " for c in TARGETS)
          + "(the paper: 0.90 / 0.92)")
    if args.json:
        try:
            write_json(Path(args.json), report)
        except OSError as err:
            raise SystemExit(f"bench_learning: cannot write --json {args.json}: {err.strerror or err} "
                             f"(the figures are above, and the evaluation in {out})") from None
    return 0


if __name__ == "__main__":
    sys.exit(main())
