"""How well can the agent's text pathway tell, from an instruction alone, which object to pick up?

    python scripts/probe_language.py                                   # gru and bigru, word dropout 0 and 0.2
    python scripts/probe_language.py --text-encoder gru --word-dropout 0 --seeds 20 --per-description
    python scripts/probe_language.py --word-dropout 0 --name-swap 0,0.8   # with renamed descriptions
    python scripts/probe_language.py --text-encoder bigru --word-dropout 0 --name-swap 0.8 --landmark-swap 0,0.5,1
    python scripts/probe_language.py --checkpoint runs/A/checkpoint.pt   # a trained agent's reading
    python scripts/probe_language.py --checkpoint weights/ours.pt --tags seen,obj_obj,task_obj   # per subgoal
    python scripts/probe_language.py --stage place_slice --text-encoder bigru --name-swap 0.8 --task-swap 0,0.3,0.8

A seconds-to-minutes stand-in for a 60-minute RL run, for choosing the text encoder and word
dropout. It builds model "ours" (agent.models) and trains only the part of it that decides
*which* object a pickup instruction is about -- token embeddings, GRU, the N_sg = 0 subgoal
attention (Eq. 1-2) and the object term of the additive head, f_int^o(o | t_sg) (Eq. 7) -- by
cross-entropy on the target object of the 40 training descriptions of the 10 pickup tasks, then
reports accuracy on the 10 held-out (unseen_desc) descriptions. Supervised labels are a
stronger signal than reward, so this bounds, roughly, what the RL agent's pickup/unseen-desc
success can reach with that text pathway (the agent also has to find the object). With
``--seeds 20`` (other options as default), gru: 0.58 held-out, gru + word dropout 0.2: 0.63, bigru: 0.54,
bigru + 0.2: 0.67 (s.e. 0.03 each); the 60-minute RL runs of the README got 0.55 (gru) and 0.66
(bigru + 0.2).

``--name-swap P`` trains as train.py's ``--name-swap P`` describes the episodes: at each step each
description is, with probability P, renamed to a random pickup object
(``language.rename_pickup_object``) and labelled with that object. The README has the figures.

``--landmark-swap P`` adds train.py's ``--landmark-swap P``: a description (after any renaming) that
has a landmark ("the toaster") has it, with probability P at each step, replaced by another object's
name (``language.swap_landmarks``; eight draws per description, made once). docs/agent.md has the figures.

``--stage place_slice`` fits both subgoals' objects of the seen place and slice types' training
descriptions (with the pickups', as the curriculum has both) and scores each subgoal on every split,
among the objects of that subgoal's role; ``--task-swap P`` renames a description, with probability
P at each step, as train.py's ``--task-swap`` does (``language.renamed_task_descriptions``).

``--checkpoint`` trains nothing: for a trained agent (an attention model), it prints, for every
pickup description, the word with the most first-subgoal attention and the pickup-able object
f_int^o scores highest -- the agent's reading of the instruction, as in the paper's Figure 3.
``--tags seen,obj_obj,task_obj`` reads the place and slice descriptions too, each subgoal on its
own (the attention after 0 and after 1 subgoal done), its object scored among the objects that
subgoal has in the task types of its kind (``role_objects``: e.g. the pan, plate and pot for a
place's second subgoal). In an episode the env's action mask narrows that choice to what is in
reach, so a wrong reading here need not fail the task.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import numpy as np  # noqa: E402
import torch  # noqa: E402
from torch.nn import functional as F  # noqa: E402

from agent.interrupt import ctrl_c_interrupts  # noqa: E402
from agent.models import TEXT_ENCODERS, ModelConfig, build_model  # noqa: E402
from agent.obs import ObsEncoder, word_dropout  # noqa: E402
from kitchen_mj import language, tasks as tasks_mod, world  # noqa: E402


LANDMARK_VARIANTS = 8


def pickup_data(encoder: ObsEncoder):
    """(tokens, target ids, texts) of the pickup tasks' train and unseen_desc descriptions, and
    under "renamed" the tokens (numpy, (D, O, L)) of every training description renamed to each pickup
    object (``language.rename_pickup_object``; its own object: itself) with those objects' ids (O,);
    under "landmarks" ``LANDMARK_VARIANTS`` landmark swaps of each (``language.swap_landmarks``; (D, O, K, L),
    drawn once from seed 0), whether it has a landmark (D, O), and each description's own object's index (D,)."""
    out = {"train": ([], [], []), "unseen_desc": ([], [], [])}
    objs = sorted(language.PICKUP_OBJECT_NAMES)
    renamed, swapped, has, own = [], [], [], []
    rng = np.random.default_rng(0)
    for task, descs in language.load_instructions().items():
        if not task.startswith("pickup "):
            continue
        obj = task.split()[1]
        for d in descs:
            tok, ys, texts = out[d.split]
            tok.append(encoder.encode_text(d.text))
            ys.append(world.OBJECT_IDS[obj])
            texts.append(d.text)
            if d.split == "train":
                texts_o = [d.text if new == obj else language.rename_pickup_object(d.text, obj, new) for new in objs]
                renamed.append([encoder.encode_text(t) for t in texts_o])
                swapped.append([[encoder.encode_text(language.swap_landmarks(t, new, rng)) for _ in range(LANDMARK_VARIANTS)]
                                for t, new in zip(texts_o, objs)])
                has.append([language.has_landmark(t) for t in texts_o])
                own.append(objs.index(obj))
    data = {k: (torch.as_tensor(np.stack(t)), torch.as_tensor(y), x) for k, (t, y, x) in out.items()}
    data["renamed"] = (np.array(renamed), torch.as_tensor([world.OBJECT_IDS[o] for o in objs]))
    data["landmarks"] = (np.array(swapped), np.array(has), np.array(own))
    return data


def object_logits(model, tokens: torch.Tensor, with_attention: bool = False, subgoals_done: int = 0):
    """f_int^o(o | t_sg) for every object, with t_sg from the attention of the subgoal after
    ``subgoals_done`` done ones (0: the first; and that attention, with ``with_attention``)."""
    text = model.text(tokens)
    n_sg = torch.full((tokens.shape[0],), subgoals_done, dtype=torch.long)
    t_sg, w = model.subgoal_attention(model.subgoal_embedding(n_sg), text.states, text.valid)
    logits = model.f_int_o(t_sg) @ model.object_embedding.weight[1:].t()
    return (logits, w) if with_attention else logits


def text_pathway_model(text_encoder: str, seed: int, vocab_size: int, lr: float):
    """A seeded model "ours", an Adam over its text pathway alone (token embeddings, GRU, subgoal
    attention, f_int^o, object embeddings), and the numpy generator of that seed."""
    torch.manual_seed(seed)
    rng = np.random.default_rng(seed)
    cfg = ModelConfig("ours", num_objects=world.NUM_OBJECTS, vocab_size=vocab_size, encoder="small",
                      text_encoder=text_encoder)
    model = build_model(cfg)
    params = [p for m in (model.text, model.subgoal_embedding, model.subgoal_attention, model.f_int_o,
                          model.object_embedding) for p in m.parameters()]
    return model, cfg, torch.optim.Adam(params, lr=lr), rng


def pickup_batch(data, rng: np.random.Generator, name_swap: float, landmark_swap: float = 0.0):
    """The pickup training descriptions' tokens (numpy, a copy) and object ids, each renamed with
    probability ``name_swap`` to a random pickup object and labelled with it; then, with probability
    ``landmark_swap``, one with a landmark has it swapped (train.py's --landmark-swap)."""
    x, y, _ = data["train"]
    tok, target = x.numpy().copy(), y
    rows = np.arange(len(y))
    _, _, obj = data["landmarks"]
    if name_swap > 0:
        renamed, renamed_ids = data["renamed"]
        swap = rng.random(len(y)) < name_swap
        new = rng.integers(0, len(renamed_ids), len(y))
        tok = np.where(swap[:, None], renamed[rows, new], tok)
        target = torch.where(torch.as_tensor(swap), renamed_ids[torch.as_tensor(new)], y)
        obj = np.where(swap, new, obj)
    if landmark_swap > 0:
        variants, has, _ = data["landmarks"]
        swap = (rng.random(len(y)) < landmark_swap) & has[rows, obj]
        k = rng.integers(0, variants.shape[2], len(y))
        tok = np.where(swap[:, None], variants[rows, obj, k], tok)
    return tok, target


def fit_text_pathway(text_encoder: str, dropout: float, seed: int, data, vocab_size: int, steps: int, lr: float,
                     name_swap: float = 0.0, landmark_swap: float = 0.0):
    """Model "ours" whose text pathway was trained to name the training descriptions' objects.
    ``name_swap``: at each step, each description is, with this probability, renamed to a random
    pickup object and labelled with it (what train.py's --name-swap does to the episodes)."""
    model, cfg, opt, rng = text_pathway_model(text_encoder, seed, vocab_size, lr)
    for _ in range(steps):
        tok, target = pickup_batch(data, rng, name_swap, landmark_swap)
        word_dropout({"obs": {"tokens": tok}, "next_obs": {"tokens": tok.copy()}}, dropout, rng)
        loss = F.cross_entropy(object_logits(model, torch.as_tensor(tok)), target - 1)
        opt.zero_grad()
        loss.backward()
        opt.step()
    return model.eval(), cfg


def probe(text_encoder: str, dropout: float, seed: int, data, vocab_size: int, steps: int, lr: float,
          name_swap: float = 0.0, landmark_swap: float = 0.0):
    """Train one text pathway; returns (train accuracy, per-held-out-description hits)."""
    model, _ = fit_text_pathway(text_encoder, dropout, seed, data, vocab_size, steps, lr, name_swap, landmark_swap)
    with torch.no_grad():
        x, y, _ = data["train"]
        train_acc = float((object_logits(model, x).argmax(1) == y - 1).float().mean())
        xt, yt, _ = data["unseen_desc"]
        hits = (object_logits(model, xt).argmax(1) == yt - 1).numpy().astype(float)
    return train_acc, hits


def two_subgoal_data(encoder: ObsEncoder):
    """The place and slice descriptions as (tokens, subgoal-1 object ids, subgoal-2 object ids, texts, task
    names) per split (train and unseen_desc: the seen types'; obj_obj, task_obj: the unseen types'), and
    under "pool" each seen type's ``language.renamed_task_descriptions`` as tokens (task name -> (n, L))."""
    out = {s: ([], [], [], [], []) for s in language.SPLITS}
    pools = {}
    for task in (t for t in tasks_mod.TASKS if t.kind != "pickup"):
        for d in language.load_instructions()[task.name]:
            tok, y0, y1, texts, names = out[d.split]
            tok.append(encoder.encode_text(d.text))
            y0.append(world.OBJECT_IDS[task.subgoals[0][1]])
            y1.append(world.OBJECT_IDS[task.subgoals[1][1]])
            texts.append(d.text)
            names.append(task.name)
        if task.tag == "seen":
            pools[task.name] = np.stack([encoder.encode_text(t) for t in language.renamed_task_descriptions(task.name)])
    data = {k: (torch.as_tensor(np.stack(t)), torch.as_tensor(a), torch.as_tensor(b), x, n)
            for k, (t, a, b, x, n) in out.items()}
    data["pool"] = pools
    return data


def fit_two_subgoals(text_encoder: str, seed: int, pickups, data, vocab_size: int, steps: int, lr: float,
                     name_swap: float, task_swap: float):
    """Model "ours" whose text pathway was trained to name both subgoals' objects of the seen place/slice
    types' training descriptions (and the pickups' object, as the curriculum has both). ``task_swap``: each
    step, each place/slice description is, with this probability, replaced by a random one of its task's
    ``renamed_task_descriptions`` (what train.py's --task-swap does to the episodes); ``name_swap`` as
    for the pickups."""
    model, _, opt, rng = text_pathway_model(text_encoder, seed, vocab_size, lr)
    x, y0, y1, _, names = data["train"]
    for _ in range(steps):
        ptok, ptarget = pickup_batch(pickups, rng, name_swap)
        tok = x.numpy().copy()
        if task_swap > 0:
            for i in np.flatnonzero(rng.random(len(names)) < task_swap):
                pool = data["pool"][names[i]]
                tok[i] = pool[rng.integers(len(pool))]
        tok = torch.as_tensor(tok)
        loss = (F.cross_entropy(object_logits(model, torch.as_tensor(ptok)), ptarget - 1)
                + F.cross_entropy(object_logits(model, tok, subgoals_done=0), y0 - 1)
                + F.cross_entropy(object_logits(model, tok, subgoals_done=1), y1 - 1))
        opt.zero_grad()
        loss.backward()
        opt.step()
    return model.eval()


def score_two_subgoals(model, data) -> dict[str, np.ndarray]:
    """Per split, a (descriptions, 2) array: whether f_int^o ranks each subgoal's object first among
    ``role_objects`` of that subgoal in the task types of its kind (what the action mask narrows to)."""
    out = {}
    with torch.no_grad():
        for split in language.SPLITS:
            x, y0, y1, _, names = data[split]
            hits = np.zeros((len(names), 2))
            for k, y in enumerate((y0, y1)):
                logits = object_logits(model, x, subgoals_done=k)
                for i, name in enumerate(names):
                    choices = role_objects(tasks_mod.get_task(name).kind, k)
                    ids = [world.OBJECT_IDS[o] - 1 for o in choices]
                    hits[i, k] = ids[int(logits[i, ids].argmax())] == int(y[i]) - 1
            out[split] = hits
    return out


def probe_two_subgoals(a, encoders, swaps, task_swaps) -> int:
    enc = ObsEncoder()
    pickups, data = pickup_data(enc), two_subgoal_data(enc)
    print(f"{'text encoder':12s} {'name swap':>9s} {'task swap':>9s}  " + "  ".join(
          f"{s + ' 1st/2nd':>17s}" for s in language.SPLITS) + "  (± s.e. over "
          f"{a.seeds} seeds; each subgoal's object among its role's objects)")
    for e, sw, ts in ((e, sw, ts) for e in encoders for sw in swaps for ts in task_swaps):
        runs = [score_two_subgoals(fit_two_subgoals(e, s, pickups, data, len(enc.vocab), a.steps, a.lr, sw, ts), data)
                for s in range(a.seeds)]
        cells = []
        for split in language.SPLITS:
            m = np.array([r[split].mean(0) for r in runs])  # (seeds, 2)
            se = m.std(0, ddof=1) / np.sqrt(len(m)) if len(m) > 1 else np.full(2, np.nan)
            cells.append(f"{m[:, 0].mean():.2f}/{m[:, 1].mean():.2f} ±{max(se):.2f}")
        print(f"{e:12s} {sw:9.2f} {ts:9.2f}  " + "  ".join(f"{c:>17s}" for c in cells), flush=True)
        if a.per_description:
            for split in ("unseen_desc", "obj_obj", "task_obj"):
                per = np.mean([r[split] for r in runs], axis=0)
                for t, n, (h0, h1) in zip(data[split][3], data[split][4], per):
                    print(f"    {split:11s} {h0:4.2f} {h1:4.2f}  {n:30s} {t}")
    return 0


PICKUP_NAMES = {  # the words that name each pickup task's object in the descriptions
    "apple": {"apple"}, "bread": {"bread", "loaf"}, "butterknife": {"butter", "knife"}, "knife": {"knife"},
    "lettuce": {"lettuce"}, "plate": {"plate"}, "pot": {"pot"}, "potato": {"potato"}, "spoon": {"spoon"},
    "tomato": {"tomato"}}
NAMES = {**PICKUP_NAMES, "pan": {"pan"}}  # and the one object of a subgoal that no pickup task has
TAGS = ("pickup", "seen", "obj_obj", "task_obj")


def role_objects(kind: str, k: int) -> list[str]:
    """The objects that the task types of ``kind`` (pickup, place, slice) have at their subgoal ``k``
    (0: what is picked up; 1: the receptacle, or what is sliced): the choices a reading is scored among."""
    return sorted({t.subgoals[k][1] for t in tasks_mod.TASKS if t.kind == kind})


def read_checkpoint(path: str, tags: tuple[str, ...] = ("pickup",)) -> int:
    """Print a trained attention agent's reading of every description of the task types of ``tags``:
    per subgoal, the word its attention weights most and the object f_int^o ranks first among
    ``role_objects`` for that subgoal; then per tag, split and subgoal how often each was right."""
    from agent.checkpoint import CheckpointError
    from agent.policy import GreedyPolicy

    try:
        policy = GreedyPolicy.from_checkpoint(path)
    except (CheckpointError, ValueError) as e:
        raise SystemExit(f"probe_language.py: --checkpoint: {e}") from None
    model, cfg = policy.model, policy.config
    if cfg.name not in ("ours", "no_cross_modal"):
        raise SystemExit(f"--checkpoint: {path} holds model {cfg.name!r}; this needs an additive attention "
                         "model (ours or no_cross_modal), whose f_int^o scores objects from the text alone")
    enc = policy.encoder
    tally: dict[tuple, list[int]] = {}  # (tag, kind, split, subgoal): [descriptions, name attended, object right]
    print(f"{path}: model {cfg.name}, text encoder {cfg.text_encoder}, "
          f"{policy.meta['counters'].get('env_steps', '?')} env steps")
    instructions = language.load_instructions()
    for task in (t for t in tasks_mod.TASKS if t.tag in tags):
        for d in instructions[task.name]:
            tok = torch.as_tensor(enc.tokens(d.text))
            words = [w_ if enc.vocab.encode(w_, 1)[0] != language.UNK else f"{w_}(unk)"
                     for w_ in language.tokenize(d.text)][: tok.shape[1]]
            for k, (_, target) in enumerate(task.subgoals):
                choices = role_objects(task.kind, k)
                ids = torch.as_tensor([world.OBJECT_IDS[o] for o in choices])
                with torch.no_grad():
                    logits, w = object_logits(model, tok, with_attention=True, subgoals_done=k)
                top = int(w[0].argmax())
                chosen = choices[int(logits[0, ids - 1].argmax())]
                named, right = words[top].split("(")[0] in NAMES[target], chosen == target
                t = tally.setdefault((task.tag, task.kind, d.split, k), [0, 0, 0])
                t[0] += 1
                t[1] += named
                t[2] += right
                what = f"{task.obj:11s}" if task.kind == "pickup" else f"{task.name:30s} subgoal {k + 1}"
                print(f"  {d.split:11s} {what} attends {words[top]!r:14s} {float(w[0, top]):.2f}  "
                      f"picks {chosen:11s} {'ok ' if right else 'NO '} {d.text}")
    for (tag, kind, split, k), (n, named, right) in tally.items():
        if tag == "pickup":
            print(f"{split}: the object's name has the most attention in {named}/{n} descriptions; "
                  f"f_int^o ranks the target first among the pickup objects in {right}/{n}")
        else:
            print(f"{tag} {kind} {split} subgoal {k + 1}: its object's name has the most attention in {named}/{n} "
                  f"descriptions; f_int^o ranks its object first among the {len(role_objects(kind, k))} "
                  f"objects of that subgoal in {right}/{n}")
    return 0


def probabilities(p: argparse.ArgumentParser, flag: str, text: str) -> list[float]:
    """``text``, comma-separated probabilities, as floats; else ``p.error`` naming ``flag``."""
    try:
        values = [float(r) for r in text.split(",")]
    except ValueError:
        p.error(f"{flag}: expected comma-separated numbers in [0, 1], got {text!r}")
    if any(not 0.0 <= r <= 1.0 for r in values):
        p.error(f"{flag}: probabilities must be in [0, 1], got {text!r}")
    return values


def main(argv=None) -> int:
    ctrl_c_interrupts()  # also when started as a `&` job, which inherits SIGINT ignored
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0], formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--text-encoder", default=",".join(TEXT_ENCODERS),
                   help=f"comma-separated, of: {', '.join(TEXT_ENCODERS)}")
    p.add_argument("--word-dropout", default="0,0.2", help="comma-separated rates in [0, 1)")
    p.add_argument("--name-swap", default="0",
                   help="comma-separated probabilities in [0, 1] of renaming a description to another pickup "
                        "object at each step (train.py's --name-swap)")
    p.add_argument("--landmark-swap", default="0",
                   help="comma-separated probabilities in [0, 1] of swapping a description's landmarks for other "
                        "objects' names at each step (train.py's --landmark-swap)")
    p.add_argument("--stage", default="pickup", choices=("pickup", "place_slice"),
                   help="pickup: name the pickups' object; place_slice: name both subgoals' objects of the place and "
                        "slice descriptions (trained on the seen types' training descriptions and the pickups')")
    p.add_argument("--task-swap", default="0",
                   help="with --stage place_slice: comma-separated probabilities of describing a place/slice "
                        "description by another of its task's renamed ones (train.py's --task-swap)")
    p.add_argument("--seeds", type=int, default=10, help="runs per setting (seeds 0..n-1)")
    p.add_argument("--steps", type=int, default=600, help="full-batch Adam steps per run")
    p.add_argument("--lr", type=float, default=1e-3)
    p.add_argument("--per-description", action="store_true", help="also print each held-out description's accuracy")
    p.add_argument("--checkpoint", default=None, help="instead of training: a trained agent's reading of each description")
    p.add_argument("--tags", default="pickup",
                   help=f"with --checkpoint: the task tags whose descriptions to read, comma-separated, of {', '.join(TAGS)} "
                        "(each subgoal of the two-subgoal types read on its own)")
    a = p.parse_args(argv)
    tags = tuple(t.strip() for t in a.tags.split(",") if t.strip())
    if not tags or set(tags) - set(TAGS):
        p.error(f"--tags takes comma-separated task tags of {', '.join(TAGS)}; got {a.tags!r}")
    if a.checkpoint:
        torch.set_num_threads(1)
        return read_checkpoint(a.checkpoint, tags)
    encoders = [e.strip() for e in a.text_encoder.split(",") if e.strip()]
    bad = [e for e in encoders if e not in TEXT_ENCODERS]
    if bad or not encoders:
        p.error(f"--text-encoder: unknown {bad or a.text_encoder!r}; valid: {', '.join(TEXT_ENCODERS)}")
    try:
        rates = [float(r) for r in a.word_dropout.split(",")]
    except ValueError:
        p.error(f"--word-dropout: expected comma-separated numbers in [0, 1), got {a.word_dropout!r}")
    if any(not 0.0 <= r < 1.0 for r in rates):
        p.error(f"--word-dropout: rates must be in [0, 1), got {a.word_dropout!r}")
    swaps = probabilities(p, "--name-swap", a.name_swap)
    landmarks = probabilities(p, "--landmark-swap", a.landmark_swap)
    if a.seeds < 1 or a.steps < 1:
        p.error("--seeds and --steps must be >= 1")
    torch.set_num_threads(1)
    if a.stage == "place_slice":
        task_swaps = probabilities(p, "--task-swap", a.task_swap)
        return probe_two_subgoals(a, encoders, swaps, task_swaps)
    enc = ObsEncoder()
    data = pickup_data(enc)
    texts = data["unseen_desc"][2]
    print(f"{'text encoder':12s} {'dropout':>7s} {'swap':>5s} {'lmark':>5s} {'train':>6s} {'held-out':>9s} {'± s.e.':>7s}  "
          f"(n = {a.seeds} seeds, {len(data['train'][1])} train / {len(texts)} held-out descriptions)")
    for e, r, sw, lm in ((e, r, sw, lm) for e in encoders for r in rates for sw in swaps for lm in landmarks):
        runs = [probe(e, r, s, data, len(enc.vocab), a.steps, a.lr, sw, lm) for s in range(a.seeds)]
        train = np.mean([t for t, _ in runs])
        held = np.array([h.mean() for _, h in runs])
        se = held.std(ddof=1) / np.sqrt(len(held)) if len(held) > 1 else float("nan")
        print(f"{e:12s} {r:7.2f} {sw:5.2f} {lm:5.2f} {train:6.2f} {held.mean():9.2f} {se:7.2f}", flush=True)
        if a.per_description:
            per = np.mean([h for _, h in runs], axis=0)
            for t, v in zip(texts, per):
                print(f"    {v:4.2f}  {t}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
