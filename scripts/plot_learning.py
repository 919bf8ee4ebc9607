"""Plot learning curves from runs' metrics.csv: training success rate and the greedy evaluations.

    python scripts/plot_learning.py docs/learning_pickup.png runs/A/metrics.csv [runs/B/metrics.csv ...] \
        [--labels "A,B"] [--x minutes] [--last-stage] [--title TEXT] [--splits train,unseen_desc] \
        [--weights averaged]

One colour per run; a solid line for the training episodes (last 100, epsilon-greedy), markers
for each evaluated split, hollow ones for the averaged weights (train.py's --average-horizon).
``--x minutes`` puts wall-clock minutes since the run's first logged row on the x axis instead
of env steps, less the time the run was stopped: a pause of more than ``PAUSE_S`` (5 minutes)
between two logged rows (train.py logs every 1,000 env steps, an evaluation takes a few minutes)
is a run stopped and resumed with ``--resume``, and counts as no time.

``--last-stage`` draws each run's last curriculum stage alone, from its start: a run of
``--curriculum pickup,place_slice`` from the step its place/slice stage began, one of
``--curriculum place_slice`` from step 0, so a pre-trained run and one from scratch line up (the
paper's Fig. 4). The start is the env step of the stage's ``charts/stage_start`` row, which
train.py logs where a stage begins; a run older than that row has it estimated as its last
``charts/stage`` row of an earlier stage, which is exact only where the earlier stage's budget
ended on train.py's log interval (1,000 env steps by default). The training curve is then the
success of the stage's own last 100 episodes (from ``charts/success``), so the earlier stage's
episodes do not leak into it.
"""

from __future__ import annotations

import argparse
import csv
import gzip
import io
import math
import os
import sys
from collections import defaultdict, deque
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
from matplotlib.backends.backend_agg import FigureCanvasAgg  # noqa: E402

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
from agent.files import temp_beside  # noqa: E402  (no torch)

MARKERS = ("o", "s", "^", "D", "v")
LINESTYLES = ("--", ":", "-.", (0, (5, 1)), (0, (1, 1)))


COLUMNS = ("step", "tag", "value", "wall_time")
PAUSE_S = 300.0  # a longer gap between two logged rows: the run was stopped, then resumed


def read_series(path: str | Path) -> tuple[dict[str, list[tuple[int, float, float]]], float]:
    """tag -> [(step, value, wall_time)], and the first wall time of the file.

    A malformed last line is the partial row of a run killed while writing it (train.py's Logger):
    it is skipped, with a note on stderr. A malformed line elsewhere is an error naming it."""
    if Path(path).is_dir():
        raise SystemExit(f"{path}: is a folder, not a train.py metrics.csv")
    opener = gzip.open if str(path).endswith(".gz") else open  # a curve kept by keep_curve.py
    try:
        with opener(path, "rt", newline="", encoding="utf-8") as f:
            text = f.read()
    except UnicodeDecodeError:
        raise SystemExit(f"{path}: not a text file, so not a train.py metrics.csv") from None
    except (gzip.BadGzipFile, EOFError):
        raise SystemExit(f"{path}: not a whole gzip file (its name ends in .gz), so not a kept metrics.csv") from None
    except OSError as e:
        raise SystemExit(f"{path}: cannot read it: {e.strerror or e}") from None
    reader = csv.reader(io.StringIO(text, newline=""))
    lines: list[tuple[int, list[str] | None, str]] = []  # (line number, fields, why not CSV)
    while True:
        try:
            fields = next(reader)
        except StopIteration:
            break
        except csv.Error as e:
            lines.append((reader.line_num, None, str(e)))
            continue
        if fields:  # blank lines carry nothing
            lines.append((reader.line_num, fields, ""))
    header = lines[0][1] if lines and lines[0][1] is not None else []
    missing = set(COLUMNS) - set(header)
    if missing:
        raise SystemExit(f"{path}: not a train.py metrics.csv (missing columns {sorted(missing)})")
    index = {name: header.index(name) for name in COLUMNS}
    series: dict[str, list[tuple[int, float, float]]] = defaultdict(list)
    first = None
    for k, (n, fields, why) in enumerate(lines[1:], start=1):
        try:
            step, tag, value, t = parse_row(fields, why, header, index)
        except ValueError as e:
            if k == len(lines) - 1:
                print(f"plot_learning.py: {path}: skipped its partial last line {n} ({e})", file=sys.stderr)
                break
            raise SystemExit(f"{path}: line {n}: {e}") from None
        first = t if first is None else min(first, t)
        series[tag].append((step, value, t))
    if first is None:
        raise SystemExit(f"{path}: no rows")
    return series, first


def parse_row(fields: list[str] | None, why: str, header: list[str], index: dict[str, int]):
    """(step, tag, value, wall_time) of one row; ValueError says what is wrong with it."""
    if fields is None:
        raise ValueError(f"not CSV: {why}")
    if len(fields) != len(header):
        raise ValueError(f"{len(fields)} fields where the header has {len(header)} ({','.join(header)})")
    step, tag, value, t = (fields[index[name]] for name in COLUMNS)
    try:
        step_num = int(step)
    except ValueError:
        try:
            as_float = float(step)
        except ValueError:
            as_float = math.nan
        if not (math.isfinite(as_float) and as_float.is_integer()):
            raise ValueError(f"step {step!r} is not a whole number") from None
        step_num = int(as_float)  # e.g. 3e5
    numbers = []
    for name, text in (("value", value), ("wall_time", t)):
        try:
            numbers.append(float(text))
        except ValueError:
            raise ValueError(f"{name} {text!r} is not a number") from None
    if not tag:
        raise ValueError("empty tag")
    return step_num, tag, numbers[0], numbers[1]


def running_clock(series: dict) -> "callable":
    """A function from a row's wall time to the seconds the run had been running by then since its
    first row: wall time less every gap of more than ``PAUSE_S`` between consecutive rows."""
    times = sorted({t for rows in series.values() for _, _, t in rows})
    running = [0.0]
    for a, b in zip(times, times[1:]):
        running.append(running[-1] + (b - a if b - a <= PAUSE_S else 0.0))
    at = dict(zip(times, running))
    return lambda t: at[t]


def last_stage(series: dict, first: float, path) -> tuple[dict, float]:
    """``series`` cut to the run's last curriculum stage, with steps counted from its start, and the
    wall time of that start; the training curve ``charts/success_rate`` rebuilt from the stage's
    own episodes (``charts/success``, the success of the last 100)."""
    stages = series.get("charts/stage")
    if not stages:
        raise SystemExit(f"{path}: has no charts/stage rows, so --last-stage cannot tell where its last stage "
                         "began (train.py logs them with the speed, every --log-every env steps)")
    last = max(v for _, v, _ in stages)
    marked = [(step, t) for step, v, t in series.get("charts/stage_start", ()) if v == last]
    earlier = marked or [(step, t) for step, v, t in stages if v < last]
    start, start_t = max(earlier) if earlier else (0, first)
    cut = {tag: [(step - start, v, t) for step, v, t in rows if step > start or not earlier]
           for tag, rows in series.items()}
    episodes = cut.get("charts/success", [])
    window: deque = deque(maxlen=100)
    rebuilt = []
    for step, v, t in episodes:
        window.append(v)
        rebuilt.append((step, sum(window) / len(window), t))
    cut["charts/success_rate"] = rebuilt
    return {tag: rows for tag, rows in cut.items() if rows}, start_t


def prepare_out(out: str) -> tuple[Path, str]:
    """Check the picture to write before reading any input: a format matplotlib writes, in an
    existing folder that takes files. Returns the temporary file it is drawn to, in that folder (then
    renamed onto ``out``, so a failure leaves any earlier picture there), and the format."""
    path = Path(out)
    formats = sorted(FigureCanvasAgg.get_supported_filetypes())
    if path.is_dir():
        raise SystemExit(f"plot_learning.py: the output {out} is a folder; give the picture's file name")
    fmt = path.suffix[1:].lower()
    if fmt == "csv":
        raise SystemExit(f"plot_learning.py: the output {out} is a .csv; the first argument is the picture to "
                         f"write (e.g. curve.png), then the metrics.csv files")
    if fmt not in formats:
        raise SystemExit(f"plot_learning.py: cannot write the picture {out!r}: its name must end with one of "
                         + ", ".join(f".{f}" for f in formats))
    folder = path.parent
    if not folder.is_dir():
        raise SystemExit(f"plot_learning.py: the folder {folder} of the output {out} does not exist")
    try:
        tmp = temp_beside(path, f".part{path.suffix}")
    except OSError as e:
        raise SystemExit(f"plot_learning.py: cannot write into the folder {folder} of the output {out}: "
                         f"{e.strerror or e}") from None
    return tmp, fmt


def main(argv=None) -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("out", help="PNG to write")
    p.add_argument("csvs", nargs="+", help="metrics.csv files of train.py runs, or curves kept from them by "
                                           "keep_curve.py (.csv.gz)")
    p.add_argument("--labels", default="", help="comma-separated run labels (default: the run folders' names)")
    p.add_argument("--x", default="steps", choices=("steps", "minutes"), help="x axis: env steps or wall minutes")
    p.add_argument("--last-stage", action="store_true",
                   help="only each run's last curriculum stage, with steps (or minutes) counted from its start")
    p.add_argument("--title", default="", help="figure title")
    p.add_argument("--splits", default="", help="comma-separated evaluated splits to draw, e.g. train,unseen_desc "
                                                "(default: every split the runs evaluated)")
    p.add_argument("--weights", default="online,averaged",
                   help="whose greedy evaluations to draw: online, averaged or both (default)")
    args = p.parse_args(argv)
    weights = {w.strip() for w in args.weights.split(",") if w.strip()}
    if not weights or weights - {"online", "averaged"}:
        raise SystemExit(f"--weights takes online, averaged or both, comma-separated; got {args.weights!r}")
    args.weights = weights
    args.splits = [s.strip() for s in args.splits.split(",") if s.strip()]
    labels = [s.strip() for s in args.labels.split(",")] if args.labels else [run_name(c) for c in args.csvs]
    if len(labels) != len(args.csvs):
        raise SystemExit(f"--labels gave {len(labels)} labels for {len(args.csvs)} files")

    tmp, fmt = prepare_out(args.out)
    try:
        drawn = draw(args, labels, tmp, fmt)
        os.replace(tmp, args.out)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise
    print(f"wrote {args.out}: " + "; ".join(drawn))


def run_name(path: str) -> str:
    """The default label of a curve: the run's folder for ``runs/<run>/metrics.csv``, the file's
    name less ``.csv.gz`` for a curve kept by keep_curve.py (``docs/fig4/curves/<run>.csv.gz``)."""
    name = Path(path).name
    if name.startswith("metrics.csv"):
        return Path(path).parent.name
    return name.removesuffix(".gz").removesuffix(".csv")


def draw(args, labels: list[str], picture: Path, fmt: str) -> list[str]:
    """Read the runs and draw their curves into ``picture``; the names of the curves drawn."""
    fig, ax = plt.subplots(figsize=(7.5, 4.2), dpi=110)
    colours = plt.rcParams["axes.prop_cycle"].by_key()["color"]
    drawn: list[str] = []
    for k, (path, label) in enumerate(zip(args.csvs, labels)):
        series, first = read_series(path)
        clock = running_clock(series)
        if args.last_stage:
            series, start_t = last_stage(series, first, path)
            t0 = clock(start_t)  # the wall time of a row of the whole run
        else:
            t0 = clock(first)
        colour = colours[k % len(colours)]

        def xs(rows):
            return [(clock(r[2]) - t0) / 60.0 if args.x == "minutes" else r[0] for r in rows]

        rows = series.get("charts/success_rate", [])
        if rows:
            ax.plot(xs(rows), [r[1] for r in rows], color=colour, lw=1.2, label=f"{label}: training episodes")
            drawn.append(f"{label}: training episodes")
        splits = sorted({t.split("/")[1] for t in series
                         if t.startswith(("eval/", "eval_averaged/")) and t.endswith("/success_rate")})
        if args.splits:
            unknown = [s for s in args.splits if s not in splits]
            if unknown:
                raise SystemExit(f"{path}: evaluated no split {', '.join(unknown)}; it has: {', '.join(splits) or 'none'}")
            splits = args.splits
        for j, split in enumerate(splits):
            for kind, how, fill in (("eval", "", colour), ("eval_averaged", ", averaged weights", "white")):
                if (kind == "eval" and "online" not in args.weights
                        or kind == "eval_averaged" and "averaged" not in args.weights):
                    continue
                rows = series.get(f"{kind}/{split}/success_rate")
                if not rows:
                    continue
                name = f"{label}: greedy{how}, {split}"
                ax.plot(xs(rows), [r[1] for r in rows], color=colour, ls=LINESTYLES[j % len(LINESTYLES)],
                        marker=MARKERS[j % len(MARKERS)], mfc=fill, ms=4, lw=0.9, label=name)
                drawn.append(name)
    ax.set_xlabel(("minutes of training" if args.x == "minutes" else "env steps")
                  + (" since the last stage began" if args.last_stage else ""))
    ax.set_ylabel("success rate")
    ax.set_ylim(0, 1.02)
    ax.grid(alpha=0.3)
    if len(drawn) > 4:  # a long legend goes beside the axes, where it hides no curve
        fig.set_size_inches(10.5, 4.2)
        ax.legend(fontsize=7, loc="upper left", bbox_to_anchor=(1.01, 1.0), borderaxespad=0.0)
    else:
        ax.legend(fontsize=7, loc="lower right")
    ax.set_title(args.title or ", ".join(labels), fontsize=9)
    fig.tight_layout()
    try:
        fig.savefig(picture, format=fmt)
    except (OSError, RuntimeError, ValueError) as e:
        raise SystemExit(f"plot_learning.py: cannot write {args.out}: {e}") from None
    plt.close(fig)
    return drawn


if __name__ == "__main__":
    main()
