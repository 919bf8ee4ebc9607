"""Benchmark the real training loop (``agent.trainer``): env steps/s, gradient updates/s, sampled
transitions consumed by updates per second, and where the learner's wall time goes (waiting for
env steps, computing frozen features, acting, updates, replay sampling and writes), as medians
over windows of env steps.

    MUJOCO_GL=egl python scripts/bench_train.py --compare --json     # both modes in turn, one JSON object
    MUJOCO_GL=egl python scripts/bench_train.py --compare --stage place_slice   # the second stage's settings
    MUJOCO_GL=egl python scripts/bench_train.py --mode frozen --steps 8000
    MUJOCO_GL=egl python scripts/bench_train.py --mode end_to_end --encoder small --steps 4000

Each mode runs with its defaults (``agent.config``: the frozen mode's, or ``--mode end_to_end``'s
preset; ``--set NAME=VALUE`` overrides one, e.g. ``--set batch_size=512``), on one stage's
training envs with that stage's settings (``--stage``: pickup, the default, or place_slice, which
trains at its own replay ratio and without the pickup stage's grounding term), at a fixed epsilon, with evaluation and saving off, in a throwaway runs folder;
windows before the updates start are left out of the medians. ``--compare`` runs the frozen mode,
then end to end, in one process on the same machine, and prints
``{"end_to_end": {...}, "frozen": {...}, "ratio": {...}}`` with ``--json``.
"""

from __future__ import annotations

import os

os.environ.setdefault("MUJOCO_GL", "egl")
os.environ.setdefault("LP_NUM_THREADS", "0")

import argparse  # noqa: E402
import dataclasses  # noqa: E402
import json  # noqa: E402
import sys  # noqa: E402
import tempfile  # noqa: E402
import time  # noqa: E402
from pathlib import Path  # noqa: E402

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import numpy as np  # noqa: E402

from agent import machine  # noqa: E402
from agent.config import MODES, STAGES, TrainConfig, preset, stage_config  # noqa: E402
from agent.interrupt import ctrl_c_interrupts  # noqa: E402
from agent.logs import Profiler  # noqa: E402

SECTIONS = ("env", "features", "act", "update", "sample", "replay_add")


class WindowProfiler(Profiler):
    """Section times, env steps, updates and samples per window of ``window`` env steps."""

    def __init__(self, window: int):
        super().__init__(enabled=True)
        self.window = window
        self.rows: list[dict] = []
        self._mark = None
        self.created = time.perf_counter()
        self.first_tick = None

    def tick(self, env_steps: int, updates: int, samples: int) -> None:
        now = time.perf_counter()
        if self._mark is None:
            self.first_tick = now
            self._mark = (now, env_steps, updates, samples, dict(self.totals))
            return
        t0, s0, u0, n0, tot0 = self._mark
        if env_steps - s0 < self.window:
            return
        dt = now - t0
        row = {"dt": dt, "sps": (env_steps - s0) / dt, "ups": (updates - u0) / dt, "samples_ps": (samples - n0) / dt,
               "updates": updates - u0}
        for name in SECTIONS:
            row[name] = (self.totals.get(name, 0.0) - tot0.get(name, 0.0)) / dt
        row["other"] = 1.0 - sum(row[name] for name in SECTIONS)
        self.rows.append(row)
        self._mark = (now, env_steps, updates, samples, dict(self.totals))


def parse_set(items: list[str]) -> dict:
    fields = {f.name: f for f in dataclasses.fields(TrainConfig)}
    out = {}
    for item in items:
        name, eq, value = item.partition("=")
        name = name.strip().replace("-", "_")
        if not eq or name not in fields:
            raise SystemExit(f"bench_train: --set takes NAME=VALUE with NAME a TrainConfig field "
                             f"(python scripts/train.py --help); got {item!r}")
        kind = type(getattr(TrainConfig(), name))
        out[name] = value.lower() in ("1", "true", "on", "yes") if kind is bool else kind(value)
    return out


def run_mode(mode: str, opts, runs_dir: str, overrides: dict) -> dict:
    from agent.trainer import Trainer

    base = preset(mode, model=opts.model)
    settings = dict(
        run_name=f"bench_{mode}", runs_dir=runs_dir, model=opts.model, curriculum=opts.stage,
        **{f"{opts.stage}_steps": opts.steps + opts.learning_starts}, learning_starts=opts.learning_starts,
        buffer_size=max(20_000, 2 * (opts.steps + opts.learning_starts)), start_e=opts.epsilon, end_e=opts.epsilon,
        eval_episodes=0, save_every=0, save_replay=False, log_every=10**9, progress=False)
    if opts.encoder:
        settings["encoder"] = opts.encoder
    if mode == "frozen" and opts.encoder_weights:
        settings["encoder_weights"] = opts.encoder_weights
    cfg = dataclasses.replace(base, **{**settings, **overrides})
    prof = WindowProfiler(opts.window)
    trainer = Trainer(cfg, profiler=prof, log=lambda text: print(f"  [{mode}] {text}", file=sys.stderr))
    try:
        summary = trainer.train()
    finally:
        trainer.close()
    rows = [r for r in prof.rows if r["updates"] > 0]
    if not rows:
        raise SystemExit("bench_train: no measurement window with updates: raise --steps")
    med = {k: float(np.median([r[k] for r in rows])) for k in rows[0]}
    c = stage_config(trainer.cfg, opts.stage)  # the settings the stage trained with
    return {
        "env_steps_per_s": med["sps"], "updates_per_s": med["ups"], "samples_per_s": med["samples_ps"],
        "stage": opts.stage, "batch_size": c.batch_size, "replay_ratio": c.replay_ratio, "grounding_loss": c.grounding_loss,
        "samples_per_env_step": c.batch_size * c.replay_ratio, "num_envs": c.num_envs,
        "torch_threads": c.torch_threads, "encoder": c.encoder, "text_encoder": c.text_encoder, "model": c.model,
        "amp_bf16": trainer.learner.amp_bf16, "windows": len(rows), "window_env_steps": opts.window,
        "time_fractions": {k: med[k] for k in (*SECTIONS, "other")},
        "whole_run_env_steps_per_s": summary["sps"], "startup_s": prof.first_tick - prof.created,
    }


def report(mode: str, r: dict) -> str:
    fr = " ".join(f"{k}={v:.2f}" for k, v in r["time_fractions"].items())
    return (f"  {mode:10s} env_steps/s={r['env_steps_per_s']:.1f} updates/s={r['updates_per_s']:.2f} "
            f"samples/s={r['samples_per_s']:.0f} (batch {r['batch_size']} x {r['replay_ratio']:g} updates per env "
            f"step = {r['samples_per_env_step']:g} samples per env step, grounding term {r['grounding_loss']:g}; {r['num_envs']} envs, "
            f"{r['torch_threads']} torch threads, {r['encoder']} encoder)\n"
            f"  {'':10s} time fractions (median of {r['windows']} windows of {r['window_env_steps']} env steps): {fr}")


def main(argv=None) -> int:
    ctrl_c_interrupts()  # also when started as a `&` job, which inherits SIGINT ignored
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--mode", default="frozen", choices=MODES, help="which training mode to run (without --compare)")
    p.add_argument("--compare", action="store_true", help="run the frozen mode, then end to end, in this process")
    p.add_argument("--json", action="store_true", help="print one JSON object (the figures) instead of text")
    p.add_argument("--stage", default="pickup", choices=STAGES,
                   help="the stage whose training envs and settings (--pickup-settings, --place-slice-settings) run")
    p.add_argument("--steps", type=int, default=6000, help="env steps to run after learning starts, per mode")
    p.add_argument("--learning-starts", type=int, default=2000, help="transitions before updates start")
    p.add_argument("--window", type=int, default=1000, help="env steps per measurement window")
    p.add_argument("--epsilon", type=float, default=0.1, help="fixed exploration rate (acting runs the net 1-eps of the time)")
    p.add_argument("--model", default="ours", help="Q-network name")
    p.add_argument("--encoder", default="", help="end to end: nature | small (default: the mode's)")
    p.add_argument("--encoder-weights", default="", help="frozen: the encoder file (default: weights/encoder.pt)")
    p.add_argument("--set", action="append", default=[], metavar="NAME=VALUE",
                   help="override a training setting of every mode run (repeatable), e.g. --set batch_size=512")
    opts = p.parse_args(argv)
    if opts.steps < opts.window or opts.window < 1 or opts.learning_starts < 1:
        p.error(f"--steps ({opts.steps}) must be at least --window ({opts.window}) >= 1, and --learning-starts >= 1")
    if not 0.0 <= opts.epsilon <= 1.0:
        p.error(f"--epsilon must be in [0, 1]; got {opts.epsilon}")
    overrides = parse_set(opts.set)
    modes = ["frozen", "end_to_end"] if opts.compare else [opts.mode]
    out = {}
    with tempfile.TemporaryDirectory(prefix="bench_train_") as runs_dir:
        for mode in modes:
            out[mode] = run_mode(mode, opts, runs_dir, overrides)
    if opts.compare:
        f, e = out["frozen"], out["end_to_end"]
        out["ratio"] = {k: f[k] / e[k] for k in ("env_steps_per_s", "updates_per_s", "samples_per_s")}
    out["machine"] = machine.record()
    if opts.json:
        print(json.dumps(out, indent=1))
        return 0
    print(f"bench_train: the {opts.stage} stage, {opts.steps} env steps per mode after {opts.learning_starts} without updates, "
          f"epsilon {opts.epsilon}, model {opts.model}" + (f", --set {' '.join(opts.set)}" if opts.set else ""))
    print(f"  {machine.describe()}")
    for mode in modes:
        print(report(mode, out[mode]))
    if opts.compare:
        print("  frozen / end to end: " + " ".join(f"{k}={v:.1f}x" for k, v in out["ratio"].items()))
    return 0


if __name__ == "__main__":
    sys.exit(main())
