"""Plot learning curves from runs' metrics.csv: training success rate and the greedy evaluations.

    python scripts/plot_learning.py docs/learning_pickup.png runs/A/metrics.csv [runs/B/metrics.csv ...] \
        [--labels "A,B"] [--x minutes] [--title TEXT]

One colour per run; a solid line for the training episodes (last 100, epsilon-greedy), markers
for each evaluated split, hollow ones for the averaged weights (train.py's --average-horizon).
``--x minutes`` puts wall-clock minutes since the run's first logged row on the x axis instead
of env steps.
"""

from __future__ import annotations

import argparse
import csv
from collections import defaultdict
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402

MARKERS = ("o", "s", "^", "D", "v")
LINESTYLES = ("--", ":", "-.", (0, (5, 1)), (0, (1, 1)))


def read_series(path: str | Path) -> tuple[dict[str, list[tuple[int, float, float]]], float]:
    """tag -> [(step, value, wall_time)], and the first wall time of the file."""
    series: dict[str, list[tuple[int, float, float]]] = defaultdict(list)
    first = None
    with open(path, newline="") as f:
        reader = csv.DictReader(f)
        missing = {"step", "tag", "value", "wall_time"} - set(reader.fieldnames or ())
        if missing:
            raise SystemExit(f"{path}: not a train.py metrics.csv (missing columns {sorted(missing)})")
        for row in reader:
            t = float(row["wall_time"])
            first = t if first is None else min(first, t)
            series[row["tag"]].append((int(row["step"]), float(row["value"]), t))
    if first is None:
        raise SystemExit(f"{path}: no rows")
    return series, first


def main(argv=None) -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("out", help="PNG to write")
    p.add_argument("csvs", nargs="+", help="metrics.csv files of train.py runs")
    p.add_argument("--labels", default="", help="comma-separated run labels (default: the run folders' names)")
    p.add_argument("--x", default="steps", choices=("steps", "minutes"), help="x axis: env steps or wall minutes")
    p.add_argument("--title", default="", help="figure title")
    args = p.parse_args(argv)
    labels = [s.strip() for s in args.labels.split(",")] if args.labels else [Path(c).parent.name for c in args.csvs]
    if len(labels) != len(args.csvs):
        raise SystemExit(f"--labels gave {len(labels)} labels for {len(args.csvs)} files")

    fig, ax = plt.subplots(figsize=(7.5, 4.2), dpi=110)
    colours = plt.rcParams["axes.prop_cycle"].by_key()["color"]
    drawn: list[str] = []
    for k, (path, label) in enumerate(zip(args.csvs, labels)):
        series, first = read_series(path)
        colour = colours[k % len(colours)]

        def xs(rows):
            return [(r[2] - first) / 60.0 if args.x == "minutes" else r[0] for r in rows]

        rows = series.get("charts/success_rate", [])
        if rows:
            ax.plot(xs(rows), [r[1] for r in rows], color=colour, lw=1.2, label=f"{label}: training episodes")
            drawn.append(f"{label}: training episodes")
        splits = sorted({t.split("/")[1] for t in series
                         if t.startswith(("eval/", "eval_averaged/")) and t.endswith("/success_rate")})
        for j, split in enumerate(splits):
            for kind, how, fill in (("eval", "", colour), ("eval_averaged", ", averaged weights", "white")):
                rows = series.get(f"{kind}/{split}/success_rate")
                if not rows:
                    continue
                name = f"{label}: greedy{how}, {split}"
                ax.plot(xs(rows), [r[1] for r in rows], color=colour, ls=LINESTYLES[j % len(LINESTYLES)],
                        marker=MARKERS[j % len(MARKERS)], mfc=fill, ms=4, lw=0.9, label=name)
                drawn.append(name)
    ax.set_xlabel("wall-clock minutes" if args.x == "minutes" else "env steps")
    ax.set_ylabel("success rate")
    ax.set_ylim(0, 1.02)
    ax.grid(alpha=0.3)
    if len(drawn) > 6:  # a long legend goes beside the axes, where it hides no curve
        fig.set_size_inches(10.5, 4.2)
        ax.legend(fontsize=7, loc="upper left", bbox_to_anchor=(1.01, 1.0), borderaxespad=0.0)
    else:
        ax.legend(fontsize=7, loc="lower right")
    ax.set_title(args.title or ", ".join(labels), fontsize=9)
    fig.tight_layout()
    fig.savefig(args.out)
    print(f"wrote {args.out}: " + "; ".join(drawn))


if __name__ == "__main__":
    main()
