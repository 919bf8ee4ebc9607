"""The README's pictures, from the real renderer: a high-resolution view of the kitchen and a strip
of the agent's 84x84 egocentric frames along an expert episode.

    MUJOCO_GL=egl python scripts/make_pictures.py   # writes docs/kitchen.png, docs/egocentric_strip.png
    MUJOCO_GL=egl python scripts/make_pictures.py --out-dir /tmp/pics   # the same pictures elsewhere
"""

from __future__ import annotations

import argparse
import os
from pathlib import Path

os.environ.setdefault("MUJOCO_GL", "egl")

import cv2  # noqa: E402
import numpy as np  # noqa: E402

from kitchen_mj.core import KitchenCore  # noqa: E402
from kitchen_mj.expert import Expert  # noqa: E402
from kitchen_mj.video import VideoCamera  # noqa: E402

DOCS = Path(__file__).resolve().parent.parent / "docs"


def write_png(path: Path, rgb: np.ndarray) -> None:
    """Writes an RGB image as PNG, or raises naming the file (cv2.imwrite only returns False)."""
    if not cv2.imwrite(str(path), np.ascontiguousarray(rgb[:, :, ::-1])):
        raise SystemExit(f"make_pictures: could not write {path} (does its folder exist and is it writable?)")


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--out-dir", type=Path, default=DOCS, help="folder of the two PNGs (default: docs/)")
    args = parser.parse_args(argv)
    out = args.out_dir
    if not out.is_dir():
        raise SystemExit(f"make_pictures: --out-dir {out} is not an existing folder")
    core = KitchenCore(split="train", task="slice bread with knife")
    rng = np.random.default_rng(3)
    core.reset(rng)
    cam = VideoCamera(core.sim, 480, 640)
    write_png(out / "kitchen.png", cam.render("overview"))
    expert = Expert(core)
    frames = [core.observation()["rgb"]]
    while not core.done:
        core.step(expert.act())
        frames.append(core.observation()["rgb"])
    pick = np.linspace(0, len(frames) - 1, 8).round().astype(int)
    strip = np.concatenate([np.pad(frames[k], ((2, 2), (2, 2), (0, 0)), constant_values=255) for k in pick], axis=1)
    strip = cv2.resize(strip, None, fx=2, fy=2, interpolation=cv2.INTER_NEAREST)
    write_png(out / "egocentric_strip.png", strip)
    print(f"wrote {out / 'kitchen.png'} and {out / 'egocentric_strip.png'} "
          f"({len(frames) - 1} expert steps of {core.task.name!r}: \"{core.instruction}\")")
    cam.close()
    core.close()


if __name__ == "__main__":
    main()
