"""The trainer's logs (TensorBoard events and metrics.csv) and its optional section profiler."""

from __future__ import annotations

import csv
import dataclasses
import io
import time
from pathlib import Path

from agent.checkpoint import atomic_write


class Logger:
    """Scalars to TensorBoard and to metrics.csv (step, tag, value, wall_time).

    ``resume_step``: the env steps of the checkpoint a resumed run continues from. A run that
    died after its last checkpoint (killed, out of memory, a power cut) had logged steps past it,
    which the resumed run logs again; so those are dropped: metrics.csv keeps its rows up to
    ``resume_step`` (rewritten atomically), and TensorBoard hides the earlier events after it
    (``SummaryWriter(purge_step=)``)."""

    def __init__(self, run_dir: Path, config, resume_step: int | None = None):
        from torch.utils.tensorboard import SummaryWriter

        path = run_dir / "metrics.csv"
        purge = None
        if resume_step is not None:
            purge = resume_step + 1  # TensorBoard hides steps >= purge_step
            if path.exists():
                drop_csv_rows_after(path, resume_step)
        self.writer = SummaryWriter(str(run_dir), purge_step=purge)
        new = not path.exists()
        self.file = open(path, "a", newline="")
        self.csv = csv.writer(self.file)
        if new:
            self.csv.writerow(["step", "tag", "value", "wall_time"])
            self.writer.add_text("hyperparameters", "|param|value|\n|-|-|\n" + "\n".join(
                f"|{k}|{v}|" for k, v in dataclasses.asdict(config).items()))

    def scalar(self, tag: str, value: float, step: int) -> None:
        self.writer.add_scalar(tag, value, step)
        self.csv.writerow([step, tag, f"{value:.6g}", f"{time.time():.3f}"])

    def flush(self) -> None:
        self.writer.flush()
        self.file.flush()

    def close(self) -> None:
        self.writer.close()
        self.file.close()


def drop_csv_rows_after(path: Path, step: int) -> None:
    """Rewrite metrics.csv without its rows past ``step`` and without partial ones (the last line
    of a run killed while writing it), through a temporary file, then a rename; left as it is
    when it has neither."""
    with open(path, newline="") as f:
        rows = list(csv.reader(f))

    def kept(row: list[str]) -> bool:
        return len(row) == 4 and row[0].isdigit() and int(row[0]) <= step

    keep = [row for row in rows[1:] if kept(row)]
    if len(keep) == len(rows) - 1:
        return
    text = io.StringIO(newline="")
    csv.writer(text).writerows(rows[:1] + keep)
    atomic_write(path, lambda f: f.write(text.getvalue().encode()), keep_prev=False)


class Profiler:
    """Wall time per section of the loop; a no-op unless ``enabled`` (``scripts/bench_train.py``)."""

    def __init__(self, enabled: bool = False):
        self.enabled = enabled
        self.totals: dict[str, float] = {}

    def section(self, name: str):
        return _Section(self, name) if self.enabled else _NULL

    def tick(self, env_steps: int, updates: int, samples: int) -> None:
        """Called once per loop iteration with the counters so far."""


class _Section:
    __slots__ = ("prof", "name", "t0")

    def __init__(self, prof: Profiler, name: str):
        self.prof, self.name = prof, name

    def __enter__(self):
        self.t0 = time.perf_counter()

    def __exit__(self, *exc):
        self.prof.totals[self.name] = self.prof.totals.get(self.name, 0.0) + time.perf_counter() - self.t0


class _NullSection:
    def __enter__(self):
        return None

    def __exit__(self, *exc):
        return False


_NULL = _NullSection()
