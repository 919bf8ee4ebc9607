"""Ship a trained checkpoint for evaluation: the networks that act (online, and averaged where the
run kept an average) with the model's and the run's settings, without the optimiser, the target
net, the replay or the RNG states, plus a JSON record beside it.

    python scripts/export_weights.py runs/bl_full_s1/checkpoint.pt --out weights/ours.pt \
        --row runs/bl_full_s1/bench_learning_eval.json --command "scripts/bench_learning.py --stage full --seed 1"

The file loads wherever a training checkpoint does for acting (``scripts/evaluate.py
--checkpoint``, ``export_video.py --policy checkpoint --checkpoint``, ``plot_attention.py``); it
cannot be resumed. The record (``<out>.json``) holds the source checkpoint, the training command
(``--command``), the commit this script ran at, the env steps, the sha256 of the file and, with
``--row`` (an ``evaluate.py --json`` file or a table3.py row; repeatable), the greedy success per column of each weights row.
"""

from __future__ import annotations

import argparse
import hashlib
import json
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from agent.checkpoint import CheckpointError, CheckpointWriteError, atomic_write, check_writable, load_checkpoint  # noqa: E402
from agent.policy import WEIGHTS  # noqa: E402

KEPT = ("counters", "config", "model_config", "encoder_weights", "env_version")  # what acting and the record need


def shipped(data: dict) -> dict:
    """The part of a loaded training checkpoint that acting needs (a checkpoint dict all the same:
    ``load_checkpoint`` reads it; ``rng`` is empty, so nothing can resume from it)."""
    learner = {w: data["learner"][w] for w in WEIGHTS if w in data["learner"]}
    return {"format_version": data["format_version"], "learner": learner, "rng": {}, "shipped": True,
            **{k: data[k] for k in KEPT if k in data}}


def read_row(path: str) -> dict:
    """``{weights label: {column: success}}`` from an ``evaluate.py --json`` file, or from one row
    of table3.py (its cache ``runs/<run>/table3_eval*.json`` or its copy under ``--results``:
    ``{"stamp": ..., "label": ..., "results": {column: {"success": ...}}}``)."""
    try:
        results = json.loads(Path(path).read_text())
        if isinstance(results, dict) and "label" in results and "results" in results:
            results = {results["label"]: results["results"]}
        return {label: {col: r["success"] for col, r in cols.items()} for label, cols in results.items()}
    except (OSError, ValueError, TypeError, KeyError, AttributeError) as e:
        raise SystemExit(f"export_weights: --row {path} is neither an evaluate.py --json file "
                         f"({{label: {{column: {{'success': ...}}}}}}) nor a table3.py row "
                         f"({{'label': ..., 'results': {{column: {{'success': ...}}}}}}): {type(e).__name__}: {e}")


def commit() -> str | None:
    try:
        out = subprocess.run(["git", "rev-parse", "HEAD"], cwd=ROOT, capture_output=True, text=True, timeout=30)
    except (OSError, subprocess.SubprocessError):
        return None
    return out.stdout.strip() or None


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("checkpoint", help="a training checkpoint (runs/<run>/checkpoint.pt)")
    p.add_argument("--out", required=True, help="the file to write (weights/<model>.pt); its record goes to <out>.json")
    p.add_argument("--row", action="append", default=[],
                   help="an evaluate.py --json file of this checkpoint: its rows go into the record (repeatable: "
                        "table3.py writes one file per weights row)")
    p.add_argument("--command", default="", help="the command that trained the checkpoint, for the record")
    args = p.parse_args(argv)
    try:
        data = load_checkpoint(args.checkpoint)
    except CheckpointError as e:
        raise SystemExit(f"export_weights: {e}")
    if data.get("shipped"):
        raise SystemExit(f"export_weights: {args.checkpoint} is already a shipped file; give the training checkpoint")
    row = None
    for path in args.row:
        rows = read_row(path)
        twice = sorted(set(rows) & set(row or {}))
        if twice:
            raise SystemExit(f"export_weights: --row {path} repeats the row(s) {', '.join(map(repr, twice))} "
                             f"of an earlier --row; give each weights row once")
        row = {**(row or {}), **rows}
    out = Path(args.out)
    record_path = out.with_name(out.name + ".json")
    for path in (out, record_path):
        try:
            check_writable(path)
        except CheckpointWriteError as e:  # names the file and why
            raise SystemExit(f"export_weights: {e}")

    import torch

    payload = shipped(data)
    atomic_write(out, lambda f: torch.save(payload, f), keep_prev=False)
    digest = hashlib.sha256(out.read_bytes()).hexdigest()
    counters = data["counters"]
    record = {"file": out.name, "source": str(args.checkpoint), "command": args.command or None, "commit": commit(),
              "model": data["model_config"].get("name"), "mode": data["config"].get("mode", "end_to_end"),
              "weights": list(payload["learner"]), "env_steps": int(counters.get("env_steps", 0)),
              "updates": int(counters.get("updates", 0)), "bytes": out.stat().st_size, "sha256": digest,
              "encoder_weights": data.get("encoder_weights"), "table3_row": row}
    text = json.dumps(record, indent=1, default=str).encode()
    atomic_write(record_path, lambda f: f.write(text), keep_prev=False)
    print(f"export_weights: wrote {out} ({out.stat().st_size / 1e6:.1f} MB; {', '.join(payload['learner'])} weights; "
          f"{record['env_steps']:,} env steps) and {record_path}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
