"""Benchmark one Double-DQN update in isolation (no envs): milliseconds per update of a batch
of 32 from a replay-sized pool of random frames, medians of repeated blocks, for the text
encoders, the instruction recurrence (nn.GRU, or agent.rnn with its compiled kernel or its torch
implementation), the bfloat16 CNN on and off, the loss as ``DoubleDQN.loss`` computes it
(shared passes) or written out pass by pass, train.py's default with its averaged weights, and
the default without the CNN's shortcuts: the first convolution folded along the width
(``ConvEncoder.fold``) and the no-grad passes' convolutions fused with their ReLU
(``ConvEncoder.fuse_relu``), one or both off.

    python scripts/bench_update.py                       # Nature CNN, 2 torch threads
    python scripts/bench_update.py --encoder small --threads 1
    python scripts/bench_update.py --profile 20          # where the end-to-end update spends its time
    python scripts/bench_update.py --rows frozen --threads 1 --batch-sizes 64,128,256,512   # the frozen mode's update
    python scripts/bench_update.py --rows frozen --profile 20 --batch-size 256
    python scripts/bench_update.py --rows frozen --threads 1 --batch-sizes 256 --grounding-loss 1   # with and without the term

``--rows frozen`` times the default training mode's update instead: a learner with a frozen
encoder (``DoubleDQN(encoder_state=...)``) on batches of stored float16 features, no CNN, at each
of ``--batch-sizes``, printing milliseconds per update and sampled transitions per second; the
batches' instructions are drawn from a pool of ``--instructions`` distinct ones (a replay holds a
few hundred: each training description, and the renamed pickup ones), as the replay gives them.
``--grounding-loss W`` adds, beside each batch size's row, the same update with train.py's
``--grounding-loss W`` (each pool instruction labelled with two random object ids), interleaved.

``--profile N`` runs N updates of train.py's default row (bigru, compiled recurrence, bf16 CNN
where the CPU has AMX, averaged weights) under ``torch.profiler`` instead, and prints the
operators by self time per update (grouped by input shapes), the number of operators per
update, and the share of the operators that take the projection's weight or its gradient (the
Linear from the last conv map to e_obs, most of the network's parameters).

Each configuration builds a fresh learner with the same seed; configurations are interleaved
over ``--rounds`` so that the machine's drift hits them alike. ``null_encoder`` rows replace
the CNN by a constant, which leaves the cost of everything else in the update (text,
attention, heads, loss, optimiser).
"""

from __future__ import annotations

import argparse
import itertools
import os
import statistics
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

import numpy as np
import torch
from torch import nn

from agent import machine
from agent.interrupt import ctrl_c_interrupts
from agent.dqn import DoubleDQN, make_adam
from agent.models import ModelConfig
from agent.trainer import subgoal_label_width
from kitchen_mj import language


class _NullEncoder(nn.Module):
    def __init__(self, features: int):
        super().__init__()
        self.bias = nn.Parameter(torch.zeros(features))

    def forward(self, rgb):
        return self.bias.expand(rgb.shape[0], -1) + 0.0


def make_batch(rng, frames, batch: int, tokens: int, vocab: int):
    n = len(frames)
    idx = rng.integers(0, n, batch)
    toks = np.zeros((batch, language.MAX_TOKENS), np.int64)
    lengths = rng.integers(max(1, tokens - 6), tokens + 1, batch)
    for i, length in enumerate(lengths):
        toks[i, :length] = rng.integers(2, vocab, length)

    def obs(rows):
        return {"rgb": torch.from_numpy(frames[rows]), "tokens": torch.from_numpy(toks.copy()),
                "objects": torch.from_numpy(rng.integers(0, 30, (batch, 12))),
                "subgoals_done": torch.from_numpy(rng.integers(0, 2, batch))}

    return {"obs": obs(idx), "next_obs": obs((idx + 1) % n), "action": torch.from_numpy(rng.integers(0, 8, batch)),
            "ret": torch.randn(batch), "discount": torch.full((batch,), 0.97)}


AVERAGE_HORIZON = 2000  # train.py's default --average-horizon
RECURRENCES = ("nn.GRU", "torch", "c")  # "torch" and "c": agent.rnn with KITCHEN_MJ_GRU=torch | c


def build(opts, text_encoder: str, recurrence: str, amp: bool, null: bool, by_passes: bool = False,
          average: bool = False, cnn: str = "fold+fuse") -> DoubleDQN:
    torch.manual_seed(0)
    cfg = ModelConfig(opts.model, num_objects=29, vocab_size=opts.vocab, encoder=opts.encoder, text_encoder=text_encoder)
    learner = DoubleDQN(cfg, lr=2.5e-4, amp_bf16=amp and not null, average_horizon=AVERAGE_HORIZON if average else 0)
    for net in (learner.online, learner.target):
        net.text.use_recurrence = recurrence != "nn.GRU"
        if not null:
            net.encoder.fold = net.encoder.fold if "fold" in cnn else 1
            net.encoder.fuse_relu = "fuse" in cnn
        if null:
            net.encoder = _NullEncoder(cfg.cnn_features)
    if null:
        learner.target.load_state_dict(learner.online.state_dict())
        learner.target.requires_grad_(False)
        learner.optimizer = make_adam(learner.online.parameters(), lr=2.5e-4)
    if by_passes:
        learner.loss = learner._loss_by_passes
    return learner


def main() -> None:
    ctrl_c_interrupts()  # also when started as a `&` job, which inherits SIGINT ignored
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--encoder", default="nature", help="nature | small")
    p.add_argument("--model", default="ours", help="Q-network name")
    p.add_argument("--threads", type=int, default=2, help="torch.set_num_threads")
    p.add_argument("--batch-size", type=int, default=32)
    p.add_argument("--tokens", type=int, default=18, help="longest instruction of a batch (rows: 6 fewer up to this)")
    p.add_argument("--vocab", type=int, default=145)
    p.add_argument("--rounds", type=int, default=3, help="interleaved rounds per configuration")
    p.add_argument("--updates", type=int, default=40, help="updates per timed block")
    p.add_argument("--rows", default="all", choices=("all", "cnn", "frozen"),
                   help="all rows, or only the end-to-end default's (bigru, compiled recurrence) with the CNN's shortcuts "
                        "on and off, or the frozen mode's update at each --batch-sizes")
    p.add_argument("--batch-sizes", default="64,128,256,512", help="with --rows frozen: comma-separated batch sizes")
    p.add_argument("--instructions", type=int, default=300, help="with --rows frozen: distinct instructions in the pool")
    p.add_argument("--grounding-loss", type=float, default=0.0,
                   help="with --rows frozen: also time each batch size with this grounding-loss weight (0: not)")
    p.add_argument("--profile", type=int, default=0, metavar="N",
                   help="profile N updates of train.py's default row by operator instead (0: time the rows)")
    p.add_argument("--top", type=int, default=25, help="operators listed by --profile")
    opts = p.parse_args()
    if opts.profile < 0 or opts.top < 1:
        p.error(f"--profile takes a number of updates >= 0 and --top one >= 1; got {opts.profile} and {opts.top}")
    for flag in ("threads", "rounds", "updates", "batch_size"):
        if getattr(opts, flag) < 1:
            p.error(f"--{flag.replace('_', '-')} takes a whole number >= 1; got {getattr(opts, flag)}")
    if not opts.grounding_loss >= 0:
        p.error(f"--grounding-loss takes a weight >= 0 (0: no rows with the term); got {opts.grounding_loss}")
    if not 1 <= opts.tokens <= language.MAX_TOKENS:
        p.error(f"--tokens takes a number of tokens from 1 to {language.MAX_TOKENS}; got {opts.tokens}")
    torch.set_num_threads(opts.threads)
    rng = np.random.default_rng(0)
    if opts.rows == "frozen":
        try:
            sizes = [int(x) for x in opts.batch_sizes.split(",") if x.strip()]
        except ValueError:
            sizes = []
        if not sizes or min(sizes) < 1 or opts.instructions < 1:
            p.error(f"--batch-sizes takes comma-separated whole numbers >= 1 and --instructions one >= 1; got "
                    f"{opts.batch_sizes!r} and {opts.instructions}")
        frozen_rows(opts, rng, sizes)
        return
    if opts.profile:
        profile(opts, rng)
        return
    frames = rng.integers(0, 256, (20_000, 84, 84, 3), dtype=np.uint8)

    configs = [(te, rec, amp, null, False, False, "fold+fuse") for null in (False, True) for te in ("gru", "bigru")
               for rec in RECURRENCES for amp in ((True, False) if not null else (False,))]
    configs += [("bigru", "c", False, null, True, False, "fold+fuse") for null in (False, True)]
    configs += [("bigru", "c", True, False, False, True, "fold+fuse")]  # train.py's defaults, with the averaged weights
    configs += [("bigru", "c", amp, False, False, False, cnn) for cnn in ("fold", "fuse", "plain")
                for amp in (True, False)]  # the CNN's shortcuts off
    if opts.rows == "cnn":
        configs = [c for c in configs if c[:2] == ("bigru", "c") and not any(c[3:6])]
    learners = {c: build(opts, *c) for c in configs}
    times: dict[tuple, list[float]] = {c: [] for c in configs}
    for c, learner in learners.items():  # warm-up
        os.environ["KITCHEN_MJ_GRU"] = "torch" if c[1] == "torch" else "c"
        for _ in range(5):
            learner.update(make_batch(rng, frames, opts.batch_size, opts.tokens, opts.vocab))
    for _, c in itertools.product(range(opts.rounds), configs):
        batches = [make_batch(rng, frames, opts.batch_size, opts.tokens, opts.vocab) for _ in range(opts.updates)]
        os.environ["KITCHEN_MJ_GRU"] = "torch" if c[1] == "torch" else "c"
        t0 = time.perf_counter()
        for b in batches:
            learners[c].update(b)
        times[c].append((time.perf_counter() - t0) / opts.updates * 1e3)

    print(f"bench_update: model={opts.model} encoder={opts.encoder} threads={opts.threads} batch={opts.batch_size} "
          f"tokens<={opts.tokens} rounds={opts.rounds}x{opts.updates} updates (ms per update, median of rounds)")
    print(f"  {machine.describe()}")
    print(f"  {'text':6s} {'recurrence':17s} {'amp_bf16':8s} {'encoder':12s} {'loss':8s} {'average':8s} "
          f"{'cnn':9s} {'ms':>6s}  rounds")
    for c in configs:
        te, rec, amp, null, by_passes, average, cnn = c
        label = rec if rec == "nn.GRU" else f"agent.rnn ({rec})"
        print(f"  {te:6s} {label:17s} {'on' if amp else 'off':8s} "
              f"{'null' if null else opts.encoder:12s} {'passes' if by_passes else 'shared':8s} "
              f"{'on' if average else 'off':8s} {'-' if null else cnn:9s} "
              f"{statistics.median(times[c]):6.1f}  "
              + " ".join(f"{t:.1f}" for t in times[c]))


def frozen_learner(opts, grounding: float = 0.0) -> DoubleDQN:
    """The default mode's learner: a frozen small encoder (random weights: the update never runs
    it), the bigru text encoder, the averaged weights (train.py's defaults)."""
    from agent.config import TrainConfig
    from agent.models import build_encoder

    torch.manual_seed(0)
    d = TrainConfig()
    cfg = ModelConfig(opts.model, num_objects=29, vocab_size=opts.vocab, encoder="small", text_encoder=d.text_encoder)
    return DoubleDQN(cfg, lr=d.learning_rate, target_update_period=d.target_update_period,
                     average_horizon=d.average_horizon, encoder_state=build_encoder("small", cfg.cnn_features).state_dict(),
                     grounding_weight=grounding)


def feature_batch(rng, learner: DoubleDQN, pool: np.ndarray, batch: int, labels: np.ndarray | None = None) -> dict:
    """A batch as the replay of features gives it: float16 features, instructions from ``pool``
    (s and s' share one), up to 5 distinct ids in view, n_sg 0..2; with ``labels`` (one row per pool
    instruction), each sample's subgoal labels as ``obs["subgoal_objects"]``."""
    shape = learner.online.feature_shape()
    idx = rng.integers(0, len(pool), batch)

    def obs():
        objects = np.zeros((batch, 29), np.int64)
        for b in range(batch):
            k = rng.integers(0, 6)
            objects[b, :k] = rng.choice(np.arange(1, 30), k, replace=False)
        return {"features": torch.from_numpy(rng.random((batch, *shape)).astype(np.float16)),
                "tokens": torch.from_numpy(pool[idx]), "objects": torch.from_numpy(objects),
                "subgoals_done": torch.from_numpy(rng.integers(0, 3, batch)),
                "action_mask": torch.from_numpy(rng.random((batch, 211)) < 0.2)}

    out = {"obs": obs(), "next_obs": obs(), "action": torch.from_numpy(rng.integers(0, 8, batch)),
           "ret": torch.randn(batch), "discount": torch.full((batch,), 0.97)}
    if labels is not None:
        out["obs"]["subgoal_objects"] = torch.from_numpy(labels[idx])
    return out


def instruction_pool(rng, opts) -> np.ndarray:
    pool = np.zeros((opts.instructions, language.MAX_TOKENS), np.int64)
    for row in pool:
        length = rng.integers(max(1, opts.tokens - 10), opts.tokens + 1)
        row[:length] = rng.integers(2, opts.vocab, length)
    return pool


def frozen_rows(opts, rng, sizes: list[int]) -> None:
    pool = instruction_pool(rng, opts)
    if opts.profile:
        learner = frozen_learner(opts)
        batches = [feature_batch(rng, learner, pool, opts.batch_size) for _ in range(10 + opts.profile)]
        for b in batches:
            b["next_obs"]["tokens"] = b["obs"]["tokens"]
        profile_updates(learner, batches, opts, f"frozen encoder (features), model={opts.model} batch={opts.batch_size}")
        return
    weights = [0.0] + ([opts.grounding_loss] if opts.grounding_loss > 0 else [])
    labels = rng.integers(1, 30, (len(pool), subgoal_label_width()))  # random object ids per pool instruction
    rows = [(b, w) for b in sizes for w in weights]
    learners = {r: frozen_learner(opts, r[1]) for r in rows}
    times: dict = {r: [] for r in rows}
    made = {}
    for r, learner in learners.items():
        made[r] = []
        for _ in range(5 + opts.updates):
            batch = feature_batch(rng, learner, pool, r[0], labels)
            batch["next_obs"]["tokens"] = batch["obs"]["tokens"]
            made[r].append(batch)
        for batch in made[r][:5]:  # warm-up
            learner.update(batch)
    for _, r in itertools.product(range(opts.rounds), rows):
        t0 = time.perf_counter()
        for batch in made[r][5:]:
            learners[r].update(batch)
        times[r].append((time.perf_counter() - t0) / opts.updates * 1e3)
    print(f"bench_update --rows frozen: model={opts.model} threads={opts.threads} instructions in the pool="
          f"{opts.instructions} tokens<={opts.tokens} rounds={opts.rounds}x{opts.updates} updates (median of rounds)")
    print(f"  {machine.describe()}")
    print(f"  {'batch':>6s} {'grounding':>9s} {'distinct instr.':>15s} {'ms/update':>10s} {'samples/s':>10s}  rounds (ms)")
    for r in rows:
        ms = statistics.median(times[r])
        distinct = statistics.mean(len(np.unique(x["obs"]["tokens"].numpy(), axis=0)) for x in made[r][5:])
        print(f"  {r[0]:6d} {r[1]:9g} {distinct:15.0f} {ms:10.1f} {r[0] / ms * 1e3:10.0f}  "
              + " ".join(f"{t:.1f}" for t in times[r]))


def profile_updates(learner: DoubleDQN, batches: list, opts, what: str) -> None:
    """Operators of ``learner``'s updates on ``batches`` (the first 10 warm up) by self time."""
    from torch.profiler import ProfilerActivity
    from torch.profiler import profile as torch_profile

    for b in batches[:10]:
        learner.update(b)
    with torch_profile(activities=[ProfilerActivity.CPU], record_shapes=True) as prof:
        t0 = time.perf_counter()
        for b in batches[10:]:
            learner.update(b)
        wall = (time.perf_counter() - t0) / opts.profile * 1e3
    n = opts.profile
    rows = list(prof.key_averages(group_by_input_shape=True))
    self_ms = sum(e.self_cpu_time_total for e in rows) / 1e3 / n
    calls = sum(e.count for e in rows if e.key.startswith("aten::")) / n
    print(f"bench_update --profile: {what}, threads={opts.threads}, {n} updates")
    print(f"  {machine.describe()}")
    print(f"  {wall:.1f} ms per update under the profiler (wall); operators' self time {self_ms:.1f} ms per "
          f"update; {calls:.0f} aten operator calls per update")
    print(f"  {'self ms/update':>14s} {'calls/update':>12s}  operator  [input shapes]")
    for e in sorted(rows, key=lambda e: -e.self_cpu_time_total)[:opts.top]:
        shapes = ", ".join(str(list(s)) for s in (e.input_shapes or []) if s)
        print(f"  {e.self_cpu_time_total / 1e3 / n:14.2f} {e.count / n:12.1f}  {e.key}  [{shapes[:90]}]")


def profile(opts, rng) -> None:
    """``--profile``: operators of train.py's default update by self CPU time (module docstring)."""
    from torch.profiler import ProfilerActivity
    from torch.profiler import profile as torch_profile

    from agent.dqn import resolve_amp_bf16

    amp = resolve_amp_bf16("auto")
    learner = build(opts, "bigru", "c", amp, False, average=True)
    frames = rng.integers(0, 256, (2_000, 84, 84, 3), dtype=np.uint8)
    batches = [make_batch(rng, frames, opts.batch_size, opts.tokens, opts.vocab) for _ in range(10 + opts.profile)]
    for b in batches[:10]:  # warm-up: kernels built, oneDNN primitives cached, optimiser state made
        learner.update(b)
    with torch_profile(activities=[ProfilerActivity.CPU], record_shapes=True) as prof:
        t0 = time.perf_counter()
        for b in batches[10:]:
            learner.update(b)
        wall = (time.perf_counter() - t0) / opts.profile * 1e3
    n = opts.profile
    rows = list(prof.key_averages(group_by_input_shape=True))
    # operators with children (aten::linear -> addmm, ...) would count their time twice in a sum of
    # totals; self times (the main thread's time in an operator outside its children, its OpenMP
    # threads' work included) add up
    self_ms = sum(e.self_cpu_time_total for e in rows) / 1e3 / n
    fc = tuple(learner.online.encoder.fc.weight.shape) if hasattr(learner.online.encoder, "fc") else None

    def on_projection(e) -> bool:  # an input of the weight's shape, or the product giving its gradient
        shapes = [tuple(s) for s in (e.input_shapes or [])]
        grad_product = e.key == "aten::mm" and len(shapes) == 2 and len(shapes[0]) == len(shapes[1]) == 2 and (
            shapes[0][0], shapes[1][1]) == fc and shapes[0][1] == shapes[1][0]
        return any(s in (fc, fc[::-1]) for s in shapes) or grad_product

    touches_fc = [e for e in rows if fc and on_projection(e)]
    fc_ms = sum(e.self_cpu_time_total for e in touches_fc) / 1e3 / n
    calls = sum(e.count for e in rows if e.key.startswith("aten::")) / n
    print(f"bench_update --profile: model={opts.model} encoder={opts.encoder} threads={opts.threads} "
          f"batch={opts.batch_size} tokens<={opts.tokens} amp_bf16={'on' if amp else 'off'} averaged weights on, "
          f"{n} updates")
    print(f"  {machine.describe()}")
    print(f"  {wall:.1f} ms per update under the profiler (wall); operators' self time {self_ms:.1f} ms per "
          f"update; {calls:.0f} aten operator calls per update")
    if fc:
        print(f"  operators on the projection's {fc[0]}x{fc[1]} weight or its gradient (casts, matmuls, "
              f"gradient norm): {fc_ms:.1f} ms per update ({fc_ms / self_ms:.0%} of the self time) in "
              f"{sum(e.count for e in touches_fc) / n:.0f} calls; fused Adam, over all "
              f"{sum(p.numel() for p in learner.online.parameters()) / 1e6:.2f} M parameters, is a row of its own")
    print(f"  {'self ms/update':>14s} {'calls/update':>12s}  operator  [input shapes]")
    for e in sorted(rows, key=lambda e: -e.self_cpu_time_total)[:opts.top]:
        shapes = ", ".join(str(list(s)) for s in (e.input_shapes or []) if s)
        print(f"  {e.self_cpu_time_total / 1e3 / n:14.2f} {e.count / n:12.1f}  {e.key}  [{shapes[:90]}]")


if __name__ == "__main__":
    main()
