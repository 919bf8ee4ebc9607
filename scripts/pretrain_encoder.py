"""Pretrain the frozen image encoder that ``scripts/train.py --mode frozen`` (the default) uses.

    MUJOCO_GL=egl python scripts/pretrain_encoder.py                        # weights/encoder.pt, as shipped
    MUJOCO_GL=egl python scripts/pretrain_encoder.py --method reconstruction --out runs/enc_recon.pt
    MUJOCO_GL=egl python scripts/train.py --encoder-weights runs/enc_recon.pt

It walks the kitchen's training task types (the privileged expert with random actions mixed in,
and random walks), records each egocentric frame with what the simulator knows of it, trains the
conv stack on it (``agent.perception``: supervised on those labels, or self-supervised by
reconstruction), and writes the encoder file (its weights, digest and how they were made) and a
JSON beside it (``<out>.json``: the settings, held-out metrics per epoch, timings). The same
command gives the same file on the same machine and torch build (seeded; ``--threads`` fixed).
"""

from __future__ import annotations

import os

os.environ.setdefault("MUJOCO_GL", "egl")
os.environ.setdefault("LP_NUM_THREADS", "0")

import argparse  # noqa: E402
import dataclasses  # noqa: E402
import json  # noqa: E402
import sys  # noqa: E402
from pathlib import Path  # noqa: E402

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from agent import machine  # noqa: E402
from agent.checkpoint import CheckpointError, atomic_write, check_writable  # noqa: E402
from agent.config import DEFAULT_ENCODER_WEIGHTS, field_docs  # noqa: E402
from agent.interrupt import ctrl_c_interrupts  # noqa: E402
from agent.perception import PretrainConfig, check_config, pretrain, save_encoder  # noqa: E402


def parse_args(argv=None) -> tuple[PretrainConfig, Path]:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0], allow_abbrev=False)
    p.add_argument("--out", default=str(DEFAULT_ENCODER_WEIGHTS), help=f"the encoder file (default: {DEFAULT_ENCODER_WEIGHTS})")
    docs = field_docs(PretrainConfig)
    for f in dataclasses.fields(PretrainConfig):
        default = f.default
        p.add_argument("--" + f.name.replace("_", "-"), type=type(default), default=default,
                       help=f"{docs.get(f.name, '')} (default: {default})")
    opts = vars(p.parse_args(argv))
    out = Path(opts.pop("out"))
    cfg = PretrainConfig(**opts)
    try:
        check_config(cfg)
        check_writable(out)
    except (ValueError, CheckpointError) as e:
        p.error(str(e))
    return cfg, out


def main(argv=None) -> int:
    ctrl_c_interrupts()
    cfg, out = parse_args(argv)
    try:
        state, record = pretrain(cfg, progress=True)
    except KeyboardInterrupt:
        print(f"pretrain_encoder: interrupted; {out} is as it was", file=sys.stderr)
        return 130
    record["machine"] = machine.record()
    save_encoder(out, state, record)
    meta = out.with_name(out.name + ".json")
    text = json.dumps({k: v for k, v in record.items()}, indent=1).encode()
    atomic_write(meta, lambda f: f.write(text), keep_prev=False)
    m = record["metrics"]
    print(f"wrote {out} ({out.stat().st_size / 1e6:.1f} MB) and {meta}: {cfg.method}, {record['frames']} frames "
          f"({record['collect_s']:.0f} s to collect), {cfg.epochs} epochs ({record['train_s']:.0f} s); held out: "
          + " ".join(f"{k}={v:.3f}" for k, v in m.items() if k not in ("epoch", "train_loss")))
    print(f"  {machine.describe()}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
