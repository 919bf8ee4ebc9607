"""Benchmark the real training loop of scripts/train.py: env steps/s, gradient updates/s, and
where the learner's wall time goes (waiting for env steps, acting, updates, replay sampling,
replay writes), as medians over windows of env steps.

    MUJOCO_GL=egl python scripts/bench_train.py --steps 4000                  # paper's encoder
    MUJOCO_GL=egl python scripts/bench_train.py --steps 4000 --encoder small
    MUJOCO_GL=egl python scripts/bench_train.py --steps 4000 --text-encoder gru   # the paper's whole network

It runs train.py's main() (pickup stage, AsyncVectorEnv, 1 update of batch 32 per 4 env steps by
default) with evaluation off, in a throwaway runs folder; windows before the updates start are
left out of the medians.
"""

from __future__ import annotations

import os

os.environ.setdefault("MUJOCO_GL", "egl")
os.environ.setdefault("LP_NUM_THREADS", "0")

import argparse
import importlib.util
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from agent import machine
from agent.interrupt import ctrl_c_interrupts

HERE = Path(__file__).resolve().parent
_spec = importlib.util.spec_from_file_location("train", HERE / "train.py")
train = importlib.util.module_from_spec(_spec)
sys.modules["train"] = train  # AsyncVectorEnv workers unpickle train._env_thunk
_spec.loader.exec_module(train)

SECTIONS = ("env", "act", "update", "sample", "replay_add")


class WindowProfiler(train.Profiler):
    """Section times, env steps and updates per window of ``window`` env steps."""

    def __init__(self, window: int):
        super().__init__(enabled=True)
        self.window = window
        self.rows: list[dict] = []
        self._mark = None
        self.created = time.perf_counter()
        self.first_tick = None

    def tick(self, env_steps: int, updates: int) -> None:
        now = time.perf_counter()
        if self._mark is None:
            self.first_tick = now
            self._mark = (now, env_steps, updates, dict(self.totals))
            return
        t0, s0, u0, tot0 = self._mark
        if env_steps - s0 < self.window:
            return
        dt = now - t0
        row = {"dt": dt, "sps": (env_steps - s0) / dt, "ups": (updates - u0) / dt, "updates": updates - u0}
        for name in SECTIONS:
            row[name] = (self.totals.get(name, 0.0) - tot0.get(name, 0.0)) / dt
        row["other"] = 1.0 - sum(row[name] for name in SECTIONS)
        self.rows.append(row)
        self._mark = (now, env_steps, updates, dict(self.totals))


def main() -> None:
    ctrl_c_interrupts()  # also when started as a `&` job, which inherits SIGINT ignored
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--steps", type=int, default=4000, help="env steps to run (after learning starts)")
    p.add_argument("--encoder", default="nature", help="nature (the paper's) | small")
    p.add_argument("--model", default="ours", help="Q-network name")
    p.add_argument("--text-encoder", default=train.Args.text_encoder,
                   help="gru (the paper's) | bigru (train.py's default)")
    p.add_argument("--amp-bf16", default="auto", choices=("auto", "on", "off"),
                   help="the image encoders in bfloat16 inside updates (auto: on with AMX bf16)")
    p.add_argument("--stage", default="pickup", choices=("pickup", "place_slice"),
                   help="whose training tasks the envs run (place_slice: the seen place/slice tasks)")
    p.add_argument("--num-envs", type=int, default=train.Args.num_envs, help="parallel envs")
    p.add_argument("--vector", default="async", help="async | sync")
    p.add_argument("--overlap", default="on", choices=("on", "off"),
                   help="async envs step while the learner updates (train.py --overlap)")
    p.add_argument("--update-thread", default="off", choices=("on", "off"),
                   help="the updates run in a second thread of the learner (train.py --update-thread)")
    p.add_argument("--torch-threads", type=int, default=2, help="torch.set_num_threads of the learner")
    p.add_argument("--update-burst", type=int, default=train.Args.update_burst,
                   help="updates run back to back once due (train.py --update-burst)")
    p.add_argument("--replay-ratio", type=float, default=0.25, help="updates per env step")
    p.add_argument("--batch-size", type=int, default=32, help="batch size of an update")
    p.add_argument("--epsilon", type=float, default=0.1, help="fixed exploration rate (acting runs the net 1-eps of the time)")
    p.add_argument("--learning-starts", type=int, default=500, help="transitions before updates start")
    p.add_argument("--window", type=int, default=500, help="env steps per measurement window")
    p.add_argument("--verbose", action="store_true", help="print every window")
    opts = p.parse_args()

    with tempfile.TemporaryDirectory(prefix="bench_train_") as runs_dir:
        run(opts, runs_dir)


def run(opts, runs_dir: str) -> None:
    args = train.Args(
        run_name="bench", runs_dir=runs_dir, model=opts.model, encoder=opts.encoder, text_encoder=opts.text_encoder,
        amp_bf16=opts.amp_bf16, curriculum=opts.stage,
        pickup_steps=opts.steps + opts.learning_starts, place_slice_steps=opts.steps + opts.learning_starts, num_envs=opts.num_envs, vector=opts.vector, overlap=opts.overlap == "on", update_thread=opts.update_thread == "on",
        torch_threads=opts.torch_threads, replay_ratio=opts.replay_ratio, update_burst=opts.update_burst, batch_size=opts.batch_size,
        learning_starts=opts.learning_starts, buffer_size=max(20_000, 2 * opts.steps), start_e=opts.epsilon,
        end_e=opts.epsilon, eval_episodes=0, save_every=0, save_replay=False, log_every=10**9, progress=False,
    )
    prof = WindowProfiler(opts.window)
    summary = train.main(args, profiler=prof)
    if opts.verbose:
        for r in prof.rows:
            print("  window " + " ".join(f"{k}={v:.2f}" for k, v in r.items()))
    rows = [r for r in prof.rows if r["updates"] > 0]
    if not rows:
        raise SystemExit("no measurement window with updates: raise --steps")
    med = {k: float(np.median([r[k] for r in rows])) for k in rows[0]}
    print(f"bench_train: stage={opts.stage} model={opts.model} encoder={opts.encoder} text_encoder={opts.text_encoder} amp_bf16={opts.amp_bf16}->{train.resolve_amp_bf16(opts.amp_bf16)} num_envs={opts.num_envs} vector={opts.vector} overlap={opts.overlap} "
          f"update_thread={opts.update_thread} torch_threads={opts.torch_threads} replay_ratio={opts.replay_ratio} update_burst={opts.update_burst} "
          f"batch={opts.batch_size} "
          f"epsilon={opts.epsilon}")
    print(f"  {machine.describe()}")
    print(f"  windows={len(rows)} x {opts.window} env steps (median): env_steps/s={med['sps']:.1f} "
          f"updates/s={med['ups']:.2f}   (whole run incl. {prof.first_tick - prof.created:.0f} s start-up and "
          f"the pre-update warm-up: {summary['sps']:.1f} env steps/s)")
    print("  time fractions (median): " + " ".join(f"{k}={med[k]:.2f}" for k in (*SECTIONS, "other")))
    print("  env = waiting for the vector env's step (overlapped with the updates when async); with the "
          "update thread, update = waiting for it to finish")


if __name__ == "__main__":
    main()
