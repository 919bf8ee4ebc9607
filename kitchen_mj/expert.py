"""A scripted expert with privileged state, acting through the ordinary action space.

For the current subgoal (interaction b on object o) it plans a shortest path over the base's
pose graph (grid cell, heading, pitch) to the nearest pose from which o should be seen within
reach (a geometric test on the object's current position), walks it, and interacts once o is
really in the observation. A goal pose where o turns out hidden (occluded) is struck off and the
plan is made again. It is the proof that every task type is solvable, and a demonstration source.

    python -m kitchen_mj.expert --split all --episodes 20
"""

from __future__ import annotations

import argparse
import collections
import math
import time

import numpy as np

from kitchen_mj import tasks as tasks_mod
from kitchen_mj.core import KitchenCore
from kitchen_mj.sim import EYE_HEIGHT, GRID, PITCH_RANGE, PITCH_STEP, REACH, Pose
from kitchen_mj.world import NUM_NAV, action_index, object_by_name

HALF_FOV = math.radians(22)  # a margin inside the camera's 30 degrees


class Expert:
    """The expert for one KitchenCore (its sim and current task)."""

    def __init__(self, core: KitchenCore):
        self.core = core
        self.sim = core.sim
        cells = self.sim.free_cells()
        self.poses = [Pose(int(i), int(j), h, p) for i, j in cells for h in range(4)
                      for p in range(PITCH_RANGE[0], PITCH_RANGE[1] + 1)]
        self._graphs: dict[int, dict] = {}  # pose graph per held object: big things need room
        self._carrying: tuple = ((), None)  # (world history, graph) while a receptacle held carries something
        self.reset()

    def neighbours(self, held: int) -> dict:
        if held == self.sim.held and self.sim.carried:
            # what a held plate, pot or pan carries needs room too: a graph for this world only
            if self._carrying[0] != self.sim.history:
                self._carrying = (self.sim.history, self._graph(held))
            return self._carrying[1]
        g = self._graphs.get(held)
        if g is None:
            g = self._graphs[held] = self._graph(held)
        return g

    def _graph(self, held: int) -> dict:
        return {q: [(a, n) for a in range(NUM_NAV) for n, why in [self.sim.next_pose(q, a, held)] if not why]
                for q in self.poses}

    def reset(self):
        self.plan: list[int] = []
        self.goal: tuple | None = None
        self.tried: set[Pose] = set()

    def act(self) -> int:
        sim, task = self.sim, self.core.task
        step = task.subgoals[task.progress(sim)]
        b, obj = step
        oid = object_by_name(obj).id
        key = (step, sim.history)
        if key != self.goal:  # new subgoal or the world changed: plan afresh
            self.goal, self.plan, self.tried = key, [], set()
        if oid in sim.visible_in_reach():
            a = action_index(b, oid)
            if sim.action_mask()[a]:
                return a
        if not self.plan:
            target = self._target(oid)
            if self._is_goal(sim.pose, target):  # should see it from here, yet does not: occluded
                self.tried.add(sim.pose)
            self.plan = self._search(target)
        if not self.plan:
            raise RuntimeError(f"expert: no pose from which {obj} is visible and in reach")
        return self.plan.pop(0)

    def _is_goal(self, q: Pose, target: np.ndarray) -> bool:
        if q in self.tried:
            return False
        x, y = q.xy
        cam = np.array([x, y, EYE_HEIGHT])
        d = target - cam
        if np.linalg.norm(d) > REACH - 0.05:
            return False
        # into the camera frame: forward along the heading, pitched down by q.pitch steps
        yaw, pitch = q.yaw, math.radians(q.pitch * PITCH_STEP)
        fwd_h = np.array([math.cos(yaw), math.sin(yaw)])
        f = d[0] * fwd_h[0] + d[1] * fwd_h[1]
        side = -d[0] * fwd_h[1] + d[1] * fwd_h[0]
        fwd = f * math.cos(pitch) - d[2] * math.sin(pitch)
        up = f * math.sin(pitch) + d[2] * math.cos(pitch)
        if fwd <= 0.1:
            return False
        return abs(math.atan2(side, fwd)) < HALF_FOV and abs(math.atan2(up, fwd)) < HALF_FOV

    def _target(self, oid: int) -> np.ndarray:
        """The point to look at: the centre of the object's nearest-to-reach geoms."""
        sim = self.sim
        boxes = sim._fixed_boxes.get(oid)
        if boxes is None:
            gs = sim.body_collision[sim.obj_body[oid]]
            return sim.data.geom_xpos[gs].mean(axis=0)
        # a fixture (maybe large, like the counters): aim at the top of its part nearest the base
        lo, hi = boxes
        x, y = self.sim.pose.xy
        c = (lo + hi) / 2
        k = np.argmin(np.hypot(c[:, 0] - x, c[:, 1] - y))
        top = c[k].copy()
        top[2] = hi[k, 2]
        return top

    def _search(self, target: np.ndarray) -> list[int]:
        start = self.sim.pose
        graph = self.neighbours(self.sim.held)
        prev = {start: None}
        queue = collections.deque([start])
        while queue:
            q = queue.popleft()
            if q != start and self._is_goal(q, target):
                path = []
                while prev[q] is not None:
                    q, a = prev[q]
                    path.append(a)
                return path[::-1]
            for a, n in graph[q]:
                if n not in prev:
                    prev[n] = (q, a)
                    queue.append(n)
        return []


def run_episodes(task: str, episodes: int, seed: int, policy: str = "expert", max_steps: int = 100,
                 core: KitchenCore | None = None) -> dict:
    """Success rate, mean steps and mean return of `policy` ('expert' or 'random') on a task type."""
    t = tasks_mod.get_task(task)
    split = t.home_split
    core = core or KitchenCore(split=split, task=task, max_steps=max_steps)
    rng = np.random.default_rng(seed)
    expert = Expert(core) if policy == "expert" else None
    wins, steps, returns = 0, [], []
    for _ in range(episodes):
        core.reset(rng, task=task)
        if expert:
            expert.reset()
        total, info = 0.0, {}
        while True:
            if expert:
                a = expert.act()
            else:
                a = int(rng.choice(np.flatnonzero(core.sim.action_mask())))
            _, r, term, trunc, info = core.step(a)
            total += r
            if term or trunc:
                break
        wins += info["success"]
        steps.append(core.steps)
        returns.append(total)
    return {"success": wins / episodes, "steps": float(np.mean(steps)), "max_steps": int(np.max(steps)),
            "return": float(np.mean(returns))}


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--split", default="all", help="a task tag (pickup, seen, obj_obj, task_obj) or 'all'")
    ap.add_argument("--episodes", type=int, default=20, help="episodes per task type and policy")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--max-steps", type=int, default=100, help="the episode time limit")
    ap.add_argument("--no-random", action="store_true", help="skip the random-policy floor")
    args = ap.parse_args(argv)
    if args.split != "all" and args.split not in tasks_mod.TAGS:
        ap.error(f"--split must be 'all' or one of {', '.join(tasks_mod.TAGS)}; got {args.split!r}")
    rows = [t for t in tasks_mod.TASKS if args.split == "all" or t.tag == args.split]
    print(f"{'task type':34s} {'tag':9s} {'success':>7s} {'steps':>6s} {'max':>4s} {'return':>7s} {'random':>7s}")
    t0 = time.time()
    all_s, cores = [], {}
    for t in rows:
        split = t.home_split
        core = cores.setdefault(split, KitchenCore(split=split, max_steps=args.max_steps))
        e = run_episodes(t.name, args.episodes, args.seed, "expert", core=core)
        r = {"success": float("nan")} if args.no_random else run_episodes(
            t.name, args.episodes, args.seed + 1, "random", core=core)
        all_s.append(e["success"])
        print(f"{t.name:34s} {t.tag:9s} {e['success']:7.2f} {e['steps']:6.1f} {e['max_steps']:4d} "
              f"{e['return']:7.2f} {r['success']:7.2f}", flush=True)
    print(f"expert success over {len(rows)} task types: {np.mean(all_s):.3f} "
          f"({args.episodes} episodes each, {time.time() - t0:.0f} s)")


if __name__ == "__main__":
    main()
