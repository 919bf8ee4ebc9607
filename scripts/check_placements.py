"""Place a movable object on a receptacle from many poses and count the physics errors.

    MUJOCO_GL=egl python scripts/check_placements.py --object pan --onto counter,table --every 2

For each receptacle: every ``--every``-th base pose (in a fixed order) from which the receptacle
is visible and within reach; from a fresh reset (seed 0) the base picks the object up, moves to
that pose and places it there. Prints, per receptacle, how many placements ended in a physics
error, with a few of the poses. Exit status 1 if any did.
"""

from __future__ import annotations

import argparse
import os
import sys
from pathlib import Path

os.environ.setdefault("MUJOCO_GL", "egl")
sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import numpy as np  # noqa: E402

from kitchen_mj import world  # noqa: E402
from kitchen_mj.sim import PITCH_RANGE, KitchenSim, Pose  # noqa: E402


def poses_seeing(sim: KitchenSim, poses: list[Pose], oid: int) -> list[Pose]:
    """The poses from which object ``oid`` is visible and within reach."""
    out = []
    for q in poses:
        sim.set_pose(q)
        if oid in sim.visible_in_reach():
            out.append(q)
    return out


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--object", default="pot", help="a movable object's name")
    p.add_argument("--onto", default="counter,table", help="comma-separated receptacle names")
    p.add_argument("--every", type=int, default=1, help="use every n-th pose that sees the receptacle")
    a = p.parse_args(argv)
    movable = [o.name for o in world.OBJECTS if o.has(world.PICKUP)]
    receptacles = [o.name for o in world.OBJECTS if o.has(world.RECEPTACLE)]
    onto = [r.strip() for r in a.onto.split(",") if r.strip()]
    if a.object not in movable:
        p.error(f"--object {a.object!r} cannot be picked up; valid: {', '.join(movable)}")
    if not onto or any(r not in receptacles for r in onto):
        p.error(f"--onto {a.onto!r}: valid receptacles: {', '.join(receptacles)}")
    if a.every < 1:
        p.error("--every must be >= 1")
    sim = KitchenSim()
    try:
        sim.reset(np.random.default_rng(0))
        poses = [Pose(int(i), int(j), h, t) for i, j in sim.free_cells() for h in range(4)
                 for t in range(PITCH_RANGE[0], PITCH_RANGE[1] + 1)]
        oid = world.OBJECT_IDS[a.object]
        start = poses_seeing(sim, poses, oid)[0]
        failed = 0
        for name in onto:
            rid = world.OBJECT_IDS[name]
            sim.reset(np.random.default_rng(0))
            seeing = poses_seeing(sim, poses, rid)[::a.every]
            errors: list[tuple[Pose, str]] = []
            for q in seeing:
                sim.reset(np.random.default_rng(0))
                sim.set_pose(start)
                r = sim.step(world.action_index("pickup", a.object))
                if not r.ok:
                    raise SystemExit(f"error: cannot pick up {a.object} from {start}: {r.reason}")
                sim.set_pose(q)
                r = sim.step(world.action_index("place", name))
                if r.physics_error:
                    errors.append((q, r.physics_error))
            failed += len(errors)
            print(f"{a.object} onto {name}: {len(errors)} of {len(seeing)} placements ended in a physics error"
                  + "".join(f"\n  {q}: {e}" for q, e in errors[:5]))
    finally:
        sim.close()
    return 1 if failed else 0


if __name__ == "__main__":
    sys.exit(main())
