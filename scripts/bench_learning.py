"""Benchmark learning within a wall-clock budget: model (c)'s pickup stage (``--stage pickup``) or
its whole curriculum (``--stage full``), trained with train.py's defaults (the frozen-encoder mode
unless ``--train-arg=--mode=end_to_end``), then its greedy success in Table 3's columns, against the
targets.

    MUJOCO_GL=egl python scripts/bench_learning.py                        # the pickup stage, 15 minutes
    MUJOCO_GL=egl python scripts/bench_learning.py --stage full --minutes 120 --seed 2 --json docs/learning/full_s2.json
    MUJOCO_GL=egl python scripts/bench_learning.py --stage full --minutes 120 --train-arg=--mode=end_to_end

Targets: the pickup stage >= 0.9 on training and >= 0.85 on held-out descriptions (the paper
reports 0.90 / 0.92); the full curriculum >= 0.9 / 0.8 on the seen place/slice tasks with training
/ held-out descriptions (the paper: 0.95 / 0.87) with its pickups still >= 0.85; the unseen tasks'
columns are reported (the paper: 0.94 / 0.91).

It runs ``scripts/train.py`` in a subprocess (``--curriculum pickup`` or ``pickup,place_slice``),
sends it Ctrl-C (SIGINT: train.py saves, then exits) when the minutes are up, counted from its
launch, and evaluates the checkpoint with ``scripts/evaluate.py`` (fixed-seed episodes, the online
and the averaged weights where the run keeps an average). A run that reaches its budgets first
ends by itself. ``--pickup-steps`` / ``--place-slice-steps`` are training settings too, not only
caps: epsilon anneals over a tenth of each. Ctrl-C on the benchmark stops the training early (it
saves) and still evaluates what it has.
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

PICKUP_TARGETS = {"pickup / seen desc": 0.9, "pickup / unseen desc": 0.85}  # the paper: 0.90 / 0.92
FULL_TARGETS = {"seen tasks / seen desc": 0.9, "seen tasks / unseen desc": 0.8,  # the paper: 0.95 / 0.87
                "pickup / seen desc": 0.85, "pickup / unseen desc": 0.85}
REPORTED = ("unseen tasks obj-obj", "unseen tasks task-obj")  # the paper: 0.94 / 0.91; no target
NAMES = {"pickup / seen desc": "pickup train", "pickup / unseen desc": "pickup held-out",
         "seen tasks / seen desc": "seen train", "seen tasks / unseen desc": "seen held-out",
         "unseen tasks obj-obj": "obj-obj", "unseen tasks task-obj": "task-obj"}
MINUTES = {"pickup": 15.0, "full": 120.0}
CURRICULUM = {"pickup": "pickup", "full": "pickup,place_slice"}
# train.py arguments of the benchmark's runs (before --train-arg): its defaults, without the replay file
TRAIN_ARGS = ["--save-replay", "false", "--progress", "false"]


def parse_args(argv=None) -> argparse.Namespace:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--stage", default="pickup", choices=tuple(CURRICULUM),
                   help="pickup: the pickup stage alone; full: the curriculum, pickup then place/slice")
    p.add_argument("--minutes", type=float, default=None,
                   help="wall-clock budget of the training, from its launch (default: 15 for pickup, 120 for full)")
    p.add_argument("--model", default="ours", help="Q-network (train.py --model)")
    p.add_argument("--seed", type=int, default=1, help="training seed")
    p.add_argument("--pickup-steps", type=int, default=None,
                   help="env-step budget of the pickup stage (default: train.py's; epsilon anneals over a tenth of it)")
    p.add_argument("--place-slice-steps", type=int, default=None,
                   help="with --stage full: env-step budget of the place/slice stage (default: train.py's)")
    p.add_argument("--run-name", default="", help="run folder under --runs-dir (default bench_learning_<stage>_<model>_s<seed>)")
    p.add_argument("--runs-dir", default="runs")
    p.add_argument("--train-arg", action="append", default=[],
                   help="an extra train.py argument, e.g. --train-arg=--torch-threads=1 (repeatable)")
    p.add_argument("--episodes", type=int, default=10, help="evaluation episodes per pickup task type")
    p.add_argument("--eval-seed", type=int, default=1234)
    p.add_argument("--eval-max-steps", type=int, default=100, help="step limit of an evaluation episode")
    p.add_argument("--json", default="", help="also write the figures here, with each task type's success rate per column and weights (per_task)")
    args = p.parse_args(argv)
    if args.minutes is None:
        args.minutes = MINUTES[args.stage]
    if not (math.isfinite(args.minutes) and args.minutes > 0):
        p.error(f"--minutes must be a positive number of minutes; got {args.minutes}")
    if args.episodes <= 0 or any(v is not None and v <= 0 for v in (args.pickup_steps, args.place_slice_steps)):
        p.error(f"--pickup-steps, --place-slice-steps and --episodes must be positive; got {args.pickup_steps}, "
                f"{args.place_slice_steps} and {args.episodes}")
    if args.eval_seed < 0:
        p.error(f"--eval-seed must be a whole number >= 0 (a numpy seed); got {args.eval_seed}")
    if args.eval_max_steps <= 0:
        p.error(f"--eval-max-steps must be a positive number of steps; got {args.eval_max_steps}")
    args.run_name = args.run_name or f"bench_learning_{args.stage}_{args.model}_s{args.seed}"
    args.targets = PICKUP_TARGETS if args.stage == "pickup" else FULL_TARGETS
    args.columns = list(args.targets) + (list(REPORTED) if args.stage == "full" else [])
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
    budgets = []
    if args.pickup_steps is not None:
        budgets += ["--pickup-steps", str(args.pickup_steps)]
    if args.place_slice_steps is not None and args.stage == "full":
        budgets += ["--place-slice-steps", str(args.place_slice_steps)]
    return [sys.executable, str(ROOT / "scripts" / "train.py"), "--run-name", args.run_name,
            "--runs-dir", args.runs_dir, "--model", args.model, "--seed", str(args.seed),
            "--curriculum", CURRICULUM[args.stage], *budgets, *TRAIN_ARGS, *args.train_arg]


def train_for(cmd: list[str], seconds: float) -> tuple[int, str, float]:
    """Run the training until it ends or ``seconds`` have passed since its launch, then Ctrl-C it
    and wait for its save: (exit status, how it ended, wall seconds)."""
    start = time.monotonic()
    proc = subprocess.Popen(cmd, cwd=ROOT)
    how = "reached its budgets"
    while True:
        try:
            if how == "reached its budgets":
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

    saved = torch.load(ckpt, map_location="cpu", weights_only=True)
    counters, config = saved["counters"], saved["config"]
    out = run_dir / "bench_learning_eval.json"
    tags = "pickup" if args.stage == "pickup" else "seen,obj_obj,task_obj,pickup"
    subprocess.run([sys.executable, str(ROOT / "scripts" / "evaluate.py"), "--checkpoint", str(ckpt), "--tags", tags,
                    "--weights", "auto", "--episodes", str(args.episodes), "--seed", str(args.eval_seed),
                    "--max-steps", str(args.eval_max_steps), "--json", str(out)], check=True, cwd=ROOT)
    results = json.loads(out.read_text())
    targets, columns = args.targets, args.columns
    weights = {label: "averaged" if "averaged weights" in label else "online" for label in results}
    rows = {weights[label]: {c: r[c]["success"] for c in columns} for label, r in results.items()}
    per_task = {weights[label]: {c: r[c]["per_task"] for c in columns} for label, r in results.items()}
    steps = int(counters["env_steps"])
    report = {"stage": args.stage, "model": args.model, "mode": config.get("mode", "end_to_end"),
              "encoder": config.get("encoder"), "seed": args.seed, "minutes": args.minutes,
              "pickup_steps": config["pickup_steps"], "place_slice_steps": config["place_slice_steps"],
              "train_args": [*TRAIN_ARGS, *args.train_arg], "ended": how, "wall_s": wall, "env_steps": steps,
              "env_steps_per_s": steps / max(wall, 1e-9), "episodes": args.episodes, "eval_seed": args.eval_seed,
              "eval_max_steps": args.eval_max_steps, "targets": targets, "success": rows,
              "met": {w: {c: r[c] >= targets[c] for c in targets} for w, r in rows.items()},
              "per_task": per_task, "encoder_weights": saved.get("encoder_weights"), "machine": machine.record()}
    print(f"\nbench_learning: stage={args.stage} model={args.model} mode={report['mode']} seed={args.seed} "
          f"budget={args.minutes:g} min ({how}): {steps:,} env steps in {wall / 60:.1f} min "
          f"({report['env_steps_per_s']:.1f} env steps/s, start-up and evaluations included); greedy, "
          f"{args.episodes} episodes per task type and column")
    print(f"  {machine.describe()}")
    print(f"  {'weights':10s} " + " ".join(f"{NAMES[c]:>16s}" for c in columns))
    for w, r in rows.items():
        marks = {c: "met" if c in targets and r[c] >= targets[c] else "   " for c in columns}
        print(f"  {w:10s} " + " ".join(f"{r[c]:12.2f} {marks[c]}" for c in columns))
    print(f"  {'target':10s} " + " ".join(f"{('>= ' + format(targets[c], '.2f')) if c in targets else 'reported':>12s}    "
                                          for c in columns))
    if args.json:
        try:
            write_json(Path(args.json), report)
        except OSError as err:
            raise SystemExit(f"bench_learning: cannot write --json {args.json}: {err.strerror or err} "
                             f"(the figures are above, and the evaluation in {out})") from None
    return 0


if __name__ == "__main__":
    sys.exit(main())
