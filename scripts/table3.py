"""All five rows of the paper's Table 3 in one command: train every model through the same
curriculum and budget, evaluate each, and print the table.

    MUJOCO_GL=egl python scripts/table3.py --pickup-steps 350000 --place-slice-steps 600000
    MUJOCO_GL=egl python scripts/table3.py ... --models ours,rnn --train-arg=--encoder=small
    MUJOCO_GL=egl python scripts/table3.py ... --dry-run          # the commands, nothing run

Each model trains in its own ``scripts/train.py`` process as ``runs/<prefix>_<model>``, with
``--curriculum pickup,place_slice`` and the same budgets, seed and extra ``--train-arg`` s, so
the rows differ only in ``--model``. A rerun of the same command continues where it stopped:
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
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import signal
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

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


def train_command(args, model: str) -> list[str]:
    run_dir = Path(args.runs_dir) / f"{args.prefix}_{model}"
    cmd = [sys.executable, str(ROOT / "scripts" / "train.py"), "--run-name", run_dir.name,
           "--runs-dir", str(args.runs_dir), "--model", model, "--curriculum", "pickup,place_slice",
           "--pickup-steps", str(args.pickup_steps), "--place-slice-steps", str(args.place_slice_steps),
           "--seed", str(args.seed), *args.train_arg]
    if (run_dir / "checkpoint.pt").exists():
        cmd.append("--resume")
    return cmd


def train_defaults() -> dict:
    """Every default of the trainer's settings (``agent.config.TrainConfig``; no torch), and the
    modes' presets. Part of a kept row's training settings: a row is reused only under the defaults
    it was trained with, so changing a default retrains instead of reusing stale rows."""
    from agent.config import MODE_PRESETS, TrainConfig

    return {**dataclasses.asdict(TrainConfig()), "mode_presets": MODE_PRESETS}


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


def evaluate(args, label: str, policy_args: list[str], cache: Path, stamp: dict) -> tuple[str, dict]:
    """evaluate.py's (label, results) for one policy, reused from ``cache`` while ``stamp`` matches."""
    if cache.exists():
        try:
            saved = json.loads(cache.read_text())
            if saved.get("stamp") == stamp:
                print(f"table3: {label}: evaluation reused from {cache}", flush=True)
                return saved["label"], saved["results"]
        except (json.JSONDecodeError, KeyError, AttributeError):
            pass  # unreadable: evaluate again
    out = cache.with_name(cache.name + ".tmp")
    cmd = [sys.executable, str(ROOT / "scripts" / "evaluate.py"), *policy_args, "--episodes", str(args.episodes),
           "--seed", str(args.eval_seed), "--max-steps", str(args.eval_max_steps), "--json", str(out)]
    print("table3: " + " ".join(cmd), flush=True)
    subprocess.run(cmd, check=True, cwd=ROOT)
    results = json.loads(out.read_text())
    (label_in_file,) = results  # one policy per call
    tmp = cache.with_name(cache.name + ".part")
    tmp.write_text(json.dumps({"stamp": stamp, "label": label_in_file, "results": results[label_in_file]}, indent=1))
    os.replace(tmp, cache)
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
            if saved["train"] != train_stamp or {k: stamp.get(k) for k in eval_stamp} != eval_stamp:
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
    tmp = path.with_name(path.name + ".part")
    tmp.write_text(json.dumps({"train": train_stamp, **saved, "machines": machines}, indent=1) + "\n")
    os.replace(tmp, path)


def row_label(model: str, counters: dict, weights: str) -> str:
    return (f"{ROW_NAMES[model]} ({counters['env_steps']} env steps"
            + ("" if weights == "online" else f", {weights} weights") + ")")


def table(rows: list[tuple[str, dict]], args) -> str:
    lines = [f"Table 3 for kitchen_mj: greedy success, {args.episodes} episodes per task type and column "
             f"(evaluation seed {args.eval_seed}, at most {args.eval_max_steps} steps); every model trained with --pickup-steps {args.pickup_steps} "
             f"--place-slice-steps {args.place_slice_steps} --seed {args.seed}"
             + (f" {' '.join(args.train_arg)}" if args.train_arg else ""), "",
             "| model | " + " | ".join(COLUMNS) + " |", "|---|" + "---|" * len(COLUMNS)]
    for label, res in rows:
        lines.append(f"| {label} | " + " | ".join(f"{res[c]['success']:.2f}" for c in COLUMNS) + " |")
    return "\n".join(lines) + "\n"


def main(argv=None) -> int:
    ctrl_c_interrupts()  # also when started as a `&` job, which inherits SIGINT ignored
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--models", default=",".join(MODEL_NAMES), help="comma-separated rows to train and evaluate")
    ap.add_argument("--pickup-steps", type=int, required=True, help="env steps of every model's pickup stage")
    ap.add_argument("--place-slice-steps", type=int, required=True, help="env steps of every model's place/slice stage")
    ap.add_argument("--seed", type=int, default=1, help="training seed, the same for every model")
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
    args = ap.parse_args(argv)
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

    from agent.policy import parse_weights

    try:
        weights = parse_weights(args.weights) or (["online", "averaged"] if averaging(args.train_arg) else ["online"])
    except ValueError as e:
        ap.error(str(e))
    if "averaged" in weights and not averaging(args.train_arg):
        ap.error("--weights averaged needs runs that keep an average: add --train-arg=--average-horizon=N (N >= 4)")

    if args.dry_run:
        for model in models:
            print(" ".join(train_command(args, model)))
        return 0
    eval_stamp = {"episodes": args.episodes, "seed": args.eval_seed, "max_steps": args.eval_max_steps}
    results_dir = Path(args.results) if args.results else None
    for flag, folder in (("--runs-dir", Path(args.runs_dir)), ("--results", results_dir)):
        try:
            if folder is not None:
                folder.mkdir(parents=True, exist_ok=True)
        except OSError as e:
            ap.error(f"{flag} {folder}: cannot make the folder: {e.strerror or e}")
    rows = []
    defaults = train_defaults()
    for model in models:
        name = f"{args.prefix}_{model}"
        train_stamp = {"model": model, "pickup_steps": args.pickup_steps, "place_slice_steps": args.place_slice_steps,
                       "seed": args.seed, "train_arg": list(args.train_arg), "train_defaults": defaults}
        kept = None if (Path(args.runs_dir) / name / "checkpoint.pt").exists() else \
            kept_rows(results_dir, name, weights, train_stamp, eval_stamp)
        if kept is not None:
            print(f"table3: {model}: rows reused from {results_dir} (its run folder is not here; delete "
                  f"{results_dir}/{name}*.json to train it again)", flush=True)
            rows += [(row_label(model, counters, w), res) for w, (_, res, counters) in zip(weights, kept)]
            continue
        cmd = train_command(args, model)
        print(f"table3: {model}: " + " ".join(cmd), flush=True)
        returncode, interrupted = run_to_the_end(cmd)
        if interrupted or returncode == 130:  # 130: train.py stopped on its own Ctrl-C, after saving
            print(f"table3: interrupted while training {model}; its run saved a checkpoint. Rerun the same "
                  "command to continue.", file=sys.stderr)
            return 130
        if returncode != 0:
            print(f"table3: training {model} failed (exit status {returncode}); see its output above",
                  file=sys.stderr)
            return 1
        ckpt = Path(args.runs_dir) / f"{args.prefix}_{model}" / "checkpoint.pt"
        counters, machines = trained_state(ckpt)
        for at in refilled_resumes(machines, counters["env_steps"]):
            print(f"table3: {model}: note: its run resumed at {at} env steps without its replay; it trained on "
                  "from a refilled buffer", flush=True)
        for w in weights:
            cache = ckpt.parent / ("table3_eval.json" if w == "online" else f"table3_eval_{w}.json")
            _, res = evaluate(args, model, ["--checkpoint", str(ckpt), "--weights", w], cache,
                              {**counters, **eval_stamp})
            if results_dir is not None:
                keep_row(results_dir, name, w, train_stamp, cache, machines)
            rows.append((row_label(model, counters, w), res))
    if args.references:
        for policy in ("expert", "random"):
            cache = (results_dir / f"{args.prefix}_{policy}.json" if results_dir is not None
                     else Path(args.runs_dir) / f"{args.prefix}_{policy}_eval.json")
            label, res = evaluate(args, policy, ["--policy", policy], cache, eval_stamp)
            rows.append((label, res))
    text = table(rows, args)
    out = Path(args.runs_dir) / f"{args.prefix}_table3.md"
    out.write_text(text)
    print("\n" + text + f"\n(written to {out})")
    return 0


if __name__ == "__main__":
    try:
        sys.exit(main())
    except KeyboardInterrupt:  # outside a training (which saves, above): an evaluation, kept only when done
        print("table3: interrupted; the runs trained so far and the evaluations finished are kept, an evaluation "
              "cut short is not. Rerun the same command to continue.", file=sys.stderr)
        sys.exit(130)
