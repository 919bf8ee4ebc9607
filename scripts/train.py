"""Train a kitchen_mj agent with Double DQN along the paper's curriculum (``agent.trainer``).

    MUJOCO_GL=egl python scripts/train.py                            # pickup, then place/slice (frozen encoder)
    MUJOCO_GL=egl python scripts/train.py --mode end_to_end          # the paper's setting: the CNN learns too
    MUJOCO_GL=egl python scripts/train.py --curriculum place_slice   # from scratch, for comparison
    MUJOCO_GL=egl python scripts/train.py --resume --run-name NAME   # continue runs/NAME

By default (``--mode frozen``) the image encoder is the pretrained, frozen one the repository
ships (``weights/encoder.pt``; pretrained first if it is missing): each frame's features are
computed once, the replay stores them, and updates never run the CNN. Perception pretrained on
simulator labels is not the paper's setting, whose CNN learns from the reward (``--mode
end_to_end``). Logs go to ``runs/<run_name>/`` (TensorBoard events and ``metrics.csv``),
checkpoints to ``runs/<run_name>/checkpoint.pt`` (+ ``replay.npz``). Ctrl-C saves and exits.
"""

from __future__ import annotations

import os

# Read by MuJoCo / Mesa when the GL library loads, so set before anything imports them; the
# AsyncVectorEnv workers inherit both. LP_NUM_THREADS=0 renders inline (faster at 84x84).
os.environ.setdefault("MUJOCO_GL", "egl")
os.environ.setdefault("LP_NUM_THREADS", "0")

import sys  # noqa: E402
from pathlib import Path  # noqa: E402

# Running the script by path puts scripts/ on sys.path, not the repository root.
sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from agent import machine  # noqa: E402
from agent.checkpoint import CheckpointError  # noqa: E402
from agent.config import parse_args  # noqa: E402


def main(argv=None) -> dict:
    cfg, given = parse_args(argv, description=__doc__.split("\n\n")[0])
    from agent.trainer import Trainer, summary_line

    trainer = Trainer(cfg, given)
    try:
        summary = trainer.train()
    finally:
        trainer.close()
    print(summary_line(summary))
    print(f"  {machine.describe()}")
    return summary


if __name__ == "__main__":
    try:
        result = main()
    except CheckpointError as err:
        raise SystemExit(f"error: {err}") from None
    sys.exit(130 if result["interrupted"] else 0)
