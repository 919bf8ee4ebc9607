"""Benchmark: env steps/s against the bare rgb + segmentation render rate of the same scene.

    MUJOCO_GL=egl python scripts/bench_env.py [--steps 3000] [--repeats 3]

Prints, from one run (medians over --repeats windows; this machine is shared and noisy):
  bare render   update_scene + rgb render + segmentation render of the egocentric camera at the
                poses a random walk visits, as is and with the sim's view-frustum culling;
  sim step      KitchenSim.step + frame + visible ids + action mask, random valid actions;
  env step      the gymnasium env's full step (task logic, reward, observation, info);
each with the frame cache off (every step renders) and on (the default; a frame is reused when
the agent's pose and the world's changes since reset repeat), and where the time goes.

    MUJOCO_GL=egl python scripts/bench_env.py --vector 1,2,4

instead times the vector envs that scripts/train.py collects with (random valid actions, frame
cache on): one env in-process (SyncVectorEnv), then AsyncVectorEnv with each given number of
spawned workers, in env steps/s summed over the workers.
"""

from __future__ import annotations

import argparse
import os
import time

os.environ.setdefault("MUJOCO_GL", "egl")

import numpy as np  # noqa: E402

import gymnasium as gym  # noqa: E402
import kitchen_mj  # noqa: E402
from kitchen_mj.sim import KitchenSim  # noqa: E402
from agent import machine  # noqa: E402
from agent.interrupt import ctrl_c_interrupts  # noqa: E402


def walk(sim: KitchenSim, rng, steps: int):
    """Random valid actions on a sim, resetting every 100 steps like an episode would."""
    for k in range(steps):
        if k % 100 == 0:
            sim.reset(rng)
        sim.step(int(rng.choice(np.flatnonzero(sim.action_mask()))))
        sim.frame()
        sim.visible_in_reach()


def bench_bare(steps: int, seed: int, cull: bool = False) -> float:
    sim = KitchenSim(frame_cache=0)
    rng = np.random.default_rng(seed)
    poses = []
    sim.reset(rng)
    for k in range(steps):  # record the poses of a random walk, then render only
        if k % 100 == 0:
            sim.reset(rng)
        sim.step(int(rng.integers(8)))
        poses.append(sim.pose)
    r = sim._renderer
    t = time.perf_counter()
    for p in poses:
        sim._set_pose(p)
        hidden = sim._cull() if cull else ()
        r.update_scene(sim.data, camera=sim.cam_id)
        sim.model.geom_group[hidden] = 2
        r.render()
        r.enable_segmentation_rendering()
        r.render()
        r.disable_segmentation_rendering()
    dt = time.perf_counter() - t
    sim.close()
    return steps / dt


def bench_sim(steps: int, seed: int, cache: int) -> tuple[float, dict]:
    sim = KitchenSim(frame_cache=cache)
    rng = np.random.default_rng(seed)
    spent = {"render": 0.0, "settle": 0.0}
    render, settle = sim._render, sim._settle

    def timed(fn, key):
        def inner(*a):
            t = time.perf_counter()
            out = fn(*a)
            spent[key] += time.perf_counter() - t
            return out
        return inner

    sim._render, sim._settle = timed(render, "render"), timed(settle, "settle")
    t = time.perf_counter()
    walk(sim, rng, steps)
    dt = time.perf_counter() - t
    sim.close()
    return steps / dt, {k: v / dt for k, v in spent.items()}


def bench_env(steps: int, seed: int, cache: int) -> float:
    env = gym.make(kitchen_mj.ENV_ID, frame_cache=cache)
    rng = np.random.default_rng(seed)
    obs, info = env.reset(seed=seed)
    t = time.perf_counter()
    for _ in range(steps):
        obs, r, term, trunc, info = env.step(int(rng.choice(np.flatnonzero(info["action_mask"]))))
        if term or trunc:
            obs, info = env.reset()
    dt = time.perf_counter() - t
    env.close()
    return steps / dt


def bench_vector(steps: int, seed: int, num_envs: int, vector: str) -> float:
    from agent.collect import make_envs
    from agent.config import TrainConfig

    envs = make_envs(TrainConfig(num_envs=num_envs, vector=vector), "pickup")
    rng = np.random.default_rng(seed)
    _, info = envs.reset(seed=seed)

    def actions(info):
        return np.array([rng.choice(np.flatnonzero(m)) for m in info["action_mask"]])

    for _ in range(20):
        _, _, _, _, info = envs.step(actions(info))
    n = max(1, steps // num_envs)
    t = time.perf_counter()
    for _ in range(n):
        _, _, _, _, info = envs.step(actions(info))
    dt = time.perf_counter() - t
    envs.close()
    return n * num_envs / dt


def worker_counts(text: str) -> list[int] | None:
    """``--vector``'s comma-separated worker counts (each >= 1), or None when it is not that."""
    try:
        counts = [int(c) for c in text.split(",")]
    except ValueError:
        return None
    return counts if all(c >= 1 for c in counts) else None


def main_vector(args) -> None:
    counts = worker_counts(args.vector)
    configs = [(1, "sync")] + [(c, "async") for c in counts]
    rows = {c: [] for c in configs}
    for k in range(args.repeats):
        for num_envs, vector in configs:
            rows[(num_envs, vector)].append(bench_vector(args.steps, args.seed + k, num_envs, vector))
    print(f"GL backend: {os.environ.get('MUJOCO_GL')}, LP_NUM_THREADS={os.environ.get('LP_NUM_THREADS')}, "
          f"{args.repeats} windows of {args.steps} env steps (medians)")
    print(machine.describe())
    base = float(np.median(rows[(1, "sync")]))
    for (num_envs, vector), v in rows.items():
        med = float(np.median(v))
        print(f"{vector:5s} vector env, {num_envs} env(s): {med:6.0f} env steps/s   ratio to one in-process env {med / base:.2f}")


def main(argv=None):
    ctrl_c_interrupts()  # also when started as a `&` job, which inherits SIGINT ignored
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--steps", type=int, default=5000, help="steps per window")
    ap.add_argument("--repeats", type=int, default=3, help="windows; medians are printed")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--vector", default="", help="comma-separated worker counts: time train.py's vector envs instead")
    args = ap.parse_args(argv)
    if args.steps < 1 or args.repeats < 1:
        ap.error(f"--steps and --repeats take whole numbers >= 1; got {args.steps} and {args.repeats}")
    if args.vector and worker_counts(args.vector) is None:
        ap.error(f"--vector takes comma-separated numbers of workers, each >= 1 (e.g. 1,2,4); got {args.vector!r}")
    if args.vector:
        return main_vector(args)
    rows: dict[str, list] = {k: [] for k in ("bare", "culled", "sim0", "sim", "env0", "env")}
    shares = []
    for k in range(args.repeats):
        s = args.seed + k
        rows["bare"].append(bench_bare(args.steps, s))
        rows["culled"].append(bench_bare(args.steps, s, cull=True))
        sps, spent = bench_sim(args.steps, s, 0)
        rows["sim0"].append(sps)
        shares.append(spent)
        rows["sim"].append(bench_sim(args.steps, s, 4096)[0])
        rows["env0"].append(bench_env(args.steps, s, 0))
        rows["env"].append(bench_env(args.steps, s, 4096))
    med = {k: float(np.median(v)) for k, v in rows.items()}
    print(f"GL backend: {os.environ.get('MUJOCO_GL')}, LP_NUM_THREADS={os.environ.get('LP_NUM_THREADS')}, "
          f"{args.repeats} windows of {args.steps} steps (medians)")
    print(machine.describe())
    print(f"bare rgb+segmentation render : {med['bare']:8.0f} frames/s")
    print(f"  the same, view-culled (the sim's render path): {med['culled']:.0f} frames/s")
    print(f"sim step, frame cache off    : {med['sim0']:8.0f} steps/s   ratio to bare {med['sim0'] / med['bare']:.2f}, to culled {med['sim0'] / med['culled']:.2f}")
    print(f"sim step, frame cache on     : {med['sim']:8.0f} steps/s   ratio to bare {med['sim'] / med['bare']:.2f}, to culled {med['sim'] / med['culled']:.2f}")
    print(f"env step, frame cache off    : {med['env0']:8.0f} steps/s   ratio to bare {med['env0'] / med['bare']:.2f}, to culled {med['env0'] / med['culled']:.2f}")
    print(f"env step, frame cache on     : {med['env']:8.0f} steps/s   ratio to bare {med['env'] / med['bare']:.2f}, to culled {med['env'] / med['culled']:.2f}")
    r = float(np.median([s["render"] for s in shares]))
    p = float(np.median([s["settle"] for s in shares]))
    print(f"where a sim step's time goes (cache off): render {r:.0%}, physics settling {p:.0%}, "
          f"the rest (actions, ids, mask) {1 - r - p:.0%}")


if __name__ == "__main__":
    main()
