"""The paper's Fig. 3 and Fig. 5 for a trained agent: where its attention goes.

    MUJOCO_GL=egl python scripts/plot_attention.py --checkpoint weights/ours.pt
    MUJOCO_GL=egl python scripts/plot_attention.py --checkpoint runs/<run>/checkpoint.pt --weights online \
        --words-out docs/attention_words.png --episodes-out docs/attention_episodes.png --json docs/attention.json

Two pictures, from a checkpoint of a model with subgoal attention (ours, no_cross_modal, full):

* ``--words-out`` (Fig. 3): the text attention of the subgoal inference (Eq. 1-2, with no subgoal
  done yet) over the words of pickup descriptions, one training and the held-out description of
  each pickup task, each word shaded by its weight.
* ``--episodes-out`` (Fig. 5): one greedy episode of a place task and one of a slice task
  (``--tasks``), key frames of each (the agent's own 84x84 view) with the cross-modal object
  attention (Eq. 3-4) beneath them, and the instruction shaded by each subgoal's text attention.

``--json`` writes the weights drawn (each row of weights sums to 1 over its words, or over the
objects in view and "no object"). Episodes are greedy from ``--seed`` (the first start pose of
that seed).
"""

from __future__ import annotations

import os

os.environ.setdefault("MUJOCO_GL", "egl")

import argparse  # noqa: E402
import json  # noqa: E402
import sys  # noqa: E402
from pathlib import Path  # noqa: E402

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import matplotlib  # noqa: E402

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from agent.files import temp_beside  # noqa: E402  (no torch)
from agent.interrupt import ctrl_c_interrupts  # noqa: E402

DEFAULT_TASKS = "place apple in plate,slice bread with knife"
FRAMES = 6  # key frames drawn per episode


def words_of(text: str) -> list[str]:
    """The words the model reads, in order (``kitchen_mj.language.words_read``)."""
    from kitchen_mj import language

    return language.words_read(text)


def text_attention(policy, text: str) -> np.ndarray:
    """(S, W): the subgoal attention over the words of ``text`` for each subgoal count s."""
    import torch

    tokens = torch.as_tensor(policy.encoder.tokens(text))
    with torch.no_grad():
        tables = policy.model.instruction_tables(tokens)
    return tables["w_text"][0, :, : len(words_of(text))].numpy()


def pickup_rows(policy) -> list[dict]:
    """One training and the held-out description of each pickup task, with the text attention of
    its first subgoal."""
    from kitchen_mj import language, tasks as tasks_mod

    rows = []
    for t in tasks_mod.TASKS:
        if t.tag != "pickup":
            continue
        for split in ("train", "unseen_desc"):
            d = language.descriptions(split=split, task=t.name)[0]
            w = text_attention(policy, d.text)[0]
            rows.append({"task": t.name, "split": split, "instruction": d.text, "words": words_of(d.text),
                         "attention": [float(x) for x in w]})
    return rows


def run_episode(policy, task: str, seed: int, max_steps: int) -> dict:
    """A greedy episode of ``task`` (its first training description), with each step's frame,
    subgoal count, action and both attentions."""
    from kitchen_mj import OBJECTS, language, tasks as tasks_mod
    from kitchen_mj.core import KitchenCore
    from kitchen_mj.world import describe_action

    t = tasks_mod.get_task(task)
    text = (language.descriptions(split="train", task=t.name) or language.descriptions(split=t.home_split, task=t.name))[0].text
    core = KitchenCore(split=t.home_split, task=t.name, max_steps=max_steps)
    names = {o.id: o.name for o in OBJECTS}
    try:
        obs = core.reset(np.random.default_rng(seed), instruction=text)
        info = core.info()
        policy.reset()
        steps = []
        while not core.done:
            a = policy.act(obs, info)
            att = policy.last_attention
            visible = [int(o) for o in obs["objects"] if o]
            obj = att.get("objects")
            objects = {} if obj is None else {**{names[o]: float(obj[k]) for k, o in enumerate(visible)},
                                              "no object": float(obj[-1])}
            steps.append({"frame": obs["rgb"].copy(), "subgoals_done": int(obs["subgoals_done"]),
                          "action": describe_action(a), "objects": objects})
            obs, _, _, _, info = core.step(a)
        steps.append({"frame": obs["rgb"].copy(), "subgoals_done": int(obs["subgoals_done"]), "action": "",
                      "objects": {}})
        attention = text_attention(policy, text)
        return {"task": t.name, "instruction": text, "words": words_of(text), "success": bool(info["success"]),
                "subgoal_attention": [[float(x) for x in attention[s]] for s in range(t.num_subgoals)],
                "steps": steps}
    finally:
        core.close()


def shade(ax, words: list[str], weights, x: float, y: float, size: float = 9.0, cmap=None) -> None:
    """Words left to right from (x, y) in axes coordinates, each on a box shaded by its weight."""
    cmap = cmap or plt.get_cmap("Oranges")
    fig = ax.figure
    renderer = fig.canvas.get_renderer()
    top = max(max(weights), 1e-9)
    for word, w in zip(words, weights):
        t = ax.text(x, y, word, transform=ax.transAxes, fontsize=size, va="center", ha="left",
                    bbox=dict(boxstyle="square,pad=0.15", facecolor=cmap(0.85 * w / top), edgecolor="none"))
        box = t.get_window_extent(renderer=renderer).transformed(ax.transAxes.inverted())
        x = box.x1 + 0.006


def words_figure(rows: list[dict], path: Path) -> None:
    fig = plt.figure(figsize=(13, 0.36 * len(rows) + 0.8))
    ax = fig.add_axes([0, 0, 1, 1])
    ax.axis("off")
    ax.text(0.01, 1 - 0.25 / (0.36 * len(rows) + 0.8), "Text attention of the first subgoal over pickup descriptions "
            "(darker: more weight; [held out]: never trained on)", fontsize=10, transform=ax.transAxes, va="center")
    for k, r in enumerate(rows):
        y = 1 - (0.6 + 0.36 * k) / (0.36 * len(rows) + 0.8)
        tag = "[held out] " if r["split"] == "unseen_desc" else ""
        ax.text(0.01, y, f"{r['task']} {tag}", fontsize=8.5, transform=ax.transAxes, va="center", color="0.35")
        shade(ax, r["words"], r["attention"], 0.2, y)
    save(fig, path)


def episodes_figure(episodes: list[dict], path: Path) -> None:
    n = FRAMES
    fig = plt.figure(figsize=(2.1 * n, 4.3 * len(episodes)))
    for e, ep in enumerate(episodes):
        steps = ep["steps"]
        picks = key_frames(steps, n)
        top = 1 - e / len(episodes)
        h = 1 / len(episodes)
        for j, k in enumerate(picks):
            s = steps[k]
            ax = fig.add_axes([j / n + 0.01, top - 0.5 * h, 1 / n - 0.02, 0.38 * h])
            ax.imshow(s["frame"])
            ax.set_xticks([])
            ax.set_yticks([])
            ax.set_title(f"step {k}, {s['subgoals_done']} done\n{s['action']}", fontsize=7)
            bx = fig.add_axes([j / n + 0.04, top - 0.73 * h, 1 / n - 0.05, 0.18 * h])
            items = sorted(s["objects"].items(), key=lambda kv: -kv[1])[:4]
            bx.barh(range(len(items)), [v for _, v in items], color="tab:blue")
            bx.set_yticks(range(len(items)), [name for name, _ in items], fontsize=6)
            bx.invert_yaxis()
            bx.set_xlim(0, 1)
            bx.tick_params(axis="x", labelsize=6)
        fig.text(0.005, top - 0.53 * h, "cross-modal object attention (objects in view, and no object):", fontsize=7,
                 color="0.35")
        tx = fig.add_axes([0, top - h + 0.01 * h, 1, 0.2 * h])
        tx.axis("off")
        tx.text(0.01, 0.85, f"{ep['task']} ({'success' if ep['success'] else 'failure'})", fontsize=9,
                transform=tx.transAxes, va="center")
        for s, w in enumerate(ep["subgoal_attention"]):
            tx.text(0.01, 0.55 - 0.3 * s, f"subgoal {s + 1}", fontsize=8, transform=tx.transAxes, va="center",
                    color="0.35")
            shade(tx, ep["words"], w, 0.09, 0.55 - 0.3 * s, size=8)
    save(fig, path)


def key_frames(steps: list[dict], n: int) -> list[int]:
    """``n`` step indices: the first, the steps just before each subgoal is reached, the last, and
    evenly spaced ones between."""
    last = len(steps) - 1
    keep = {0, last} | {k for k in range(last) if steps[k + 1]["subgoals_done"] > steps[k]["subgoals_done"]}
    for k in np.linspace(0, last, n).round().astype(int):
        if len(keep) >= n:
            break
        keep.add(int(k))
    return sorted(keep)[:n] if len(keep) <= n else sorted(keep)[-n:]


def save(fig, path: Path) -> None:
    tmp = temp_beside(path, ".part.png")
    try:
        fig.savefig(tmp, dpi=110, format="png")
        os.replace(tmp, path)
    finally:
        plt.close(fig)
        tmp.unlink(missing_ok=True)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--checkpoint", required=True, help="a training checkpoint or shipped weights (weights/<model>.pt)")
    ap.add_argument("--weights", default="auto", help="online | averaged | auto (averaged where the file has them)")
    ap.add_argument("--words-out", default="docs/attention_words.png", help="Fig. 3: pickup descriptions' text attention")
    ap.add_argument("--episodes-out", default="docs/attention_episodes.png", help="Fig. 5: a place and a slice episode")
    ap.add_argument("--tasks", default=DEFAULT_TASKS, help="comma-separated task types of the episodes")
    ap.add_argument("--seed", type=int, default=0, help="seed of the episodes' start poses")
    ap.add_argument("--max-steps", type=int, default=60, help="step limit of an episode")
    ap.add_argument("--json", default="", help="also write the attention weights drawn here")
    args = ap.parse_args(argv)
    ctrl_c_interrupts()
    from agent.checkpoint import CheckpointError
    from agent.policy import GreedyPolicy, checkpoint_weights
    from kitchen_mj import tasks as tasks_mod

    tasks = [t.strip() for t in args.tasks.split(",") if t.strip()]
    for t in tasks:
        try:
            tasks_mod.get_task(t)
        except ValueError as e:
            ap.error(f"--tasks: {e}")
    for flag, out in (("--words-out", args.words_out), ("--episodes-out", args.episodes_out), ("--json", args.json)):
        if out and not Path(out).parent.is_dir():
            ap.error(f"{flag} {out}: the folder {Path(out).parent} does not exist")
    if args.max_steps < 1 or args.seed < 0:
        ap.error(f"--max-steps must be >= 1 and --seed >= 0; got {args.max_steps} and {args.seed}")
    try:
        weights = checkpoint_weights(args.checkpoint)[-1] if args.weights == "auto" else args.weights
        policy = GreedyPolicy.from_checkpoint(args.checkpoint, weights=weights)
    except (CheckpointError, ValueError) as e:
        ap.error(str(e))
    if not hasattr(policy.model, "subgoal_attention"):
        ap.error(f"{args.checkpoint} holds the {policy.config.name!r} model, which has no subgoal attention to draw "
                 "(ours, no_cross_modal and full have it)")
    rows = pickup_rows(policy)
    episodes = [run_episode(policy, t, args.seed, args.max_steps) for t in tasks]
    words_figure(rows, Path(args.words_out))
    episodes_figure(episodes, Path(args.episodes_out))
    if args.json:
        out = {"checkpoint": args.checkpoint, "weights": weights, "pickup": rows,
               "episodes": [{**{k: v for k, v in ep.items() if k != "steps"},
                             "steps": [{k: v for k, v in s.items() if k != "frame"} for s in ep["steps"]]}
                            for ep in episodes]}
        Path(args.json).write_text(json.dumps(out, indent=1) + "\n")
    print(f"wrote {args.words_out} ({len(rows)} descriptions) and {args.episodes_out} "
          + ", ".join(f"{ep['task']}: {'success' if ep['success'] else 'failure'} in {len(ep['steps']) - 1} steps"
                      for ep in episodes))
    return 0


if __name__ == "__main__":
    sys.exit(main())
