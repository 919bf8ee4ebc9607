"""Headless MP4 of episodes: the 84x84 egocentric view (upscaled) beside the larger video camera,
with the instruction, the subgoal count and each action (and whether it succeeded) on the frame.

    MUJOCO_GL=egl python scripts/export_video.py --task "slice bread with knife" --policy expert
    MUJOCO_GL=egl python scripts/export_video.py --task "pickup apple" --policy random --episodes 2
    MUJOCO_GL=egl python scripts/export_video.py --task "place knife in pot" --policy checkpoint \
        --checkpoint runs/<run>/checkpoint.pt

Works with MUJOCO_GL=egl or osmesa and no display.
"""

from __future__ import annotations

import argparse
import os
import textwrap
from pathlib import Path

os.environ.setdefault("MUJOCO_GL", "egl")

import cv2  # noqa: E402
import imageio.v2 as imageio  # noqa: E402
import numpy as np  # noqa: E402

from kitchen_mj import tasks as tasks_mod  # noqa: E402
from kitchen_mj.core import KitchenCore  # noqa: E402
from kitchen_mj.expert import Expert  # noqa: E402
from kitchen_mj.video import VideoCamera  # noqa: E402

PANEL = 360  # px: height of both views


def compose(ego: np.ndarray, video: np.ndarray, lines: list[tuple[str, tuple]]) -> np.ndarray:
    """One video frame: egocentric view and video camera side by side, text underneath."""
    left = cv2.resize(ego, (PANEL, PANEL), interpolation=cv2.INTER_NEAREST)
    top = np.concatenate([left, video], axis=1)
    top = np.pad(top, ((0, 0), (0, -top.shape[1] % 16), (0, 0)), constant_values=245)  # whole macro blocks
    h = 26 * len(lines) + 12
    h += -(top.shape[0] + h) % 16  # codecs want sizes in whole macro blocks
    text = np.full((h, top.shape[1], 3), 245, np.uint8)
    for k, (line, color) in enumerate(lines):
        cv2.putText(text, line, (10, 26 * k + 26), cv2.FONT_HERSHEY_SIMPLEX, 0.55, color, 1, cv2.LINE_AA)
    return np.concatenate([top, text], axis=0)


def make_policy(kind: str, core: KitchenCore, rng: np.random.Generator, checkpoint: str | None,
                weights: str = "auto"):
    """(reset, act, label) of the policy that acts; the label names it in the summary line (a
    checkpoint's with the weights that act, which ``auto`` resolves)."""
    if kind == "expert":
        expert = Expert(core)
        return expert.reset, lambda obs, info: expert.act(), "expert"
    if kind == "random":
        return (lambda: None), lambda obs, info: int(rng.choice(np.flatnonzero(info["action_mask"]))), "random"
    if kind == "checkpoint":
        if not checkpoint:
            raise SystemExit("--policy checkpoint needs --checkpoint PATH")
        from agent.checkpoint import CheckpointError  # the agent package; imported only when asked for
        from agent.policy import GreedyPolicy, checkpoint_weights

        try:
            if weights == "auto":  # the averaged weights where the run kept them: they scored higher
                weights = checkpoint_weights(checkpoint)[-1]
            policy = GreedyPolicy.from_checkpoint(checkpoint, weights=weights)
        except (CheckpointError, ValueError) as e:
            raise SystemExit(f"export_video.py: {e}") from None
        return policy.reset, policy.act, f"checkpoint ({policy.meta['weights']} weights)"
    raise SystemExit(f"unknown --policy {kind!r}; choose expert, random or checkpoint")


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--task", default="slice bread with knife", help="a task type name")
    ap.add_argument("--policy", default="expert", help="expert | random | checkpoint")
    ap.add_argument("--checkpoint", default=None, help="agent checkpoint for --policy checkpoint")
    ap.add_argument("--weights", default="auto", choices=("auto", "online", "averaged"),
                    help="the checkpoint's weights that act: online, averaged (train.py's --average-horizon), "
                         "or auto (averaged where the checkpoint has them, else online)")
    ap.add_argument("--episodes", type=int, default=1)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--max-steps", type=int, default=100)
    ap.add_argument("--instruction", default=None, help="your own description of the task")
    ap.add_argument("--camera", default="over_shoulder", help="over_shoulder | overview")
    ap.add_argument("--fps", type=int, default=4)
    ap.add_argument("--out", default=None, help="MP4 path (default videos/<task>_<policy>.mp4)")
    args = ap.parse_args(argv)

    task = tasks_mod.get_task(args.task)
    split = task.home_split
    core = KitchenCore(split=split, task=task.name, max_steps=args.max_steps)
    rng = np.random.default_rng(args.seed)
    reset_policy, act, label = make_policy(args.policy, core, rng, args.checkpoint, args.weights)
    camera = VideoCamera(core.sim, PANEL, 480)
    out = Path(args.out or f"videos/{task.name.replace(' ', '_')}_{args.policy}.mp4")
    out.parent.mkdir(parents=True, exist_ok=True)
    writer = imageio.get_writer(out, fps=args.fps, codec="libx264", quality=8, macro_block_size=16)
    summary = []
    for ep in range(args.episodes):
        obs = core.reset(rng, instruction=args.instruction)
        info = core.info()
        reset_policy()
        head = textwrap.wrap(f'"{core.instruction}"', 95)[:2]
        total, last = 0.0, ("start", (60, 60, 60))
        while True:
            lines = [(h, (20, 20, 20)) for h in head]
            lines.append((f"episode {ep + 1}  step {core.steps}  subgoals {int(obs['subgoals_done'])}/"
                          f"{task.num_subgoals}  return {total:+.2f}", (60, 60, 60)))
            lines.append(last)
            writer.append_data(compose(obs["rgb"], camera.render(args.camera), lines))
            if core.done:
                break
            a = act(obs, info)
            obs, reward, term, trunc, info = core.step(a)
            total += reward
            ok = "ok" if info["action_ok"] else f"failed: {info['reason']}"
            last = (f"{info['action']} -> {ok}" + ("   SUCCESS" if info["success"] else ""),
                    (0, 130, 0) if info["action_ok"] else (200, 0, 0))
        for _ in range(args.fps):  # hold the last frame for a second
            writer.append_data(compose(obs["rgb"], camera.render(args.camera), lines[:-1] + [last]))
        summary.append((info.get("success", False), core.steps, total))
    writer.close()
    camera.close()
    core.close()
    wins = sum(s for s, _, _ in summary)
    print(f"wrote {out}: {args.episodes} episode(s) of {task.name!r} by {label}, "
          f"success {wins}/{args.episodes}, steps {[n for _, n, _ in summary]}")


if __name__ == "__main__":
    main()
