"""Table 3 over training seeds: the rows that ``scripts/table3.py --results DIR`` kept for several
seeds, as the mean and the standard error across seeds of every column, per model and weights.

    python scripts/table3_seeds.py docs/table3                      # every prefix in the folder
    python scripts/table3_seeds.py docs/table3 --prefixes t3,t3s2 --out runs/table3_seeds.md
    python scripts/table3_seeds.py docs/table3 --against ours       # and every row's gap to (c)

A kept row is ``DIR/<prefix>_<model>.json`` (online weights) or ``..._averaged.json``; a prefix
is one table3.py command, so one training seed. Rows are pooled only when they were trained and
evaluated alike: the same budgets, ``--train-arg`` s and train.py defaults for every model and
seed, and the same evaluation settings; anything else is refused with the files and the
settings that differ. Two rows of one model, weights and seed are refused as well. The standard
error is the sample standard deviation across seeds over the square root of their number (none
with one seed); it does not include the evaluation's own noise (10 episodes per task type).

``--against MODEL`` adds a second table: for every other row of the same weights, the difference
of its column means from MODEL's and that difference in units of its standard error, the root of
the sum of the two rows' squared standard errors (the seeds treated as independent draws; none
when either row has a single seed or both standard errors are zero). With two or three seeds
that standard error is itself rough, so the ratio is a guide, not a test.
"""

from __future__ import annotations

import argparse
import json
import math
import re
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from agent.checkpoint import CheckpointWriteError, atomic_write, check_writable  # noqa: E402
from agent.models import MODEL_NAMES  # noqa: E402
from agent.policy import WEIGHTS  # noqa: E402

sys.path.insert(0, str(ROOT / "scripts"))
from table3 import COLUMNS, ROW_NAMES, comparable  # noqa: E402

# the names table3.result_path gives kept rows: <prefix>_<model>.json (online), <prefix>_<model>_<weights>.json
_NAME = re.compile(r"^(?P<prefix>.+)_(?P<model>" + "|".join(MODEL_NAMES) + r")(?:_(?P<weights>"
                   + "|".join(w for w in WEIGHTS if w != "online") + r"))?\.json$")


class SeedsError(ValueError):
    """Rows that cannot be pooled, or no rows at all."""


def find_rows(results_dir: Path, prefixes: list[str] | None = None) -> list[dict]:
    """The kept rows of ``results_dir`` (of ``prefixes`` only, if given), each as a dict with its
    path, prefix, model, weights, seed, training settings, evaluation settings and results."""
    if not results_dir.is_dir():
        raise SeedsError(f"{results_dir} is not a folder (give the folder of table3.py --results)")
    rows = []
    for path in sorted(results_dir.glob("*.json")):
        m = _NAME.match(path.name)
        if m is None or (prefixes is not None and m["prefix"] not in prefixes):
            continue
        try:
            saved = json.loads(path.read_text())
            train, stamp, results = saved["train"], saved["stamp"], saved["results"]
            seed = train["seed"]
            success = {c: float(results[c]["success"]) for c in COLUMNS}
        except (OSError, UnicodeDecodeError, json.JSONDecodeError, KeyError, TypeError, ValueError) as exc:
            raise SeedsError(f"{path}: not a row kept by table3.py --results ({type(exc).__name__}: {exc})") from exc
        problem = _row_problem(train, stamp, seed)
        if problem:
            raise SeedsError(f"{path}: not a row kept by table3.py --results ({problem})")
        try:  # for --failures: each column's failed episodes and how many episodes it ran
            failed = {c: results[c].get("failed") for c in COLUMNS}
            episodes = {c: len(results[c]["per_task"]) * int(stamp["episodes"]) for c in COLUMNS}
        except (KeyError, TypeError, ValueError, AttributeError) as exc:
            raise SeedsError(f"{path}: not a row kept by table3.py --results ({type(exc).__name__}: {exc})") from exc
        rows.append({"path": path, "prefix": m["prefix"], "model": m["model"],
                     "weights": m["weights"] or "online", "seed": seed,
                     "train": {k: v for k, v in comparable(train).items() if k not in ("model", "seed")},
                     "eval": {k: stamp.get(k) for k in ("episodes", "seed", "max_steps")}, "success": success,
                     "failed": failed, "episodes": episodes})
    if prefixes is not None:
        missing = sorted(set(prefixes) - {r["prefix"] for r in rows})
        if missing:
            raise SeedsError(f"no rows with the prefix {', '.join(missing)} in {results_dir}")
    if not rows:
        raise SeedsError(f"no rows kept by table3.py --results in {results_dir} "
                         f"(files named <prefix>_<model>[_averaged].json, model one of {', '.join(MODEL_NAMES)})")
    return rows


def _row_problem(train, stamp, seed) -> str | None:
    """What in a row's settings is not as table3.py writes them, or None."""
    for key, value in (("train", train), ("stamp", stamp)):
        if not isinstance(value, dict):
            return f"its \"{key}\" is of type {type(value).__name__}, not an object"
    if isinstance(seed, bool) or not isinstance(seed, int):
        return f"its train.seed is {seed!r}, not an integer"
    train_arg = train.get("train_arg", [])
    if not isinstance(train_arg, list) or not all(isinstance(a, str) for a in train_arg):
        return f"its train.train_arg is {train_arg!r}, not a list of train.py arguments (strings)"
    return None


def check_out(out: Path) -> str | None:
    """Why the table cannot be written to ``out``, or None: found before any work, and nothing left there."""
    try:
        check_writable(out)
    except CheckpointWriteError as e:
        return f"--out: {e}"
    return None


def write_atomic(out: Path, text: str) -> None:
    """``text`` into ``out`` through a temporary file and a rename (removed when it fails)."""
    data = text.encode()
    atomic_write(out, lambda f: f.write(data), keep_prev=False)


def _differences(a: dict, b: dict) -> list[str]:
    keys = sorted(set(a) | set(b))
    out = []
    for k in keys:
        if isinstance(a.get(k), dict) and isinstance(b.get(k), dict):
            out += [f"{k}.{d}" for d in _differences(a[k], b[k])]
        elif a.get(k) != b.get(k):
            out.append(f"{k} ({a.get(k)!r} against {b.get(k)!r})")
    return out


def check_poolable(rows: list[dict]) -> None:
    """Refuse rows trained or evaluated differently, and two rows of one model, weights and seed."""
    first = rows[0]
    for row in rows[1:]:
        for part, what in (("train", "training settings"), ("eval", "evaluation settings")):
            diff = _differences(first[part], row[part])
            if diff:
                raise SeedsError(f"{row['path']} and {first['path']} differ in their {what}: {'; '.join(diff)}. "
                                 "Only rows trained and evaluated alike, apart from the model and the seed, "
                                 "make one table (pick them with --prefixes)")
    seen: dict[tuple, Path] = {}
    for row in rows:
        key = (row["model"], row["weights"], row["seed"])
        if key in seen:
            raise SeedsError(f"{row['path']} and {seen[key]} are both {row['model']} ({row['weights']} weights) "
                             f"with seed {row['seed']}: keep one (pick prefixes with --prefixes)")
        seen[key] = row["path"]


def mean_and_se(values: list[float]) -> tuple[float, float | None]:
    """Mean and standard error across seeds (None for a single seed)."""
    n = len(values)
    mean = sum(values) / n
    if n < 2:
        return mean, None
    var = sum((v - mean) ** 2 for v in values) / (n - 1)
    return mean, math.sqrt(var / n)


def pooled(rows: list[dict]) -> list[dict]:
    """One entry per (model, weights), in the paper's row order: seeds and per-column mean and s.e."""
    out = []
    for model in ROW_NAMES:
        for weights in WEIGHTS:
            group = sorted((r for r in rows if r["model"] == model and r["weights"] == weights), key=lambda r: r["seed"])
            if not group:
                continue
            out.append({"model": model, "weights": weights, "seeds": [r["seed"] for r in group],
                        "columns": {c: mean_and_se([r["success"][c] for r in group]) for c in COLUMNS}})
    return out


def table(rows: list[dict]) -> str:
    first = rows[0]
    train = first["train"]
    lines = [f"Table 3 for kitchen_mj over training seeds: mean ± standard error across seeds of the greedy "
             f"success ({first['eval']['episodes']} episodes per task type and column, evaluation seed "
             f"{first['eval']['seed']}, at most {first['eval']['max_steps']} steps); every run trained with "
             f"--pickup-steps {train.get('pickup_steps')} --place-slice-steps {train.get('place_slice_steps')}"
             + (f" {' '.join(train.get('train_arg', []))}" if train.get("train_arg") else ""), "",
             "| model | weights | seeds | " + " | ".join(COLUMNS) + " |", "|---|---|---|" + "---|" * len(COLUMNS)]
    for entry in pooled(rows):
        cells = [f"{m:.2f} ± {se:.2f}" if se is not None else f"{m:.2f}" for m, se in entry["columns"].values()]
        lines.append(f"| {ROW_NAMES[entry['model']]} | {entry['weights']} | {','.join(map(str, entry['seeds']))} | "
                     + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


def gaps(rows: list[dict], against: str) -> list[dict]:
    """Per (model, weights) other than ``against``: per column the difference of the means from
    ``against``'s row of the same weights, and that difference over its standard error (or None)."""
    entries = pooled(rows)
    reference = {e["weights"]: e for e in entries if e["model"] == against}
    out = []
    for entry in entries:
        ref = reference.get(entry["weights"])
        if entry["model"] == against or ref is None:
            continue
        columns = {}
        for c in COLUMNS:
            (m, se), (m0, se0) = entry["columns"][c], ref["columns"][c]
            se_diff = math.hypot(se, se0) if se is not None and se0 is not None else None
            columns[c] = (m - m0, (m - m0) / se_diff if se_diff else None)
        out.append({"model": entry["model"], "weights": entry["weights"], "seeds": entry["seeds"],
                    "against_seeds": ref["seeds"], "columns": columns})
    return out


def _signed(x: float, digits: int) -> str:
    """``x`` with its sign, as printed to ``digits`` places; one that rounds to zero is +0 (never -0.00)."""
    return f"{(x if round(x, digits) != 0 else 0.0):+.{digits}f}"


def gaps_table(rows: list[dict], against: str) -> str:
    lines = [f"Against {ROW_NAMES[against]}, the same weights: the row's mean minus its mean and, in brackets, that "
             "difference over its standard error (the root of the two rows' squared standard errors; none with "
             "a single seed)", "",
             f"| model | weights | seeds (against) | " + " | ".join(COLUMNS) + " |", "|---|---|---|" + "---|" * len(COLUMNS)]
    for entry in gaps(rows, against):
        cells = [f"{_signed(d, 2)}" + (f" ({_signed(r, 1)})" if r is not None else "") for d, r in entry["columns"].values()]
        lines.append(f"| {ROW_NAMES[entry['model']]} | {entry['weights']} | {','.join(map(str, entry['seeds']))} "
                     f"({','.join(map(str, entry['against_seeds']))}) | " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


def failures_table(rows: list[dict]) -> str:
    """Per (model, weights) and column, the share of all its seeds' episodes that failed in each way
    (``evaluate.failure_kind``, from the traces of the failed episodes a row keeps)."""
    import evaluate  # the env's task registry, only for this table

    lacking = sorted(str(r["path"]) for r in rows if any(f is None for f in r["failed"].values()))
    if lacking:
        more = f" and {len(lacking) - 2} more" if len(lacking) > 2 else ""
        raise SeedsError(f"--failures: {', '.join(lacking[:2])}{more} keep no traces of their failed episodes "
                         "(kept before evaluate.py recorded them); pick rows that do with --prefixes")
    lines = ["How the episodes failed, pooled over the seeds: the share of each column's episodes (all seeds) "
             "that failed in each way, " + " / ".join(evaluate.FAILURE_KINDS) + " (evaluate.failure_kind: "
             "nothing picked up; the first pickup of another object; or, holding the right one, no place or "
             "slice after it, the other of the two, or the right one on another object)", "",
             "| model | weights | seeds | " + " | ".join(COLUMNS) + " |", "|---|---|---|" + "---|" * len(COLUMNS)]
    for model in ROW_NAMES:
        for weights in WEIGHTS:
            group = [r for r in rows if r["model"] == model and r["weights"] == weights]
            if not group:
                continue
            cells = []
            for c in COLUMNS:
                counts = dict.fromkeys(evaluate.FAILURE_KINDS, 0)
                for r in group:
                    try:
                        found = evaluate.failure_kinds(r["failed"][c])
                    except (KeyError, ValueError, TypeError, AttributeError) as exc:  # a trace or task not as evaluate.py writes them
                        raise SeedsError(f"--failures: {r['path']}: its failed episodes of {c!r} are not traces "
                                         f"evaluate.py writes ({type(exc).__name__}: {exc})") from exc
                    for kind, n in found.items():
                        counts[kind] += n
                total = sum(r["episodes"][c] for r in group)
                cells.append(" / ".join(f"{n / total:.2f}" for n in counts.values()))
            seeds_ = ",".join(str(r["seed"]) for r in sorted(group, key=lambda r: r["seed"]))
            lines.append(f"| {ROW_NAMES[model]} | {weights} | {seeds_} | " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("results", help="the folder of table3.py --results (e.g. docs/table3)")
    ap.add_argument("--prefixes", default=None,
                    help="comma-separated table3.py prefixes to pool, one per seed (default: every prefix there)")
    ap.add_argument("--out", default=None, help="also write the table to this file")
    ap.add_argument("--against", default=None, metavar="MODEL",
                    help=f"also print every row's gap to this model's, in standard errors (one of {', '.join(MODEL_NAMES)})")
    ap.add_argument("--failures", action="store_true",
                    help="also print how the failed episodes failed (evaluate.failure_kind: another object picked up, "
                         "no place/slice after the pickup, the other verb, another target), as shares of each "
                         "column's episodes")
    args = ap.parse_args(argv)
    prefixes = None
    if args.prefixes is not None:
        prefixes = [p.strip() for p in args.prefixes.split(",") if p.strip()]
        if not prefixes:
            ap.error(f"--prefixes takes a comma-separated list of table3.py prefixes; got {args.prefixes!r}")
    if args.against is not None and args.against not in MODEL_NAMES:
        ap.error(f"--against takes one model, one of {', '.join(MODEL_NAMES)}; got {args.against!r}")
    out = Path(args.out) if args.out else None
    problem = check_out(out) if out is not None else None
    if problem:
        print(f"table3_seeds.py: {problem}", file=sys.stderr)
        return 2
    try:
        rows = find_rows(Path(args.results), prefixes)
        check_poolable(rows)
        if args.against is not None and not any(r["model"] == args.against for r in rows):
            raise SeedsError(f"--against {args.against}: no rows of that model among "
                             f"{', '.join(sorted({r['model'] for r in rows}))}")
        text = table(rows)
        if args.against is not None:
            text += "\n" + gaps_table(rows, args.against)
        if args.failures:
            text += "\n" + failures_table(rows)
    except SeedsError as exc:
        print(f"table3_seeds.py: {exc}", file=sys.stderr)
        return 2
    if out is not None:
        try:
            write_atomic(out, text)
        except OSError as exc:
            print(f"table3_seeds.py: cannot write --out {out}: {exc.strerror or exc}", file=sys.stderr)
            return 2
    print(text, end="")
    return 0


if __name__ == "__main__":
    sys.exit(main())
