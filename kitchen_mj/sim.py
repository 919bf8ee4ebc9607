"""KitchenSim: the one core under both adapters (gymnasium, dm_control-style suite).

It owns an MjModel compiled once per instance, its MjData, the agent's grid pose, the held object
and the objects' states; it applies one discrete action and says what happened; it renders the
egocentric rgb frame and the ids of the interactable objects in it from a segmentation render.

Physics only runs when something was let go (place, slice): navigation is kinematic, and a held
object is carried by a weld to the hand and put at its weld pose after every move (a plate, pot
or pan with what lies in it, kept where it lies), so the scene stays at rest and the frame is a
pure function of the state. That makes a frame cache possible:
frames are keyed by the agent's pose and the sequence of world changes since reset.
"""

from __future__ import annotations

import collections
import dataclasses
import math

import numpy as np

from kitchen_mj import world
from kitchen_mj.rendering import make_renderer
from kitchen_mj.world import (CUTTER, INTERACTIONS, NUM_NAV, NUM_OBJECTS, OBJECTS, PICKUP, RECEPTACLE,
                              SLICEABLE, TOGGLE, TURN)

import mujoco

GRID = 0.25  # m, one move
ROOM = (5.0, 4.0)  # m, inner size (x, y)
BASE_RADIUS = 0.2  # m, footprint of the base for collision checks
EYE_HEIGHT = 1.5  # m
PITCH_STEP = 30  # degrees per look up / down
PITCH_RANGE = (-1, 2)  # in steps: 30 deg up .. 60 deg down (AI2-THOR's defaults)
START_PITCH = 1  # 30 deg down
REACH = 1.5  # m from the camera to the object's nearest point
MIN_PIXELS = 4  # an object is visible when it covers at least this many pixels
SETTLE_STEPS = (25, 300)  # physics steps per settle chunk, and at most
SETTLE_SPEED = 0.02  # m/s: at rest
# Speed limits of a free body while things settle. A drop of 10 cm reaches 1.4 m/s; thin
# objects (a spoon, a knife, a spatula) piled in a pan and hit at a few m/s sink into each other
# within one step, and the contact forces that push them apart launched one out of the room at
# 100 m/s (two recorded training episodes, tests/kitchen_mj/data/pile_in_pan.jsonl).
MAX_SETTLE_SPEED = 1.5  # m/s
MAX_SETTLE_SPIN = 30.0  # rad/s
HOLD_OFFSET = np.array([0.0, 0.0, -0.03])  # held object's origin relative to the grip site, hand frame
HOLD_QUAT = np.array([math.cos(math.pi / 4), 0.0, 0.0, math.sin(math.pi / 4)])  # held across the view

ON_COLORS = {
    "faucet_water": None,  # shown by geom group, not colour
    "microwave_light": (1.0, 0.85, 0.35, 1.0),
    "microwave_window_visual": (0.95, 0.8, 0.35, 1.0),  # the lit oven shows through the door
    "coffee_machine_display": (0.1, 0.9, 0.3, 1.0),
    "toaster_slots_glow": (1.0, 0.45, 0.1, 1.0),
    "coffee_machine_led": (0.1, 1.0, 0.2, 1.0),
    "lamp_shade": (1.0, 0.95, 0.45, 1.0),
    "lamp_bulb": (1.0, 1.0, 0.7, 1.0),
}
BURNER_ON = (1.0, 0.25, 0.05, 1.0)  # glow rings and knobs of a burner that is on
VISIBLE_GROUP, HIDDEN_GROUP = 2, 5
_STEPS = ((1, 0), (0, 1), (-1, 0), (0, -1))  # grid step of headings east, north, west, south
_IN_SLACK = np.array([0.0, 0.0, 0.01])
_GEOM = int(mujoco.mjtObj.mjOBJ_GEOM)  # a plain int: comparing arrays to the enum is elementwise Python


@dataclasses.dataclass(frozen=True)
class Pose:
    """The base on the grid: cell (i, j) at (i * GRID, j * GRID), heading 0..3 (east, north,
    west, south), pitch in PITCH_STEP degrees (positive looks down)."""

    i: int
    j: int
    heading: int
    pitch: int

    @property
    def xy(self) -> tuple[float, float]:
        return self.i * GRID, self.j * GRID

    @property
    def yaw(self) -> float:
        return self.heading * math.pi / 2


@dataclasses.dataclass(frozen=True)
class StepResult:
    ok: bool
    reason: str  # "" when ok, else why the action failed
    event: tuple | None = None  # what changed in the world, e.g. ("pickup", 9)
    physics_error: str = ""  # a MuJoCo warning or NaN: the episode must end


@dataclasses.dataclass
class Frame:
    rgb: np.ndarray  # (H, W, 3) uint8
    ids: np.ndarray  # (H, W) uint8 object id per pixel, 0 = none
    visible: np.ndarray  # sorted ids with >= MIN_PIXELS pixels (reach not applied)


def _quat_yaw_pitch(yaw: float, pitch: float) -> np.ndarray:
    qz = np.array([math.cos(yaw / 2), 0.0, 0.0, math.sin(yaw / 2)])
    qy = np.array([math.cos(pitch / 2), 0.0, math.sin(pitch / 2), 0.0])
    out = np.empty(4)
    mujoco.mju_mulQuat(out, qz, qy)
    return out


class KitchenSim:
    """The kitchen world. Actions follow DESIGN.md: 0..7 navigation, then 8 + b*N + (o-1)."""

    def __init__(self, width: int = 84, height: int = 84, render: bool = True, frame_cache: int = 4096,
                 model_path=None):
        self.model = world.load_model(model_path)
        self.data = mujoco.MjData(self.model)
        self.width, self.height = width, height
        m = self.model
        self.held = 0
        self._index_objects()
        self._grid_free = self._free_cells()
        self._free_list = np.argwhere(self._grid_free)
        # canonical layout: let the scene settle once, then every reset restores it exactly
        mujoco.mj_forward(m, self.data)
        self._settle()
        if self.data.warning.number.any():
            raise RuntimeError("the canonical kitchen raised MuJoCo warnings while settling")
        self._qpos0 = self.data.qpos.copy()
        self._geom_rgba0 = m.geom_rgba.copy()
        self._geom_group0 = m.geom_group.copy()
        self._contype0 = m.geom_contype.copy()
        self._conaff0 = m.geom_conaffinity.copy()
        self._renderer = make_renderer(m, height, width) if render else None
        self._cache: collections.OrderedDict = collections.OrderedDict()
        self._cache_size = frame_cache
        self._ray_group = np.array([0, 0, 1, 0, 0, 0], dtype=np.uint8)
        # view-frustum culling of the visual geoms (walls, floor and ceiling are always in view)
        self._cull_geoms = np.flatnonzero((m.geom_group == VISIBLE_GROUP) & (m.geom_bodyid > 0))
        self._tan_half = math.tan(math.radians(m.cam_fovy[self.cam_id]) / 2)
        self._aspect = width / height
        self._cull_k = math.sqrt(1 + self._tan_half ** 2 * max(1.0, self._aspect) ** 2)
        self._reset_state()
        self._set_pose(Pose(8, 8, 0, START_PITCH))  # the camera where the pose says, before any reset

    # ---------------------------------------------------------------- indexing
    def _index_objects(self):
        m = self.model
        n = m.ngeom
        self.geom_obj = np.zeros(n + 1, dtype=np.uint8)  # index -1 (background) -> 0
        self.obj_body = {}  # object id -> the body that is "the object" now (whole or sliced)
        self.sliced_body = {}
        geom_names = [mujoco.mj_id2name(m, mujoco.mjtObj.mjOBJ_GEOM, g) or "" for g in range(n)]
        self.obj_geoms: dict[int, np.ndarray] = {}
        for o in OBJECTS:
            bodies = [m.body(b).id for b in o.bodies]
            gs = [g for g in range(n) if m.geom_bodyid[g] in bodies
                  and (not o.geom_prefixes or geom_names[g].startswith(o.geom_prefixes))]
            if not gs:
                raise world.KitchenModelError(f"object {o.name} has no geoms in the MJCF")
            self.geom_obj[gs] = o.id
            self.obj_geoms[o.id] = np.array(gs)
            self.obj_body[o.id] = m.body(o.bodies[0]).id
            if o.sliced_body:
                self.sliced_body[o.id] = m.body(o.sliced_body).id
        self.geom_names = geom_names
        self.hand_body = m.body("hand").id
        self.grip_site = m.site("grip").id
        self.base_mocap = m.body_mocapid[m.body("base").id]
        self.head_mocap = m.body_mocapid[m.body("head").id]
        self.cam_id = m.camera("egocentric").id
        # free bodies: qpos / qvel addresses and collision geoms
        self.free_bodies = [b for b in range(m.nbody) if m.body_jntnum[b] == 1
                            and m.jnt_type[m.body_jntadr[b]] == mujoco.mjtJoint.mjJNT_FREE]
        self.qadr = {b: m.jnt_qposadr[m.body_jntadr[b]] for b in self.free_bodies}
        self.vadr = {b: m.jnt_dofadr[m.body_jntadr[b]] for b in self.free_bodies}
        self._free_dofs = np.array([self.vadr[b] + np.arange(6) for b in self.free_bodies], dtype=int).reshape(-1, 6)
        self.body_collision = {b: np.array([g for g in range(n) if m.geom_bodyid[g] == b and m.geom_group[g] == 3])
                               for b in self.free_bodies}
        # half the length of each movable body along its own x axis (its collision boxes)
        self.half_length = {}
        for b in self.free_bodies:
            gs = self.body_collision[b]
            self.half_length[b] = float(max(abs(m.geom_pos[g][0]) + (m.geom_size[g][0] if m.geom_type[g] ==
                                            mujoco.mjtGeom.mjGEOM_BOX else m.geom_rbound[g]) for g in gs))
        # where each movable body's collision geoms would be, in the head frame, while held
        hand = m.body_pos[self.hand_body]
        rel = m.site_pos[self.grip_site] + HOLD_OFFSET
        Rrel = np.zeros(9)
        mujoco.mju_quat2Mat(Rrel, HOLD_QUAT)
        Rrel = Rrel.reshape(3, 3)
        self._held_pts = {b: hand + rel + m.geom_pos[gs] @ Rrel.T for b, gs in self.body_collision.items()}
        self._hold_pos, self._hold_R = hand + rel, Rrel  # a held body's origin and rotation, head frame
        self._held_r = {b: m.geom_rbound[gs] for b, gs in self.body_collision.items()}
        # horizontal radius of each movable body around its origin
        self.footprint = {b: float(max(np.hypot(*m.geom_pos[g][:2]) + m.geom_rbound[g] for g in gs))
                          for b, gs in self.body_collision.items()}
        self._held_cache: dict = {}
        self.weld = {}
        for e in range(m.neq):
            name = mujoco.mj_id2name(m, mujoco.mjtObj.mjOBJ_EQUALITY, e)
            if name and name.startswith("grasp_"):
                self.weld[m.eq_obj2id[e]] = e
        self.state_geoms = {o.id: np.array([m.geom(g).id for g in o.state_geoms]) for o in OBJECTS if o.state_geoms}
        self.regions = {o.id: m.site(o.region).id for o in OBJECTS if o.region}
        self.counter_regions = [m.site(f"{f}_region").id for f in
                                ("counter_060", "counter_050", "counter_045", "counter_220")]
        self.movable = np.array([o.id for o in OBJECTS if o.has(PICKUP)])
        # fixtures never move: their reach boxes are fixed once
        mujoco.mj_forward(m, self.data)
        self._fixed_boxes = {o.id: self._boxes(self._reach_geoms(o.id)) for o in OBJECTS if not o.has(PICKUP)}

    def _boxes(self, geoms: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Per-geom world bounding boxes (G, 3): exact for boxes, bounding spheres otherwise."""
        d, m = self.data, self.model
        c = d.geom_xpos[geoms]
        half = np.repeat(m.geom_rbound[geoms][:, None], 3, axis=1)
        for k, g in enumerate(geoms):
            if m.geom_type[g] == mujoco.mjtGeom.mjGEOM_BOX:
                half[k] = np.abs(d.geom_xmat[g].reshape(3, 3)) @ m.geom_size[g]
        return c - half, c + half

    def _free_cells(self) -> np.ndarray:
        """Grid cells where the base's disk clears every static collision geom and the walls."""
        m, d = self.model, self.data
        mujoco.mj_forward(m, d)
        nx, ny = int(ROOM[0] / GRID) + 1, int(ROOM[1] / GRID) + 1
        boxes, boxes3 = [], []
        for g in range(m.ngeom):
            if m.geom_bodyid[g] == 0 or m.geom_group[g] != 3 or m.body_mocapid[m.geom_bodyid[g]] >= 0:
                continue
            if m.body_jntnum[m.geom_bodyid[g]] > 0:  # movable objects do not block the base
                continue
            half = np.abs(d.geom_xmat[g].reshape(3, 3)) @ m.geom_size[g]
            lo, hi = d.geom_xpos[g] - half, d.geom_xpos[g] + half
            boxes3.append((lo, hi, m.geom_bodyid[g]))
            if hi[2] > 0.0 and lo[2] < 1.8:
                boxes.append((lo[:2], hi[:2], m.geom_bodyid[g]))
        self._obstacles = boxes
        self._box_lo = np.array([b[0] for b in boxes3])
        self._box_hi = np.array([b[1] for b in boxes3])
        self._box_body = np.array([b[2] for b in boxes3])
        free = np.zeros((nx, ny), dtype=bool)
        for i in range(nx):
            for j in range(ny):
                x, y = i * GRID, j * GRID
                if not (BASE_RADIUS <= x <= ROOM[0] - BASE_RADIUS and BASE_RADIUS <= y <= ROOM[1] - BASE_RADIUS):
                    continue
                free[i, j] = not any(self._disk_hits(x, y, lo, hi) for lo, hi, _ in boxes)
        return free

    @staticmethod
    def _disk_hits(x, y, lo, hi) -> bool:
        cx, cy = min(max(x, lo[0]), hi[0]), min(max(y, lo[1]), hi[1])
        return (cx - x) ** 2 + (cy - y) ** 2 < BASE_RADIUS ** 2

    def _blocker(self, i: int, j: int) -> str:
        x, y = i * GRID, j * GRID
        for lo, hi, b in self._obstacles:
            if self._disk_hits(x, y, lo, hi):
                return mujoco.mj_id2name(self.model, mujoco.mjtObj.mjOBJ_BODY, b)
        return "wall"

    # ---------------------------------------------------------------- reset and state
    def free_cells(self) -> np.ndarray:
        """(M, 2) grid cells the base may stand on."""
        return self._free_list.copy()

    def reset(self, rng: np.random.Generator, pose: Pose | None = None):
        """Restore the canonical layout exactly and put the base on a free cell drawn from rng."""
        m, d = self.model, self.data
        mujoco.mj_resetData(m, d)
        d.qpos[:] = self._qpos0
        m.geom_rgba[:] = self._geom_rgba0
        m.geom_group[:] = self._geom_group0
        m.geom_contype[:] = self._contype0
        m.geom_conaffinity[:] = self._conaff0
        self._reset_state()
        if pose is None:
            i, j = self._free_list[rng.integers(len(self._free_list))]
            pose = Pose(int(i), int(j), int(rng.integers(4)), START_PITCH)
        self.set_pose(pose)

    def _reset_state(self):
        self.held = 0
        self.sliced = {o.id: False for o in OBJECTS if o.has(SLICEABLE)}
        self.sliced_with: dict[int, int] = {}  # sliced object -> the cutter that sliced it
        self.on = {o.id: False for o in OBJECTS if o.has(TOGGLE) or o.has(TURN)}
        self.history: tuple = ()  # world changes since reset: the frame cache's key
        self._frame: Frame | None = None
        self.obj_body = {o.id: self.model.body(o.bodies[0]).id for o in OBJECTS}
        # what the held receptacle carries: object id -> (body, position, quaternion in its frame)
        self.carried: dict[int, tuple[int, np.ndarray, np.ndarray]] = {}
        self._carried_pts = None  # their collision geoms in the head frame (centres, radii)
        self._carried_hits: dict = {}
        self._contents_cache: dict[int, tuple[int, ...]] = {}
        for e in self.weld.values():
            self.data.eq_active[e] = 0

    def set_pose(self, pose: Pose):
        """Put the base at a pose on a free cell (the held object comes along); for tools and tests."""
        if not (0 <= pose.i < self._grid_free.shape[0] and 0 <= pose.j < self._grid_free.shape[1]) \
                or not self._grid_free[pose.i, pose.j]:
            raise ValueError(f"pose {pose} is not on a free cell")
        if not PITCH_RANGE[0] <= pose.pitch <= PITCH_RANGE[1] or pose.heading not in range(4):
            raise ValueError(f"pose {pose}: heading must be 0..3 and pitch {PITCH_RANGE[0]}..{PITCH_RANGE[1]}")
        self._set_pose(pose)

    def _set_pose(self, pose: Pose):
        d = self.data
        x, y = pose.xy
        d.mocap_pos[self.base_mocap] = (x, y, 0.0)
        d.mocap_quat[self.base_mocap] = _quat_yaw_pitch(pose.yaw, 0.0)
        d.mocap_pos[self.head_mocap] = (x, y, EYE_HEIGHT)
        d.mocap_quat[self.head_mocap] = _quat_yaw_pitch(pose.yaw, math.radians(pose.pitch * PITCH_STEP))
        self.pose = pose
        self._frame = None
        mujoco.mj_kinematics(self.model, d)
        if self.held:
            self._carry()
        mujoco.mj_camlight(self.model, d)

    def _carry(self):
        """Put the held object at its weld pose relative to the hand (the weld keeps it there)."""
        m, d = self.model, self.data
        b = self.obj_body[self.held]
        e = self.weld[b]
        rel_pos, rel_quat = m.eq_data[e, 3:6], m.eq_data[e, 6:10]
        pos = d.xpos[self.hand_body] + d.xmat[self.hand_body].reshape(3, 3) @ rel_pos
        quat = np.empty(4)
        mujoco.mju_mulQuat(quat, d.xquat[self.hand_body], rel_quat)
        a = self.qadr[b]
        d.qpos[a:a + 3] = pos
        d.qpos[a + 3:a + 7] = quat
        d.qvel[self.vadr[b]:self.vadr[b] + 6] = 0
        self._put_carried(pos, quat)
        mujoco.mj_kinematics(m, d)

    def _put_carried(self, pos: np.ndarray, quat: np.ndarray):
        """Put what the held receptacle carries where it lies in it, for the receptacle at pos, quat."""
        d = self.data
        if not self.carried:
            return
        R = np.empty(9)
        mujoco.mju_quat2Mat(R, quat)
        R = R.reshape(3, 3)
        q = np.empty(4)
        for body, rel_pos, rel_quat in self.carried.values():
            a = self.qadr[body]
            d.qpos[a:a + 3] = pos + R @ rel_pos
            mujoco.mju_mulQuat(q, quat, rel_quat)
            d.qpos[a + 3:a + 7] = q
            d.qvel[self.vadr[body]:self.vadr[body] + 6] = 0

    # ---------------------------------------------------------------- queries
    def camera_position(self) -> np.ndarray:
        return self.data.cam_xpos[self.cam_id].copy()

    def distance(self, oid: int) -> float:
        """From the camera to the nearest point of the object (its geoms' bounding boxes)."""
        boxes = self._fixed_boxes.get(oid)
        if boxes is None:
            gs = self.body_collision[self.obj_body[oid]]
            c, r = self.data.geom_xpos[gs], self.model.geom_rbound[gs][:, None]
            boxes = (c - r, c + r)
        lo, hi = boxes
        cam = self.data.cam_xpos[self.cam_id]
        gap = np.maximum(np.maximum(lo - cam, 0), cam - hi)
        return float(np.sqrt((gap * gap).sum(axis=1)).min())

    def _reach_geoms(self, oid: int) -> np.ndarray:
        """Geoms that reach is measured to: collision geoms where the object has them."""
        gs = self.obj_geoms[oid]
        col = gs[self.model.geom_group[gs] == 3]
        return col if len(col) else gs

    def object_position(self, oid: int) -> np.ndarray:
        return self.data.xpos[self.obj_body[oid]].copy()

    def is_in(self, oid: int, rid: int) -> bool:
        """Is object oid resting in/on receptacle rid (and not held)?"""
        if oid == self.held or oid == rid:
            return False
        p = self.data.xpos[self.obj_body[oid]]
        sites = self.counter_regions if rid == world.OBJECT_IDS["counter"] else [self.regions[rid]]
        for s in sites:
            c = self.data.site_xpos[s]
            R = self.data.site_xmat[s].reshape(3, 3)
            local = R.T @ (p - c)
            # 1 cm of slack below: a thing resting on a top sits a hair into it
            if np.all(np.abs(local) <= self.model.site_size[s] + _IN_SLACK):
                return True
        return False

    def contents(self, rid: int) -> tuple[int, ...]:
        """Ids (sorted) of the movable objects resting in or on receptacle rid, and in or on those
        (an apple on a plate in the pan): what comes along when rid is picked up."""
        found = self._contents_cache.get(rid)
        if found is None:
            if not (isinstance(rid, (int, np.integer)) and 1 <= rid <= NUM_OBJECTS
                    and OBJECTS[rid - 1].has(RECEPTACLE)):
                names = ", ".join(f"{o.id} {o.name}" for o in OBJECTS if o.has(RECEPTACLE))
                raise ValueError(f"contents: {rid!r} is not the id of a receptacle ({names})")
            seen, todo = set(), [rid]
            while todo:
                r = todo.pop()
                for o in self.movable:
                    o = int(o)
                    if o != rid and o not in seen and self.is_in(o, r):
                        seen.add(o)
                        if OBJECTS[o - 1].has(RECEPTACLE):
                            todo.append(o)
            found = self._contents_cache[rid] = tuple(sorted(seen))
        return found

    # ---------------------------------------------------------------- rendering
    def frame(self) -> Frame:
        """The current egocentric frame (rgb, per-pixel ids, visible ids), rendered or cached."""
        if self._frame is not None:
            return self._frame
        self._in_reach = None
        key = (self.pose, self.history)
        f = self._cache.get(key)
        if f is None:
            f = self._render()
            if self._cache_size:
                self._cache[key] = f
                if len(self._cache) > self._cache_size:
                    self._cache.popitem(last=False)
        else:
            self._cache.move_to_end(key)
        self._frame = f
        return f

    def _cull(self) -> np.ndarray:
        """Hide (for the next update_scene only) the visual geoms whose bounding spheres lie outside
        the camera's view. llvmpipe's cost grows with every mesh drawn, so this renders ~1.5-2x
        faster, and the frames are the same: the hidden geoms would not have covered a pixel."""
        m, d = self.model, self.data
        g = self._cull_geoms[m.geom_group[self._cull_geoms] == VISIBLE_GROUP]
        R = d.cam_xmat[self.cam_id].reshape(3, 3)
        v = (d.geom_xpos[g] - d.cam_xpos[self.cam_id]) @ R
        f, rad = -v[:, 2], m.geom_rbound[g]
        lim = f * self._tan_half + rad * self._cull_k
        out = g[(f < -rad) | (np.abs(v[:, 0]) > lim * self._aspect) | (np.abs(v[:, 1]) > lim)]
        m.geom_group[out] = HIDDEN_GROUP
        return out

    def _render(self) -> Frame:
        r = self._renderer
        if r is None:
            raise RuntimeError("this KitchenSim was made with render=False")
        hidden = self._cull()
        r.update_scene(self.data, camera=self.cam_id)
        self.model.geom_group[hidden] = VISIBLE_GROUP
        rgb = r.render().copy()
        r.enable_segmentation_rendering()
        seg = r.render()
        r.disable_segmentation_rendering()
        geom = seg[:, :, 0]
        # segmentation ids are geoms only where objtype is mjOBJ_GEOM; -1 is background
        geom = np.where(seg[:, :, 1] == _GEOM, geom, -1)
        ids = self.geom_obj[geom]
        counts = np.bincount(ids.ravel(), minlength=NUM_OBJECTS + 1)
        visible = np.flatnonzero(counts[1:] >= MIN_PIXELS) + 1
        for a in (rgb, ids, visible):
            a.flags.writeable = False
        return Frame(rgb, ids, visible)

    def visible_in_reach(self) -> np.ndarray:
        """Ids (sorted) of interactable objects visible in the current frame and within reach."""
        f = self.frame()
        if self._in_reach is None:
            self._in_reach = np.array([o for o in f.visible if self.distance(int(o)) <= REACH], dtype=np.int64)
            self._in_reach.flags.writeable = False
        return self._in_reach

    # ---------------------------------------------------------------- actions
    def action_mask(self) -> np.ndarray:
        """Which actions would succeed now (navigation: not blocked; interactions: preconditions)."""
        mask = np.zeros(NUM_NAV + len(INTERACTIONS) * NUM_OBJECTS, dtype=bool)
        for a in range(NUM_NAV):
            mask[a] = self._nav_target(a)[1] == ""
        for o in self.visible_in_reach():
            for b in range(len(INTERACTIONS)):
                mask[NUM_NAV + b * NUM_OBJECTS + int(o) - 1] = self._why_not(b, int(o)) == ""
        return mask

    def _nav_target(self, a: int) -> tuple[Pose, str]:
        return self.next_pose(self.pose, a, self.held)

    def next_pose(self, p: Pose, a: int, held: int = 0) -> tuple[Pose, str]:
        """Where navigation action a leads from pose p, and '' or why it is refused (also when the
        object `held` would hit something on the way there)."""
        q, why = self._next_pose(p, a)
        if why or not held:
            return q, why
        hit = self.held_hits(q, self.obj_body[held])
        if hit:
            return p, f"the held {OBJECTS[held - 1].name} would hit the {hit}"
        if held == self.held and self._carried_pts is not None:
            hit = self._carried_hits.get(q)
            if hit is None:
                hit = self._carried_hits[q] = self._hits(q, *self._carried_pts)
            if hit:
                return p, f"what the held {OBJECTS[held - 1].name} carries would hit the {hit}"
        return q, ""

    def _next_pose(self, p: Pose, a: int) -> tuple[Pose, str]:
        if a < 4:
            # forward, back, left, right relative to the heading
            di, dj = _STEPS[(p.heading + (0, 2, 1, 3)[a]) % 4]
            i, j = p.i + di, p.j + dj
            if not (0 <= i < self._grid_free.shape[0] and 0 <= j < self._grid_free.shape[1]) \
                    or not self._grid_free[i, j]:
                return p, "blocked"
            return Pose(i, j, p.heading, p.pitch), ""
        if a == 4:
            return Pose(p.i, p.j, (p.heading + 1) % 4, p.pitch), ""
        if a == 5:
            return Pose(p.i, p.j, (p.heading - 1) % 4, p.pitch), ""
        pitch = p.pitch - 1 if a == 6 else p.pitch + 1
        if not PITCH_RANGE[0] <= pitch <= PITCH_RANGE[1]:
            return p, "cannot look further " + ("up" if a == 6 else "down")
        return Pose(p.i, p.j, p.heading, pitch), ""

    def held_hits(self, pose: Pose, body: int) -> str:
        """'' if `body`, held in the hand at `pose`, stays clear of walls, floor and fixtures;
        else what it would run into. Held things do not collide in the physics, so this keeps
        them from passing through the kitchen. (Fixtures never move: the answers are cached.)"""
        key = (pose, body)
        hit = self._held_cache.get(key)
        if hit is None:
            hit = self._held_cache[key] = self._held_hits(pose, body)
        return hit

    def _held_hits(self, pose: Pose, body: int) -> str:
        return self._hits(pose, self._held_pts[body], self._held_r[body])

    def _hits(self, pose: Pose, pts: np.ndarray, r: np.ndarray) -> str:
        """'' if spheres of radii r at pts (head frame) stay clear of walls, floor and fixtures at
        pose; else what they run into."""
        yaw, pitch = pose.yaw, math.radians(pose.pitch * PITCH_STEP)
        cy, sy, cp, sp = math.cos(yaw), math.sin(yaw), math.cos(pitch), math.sin(pitch)
        R = np.array([[cy * cp, -sy, cy * sp], [sy * cp, cy, sy * sp], [-sp, 0.0, cp]])  # Rz(yaw) @ Ry(pitch)
        x, y = pose.xy
        c = np.array([x, y, EYE_HEIGHT]) + pts @ R.T
        if ((c[:, 0] < r) | (c[:, 0] > ROOM[0] - r) | (c[:, 1] < r) | (c[:, 1] > ROOM[1] - r)).any():
            return "wall"
        if (c[:, 2] < r).any():
            return "floor"
        gap = np.maximum(np.maximum(self._box_lo[None] - c[:, None], 0), c[:, None] - self._box_hi[None])
        hit = ((gap * gap).sum(axis=2) < (r * r)[:, None]).any(axis=0)
        if hit.any():
            return mujoco.mj_id2name(self.model, mujoco.mjtObj.mjOBJ_BODY, int(self._box_body[np.argmax(hit)]))
        return ""

    def _ahead(self, a: int) -> tuple[int, int]:
        di, dj = _STEPS[(self.pose.heading + (0, 2, 1, 3)[a]) % 4]
        return self.pose.i + di, self.pose.j + dj

    def _why_not(self, b: int, o: int) -> str:
        """'' if interaction b on object o can happen now (o visible and in reach), else why not."""
        spec = OBJECTS[o - 1]
        name = INTERACTIONS[b]
        if name == "pickup":
            if not spec.has(PICKUP):
                return f"{spec.name} cannot be picked up"
            if self.held:
                return f"already holding {OBJECTS[self.held - 1].name}"
            hit = self.held_hits(self.pose, self.obj_body[o])
            if hit:
                return f"no room to hold the {spec.name} here: it would hit the {hit}"
            inside = self.contents(o) if spec.has(RECEPTACLE) else ()
            if inside:
                hit = self._hits(self.pose, *self._content_pts(self.obj_body[o], inside))
                if hit:
                    return f"no room to hold the {spec.name} here: what it carries would hit the {hit}"
            return ""
        if name == "place":
            if not self.held:
                return "holding nothing to place"
            if not spec.has(RECEPTACLE):
                return f"{spec.name} is not a receptacle"
            if o == self.held:
                return f"cannot place {spec.name} in itself"
            if o in self.carried:
                return f"cannot place {OBJECTS[self.held - 1].name} in the {spec.name} it carries"
            return ""
        if name == "slice":
            if not spec.has(SLICEABLE):
                return f"{spec.name} cannot be sliced"
            if self.sliced[o]:
                return f"{spec.name} is already sliced"
            if not self.held or not OBJECTS[self.held - 1].has(CUTTER):
                return "slicing needs a knife or butter knife in hand"
            return ""
        need = TOGGLE if name.startswith("toggle") else TURN
        if not spec.has(need):
            return f"{spec.name} cannot be {name.replace('_', ' ')}"
        want_on = name.endswith("_on")
        if self.on[o] == want_on:
            return f"{spec.name} is already {'on' if want_on else 'off'}"
        return ""

    def step(self, action: int) -> StepResult:
        """Apply one action (already validated as an int in range)."""
        if action < NUM_NAV:
            pose, why = self._nav_target(action)
            if why == "blocked":
                why = f"blocked by {self._blocker(*self._ahead(action))}"
            if why:
                return StepResult(False, why)
            self._set_pose(pose)
            return StepResult(True, "")
        b, o = divmod(action - NUM_NAV, NUM_OBJECTS)
        o += 1
        if o not in self.visible_in_reach():
            spec = OBJECTS[o - 1]
            why = (f"{spec.name} is not visible" if o not in self.frame().visible
                   else f"{spec.name} is out of reach")
            return StepResult(False, why)
        why = self._why_not(b, o)
        if why:
            return StepResult(False, why)
        return getattr(self, "_" + INTERACTIONS[b].split("_")[0])(b, o)

    def _changed(self, event: tuple, physics_error: str = "") -> StepResult:
        self.history = self.history + ((event, self.pose),)
        self._frame = None
        self._contents_cache = {}
        return StepResult(True, "", event, physics_error)

    def _pickup(self, b: int, o: int) -> StepResult:
        m, d = self.model, self.data
        body = self.obj_body[o]
        e = self.weld[body]
        # the weld's relative pose is set from where the object will be held, then activated
        # (a runtime weld would otherwise pull towards its compile-time pose: PITFALLS.md)
        grip = m.site_pos[self.grip_site] + HOLD_OFFSET
        m.eq_data[e, 0:3] = 0.0
        m.eq_data[e, 3:6] = grip
        m.eq_data[e, 6:10] = HOLD_QUAT
        m.eq_data[e, 10] = 1.0
        d.eq_active[e] = 1
        self._collide(body, False)
        inside = self.contents(o) if OBJECTS[o - 1].has(RECEPTACLE) else ()
        if inside:  # what lies in it comes along, kept where it lies in it (and not colliding)
            self._carried_pts = self._content_pts(body, inside)
            self._carried_hits = {}
            qinv = np.empty(4)
            mujoco.mju_negQuat(qinv, d.xquat[body])
            Rr, xr = d.xmat[body].reshape(3, 3), d.xpos[body]
            for c in inside:
                cb = self.obj_body[c]
                rel_quat = np.empty(4)
                mujoco.mju_mulQuat(rel_quat, qinv, d.xquat[cb])
                self.carried[c] = (cb, Rr.T @ (d.xpos[cb] - xr), rel_quat)
                self._collide(cb, False)
        self.held = o
        self._carry()
        mujoco.mj_camlight(m, d)
        return self._changed(("pickup", o))

    def _content_pts(self, body: int, inside: tuple[int, ...]) -> tuple[np.ndarray, np.ndarray]:
        """Where the collision geoms of `inside`, lying in `body`, would be in the head frame once
        `body` is held (centres, radii)."""
        d = self.data
        gs = np.concatenate([self.body_collision[self.obj_body[c]] for c in inside])
        local = (d.geom_xpos[gs] - d.xpos[body]) @ d.xmat[body].reshape(3, 3)  # in body's frame
        return self._hold_pos + local @ self._hold_R.T, self.model.geom_rbound[gs]

    def _collide(self, body: int, on: bool):
        gs = self.body_collision[body]
        self.model.geom_contype[gs] = self._contype0[gs] if on else 0
        self.model.geom_conaffinity[gs] = self._conaff0[gs] if on else 0

    def _place(self, b: int, o: int) -> StepResult:
        m, d = self.model, self.data
        target = self._place_point(o)
        body = self.obj_body[self.held]
        target[2] = self._drop_height(target, body)
        quat = _quat_yaw_pitch(self.pose.yaw + math.pi / 2, 0.0)
        if not OBJECTS[o - 1].surface:
            # something longer than the receptacle is wide (a knife in a pot) goes in leaning
            half = self.model.site_size[self.regions[o]][:2].min() * 0.9
            length = self.half_length[body]
            if length > half:
                tilt = math.acos(half / length)
                quat = _quat_yaw_pitch(self.pose.yaw + math.pi / 2, tilt)
                target = target + np.array([0.0, 0.0, length * math.sin(tilt)])
        d.eq_active[self.weld[body]] = 0
        self._collide(body, True)
        a = self.qadr[body]
        d.qpos[a:a + 3] = target
        d.qpos[a + 3:a + 7] = quat
        d.qvel[self.vadr[body]:self.vadr[body] + 6] = 0
        self._put_carried(target, quat)  # what it carries goes in with it
        for cb, _, _ in self.carried.values():
            self._collide(cb, True)
        self.carried, self._carried_pts = {}, None
        held = self.held
        self.held = 0
        err = self._settle()
        return self._changed(("place", held, o), err)

    def _place_point(self, o: int) -> np.ndarray:
        """Where the held object's origin goes: the floor of the receptacle's region, or for a
        counter or the table the spot of its top nearest to what the camera sees of it at the
        image centre (the ray through that pixel, clamped onto the top)."""
        d = self.data
        if not OBJECTS[o - 1].surface:
            s = self.regions[o]
            c, half = d.site_xpos[s], self.model.site_size[s]
            return np.array([c[0], c[1], c[2] - half[2] + 0.01])
        vv, uu = np.nonzero(self.frame().ids == o)
        k = np.argmin((vv - self.height / 2 + 0.5) ** 2 + (uu - self.width / 2 + 0.5) ** 2)
        hit = self._ray_hit(uu[k], vv[k])
        if hit is None:  # cannot happen for a pixel of o, but stay safe: aim at the camera's foot
            hit = d.cam_xpos[self.cam_id].copy()
        sites = self.counter_regions if o == world.OBJECT_IDS["counter"] else [self.regions[o]]
        radius = self.footprint[self.obj_body[self.held]] if self.held else 0.0
        best = None
        for s in sites:  # clamp onto each top, in the site's own frame (a site may be rotated)
            c, half = d.site_xpos[s], self.model.site_size[s]
            R = d.site_xmat[s].reshape(3, 3)
            local = R.T @ (hit - c)
            margin = np.minimum(0.08, half[:2])
            local[:2] = np.clip(local[:2], -half[:2] + margin, half[:2] - margin)
            local[2] = -half[2] + 0.005
            spot = c + R @ local
            if radius > 0 and not self._spots_clear(spot[None], radius)[0]:
                spot = self._nearest_clear_spot(c, R, half, margin, hit, radius, spot)
            gap = float(np.linalg.norm(spot[:2] - hit[:2]))
            if best is None or gap < best[0]:
                best = (gap, spot)
        return best[1]

    def _spots_clear(self, pts: np.ndarray, radius: float) -> np.ndarray:
        """(P,) bool: a disc of ``radius`` around each spot of a top (P, 3) clears the walls and
        every fixture that stands on the top (a coffee machine on a counter, the lamp on the
        table). Letting a pot go half inside the coffee machine launched it out of the room."""
        z = pts[:, 2]
        rises = (self._box_hi[None, :, 2] > z[:, None] + 0.01) & (self._box_lo[None, :, 2] < z[:, None] + 0.3)
        cx = np.clip(pts[:, None, 0], self._box_lo[None, :, 0], self._box_hi[None, :, 0])
        cy = np.clip(pts[:, None, 1], self._box_lo[None, :, 1], self._box_hi[None, :, 1])
        hits = rises & ((cx - pts[:, None, 0]) ** 2 + (cy - pts[:, None, 1]) ** 2 < radius ** 2)
        inside = ((pts[:, 0] >= radius) & (pts[:, 0] <= ROOM[0] - radius)
                  & (pts[:, 1] >= radius) & (pts[:, 1] <= ROOM[1] - radius))
        return inside & ~hits.any(axis=1)

    def _nearest_clear_spot(self, c, R, half, margin, hit, radius, fallback) -> np.ndarray:
        """The spot of a top (site centre c, rotation R, half sizes) nearest to ``hit`` whose disc
        is clear (``_spots_clear``), on a 2 cm grid; ``fallback`` if there is none."""
        axes = [np.arange(-h + mg, h - mg + 1e-9, 0.02) if h - mg > 0 else np.zeros(1)
                for h, mg in zip(half[:2], margin)]
        gx, gy = np.meshgrid(*axes, indexing="ij")
        local = np.stack([gx.ravel(), gy.ravel(), np.full(gx.size, -half[2] + 0.005)], axis=1)
        pts = c + local @ R.T
        clear = self._spots_clear(pts, radius)
        if not clear.any():
            return fallback
        pts = pts[clear]
        return pts[np.argmin(np.hypot(pts[:, 0] - hit[0], pts[:, 1] - hit[1]))]

    def _drop_height(self, target: np.ndarray, body: int) -> float:
        """The height to let `body` go from at `target`: on top of whatever already lies there,
        so that nothing starts inside anything else (deep overlaps make physics explode)."""
        d, m = self.data, self.model
        reach = self.footprint[body]
        z = target[2]
        carried = {cb for cb, _, _ in self.carried.values()}
        for b in self.free_bodies:
            if b == body or b in carried:
                continue
            gs = self.body_collision[b]
            c, r = d.geom_xpos[gs], m.geom_rbound[gs]
            near = np.hypot(c[:, 0] - target[0], c[:, 1] - target[1]) < reach + r
            if near.any():
                top = float((c[near, 2] + r[near]).max())
                if top > z and top - z < 0.5:  # only things resting in or on the receptacle
                    z = top + 0.005
        return z

    def _ray_hit(self, u: int, v: int) -> np.ndarray | None:
        d = self.data
        c = d.cam_xpos[self.cam_id]
        R = d.cam_xmat[self.cam_id].reshape(3, 3)
        t = math.tan(math.radians(self.model.cam_fovy[self.cam_id]) / 2)
        x = ((u + 0.5) / self.width * 2 - 1) * t * self.width / self.height
        y = (1 - (v + 0.5) / self.height * 2) * t
        ray = R @ np.array([x, y, -1.0])
        geomid = np.zeros(1, dtype=np.int32)
        body = self.obj_body[self.held] if self.held else -1
        dist = mujoco.mj_ray(self.model, d, c, ray, self._ray_group, 1, body, geomid)
        return None if dist < 0 else c + dist * ray

    def _slice(self, b: int, o: int) -> StepResult:
        m, d = self.model, self.data
        whole, pieces = self.obj_body[o], self.sliced_body[o]
        aw, ap = self.qadr[whole], self.qadr[pieces]
        d.qpos[ap:ap + 7], d.qpos[aw:aw + 7] = d.qpos[aw:aw + 7].copy(), d.qpos[ap:ap + 7].copy()
        d.qpos[ap + 2] += 0.003
        d.qvel[self.vadr[whole]:self.vadr[whole] + 6] = 0
        d.qvel[self.vadr[pieces]:self.vadr[pieces] + 6] = 0
        self.obj_body[o] = pieces
        self.sliced[o] = True
        self.sliced_with[o] = self.held
        err = self._settle()
        return self._changed(("slice", o), err)

    def _toggle(self, b: int, o: int) -> StepResult:
        return self._switch(o, INTERACTIONS[b].endswith("_on"))

    _turn = _toggle

    def _switch(self, o: int, on: bool) -> StepResult:
        m = self.model
        self.on[o] = on
        for g in self.state_geoms[o]:
            name = self.geom_names[g]
            if name == "faucet_water":
                m.geom_group[g] = VISIBLE_GROUP if on else HIDDEN_GROUP
            else:
                color = ON_COLORS.get(name, BURNER_ON)
                m.geom_rgba[g] = color if on else self._geom_rgba0[g]
        return self._changed(("on" if on else "off", o))

    # ---------------------------------------------------------------- physics
    def _settle(self) -> str:
        """Step physics until everything is at rest. Returns '' or a description of a physics error."""
        m, d = self.model, self.data
        steps, limit = SETTLE_STEPS
        n = 0
        w0 = d.warning.number.copy()
        while n < limit:
            for _ in range(steps):
                mujoco.mj_step(m, d)
                self._limit_speeds()
            n += steps
            if self.held:
                self._carry()
            if not np.isfinite(d.qpos).all() or not np.isfinite(d.qvel).all():
                return "NaN in the physics state"
            if (d.warning.number != w0).any():
                k = int(np.flatnonzero(d.warning.number != w0)[0])
                return f"MuJoCo warning: {mujoco.mjtWarning(k).name}"
            if np.abs(d.qvel).max() < SETTLE_SPEED:
                break
        d.qvel[:] = 0
        mujoco.mj_forward(m, d)
        out = [b for b in self.free_bodies if d.xpos[b][2] > -1.0 and not (
            -0.05 <= d.xpos[b][0] <= ROOM[0] + 0.05 and -0.05 <= d.xpos[b][1] <= ROOM[1] + 0.05 and d.xpos[b][2] > -0.05)]
        if out:
            return f"{self.model.body(out[0]).name} left the room"
        if self.held:
            self._carry()
        mujoco.mj_camlight(m, d)
        return ""

    def _limit_speeds(self) -> None:
        """Scale down the velocity of any free body moving faster than MAX_SETTLE_SPEED or spinning
        faster than MAX_SETTLE_SPIN, so that a deep overlap is pushed apart over a few steps
        instead of in one violent one. Bodies slower than that (every ordinary fall onto a
        receptacle) are untouched."""
        v = self.data.qvel[self._free_dofs]  # (bodies, 6): linear, angular
        lin = np.linalg.norm(v[:, :3], axis=1)
        ang = np.linalg.norm(v[:, 3:], axis=1)
        fast = (lin > MAX_SETTLE_SPEED) | (ang > MAX_SETTLE_SPIN)
        if not fast.any():
            return
        scale = np.minimum(MAX_SETTLE_SPEED / np.maximum(lin, 1e-9), MAX_SETTLE_SPIN / np.maximum(ang, 1e-9))
        scale = np.minimum(scale, 1.0)[fast]
        self.data.qvel[self._free_dofs[fast]] = v[fast] * scale[:, None]

    def close(self):
        if self._renderer is not None:
            self._renderer.close()
            self._renderer = None
