"""Re-run a recorded episode, step for step, e.g. one that a physics error cut short in training.

    MUJOCO_GL=egl python scripts/replay_episode.py runs/<run>/physics_errors.jsonl            # every record
    MUJOCO_GL=egl python scripts/replay_episode.py runs/<run>/physics_errors.jsonl --index 0 --verbose

scripts/train.py appends a line to runs/<run>/physics_errors.jsonl whenever an episode ends in a
physics error: ``{"env_steps", "error", "record"}``, where the record (``KitchenCore.episode_record``)
holds the reset's RNG state and arguments and the actions taken. The sim is deterministic, so the
replay takes the same steps; this prints, per record, the task, the instruction, the last actions
and whether the error came back. Exit status 1 if a record's error does not recur.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
from pathlib import Path

os.environ.setdefault("MUJOCO_GL", "egl")
sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import numpy as np  # noqa: E402

from kitchen_mj.core import KitchenCore, check_action  # noqa: E402

EXPECTED = "expected lines of physics_errors.jsonl as scripts/train.py writes them"


def record_problem(record) -> str | None:
    """What makes ``record`` (a line's "record") no episode record that can be replayed, or None."""
    if not isinstance(record, dict):
        return f"its \"record\" is of type {type(record).__name__}, not an object (an episode record)"
    missing = [k for k in ("split", "tasks", "rng_state", "actions") if k not in record]
    if missing:
        return f"its \"record\" lacks {', '.join(missing)}"
    if not isinstance(record["split"], str):
        return f"its \"split\" is {record['split']!r}, not a split's name"
    tasks = record["tasks"]
    if not (isinstance(tasks, str) or isinstance(tasks, list) and all(isinstance(t, str) for t in tasks)):
        return f"its \"tasks\" is {tasks!r}, not a task group's name or a list of task names"
    for key in ("task", "instruction"):
        if record.get(key) is not None and not isinstance(record[key], str):
            return f"its \"{key}\" is {record[key]!r}, not a string (or null)"
    try:
        np.random.PCG64().state = record["rng_state"]
    except (TypeError, ValueError, KeyError, OverflowError) as err:
        return f"its \"rng_state\" is not the state of a numpy PCG64 generator ({type(err).__name__}: {err})"
    actions = record["actions"]
    if not isinstance(actions, list):
        return f"its \"actions\" is of type {type(actions).__name__}, not a list of action ids"
    for k, action in enumerate(actions):
        try:
            check_action(action)
        except ValueError as err:
            return f"its action {k}: {err}"
    return None


def read_records(path: Path) -> list[tuple[int, dict]]:
    """The rows of a physics_errors.jsonl, each with its line number; SystemExit on anything else."""
    try:
        data = path.read_bytes()
    except OSError as err:
        raise SystemExit(f"error: cannot read {path}: {err.strerror}") from None
    try:
        text = data.decode("utf-8")
    except UnicodeDecodeError as err:
        raise SystemExit(f"error: {path} is not a text file (not UTF-8 at byte {err.start}); {EXPECTED}") from None
    rows = []
    for n, line in enumerate(text.splitlines(), 1):
        if not line.strip():
            continue
        try:
            row = json.loads(line)
        except json.JSONDecodeError as err:
            raise SystemExit(f"error: {path}:{n} is not JSON ({err.msg})") from None
        if not isinstance(row, dict) or "record" not in row:
            raise SystemExit(f"error: {path}:{n} has no \"record\" (expected lines of physics_errors.jsonl)")
        if isinstance(row["record"], str):  # KitchenCore.replay takes a record's JSON too
            try:
                row["record"] = json.loads(row["record"])
            except json.JSONDecodeError as err:
                raise SystemExit(f"error: {path}:{n}: its \"record\" is a string that is not JSON ({err.msg})") from None
        problem = record_problem(row["record"])
        if problem:
            raise SystemExit(f"error: {path}:{n} is no episode record to replay: {problem}; {EXPECTED}")
        rows.append((n, row))
    if not rows:
        raise SystemExit(f"error: {path} holds no records ({EXPECTED}, one per episode that ended in a physics error)")
    return rows


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0], formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("path", type=Path, help="a physics_errors.jsonl of a training run")
    p.add_argument("--index", type=int, default=None, help="replay only this record (0-based)")
    p.add_argument("--verbose", action="store_true", help="print every step")
    a = p.parse_args(argv)
    rows = read_records(a.path)
    if a.index is not None:
        if not 0 <= a.index < len(rows):
            p.error(f"--index {a.index}: {a.path} holds {len(rows)} records (valid: 0..{len(rows) - 1})")
        rows = [rows[a.index]]
    missed = 0
    for n, row in rows:
        try:
            core, steps = KitchenCore.replay(row["record"])
        except (ValueError, TypeError, KeyError) as err:
            raise SystemExit(f"error: {a.path}:{n}: the record cannot be replayed: {err}") from None
        try:
            infos = [s[4] for s in steps]
            print(f"record from env step {row.get('env_steps', '?')}: {core.task.name!r}, {core.instruction!r}, "
                  f"{len(steps)} steps; recorded error: {row.get('error', '')!r}")
            shown = infos if a.verbose else infos[-5:]
            for k, info in enumerate(shown, len(infos) - len(shown) + 1):
                print(f"  step {k:3d}: {info['action']:<40s} {'ok' if info['action_ok'] else info['reason']}")
            got = infos[-1].get("physics_error", "") if infos else ""
            print(f"  replayed error: {got!r}" + ("" if got == row.get("error", "") else "  (DIFFERS)"))
            missed += got != row.get("error", "")
        finally:
            core.close()
    return 1 if missed else 0


if __name__ == "__main__":
    sys.exit(main())
