"""Keep the part of a run's metrics.csv that its learning curves are drawn from, small enough to
commit beside the results (``runs/`` is not committed and does not outlive a machine).

    python scripts/keep_curve.py runs/fig4f_pre_s1/metrics.csv docs/fig4/curves/fig4f_pre_s1.csv.gz

Kept, row for row as train.py logged them: the success of each training episode
(``charts/success``), the success rate of the last 100 (``charts/success_rate``), the stage rows
(``charts/stage``, ``charts/stage_start``), the speed (``charts/sps``) and every greedy
evaluation's success rate (``eval/<split>/success_rate``, ``eval_averaged/<split>/success_rate``).
That is all ``plot_learning.py`` draws, with ``--last-stage`` and ``--x minutes`` included: the
stage rows every 1,000 env steps carry the wall times that tell it where a run was stopped. The
output is gzip-compressed CSV in the same four columns (222 kB from a run's 5.2 MB file), and
``plot_learning.py`` reads it in place of the metrics.csv. It is written through a temporary file,
so an earlier copy survives a failed or interrupted write.
"""

from __future__ import annotations

import argparse
import csv
import gzip
import io
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
from agent.files import replace_bytes  # noqa: E402
from plot_learning import COLUMNS, read_series  # noqa: E402

KEPT = ("charts/success", "charts/success_rate", "charts/stage", "charts/stage_start", "charts/sps")


def kept(tag: str) -> bool:
    """Whether a curve of plot_learning.py is drawn from rows of this tag."""
    return tag in KEPT or (tag.startswith(("eval/", "eval_averaged/")) and tag.endswith("/success_rate"))


def main(argv=None) -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("metrics", help="a train.py run's metrics.csv (runs/<run>/metrics.csv)")
    p.add_argument("out", help="the kept curve to write, ending in .csv.gz")
    args = p.parse_args(argv)
    out = Path(args.out)
    if not out.name.endswith(".csv.gz"):
        raise SystemExit(f"keep_curve.py: the output {out} must end in .csv.gz (gzip-compressed CSV, which "
                         "plot_learning.py reads)")
    if not out.parent.is_dir():
        raise SystemExit(f"keep_curve.py: the folder of {out} does not exist")
    if out.resolve() == Path(args.metrics).resolve():
        raise SystemExit(f"keep_curve.py: the output {out} is the input; give another file")
    series, _ = read_series(args.metrics)  # refuses a file that is not a metrics.csv, naming the line
    # grouped by tag, each tag's rows in the order they were logged (all plot_learning.py reads)
    rows = [(step, tag, value, t) for tag, rs in series.items() if kept(tag) for step, value, t in rs]
    if not rows:
        raise SystemExit(f"keep_curve.py: {args.metrics} has no rows a curve is drawn from ({', '.join(KEPT)}, "
                         "eval*/<split>/success_rate)")
    text = io.StringIO()
    writer = csv.writer(text, lineterminator="\n")
    writer.writerow(COLUMNS)
    for step, tag, value, t in rows:
        writer.writerow((step, tag, repr(value), f"{t:.3f}"))
    try:
        replace_bytes(out, gzip.compress(text.getvalue().encode("utf-8")))
    except OSError as e:
        raise SystemExit(f"keep_curve.py: cannot write {out}: {e.strerror or e}") from None
    tags = sorted({r[1] for r in rows})
    print(f"wrote {out}: {len(rows)} rows of {len(tags)} tags, env steps {min(r[0] for r in rows)}-{max(r[0] for r in rows)}, "
          f"{out.stat().st_size / 1e3:.0f} kB")


if __name__ == "__main__":
    main()
