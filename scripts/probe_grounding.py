"""Does a trained agent act on its instruction, and on the object it names? A probe of the Q-values.

    MUJOCO_GL=egl python scripts/probe_grounding.py --checkpoint weights/ours.pt [--checkpoint ...]
    MUJOCO_GL=egl python scripts/probe_grounding.py --checkpoint runs/A/checkpoint.pt --weights averaged --json out.json

The expert plays --episodes episodes of each task type of --tags (default: the 15 seen place/slice
task types, described by a training description); along them, every frame is shown to each
policy under its own instruction and under one training description of each of the other task
types of the set. Two figures per policy:

- **same action under another instruction**: the share of the other task types' instructions
  under which the greedy action (over the actions the policy considers) is the one it takes under
  the frame's own instruction, averaged over the frames; 1.0 means the instruction is ignored.
- **named object first**: on frames where the first subgoal is still to do and both its object (X
  of "place X in Y", the cutter of "slice X with Y") and at least one other object can be picked
  up, the share where the policy's Q-values rank picking up the named object above picking up any
  other one. ``frames`` says on how many frames this was measured.

This scores the Q-values, not episodes (``evaluate.py`` does that): it says whether a policy that
fails goes for the wrong object where the right one is in reach, or acts the same whatever it is
told.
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

from kitchen_mj import NUM_OBJECTS, tasks as tasks_mod  # noqa: E402
from kitchen_mj.world import action_index  # noqa: E402

TAGS = tasks_mod.TAGS


def task_set(tags: list[str]) -> list:
    """The task types of ``tags``, in the suite's order."""
    return [t for t in tasks_mod.TASKS if t.tag in tags]


def instructions_for(task_types: list) -> list[str]:
    """One training description of each task type (unseen task types: one of their own split's)."""
    from kitchen_mj import language

    return [language.descriptions(t.home_split, task=t.name)[0].text for t in task_types]


def expert_frames(task_types: list, episodes: int, seed: int, max_steps: int = 100) -> list[tuple[dict, np.ndarray, int]]:
    """(observation, the env's action mask, index of its task type) along the expert's episodes of
    each task type."""
    from kitchen_mj.core import KitchenCore
    from kitchen_mj.expert import Expert

    rng = np.random.default_rng(seed)
    frames = []
    cores: dict[str, KitchenCore] = {}
    try:
        for k, t in enumerate(task_types):
            core = cores.get(t.home_split)
            if core is None:
                core = cores[t.home_split] = KitchenCore(split=t.home_split, max_steps=max_steps)
            expert = Expert(core)
            for _ in range(episodes):
                obs = core.reset(rng, task=t.name)
                info = core.info()
                expert.reset()
                while True:
                    frames.append((obs, np.asarray(info["action_mask"], np.bool_), k))
                    obs, _, term, trunc, info = core.step(expert.act())
                    if term or trunc:
                        break
    finally:
        for core in cores.values():
            core.close()
    return frames


def first_object(task) -> str:
    """What the first subgoal picks up: X of a place or pickup task, the cutter of a slice task."""
    return task.subgoals[0][1]


def probe(policy, task_types: list, instructions: list[str], frames: list[tuple[dict, np.ndarray, int]]) -> dict:
    """The two figures of this script's docstring for one ``agent.policy.GreedyPolicy``."""
    pickups = np.array([action_index("pickup", o) for o in range(1, NUM_OBJECTS + 1)])
    same, named_first = [], []
    n = len(instructions)
    for obs, mask, k in frames:
        out, valid = policy.forward({"rgb": np.repeat(np.asarray(obs["rgb"])[None], n, axis=0),
                                     "objects": np.repeat(np.asarray(obs["objects"])[None], n, axis=0),
                                     "subgoals_done": np.full(n, int(obs["subgoals_done"])),
                                     "instruction": instructions}, np.repeat(mask[None], n, axis=0))
        q = out.q
        greedy = q.masked_fill(~valid, float("-inf")).argmax(1).numpy()
        if n > 1:
            same.append(float(np.mean(np.delete(greedy, k) == greedy[k])))
        if int(obs["subgoals_done"]) == 0:
            can = valid[k].numpy()[pickups]
            named = action_index("pickup", first_object(task_types[k])) - pickups[0]
            if can[named] and can.sum() >= 2:
                qp = q[k].numpy()[pickups].copy()
                qp[~can] = -np.inf
                named_first.append(int(np.argmax(qp)) == named)
    return {"same_action_under_another_instruction": float(np.mean(same)) if same else None,
            "named_object_first": float(np.mean(named_first)) if named_first else None,
            "named_object_frames": len(named_first), "frames": len(frames)}


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--checkpoint", action="append", default=[], required=True,
                    help="a training checkpoint or a shipped weights file (repeatable)")
    ap.add_argument("--weights", default="auto",
                    help="which weights of each checkpoint: online | averaged | auto (averaged where the "
                         "checkpoint has an average, else online)")
    ap.add_argument("--tags", default="seen", help=f"task tags whose task types to probe, comma-separated, from "
                                                   f"{', '.join(TAGS)} (default: seen)")
    ap.add_argument("--episodes", type=int, default=4, help="expert episodes per task type")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--json", default=None, help="also write the results here")
    args = ap.parse_args(argv)
    tags = [t.strip() for t in args.tags.split(",") if t.strip()]
    if not tags or set(tags) - set(TAGS):
        ap.error(f"--tags takes tags from {', '.join(TAGS)}; got {args.tags!r}")
    if args.episodes < 1:
        ap.error(f"--episodes must be an integer >= 1; got {args.episodes}")
    if args.weights not in ("online", "averaged", "auto"):
        ap.error(f"--weights must be online, averaged or auto; got {args.weights!r}")

    from agent.checkpoint import CheckpointError, atomic_write, check_writable
    from agent.policy import GreedyPolicy, checkpoint_weights

    if args.json:
        try:
            check_writable(args.json)
        except CheckpointError as e:
            ap.error(f"--json: {e}")
    policies = {}
    for c in args.checkpoint:
        try:
            kept = checkpoint_weights(c)
            w = ("averaged" if "averaged" in kept else "online") if args.weights == "auto" else args.weights
            policies[f"{c} ({w})"] = GreedyPolicy.from_checkpoint(c, weights=w)
        except (CheckpointError, ValueError) as e:
            ap.error(str(e))
    task_types = task_set(tags)
    instructions = instructions_for(task_types)
    frames = expert_frames(task_types, args.episodes, args.seed)
    results = {label: probe(p, task_types, instructions, frames) for label, p in policies.items()}
    print(f"Probe of {len(task_types)} task types ({', '.join(tags)}), {len(frames)} expert frames "
          f"({args.episodes} episodes each, seed {args.seed})\n")
    print("| policy | same action under another instruction | named object first | its frames |")
    print("|---|---|---|---|")

    def fmt(x):
        return "–" if x is None else f"{x:.2f}"

    for label, r in results.items():
        print(f"| {label} | {fmt(r['same_action_under_another_instruction'])} | {fmt(r['named_object_first'])} "
              f"| {r['named_object_frames']} |")
    if args.json:
        text = json.dumps(results, indent=1).encode()
        atomic_write(args.json, lambda f: f.write(text), keep_prev=False)


if __name__ == "__main__":
    main()
