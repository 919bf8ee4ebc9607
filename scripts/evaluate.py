"""Viewer-free evaluation: the paper's Table 3 for our kitchen, on the dm_control-style suite.

    MUJOCO_GL=egl python scripts/evaluate.py --checkpoint runs/A/checkpoint.pt [--checkpoint runs/B/...]
    MUJOCO_GL=egl python scripts/evaluate.py --policy expert      # the ceiling
    MUJOCO_GL=egl python scripts/evaluate.py --policy random      # the floor
    MUJOCO_GL=egl python scripts/evaluate.py --checkpoint runs/A/checkpoint.pt --epsilon 0.05 --failures
    MUJOCO_GL=egl python scripts/evaluate.py --checkpoint runs/A/checkpoint.pt --weights averaged
    MUJOCO_GL=egl python scripts/evaluate.py --checkpoint weights/ours.pt --instructions mine.jsonl --json out.json

For each policy: greedy success rate on seen place/slice task types with their training
descriptions ("seen tasks, seen descriptions") and their held-out ones ("unseen descriptions"),
and on the unseen task types of the obj-obj and task-obj settings; plus the pickup types with
training and held-out descriptions. --episodes per task type and column, fixed seeds.

Each checkpoint gets a row for its online net and, where the run kept one (train.py's
--average-horizon, on by default), a row for the moving average of its weights; --weights online
or --weights averaged picks one.

--instructions FILE evaluates your own descriptions instead of Table 3: FILE has one JSON object
per line, ``{"task": "<task type>", "instruction": "<any text>"}`` (blank lines are skipped); each
line's task runs --episodes times described by that text, from the same fixed seeds for every line
(so two descriptions of one task meet the same start poses), and the success of each line, and its
mean per task type and per split of the task types (pickup, seen, obj_obj, task_obj), are printed
and written with --json. A file with a line that is not a JSON object, lacks a key, has another key,
names an unknown task or gives a non-string instruction is refused, every such line named by its
number, before anything runs.

--epsilon E evaluates a checkpoint's policy epsilon-greedily, as it acts in training (a random
action among those it considers, with probability E). --failures adds a table of how episodes
ended: success; "repeat", a failure in which the agent came back to a state it had been in (its
pose and the world): a greedy policy, which acts on what it sees alone, then goes round the same
loop until the time limit; a time-out without that; and anything else (a physics error); then how
far the failed episodes got (how many subgoals they had done), what went wrong in them
(``failure_kind``: nothing picked up, another object picked up first, or after the right pickup no
place or slice, the other of the two, or the right one on another object) and, per task type, which
interactions took effect in them (e.g. "pickup(butterknife) > slice(apple)"). The JSON output has
the outcome counts of every column ("outcomes") and each failed episode's trace ("failed": per
task type, [{"subgoals": n, "done": "pickup(knife) > [place(counter) > pickup(knife)] x9"}]).
"""

from __future__ import annotations

import argparse
import collections
import json
import os
import re
import sys
import time
from pathlib import Path

os.environ.setdefault("MUJOCO_GL", "egl")
sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import numpy as np  # noqa: E402

from kitchen_mj import NUM_NAV, suite, tasks as tasks_mod  # noqa: E402
from kitchen_mj.expert import Expert  # noqa: E402
from kitchen_mj.sim import KitchenSim  # noqa: E402

# (column, split of descriptions, task tag)
COLUMNS = (
    ("seen tasks / seen desc", "train", "seen"),
    ("seen tasks / unseen desc", "unseen_desc", "seen"),
    ("unseen tasks obj-obj", "obj_obj", "obj_obj"),
    ("unseen tasks task-obj", "task_obj", "task_obj"),
    ("pickup / seen desc", "train", "pickup"),
    ("pickup / unseen desc", "unseen_desc", "pickup"),
)


OUTCOMES = ("success", "repeat", "timeout", "other")


def run_episode(env, act, trace: dict | None = None) -> tuple[str, int]:
    """One episode; its outcome (one of OUTCOMES) and its length in steps. A state is the agent's
    pose and the world's changes since reset (what the sim's frame cache keys frames by), which
    fix everything a policy observes. A ``trace`` dict is filled with how far the episode got: the
    most subgoals it had done (``subgoals``) and the interactions that took effect, in order
    (``done``, e.g. ["pickup(knife)", "slice(apple)"])."""
    ts = env.reset()
    sim = env.core.sim
    seen = {(sim.pose, sim.history)}
    repeated, steps, done = False, 0, []
    while not ts.last():
        a = act(ts.observation, env.last_info)
        ts = env.step(a)
        steps += 1
        state = (sim.pose, sim.history)
        repeated = repeated or state in seen
        seen.add(state)
        if a >= NUM_NAV and env.last_info.get("action_ok"):
            done.append(env.last_info["action"])
    info = env.last_info
    if trace is not None:
        trace.update(subgoals=int(info["subgoals_best"]), done=done)
    if info["success"]:
        return "success", steps
    if repeated:
        return "repeat", steps
    return ("timeout" if steps >= env.core.max_steps else "other"), steps


def success_rate(make_act, split: str, tag: str, episodes: int, seed: int,
                 max_steps: int, sim=None) -> tuple[float, list, dict, dict]:
    """Mean success over the tag's task types (``episodes`` each), per-task success, the outcome
    counts of all its episodes, and per task type the traces of its failed episodes (``run_episode``'s
    ``trace``: how many subgoals were done, and which interactions took effect). ``sim``: one
    KitchenSim that every task type's env runs on (``suite.load``'s ``sim``; the same episodes as
    an env of its own each, without building a renderer per task type)."""
    per_task, outcomes, failed = [], dict.fromkeys(OUTCOMES, 0), {}
    for t in tasks_mod.TASKS:
        if t.tag != tag:
            continue
        env = suite.load(t.name, split=split, seed=seed, max_steps=max_steps, sim=sim)
        act, reset = make_act(env)
        wins = 0
        for _ in range(episodes):
            reset()
            trace = {}
            outcome, _ = run_episode(env, act, trace)
            outcomes[outcome] += 1
            wins += outcome == "success"
            if outcome != "success":  # kept folded: a loop of 90 interactions is one short line
                failed.setdefault(t.name, []).append({"subgoals": trace["subgoals"], "done": folded(trace["done"])})
        per_task.append((t.name, wins / episodes))
        env.close()
    return float(np.mean([s for _, s in per_task])), per_task, outcomes, failed


def folded(done: list[str]) -> str:
    """A trace's interactions as text, a repeated run folded: "pickup(knife) > place(counter)" and
    then "[pickup(knife) > place(counter)] x12" for the same pair done twelve times over."""
    out, i = [], 0
    while i < len(done):
        best = (1, 1)  # (period, repeats)
        for period in range(1, 5):
            unit, k = done[i:i + period], 1
            while len(unit) == period and done[i + k * period:i + (k + 1) * period] == unit:
                k += 1
            if k > 1 and k * period > best[0] * best[1]:
                best = (period, k)
        period, k = best
        unit = " > ".join(done[i:i + period])
        out.append(f"[{unit}] x{k}" if k > 1 else unit)
        i += period * k
    return " > ".join(out) or "nothing"


def unfolded(text: str) -> list[str]:
    """``folded``'s inverse: a trace's text back to its interactions, in order."""
    if text == "nothing":
        return []
    parts, depth, start = [], 0, 0
    for i, ch in enumerate(text):  # split at the " > " outside brackets
        depth += (ch == "[") - (ch == "]")
        if depth == 0 and text.startswith(" > ", i):
            parts.append(text[start:i])
            start = i + 3
    parts.append(text[start:])
    out = []
    for part in parts:
        m = re.fullmatch(r"\[(.+)\] x(\d+)", part)
        if m:
            out += unfolded(m[1]) * int(m[2])
        elif re.fullmatch(r"[a-z_]+\([a-z_]*\)", part):
            out.append(part)
        else:
            raise ValueError(f"not a trace of interactions: {text!r} (at {part!r})")
    return out


# what went wrong in a failed episode, from the interactions that took effect (``failure_kind``)
FAILURE_KINDS = ("no pickup", "another object", "no second step", "other verb", "another target", "other")


def failure_kind(task: str, done: list[str]) -> str:
    """Which of FAILURE_KINDS a failed episode of ``task`` was, from its interactions in order: it
    picked nothing up; its first pickup was of another object than the task's first subgoal wants
    (another thing to place, another cutter, another pickup); or, holding the right one, what its
    next place or slice was: none at all (only appliances switched, or nothing), the other verb
    (sliced where it was to place, put down where it was to slice), or the right verb on another
    object (placed elsewhere, sliced something else); "other" for the rest (e.g. both subgoals
    done, then one undone)."""
    subgoals = tasks_mod.get_task(task).subgoals
    acts = [tuple(d[:-1].split("(", 1)) for d in done]
    pickups = [k for k, (verb, _) in enumerate(acts) if verb == "pickup"]
    if not pickups:
        return "no pickup"
    if acts[pickups[0]][1] != subgoals[0][1]:
        return "another object"
    if len(subgoals) == 1:
        return "other"
    verb, target = subgoals[1]
    second = [(v, obj) for v, obj in acts[pickups[0] + 1:] if v in ("place", "slice")]
    if not second:
        return "no second step"
    if second[0][0] != verb:
        return "other verb"
    return "another target" if second[0][1] != target else "other"


def failure_kinds(failed: dict) -> dict:
    """How many of a column's failed episodes were of each of FAILURE_KINDS, from its traces
    (``{task: [{"done": folded text, ...}, ...]}``, as success_rate and the JSON keep them)."""
    counts = dict.fromkeys(FAILURE_KINDS, 0)
    for task, traces in failed.items():
        for trace in traces:
            counts[failure_kind(task, unfolded(trace["done"]))] += 1
    return counts


def print_table(title: str, results: dict, cols: list[str], cell) -> None:
    """A markdown table, a row per policy and a column per Table 3 column: ``cell(results[label][col])``."""
    if title:
        print(title)
    print("| model | " + " | ".join(cols) + " |")
    print("|---|" + "---|" * len(cols))
    for label, r in results.items():
        print(f"| {label} | " + " | ".join(cell(r[c]) for c in cols) + " |")


def print_failure_traces(results: dict, cols: list[str]) -> None:
    """--failures: how far the failed episodes got (subgoals done) per column, and per task type
    the commonest interaction sequences of its failed episodes."""
    def reached(r: dict) -> str:
        k = [tr["subgoals"] for trs in r["failed"].values() for tr in trs]
        if not k:
            return "no failures"
        return " / ".join(f"{f:.2f}" for f in (k.count(0) / len(k), k.count(1) / len(k), sum(x >= 2 for x in k) / len(k)))

    print_table("\nFailed episodes by subgoals done before the end (fractions of each column's failed episodes: "
                "none / one / two or more)\n", results, cols, reached)

    def kinds(r: dict) -> str:
        counts = failure_kinds(r["failed"])
        total = sum(counts.values())
        return " / ".join(f"{n / total:.2f}" for n in counts.values()) if total else "no failures"

    print_table("\nFailed episodes by what went wrong (fractions of each column's failed episodes: "
                + " / ".join(FAILURE_KINDS) + "; see failure_kind)\n", results, cols, kinds)
    for label, r in results.items():
        print(f"\n{label}: the failed episodes of each task type, by the interactions that took effect "
              "(commonest first; \"nothing\": only navigation or refused interactions)")
        for c in cols:
            for task, traces in r[c]["failed"].items():
                seqs = collections.Counter(tr["done"] for tr in traces)
                common = "; ".join(f"{n}x {seq}" for seq, n in seqs.most_common(3))
                more = f"; {len(seqs) - 3} other sequences" if len(seqs) > 3 else ""
                print(f"  {c}: {task}: {len(traces)} failed: {common}{more}")


INSTRUCTION_KEYS = ("task", "instruction")


def read_instructions(path: str) -> list[dict]:
    """The lines of an --instructions file as [{"line", "task", "instruction", "tag"}]; ValueError
    naming every bad line (its number and what is wrong) and what a line must be."""
    try:
        with open(path, encoding="utf-8") as f:
            text = f.read()
    except (OSError, UnicodeDecodeError) as e:
        raise ValueError(f"--instructions {path}: cannot be read ({getattr(e, 'strerror', None) or e})") from None
    lines, bad = [], []
    for n, raw in enumerate(text.splitlines(), start=1):
        if not raw.strip():
            continue
        try:
            item = json.loads(raw)
        except json.JSONDecodeError as e:
            bad.append(f"line {n}: not JSON ({e.msg})")
            continue
        if not isinstance(item, dict):
            bad.append(f"line {n}: a JSON {type(item).__name__}, not an object")
            continue
        missing = [k for k in INSTRUCTION_KEYS if k not in item]
        extra = sorted(set(item) - set(INSTRUCTION_KEYS))
        if missing or extra:
            bad.append(f"line {n}: " + "; ".join(([f"no {', '.join(repr(k) for k in missing)}"] if missing else [])
                                                  + ([f"unknown key(s) {', '.join(map(repr, extra))}"] if extra else [])))
            continue
        task, instruction = item["task"], item["instruction"]
        if not isinstance(instruction, str):
            bad.append(f"line {n}: the instruction must be a string, got {type(instruction).__name__}")
            continue
        try:
            t = tasks_mod.get_task(task) if isinstance(task, str) else None
        except (KeyError, ValueError):
            t = None
        if t is None:
            bad.append(f"line {n}: unknown task {task!r}")
            continue
        lines.append({"line": n, "task": t.name, "instruction": instruction, "tag": t.tag})
    if bad:
        raise ValueError(f"--instructions {path}: " + "; ".join(bad) + ". Each line must be "
                         '{"task": "<task type>", "instruction": "<any text>"}; task types: '
                         + ", ".join(t.name for t in tasks_mod.TASKS))
    if not lines:
        raise ValueError(f"--instructions {path}: no line to evaluate (one JSON object per line: "
                         '{"task": "<task type>", "instruction": "<any text>"})')
    return lines


def instruction_rates(make_act, lines: list[dict], episodes: int, seed: int, max_steps: int, sim=None) -> dict:
    """Success of each instruction line over ``episodes`` fixed-seed episodes (the same seed for
    every line), and the means per task type and per split (task tag); ``sim`` as in ``success_rate``."""
    out = []
    for item in lines:
        env = suite.load(item["task"], seed=seed, max_steps=max_steps, instruction=item["instruction"], sim=sim)
        act, reset = make_act(env)
        outcomes = dict.fromkeys(OUTCOMES, 0)
        for _ in range(episodes):
            reset()
            outcome, _ = run_episode(env, act)
            outcomes[outcome] += 1
        env.close()
        out.append({**item, "success": outcomes["success"] / episodes, "outcomes": outcomes})
        print(f"    line {item['line']}: {item['task']}: {out[-1]['success']:.2f}  {item['instruction'][:60]!r}",
              file=sys.stderr, flush=True)

    def means(key: str) -> dict:
        groups: dict[str, list[float]] = {}
        for r in out:
            groups.setdefault(r[key], []).append(r["success"])
        return {k: float(np.mean(v)) for k, v in groups.items()}

    return {"lines": out, "per_task": means("task"), "per_split": means("tag")}


def policy_factory(kind: str, checkpoint: str | None, seed: int, epsilon: float = 0.0, weights: str = "online"):
    if kind == "expert":
        def make(env):
            e = Expert(env.core)
            return (lambda obs, info: e.act()), e.reset
        return make, "expert (privileged)"
    if kind == "random":
        rng = np.random.default_rng(seed)

        def make(env):
            return (lambda obs, info: int(rng.choice(np.flatnonzero(info["action_mask"])))), (lambda: None)
        return make, "random (valid actions)"
    from agent.policy import GreedyPolicy

    policy = GreedyPolicy.from_checkpoint(checkpoint, epsilon=epsilon, seed=seed, weights=weights)
    cfg = policy.config
    steps = policy.meta["counters"].get("env_steps", "?")

    def make(env):
        return (lambda obs, info: policy.act({**obs, "instruction": str(obs["instruction"])}, info)), policy.reset
    how = (f", epsilon {epsilon:g}" if epsilon else "") + (f", {weights} weights" if weights != "online" else "")
    return make, f"{cfg.name} ({cfg.encoder} encoder, {steps} env steps{how})"


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--checkpoint", action="append", default=[], help="a training checkpoint (repeatable)")
    ap.add_argument("--policy", action="append", default=[], choices=["expert", "random"],
                    help="a reference policy (repeatable)")
    ap.add_argument("--episodes", type=int, default=10, help="episodes per task type and column")
    ap.add_argument("--seed", type=int, default=1234)
    ap.add_argument("--max-steps", type=int, default=100)
    ap.add_argument("--json", default=None, help="also write the results here")
    ap.add_argument("--tags", default="seen,obj_obj,task_obj,pickup",
                    help="task tags whose columns to evaluate (comma-separated; e.g. pickup)")
    ap.add_argument("--epsilon", type=float, default=0.0,
                    help="checkpoint policies act epsilon-greedily (0: greedy, the default)")
    ap.add_argument("--weights", default="auto",
                    help="which weights of each checkpoint act, comma-separated rows: online (the learner's "
                         "online net) | averaged (the moving average of its weights that train.py keeps, "
                         "--average-horizon) | auto (both where the checkpoint has an average, else online)")
    ap.add_argument("--instructions", default=None, metavar="FILE",
                    help='your own descriptions instead of Table 3: a .jsonl file of {"task": ..., "instruction": ...} '
                         "lines, each evaluated --episodes times (see the top of this file)")
    ap.add_argument("--failures", action="store_true",
                    help="also print how the episodes ended: success, failed after repeating a state, time-out, other")
    args = ap.parse_args(argv)
    if not 0.0 <= args.epsilon <= 1.0:
        ap.error(f"--epsilon must be in [0, 1]; got {args.epsilon}")
    for flag, value, least in (("--episodes", args.episodes, 1), ("--max-steps", args.max_steps, 1),
                               ("--seed", args.seed, 0)):
        if value < least:
            ap.error(f"{flag} must be an integer >= {least}; got {value}")
    tags = {t.strip() for t in args.tags.split(",") if t.strip()}
    known = {tag for _, _, tag in COLUMNS}
    if not tags or tags - known:
        ap.error(f"--tags takes tags from {', '.join(sorted(known))}; got {args.tags!r}")
    columns = [c for c in COLUMNS if c[2] in tags]
    lines = None
    if args.instructions is not None:
        try:
            lines = read_instructions(args.instructions)
        except ValueError as e:
            ap.error(str(e))
    from agent.checkpoint import CheckpointError, atomic_write, check_writable
    from agent.interrupt import ctrl_c_interrupts
    from agent.policy import checkpoint_weights, parse_weights

    if args.json:  # before the evaluation, not after it
        try:
            check_writable(args.json)
        except CheckpointError as e:
            ap.error(f"--json: {e}")

    try:
        weights = parse_weights(args.weights)
    except ValueError as e:
        ap.error(str(e))
    rows = []
    for c in args.checkpoint:
        try:
            rows += [("checkpoint", c, w) for w in (checkpoint_weights(c) if weights is None else weights)]
        except CheckpointError as e:  # a missing, corrupt or foreign file: the message names it
            ap.error(str(e))
    rows += [(p, None, "online") for p in args.policy]
    if not rows:
        ap.error("give at least one --checkpoint or --policy")
    ctrl_c_interrupts()
    results = {}
    t0 = time.time()
    sim = KitchenSim()  # one renderer for every row, column and task type (each reset restores the kitchen)
    try:
        for kind, ckpt, w in rows:
            try:
                make, label = policy_factory(kind, ckpt, args.seed, args.epsilon, w)
                if label in results:  # two checkpoints of one model at one step count
                    label += f" [{ckpt}]"
            except (ValueError, CheckpointError) as e:  # e.g. --weights averaged for a run that kept no average
                ap.error(str(e))
            if lines is not None:
                results[label] = instruction_rates(make, lines, args.episodes, args.seed, args.max_steps, sim)
                continue
            results[label] = {}
            for col, split, tag in columns:
                mean, per_task, outcomes, failed = success_rate(make, split, tag, args.episodes, args.seed,
                                                                args.max_steps, sim)
                results[label][col] = {"success": mean, "per_task": dict(per_task), "outcomes": outcomes,
                                       "failed": failed}
                print(f"  {label}: {col}: {mean:.2f}", file=sys.stderr, flush=True)
    except KeyboardInterrupt:
        kept = f" ({args.json} is as it was)" if args.json else ""
        print(f"evaluate.py: interrupted; wrote nothing{kept}", file=sys.stderr)
        raise SystemExit(130) from None
    finally:
        sim.close()
    if lines is not None:
        print_instruction_results(results, lines, args, time.time() - t0)
        if args.json:
            text = json.dumps(results, indent=1).encode()
            atomic_write(args.json, lambda f: f.write(text), keep_prev=False)
        return
    cols = [c for c, _, _ in columns]
    print(f"\nTable 3 for kitchen_mj: task success rates ({args.episodes} episodes per task type and "
          f"column, seed {args.seed}, {time.time() - t0:.0f} s)\n")
    print_table("", results, cols, lambda r: f"{r['success']:.2f}")
    if args.failures:
        def ended(r: dict) -> str:
            total = sum(r["outcomes"].values())
            return " / ".join(f"{r['outcomes'][o] / total:.2f}" for o in OUTCOMES)

        print_table("\nHow the episodes ended (fractions of each column's episodes: success / failed after coming "
                    "back to an earlier state / timed out otherwise / other)\n", results, cols, ended)
        print_failure_traces(results, cols)
    if args.json:
        text = json.dumps(results, indent=1).encode()
        atomic_write(args.json, lambda f: f.write(text), keep_prev=False)


def print_instruction_results(results: dict, lines: list[dict], args, seconds: float) -> None:
    labels = list(results)
    print(f"\nYour descriptions ({args.instructions}): greedy success, {args.episodes} episodes per line from the "
          f"same seeds (seed {args.seed}), {seconds:.0f} s\n")
    print("| line | task | instruction | " + " | ".join(labels) + " |")
    print("|---|---|---|" + "---|" * len(labels))
    for k, item in enumerate(lines):
        text = item["instruction"].replace("|", "\\|")
        print(f"| {item['line']} | {item['task']} | {text} | "
              + " | ".join(f"{results[lb]['lines'][k]['success']:.2f}" for lb in labels) + " |")
    for key, name in (("per_task", "task type"), ("per_split", "split")):
        groups = list(results[labels[0]][key])
        print(f"\n| {name} | " + " | ".join(labels) + " |")
        print("|---|" + "---|" * len(labels))
        for g in groups:
            print(f"| {g} | " + " | ".join(f"{results[lb][key][g]:.2f}" for lb in labels) + " |")


if __name__ == "__main__":
    main()
