"""Plot a run's learning curve from its metrics.csv (training success rate and greedy evaluation).

    python scripts/plot_learning.py runs/<run>/metrics.csv docs/learning_pickup.png
"""

from __future__ import annotations

import csv
import sys
from collections import defaultdict

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402


def main(src: str, out: str, title: str = ""):
    series = defaultdict(list)
    with open(src) as f:
        for row in csv.DictReader(f):
            series[row["tag"]].append((int(row["step"]), float(row["value"])))
    fig, ax = plt.subplots(figsize=(7, 4), dpi=110)
    tags = [("charts/success_rate", "training episodes (last 100, ε-greedy)")]
    tags += [(t, "greedy eval: " + t.split("/")[1]) for t in sorted(series) if t.startswith("eval/") and t.endswith("success_rate")]
    for tag, label in tags:
        if series[tag]:
            x, y = zip(*series[tag])
            ax.plot(x, y, marker="o" if tag.startswith("eval/") else None, label=label)
    ax.set_xlabel("env steps")
    ax.set_ylabel("success rate")
    ax.set_ylim(0, 1)
    ax.grid(alpha=0.3)
    ax.legend()
    ax.set_title(title or src)
    fig.tight_layout()
    fig.savefig(out)
    print(f"wrote {out}")


if __name__ == "__main__":
    main(*sys.argv[1:4])
