"""Headless MP4 of episodes: the 84x84 egocentric view (upscaled) beside the larger video camera,
with the instruction, the subgoal count and each action (and whether it succeeded) on the frame.
A checkpoint's policy also shows its attention on every frame (``--attention on``, the default for
it): the instruction's words shaded by the subgoal attention that chose the action, and the object
the cross-modal attention weighs most (with its weight), outlined in the egocentric view.

    MUJOCO_GL=egl python scripts/export_video.py --task "slice bread with knife" --policy expert
    MUJOCO_GL=egl python scripts/export_video.py --task "pickup apple" --policy random --episodes 2
    MUJOCO_GL=egl python scripts/export_video.py --task "place knife in pot" --policy checkpoint \
        --checkpoint runs/<run>/checkpoint.pt

Works with MUJOCO_GL=egl or osmesa and no display.
"""

from __future__ import annotations

import argparse
import os
import sys
import textwrap
from pathlib import Path

os.environ.setdefault("MUJOCO_GL", "egl")

import cv2  # noqa: E402
import imageio.v2 as imageio  # noqa: E402
import numpy as np  # noqa: E402

from agent.files import temp_beside  # noqa: E402  (no torch)
from agent.interrupt import ctrl_c_interrupts  # noqa: E402  (no torch)
from kitchen_mj import tasks as tasks_mod  # noqa: E402
from kitchen_mj.core import KitchenCore  # noqa: E402
from kitchen_mj.expert import Expert  # noqa: E402
from kitchen_mj.video import VideoCamera  # noqa: E402

PANEL = 360  # px: height of both views
CAMERAS = ("over_shoulder", "overview", "egocentric")  # the cameras of the kitchen model (mjcf/)
POLICIES = ("expert", "random", "checkpoint")


def compose(ego: np.ndarray, video: np.ndarray, lines: list[tuple[str, tuple]],
            words: list[tuple[str, float]] | None = None, outline: np.ndarray | None = None) -> np.ndarray:
    """One video frame: egocentric view and video camera side by side, text underneath; ``words``
    (word, weight) are drawn on a row of their own, each on a box shaded by its weight, and
    ``outline`` (an 84x84 bool mask) is drawn around in the egocentric view."""
    left = cv2.resize(ego, (PANEL, PANEL), interpolation=cv2.INTER_NEAREST)
    if outline is not None and outline.any():
        mask = cv2.resize(outline.astype(np.uint8), (PANEL, PANEL), interpolation=cv2.INTER_NEAREST)
        contours, _ = cv2.findContours(mask, cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_SIMPLE)
        left = np.ascontiguousarray(left)
        cv2.drawContours(left, contours, -1, (255, 40, 200), 2)
    top = np.concatenate([left, video], axis=1)
    top = np.pad(top, ((0, 0), (0, -top.shape[1] % 16), (0, 0)), constant_values=245)  # whole macro blocks
    rows = len(lines) + (1 if words is not None else 0)
    h = 26 * rows + 12
    h += -(top.shape[0] + h) % 16  # codecs want sizes in whole macro blocks
    text = np.full((h, top.shape[1], 3), 245, np.uint8)
    for k, (line, color) in enumerate(lines):
        cv2.putText(text, line, (10, 26 * k + 26), cv2.FONT_HERSHEY_SIMPLEX, 0.55, color, 1, cv2.LINE_AA)
    if words:
        shade_words(text, words, 10, 26 * (len(lines)) + 26)
    return np.concatenate([top, text], axis=0)


def shade_words(img: np.ndarray, words: list[tuple[str, float]], x: int, y: int) -> None:
    """Words from (x, y) (baseline) rightwards, each on a box from white to orange by its weight
    (relative to the largest), wrapping nothing: what does not fit is cut."""
    top = max((w for _, w in words), default=0.0) or 1.0
    for word, w in words:
        (tw, th), base = cv2.getTextSize(word, cv2.FONT_HERSHEY_SIMPLEX, 0.5, 1)
        if x + tw + 4 > img.shape[1]:
            break
        a = float(w) / top
        color = tuple(int(255 - a * (255 - c)) for c in (255, 140, 0))  # white .. orange (RGB)
        cv2.rectangle(img, (x - 2, y - th - 4), (x + tw + 2, y + base), color, -1)
        cv2.putText(img, word, (x, y), cv2.FONT_HERSHEY_SIMPLEX, 0.5, (20, 20, 20), 1, cv2.LINE_AA)
        x += tw + 8


def make_policy(kind: str, core: KitchenCore, rng: np.random.Generator, checkpoint: str | None,
                weights: str = "auto"):
    """(reset, act, label, attention) of the policy that acts; the label names it in the summary
    line (a checkpoint's with the weights that act, which ``auto`` resolves); ``attention()`` is
    what the last action attended to (None for policies without attention)."""
    if kind == "expert":
        expert = Expert(core)
        return expert.reset, lambda obs, info: expert.act(), "expert", lambda: None
    if kind == "random":
        return ((lambda: None), lambda obs, info: int(rng.choice(np.flatnonzero(info["action_mask"]))), "random",
                lambda: None)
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
        return policy.reset, policy.act, f"checkpoint ({policy.meta['weights']} weights)", lambda: policy.last_attention
    raise SystemExit(f"unknown --policy {kind!r}; choose expert, random or checkpoint")


def at_least(low: int):
    """An argparse type: an integer >= ``low``."""
    def parse(text: str) -> int:
        try:
            value = int(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"expected an integer >= {low}; got {text!r}") from None
        if value < low:
            raise argparse.ArgumentTypeError(f"expected an integer >= {low}; got {value}")
        return value
    parse.__name__ = f"integer >= {low}"
    return parse


def prepare_out(out: Path) -> tuple[Path, list[Path]]:
    """Check that ``out`` can be written, before anything is simulated: make its folder (the
    folders made are returned, to be removed again if the run fails) and the temporary file the
    video is written to, in the same folder, renamed onto ``out`` only once complete."""
    made: list[Path] = []
    try:
        if out.is_dir():
            raise SystemExit(f"export_video.py: --out {out} is a folder; give the path of the .mp4 to write")
        if out.suffix.lower() != ".mp4":
            raise SystemExit(f"export_video.py: --out {str(out)!r} must be an .mp4 file "
                             "(the video is H.264 in MP4)")
        folder = out.parent
        while not folder.exists():
            made.append(folder)
            folder = folder.parent
        if not folder.is_dir():
            raise SystemExit(f"export_video.py: cannot make the folder for --out {out}: {folder} is not a folder")
        out.parent.mkdir(parents=True, exist_ok=True)
    except OSError as e:
        remove_folders(made)
        raise SystemExit(f"export_video.py: cannot make the folder {out.parent} for --out {out}: "
                         f"{e.strerror or e}") from None
    try:
        tmp = temp_beside(out, ".part.mp4")
    except OSError as e:
        remove_folders(made)
        raise SystemExit(f"export_video.py: cannot write into the folder {out.parent} for --out {out}: "
                         f"{e.strerror or e}") from None
    return tmp, made


def remove_folders(made: list[Path]) -> None:
    """Remove the folders prepare_out made (deepest first), where they are still empty."""
    for folder in made:
        try:
            folder.rmdir()
        except OSError:
            pass


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--task", default="slice bread with knife", help="a task type name")
    ap.add_argument("--policy", default="expert", choices=POLICIES, help="expert | random | checkpoint")
    ap.add_argument("--checkpoint", default=None, help="agent checkpoint for --policy checkpoint")
    ap.add_argument("--weights", default="auto", choices=("auto", "online", "averaged"),
                    help="the checkpoint's weights that act: online, averaged (train.py's --average-horizon), "
                         "or auto (averaged where the checkpoint has them, else online)")
    ap.add_argument("--episodes", type=at_least(1), default=1)
    ap.add_argument("--seed", type=at_least(0), default=0)
    ap.add_argument("--max-steps", type=at_least(1), default=100)
    ap.add_argument("--instruction", default=None, help="your own description of the task")
    ap.add_argument("--camera", default="over_shoulder", choices=CAMERAS, help=" | ".join(CAMERAS))
    ap.add_argument("--attention", default="on", choices=("on", "off"),
                    help="with --policy checkpoint, show its attention on every frame (words shaded by the subgoal "
                         "attention, the most attended object named and outlined)")
    ap.add_argument("--fps", type=at_least(1), default=4, help="frames per second (each action is one frame)")
    ap.add_argument("--out", default=None, help="MP4 path (default videos/<task>_<policy>.mp4)")
    args = ap.parse_args(argv)

    try:
        task = tasks_mod.get_task(args.task)
    except ValueError as e:
        raise SystemExit(f"export_video.py: --task: {e}") from None
    if args.policy == "checkpoint" and not args.checkpoint:
        raise SystemExit("export_video.py: --policy checkpoint needs --checkpoint PATH")
    out = Path(args.out or f"videos/{task.name.replace(' ', '_')}_{args.policy}.mp4")
    ctrl_c_interrupts()  # however it was started (a `&` job inherits SIGINT ignored)
    tmp, made = prepare_out(out)
    try:
        summary, label = record(args, task, tmp)
        os.replace(tmp, out)
    except BaseException as e:
        tmp.unlink(missing_ok=True)
        remove_folders(made)
        if isinstance(e, KeyboardInterrupt):
            print(f"export_video.py: interrupted; wrote nothing ({out} is as it was)", file=sys.stderr)
            raise SystemExit(130) from None
        raise
    wins = sum(s for s, _, _ in summary)
    print(f"wrote {out}: {args.episodes} episode(s) of {task.name!r} by {label}, "
          f"success {wins}/{args.episodes}, steps {[n for _, n, _ in summary]}")


def attention_overlay(core: KitchenCore, obs: dict, att: dict):
    """(words with their text attention, the outline of the most attended object in view, a line
    naming it) of a checkpoint policy's last action."""
    from kitchen_mj import OBJECTS, language

    words = None
    if att.get("text") is not None:
        tokens = language.words_read(core.instruction)
        words = list(zip(tokens, att["text"][: len(tokens)]))
    objects = att.get("objects")
    if objects is None:
        return words, None, "attention: text only (this model has no cross-modal attention)"
    visible = [int(o) for o in obs["objects"] if o]
    if not visible or objects[-1] >= max(objects[: len(visible)]):
        return words, None, f"attends to: no object ({objects[-1]:.2f})"
    k = int(np.argmax(objects[: len(visible)]))
    oid = visible[k]
    name = {o.id: o.name for o in OBJECTS}[oid]
    return words, core.sim.frame().ids == oid, f"attends to: {name} ({objects[k]:.2f}; no object {objects[-1]:.2f})"


def record(args, task, path: Path) -> tuple[list[tuple[bool, int, float]], str]:
    """Simulate the episodes and write their video to ``path``; (per episode (success, steps,
    return), the policy's label)."""
    split = task.home_split
    core = KitchenCore(split=split, task=task.name, max_steps=args.max_steps)
    rng = np.random.default_rng(args.seed)
    reset_policy, act, label, attention = make_policy(args.policy, core, rng, args.checkpoint, args.weights)
    show = args.attention == "on"
    camera = VideoCamera(core.sim, PANEL, 480)
    writer = imageio.get_writer(path, fps=args.fps, codec="libx264", quality=8, macro_block_size=16)
    summary = []
    try:
        for ep in range(args.episodes):
            obs = core.reset(rng, instruction=args.instruction)
            info = core.info()
            reset_policy()
            head = textwrap.wrap(f'"{core.instruction}"', 95)[:2]
            total, last = 0.0, ("start", (60, 60, 60))
            while True:
                a = None if core.done else act(obs, info)  # first, so the frame shows what chose it
                lines = [(h, (20, 20, 20)) for h in head]
                lines.append((f"episode {ep + 1}  step {core.steps}  subgoals {int(obs['subgoals_done'])}/"
                              f"{task.num_subgoals}  return {total:+.2f}", (60, 60, 60)))
                att = attention() if show and a is not None else None
                if att:
                    words, outline, focus = attention_overlay(core, obs, att)
                elif show and args.policy == "checkpoint":  # the last frame: no action, keep the layout
                    words, outline, focus = [], None, ""
                else:
                    words, outline, focus = None, None, None
                if focus is not None:
                    lines.append((focus, (150, 20, 130)))
                lines.append(last)
                writer.append_data(compose(obs["rgb"], camera.render(args.camera), lines, words, outline))
                if core.done:
                    break
                obs, reward, term, trunc, info = core.step(a)
                total += reward
                ok = "ok" if info["action_ok"] else f"failed: {info['reason']}"
                last = (f"{info['action']} -> {ok}" + ("   SUCCESS" if info["success"] else ""),
                        (0, 130, 0) if info["action_ok"] else (200, 0, 0))
            for _ in range(args.fps):  # hold the last frame for a second
                writer.append_data(compose(obs["rgb"], camera.render(args.camera), lines[:-1] + [last], words, outline))
            summary.append((info.get("success", False), core.steps, total))
    finally:
        writer.close()
        camera.close()
        core.close()
    return summary, label


if __name__ == "__main__":
    main()
