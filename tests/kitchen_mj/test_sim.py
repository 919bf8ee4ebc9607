"""KitchenSim end to end: real MuJoCo, real rendering. Every move and interaction, the oracle ids,
10,000 random actions, determinism, reset and bad input."""

import os
import subprocess
import sys

os.environ.setdefault("MUJOCO_GL", "egl")

import mujoco  # noqa: E402
import numpy as np  # noqa: E402
import pytest  # noqa: E402

from kitchen_mj import world  # noqa: E402
from kitchen_mj.core import KitchenCore, check_action  # noqa: E402
from kitchen_mj.sim import MIN_PIXELS, PITCH_RANGE, REACH, KitchenSim, Pose  # noqa: E402
from kitchen_mj.world import NUM_ACTIONS, NUM_OBJECTS, OBJECTS, action_index, object_by_name  # noqa: E402

ID = {o.name: o.id for o in OBJECTS}


@pytest.fixture(scope="module")
def sim():
    s = KitchenSim()
    yield s
    s.close()


def all_poses(sim):
    return [Pose(int(i), int(j), h, p) for i, j in sim.free_cells() for h in range(4)
            for p in range(PITCH_RANGE[0], PITCH_RANGE[1] + 1)]


def go_where_visible(sim, oid):
    """Put the base at the first pose (in a fixed order) where oid is visible and within reach."""
    for p in all_poses(sim):
        sim.set_pose(p)
        if oid in sim.visible_in_reach():
            return p
    raise AssertionError(f"no pose shows {OBJECTS[oid - 1].name} within reach")


def go_where_best_seen(sim, oid):
    """Put the base at the nearby pose where oid covers the most pixels, within reach."""
    c = sim.object_position(oid) if OBJECTS[oid - 1].has(world.PICKUP) else sim._fixed_boxes[oid][0].mean(0)
    best = None
    for p in all_poses(sim):
        if np.hypot(p.xy[0] - c[0], p.xy[1] - c[1]) < 1.6 and p.pitch in (0, 1):
            sim.set_pose(p)
            n = int((sim.frame().ids == oid).sum())
            if oid in sim.visible_in_reach() and (best is None or n > best[0]):
                best = (n, p)
    assert best is not None, OBJECTS[oid - 1].name
    sim.set_pose(best[1])
    return best[1]


def do(sim, interaction, name):
    r = sim.step(action_index(interaction, name))
    assert r.ok, r.reason
    assert not r.physics_error
    return r


def hand_relative(sim, body):
    d = sim.data
    R = d.xmat[sim.hand_body].reshape(3, 3)
    return R.T @ (d.xpos[body] - d.xpos[sim.hand_body]), R.T @ d.xmat[body].reshape(3, 3)


def test_pickup_then_the_object_follows_every_move_turn_and_look(sim):
    sim.reset(np.random.default_rng(0))
    go_where_visible(sim, ID["spoon"])
    do(sim, "pickup", "spoon")
    body = sim.obj_body[ID["spoon"]]
    assert sim.held == ID["spoon"] and sim.data.eq_active[sim.weld[body]]
    assert not sim.model.geom_contype[sim.body_collision[body]].any()  # carried things do not collide
    pos0, rot0 = hand_relative(sim, body)
    moved = 0
    for a in (1, 4, 7, 1, 5, 6, 6, 0, 4, 4, 3, 2, 7):
        before = sim.data.xpos[body].copy()
        if sim.step(a).ok:
            moved += not np.allclose(before, sim.data.xpos[body])
        pos, rot = hand_relative(sim, body)
        np.testing.assert_allclose(pos, pos0, atol=1e-9)
        np.testing.assert_allclose(rot, rot0, atol=1e-9)
        assert ID["spoon"] in sim.frame().visible, "the held spoon is drawn in the hand"
    assert moved >= 8


@pytest.mark.parametrize("receptacle", ["plate", "pot", "pan", "sink", "trashcan", "counter", "table"])
def test_placed_object_rests_inside_its_receptacle(sim, receptacle):
    sim.reset(np.random.default_rng(1))
    go_where_visible(sim, ID["potato"])
    do(sim, "pickup", "potato")
    go_where_visible(sim, ID[receptacle])
    r = do(sim, "place", receptacle)
    assert r.event == ("place", ID["potato"], ID[receptacle])
    assert sim.held == 0 and not sim.data.eq_active.any()
    assert sim.is_in(ID["potato"], ID[receptacle])
    body = sim.obj_body[ID["potato"]]
    rest = sim.data.xpos[body].copy()
    mujoco.mj_step(sim.model, sim.data, nstep=250)  # one more second: it stays put
    assert np.linalg.norm(sim.data.xpos[body] - rest) < 2e-3
    assert np.abs(sim.data.qvel).max() < 0.05


@pytest.mark.parametrize("what,pose", [("pot", Pose(6, 7, 2, 1)), ("pot", Pose(6, 12, 2, 1)),
                                       ("pan", Pose(3, 4, 1, 1)), ("pan", Pose(4, 12, 2, 1))])
def test_placing_beside_a_fixture_on_the_counter_keeps_clear_of_it(sim, what, pose):
    """From these poses the spot the camera points at lies against the coffee machine or the
    microwave; a pot or pan let go there started half inside the fixture and physics launched
    it out of the room. The spot now moves along the top until the object's disc is clear."""
    sim.reset(np.random.default_rng(0))
    go_where_visible(sim, ID[what])
    do(sim, "pickup", what)
    sim.set_pose(pose)
    r = do(sim, "place", "counter")  # asserts ok and no physics error
    assert r.event == ("place", ID[what], ID["counter"]) and sim.is_in(ID[what], ID["counter"])
    body = sim.obj_body[ID[what]]
    assert sim._spots_clear(sim.data.xpos[body][None], sim.footprint[body] * 0.9)[0]
    assert np.abs(sim.data.qvel).max() < 0.05


def test_long_object_leans_into_a_pot(sim):
    sim.reset(np.random.default_rng(2))
    go_where_visible(sim, ID["knife"])
    do(sim, "pickup", "knife")
    go_where_visible(sim, ID["pot"])
    do(sim, "place", "pot")
    assert sim.is_in(ID["knife"], ID["pot"])


def go_where_can(sim, interaction, name):
    """Put the base at the first pose (in a fixed order) where the action is allowed now."""
    a = action_index(interaction, name)
    for p in all_poses(sim):
        sim.set_pose(p)
        if sim.action_mask()[a]:
            return p
    raise AssertionError(f"no pose allows {interaction} {name}")


def relative_to(sim, body, ref):
    """Position and rotation of body in the frame of body ref."""
    d = sim.data
    R = d.xmat[ref].reshape(3, 3)
    return R.T @ (d.xpos[body] - d.xpos[ref]), R.T @ d.xmat[body].reshape(3, 3)


@pytest.mark.parametrize("thing,receptacle", [("potato", "pot"), ("tomato", "plate"), ("knife", "pot"),
                                              ("apple", "pan")])
def test_a_picked_up_receptacle_carries_what_lies_in_it(sim, thing, receptacle):
    """What lies in a plate, pot or pan comes along when it is picked up (it used to stay floating
    where it lay), keeps its place in it through every move, turn and look, and goes down with it."""
    sim.reset(np.random.default_rng(2))
    go_where_can(sim, "pickup", thing)
    do(sim, "pickup", thing)
    go_where_can(sim, "place", receptacle)
    do(sim, "place", receptacle)
    t, r = ID[thing], ID[receptacle]
    assert sim.contents(r) == (t,)
    tb, rb = sim.obj_body[t], sim.obj_body[r]
    pos0, rot0 = relative_to(sim, tb, rb)
    start = sim.data.xpos[tb].copy()
    go_where_can(sim, "pickup", receptacle)
    do(sim, "pickup", receptacle)
    assert sim.held == r and list(sim.carried) == [t]
    assert not sim.model.geom_contype[sim.body_collision[tb]].any()  # carried things do not collide
    moved = seen = 0
    for a in (1, 4, 7, 1, 5, 6, 6, 0, 4, 4, 3, 2, 7, 0, 0, 5):
        before = sim.data.xpos[rb].copy()
        if sim.step(a).ok:
            moved += not np.allclose(before, sim.data.xpos[rb])
        pos, rot = relative_to(sim, tb, rb)
        np.testing.assert_allclose(pos, pos0, atol=1e-9)
        np.testing.assert_allclose(rot, rot0, atol=1e-9)
        assert sim.is_in(t, r)
        seen += t in sim.frame().visible
    assert moved >= 6 and np.linalg.norm(sim.data.xpos[tb] - start) > 0.25
    if receptacle == "plate":
        assert seen, "what lies on a held plate is drawn with it"
    go_where_can(sim, "place", "counter")
    do(sim, "place", "counter")  # asserts no physics error
    assert sim.carried == {} and sim.is_in(r, ID["counter"]) and sim.is_in(t, r)
    np.testing.assert_array_equal(sim.model.geom_contype[sim.body_collision[tb]],
                                  sim._contype0[sim.body_collision[tb]])
    rest = sim.data.xpos[tb].copy()
    mujoco.mj_step(sim.model, sim.data, nstep=250)  # one more second: it stays put
    assert np.linalg.norm(sim.data.xpos[tb] - rest) < 2e-3
    if thing != "knife":  # a knife leaning on the rim creeps (under 1 mm a second), then stops
        assert np.abs(sim.data.qvel).max() < 0.05


def test_a_held_pan_carries_a_plate_with_what_is_on_it_and_cannot_go_into_it(sim):
    sim.reset(np.random.default_rng(1))
    for interaction, name in (("pickup", "tomato"), ("place", "plate"), ("pickup", "plate"), ("place", "pan")):
        go_where_can(sim, interaction, name)
        do(sim, interaction, name)
    assert sim.is_in(ID["plate"], ID["pan"]) and sim.is_in(ID["tomato"], ID["plate"])
    assert sim.contents(ID["pan"]) == (ID["tomato"], ID["plate"])
    go_where_can(sim, "pickup", "pan")
    do(sim, "pickup", "pan")
    assert sorted(sim.carried) == [ID["tomato"], ID["plate"]]
    a = action_index("place", "plate")
    assert ID["plate"] in sim.visible_in_reach() and not sim.action_mask()[a]
    r = sim.step(a)
    assert not r.ok and r.reason == "cannot place pan in the plate it carries"


@pytest.mark.parametrize("bad", [ID["apple"], 0, 99, "pot", True])
def test_contents_of_what_is_no_receptacle_is_refused_naming_the_receptacles(sim, bad):
    with pytest.raises(ValueError, match=r"is not the id of a receptacle \(11 plate, 12 pot, 13 pan, 17 sink"):
        sim.contents(bad)


def test_what_a_held_pot_carries_keeps_clear_of_the_kitchen(sim):
    """A knife leans out of the held pot: a move the pot alone could make but that would put the
    knife into a fixture is refused, and at every pose a move reaches, MuJoCo's own collision
    detection finds neither inside the kitchen's walls, floor or fixtures."""
    sim.reset(np.random.default_rng(2))
    for interaction, name in (("pickup", "knife"), ("place", "pot"), ("pickup", "pot")):
        go_where_can(sim, interaction, name)
        do(sim, interaction, name)
    assert list(sim.carried) == [ID["knife"]]
    m, d = sim.model, sim.data
    gs = np.concatenate([sim.body_collision[sim.obj_body[ID[n]]] for n in ("knife", "pot")])
    movable = set(sim.free_bodies)

    def depth(q):
        """Deepest contact between the carried geoms and anything that does not move at q."""
        sim.set_pose(q)
        m.geom_contype[gs], m.geom_conaffinity[gs] = sim._contype0[gs], sim._conaff0[gs]
        mujoco.mj_forward(m, d)
        m.geom_contype[gs] = m.geom_conaffinity[gs] = 0
        worst = 0.0
        for c in d.contact[:d.ncon]:
            if (c.geom1 in gs) != (c.geom2 in gs):
                other = c.geom2 if c.geom1 in gs else c.geom1
                if m.geom_bodyid[other] not in movable:
                    worst = min(worst, c.dist)
        return worst

    reached, refused = set(), set()
    for p in all_poses(sim):
        for a in range(8):
            q, why = sim.next_pose(p, a, sim.held)
            if not why:
                reached.add(q)
            elif why.startswith("what the held pot carries would hit"):
                refused.add(sim._next_pose(p, a)[0])
    assert refused, "some move is refused for the knife alone"
    assert all(depth(q) < -1e-3 for q in refused)  # those would have put the knife into something
    assert max(depth(q) for q in reached) == 0.0


def test_slice_needs_a_cutter_and_the_object_stays_sliced(sim):
    sim.reset(np.random.default_rng(3))
    go_where_visible(sim, ID["bread"])
    r = sim.step(action_index("slice", "bread"))
    assert not r.ok and "knife" in r.reason  # nothing in hand
    whole = sim.obj_body[ID["bread"]]
    go_where_visible(sim, ID["butterknife"])
    do(sim, "pickup", "butterknife")
    go_where_visible(sim, ID["bread"])
    where = sim.data.xpos[whole].copy()
    do(sim, "slice", "bread")
    pieces = sim.obj_body[ID["bread"]]
    assert pieces != whole and sim.sliced[ID["bread"]] and sim.sliced_with[ID["bread"]] == ID["butterknife"]
    assert np.linalg.norm(sim.data.xpos[pieces][:2] - where[:2]) < 0.03, "slices lie where the loaf was"
    assert sim.data.xpos[whole][2] < -1.0, "the whole loaf is gone from the room"
    # the slices render, and their pixels carry the bread's id
    geoms = sim.frame().ids == ID["bread"]
    assert geoms.sum() >= MIN_PIXELS
    for _ in range(5):
        sim.step(4)
    assert sim.sliced[ID["bread"]]
    go_where_visible(sim, ID["bread"])
    r = sim.step(action_index("slice", "bread"))
    assert not r.ok and "already sliced" in r.reason
    mujoco.mj_step(sim.model, sim.data, nstep=100)
    assert sim.sliced[ID["bread"]] and sim.data.xpos[whole][2] < -1.0


APPLIANCES = [o for o in OBJECTS if o.has(world.TOGGLE) or o.has(world.TURN)]


@pytest.mark.parametrize("spec", APPLIANCES, ids=lambda o: o.name)
def test_appliance_changes_state_and_look(sim, spec):
    on, off = ("toggle_on", "toggle_off") if spec.has(world.TOGGLE) else ("turn_on", "turn_off")
    sim.reset(np.random.default_rng(4))
    go_where_best_seen(sim, spec.id)
    before = sim.frame().rgb.copy()
    do(sim, on, spec.name)
    assert sim.on[spec.id]
    after = sim.frame().rgb
    assert (after != before).any(axis=2).sum() >= 3, "turning it on must change how it looks"
    mask = sim.action_mask()
    assert not mask[action_index(on, spec.name)] and mask[action_index(off, spec.name)]
    wrong = ("turn_on" if on == "toggle_on" else "toggle_on")
    assert not sim.step(action_index(wrong, spec.name)).ok
    do(sim, off, spec.name)
    assert not sim.on[spec.id]
    np.testing.assert_array_equal(sim.frame().rgb, before)


def test_visible_ids_agree_with_an_independent_segmentation_render(sim):
    rng = np.random.default_rng(5)
    sim.reset(rng)
    m = sim.model
    renderer = mujoco.Renderer(m, 84, 84)
    renderer.enable_segmentation_rendering()
    # map geoms to objects by name, independently of the sim's own tables
    by_name = np.zeros(m.ngeom, dtype=int)
    for g in range(m.ngeom):
        gname = mujoco.mj_id2name(m, mujoco.mjtObj.mjOBJ_GEOM, g)
        bname = mujoco.mj_id2name(m, mujoco.mjtObj.mjOBJ_BODY, m.geom_bodyid[g])
        for o in OBJECTS:
            if o.geom_prefixes:
                if gname.startswith(o.geom_prefixes):
                    by_name[g] = o.id
            elif bname in o.bodies:
                by_name[g] = o.id
    poses = all_poses(sim)
    seen = set()
    for k in rng.choice(len(poses), 60, replace=False):
        sim.set_pose(poses[k])
        renderer.update_scene(sim.data, camera="egocentric")
        seg = renderer.render()
        ids = np.where((seg[:, :, 1] == int(mujoco.mjtObj.mjOBJ_GEOM)) & (seg[:, :, 0] >= 0),
                       by_name[np.clip(seg[:, :, 0], 0, None)], 0)
        np.testing.assert_array_equal(sim.frame().ids, ids)
        counts = np.bincount(ids.ravel(), minlength=NUM_OBJECTS + 1)
        np.testing.assert_array_equal(sim.frame().visible, np.flatnonzero(counts[1:] >= MIN_PIXELS) + 1)
        reach = sim.visible_in_reach()
        assert set(reach) <= set(sim.frame().visible)
        assert all(sim.distance(int(o)) <= REACH for o in reach)
        seen.update(reach.tolist())
    renderer.close()
    assert len(seen) >= 10


def test_interaction_needs_visibility_and_reach(sim):
    sim.reset(np.random.default_rng(6), pose=Pose(17, 2, 1, 1))  # near the lamp, far from the stove
    qpos = sim.data.qpos.copy()
    r = sim.step(action_index("turn_on", "stove_burner_front_left"))
    assert not r.ok and "not visible" in r.reason
    # the table is in view from afar, but not within reach
    far = next(p for p in all_poses(sim) if not sim.set_pose(p) and ID["table"] in sim.frame().visible
               and ID["table"] not in sim.visible_in_reach())
    assert sim.pose == far and sim.distance(ID["table"]) > REACH
    do_pick = sim.step(action_index("place", "table"))
    assert not do_pick.ok and "out of reach" in do_pick.reason
    np.testing.assert_array_equal(sim.data.qpos, qpos)


def test_blocked_move_is_refused_and_reported(sim):
    sim.reset(np.random.default_rng(7), pose=Pose(4, 12, 1, 1))  # facing the sink
    p = sim.pose
    r = sim.step(0)
    assert not r.ok and r.reason.startswith("blocked by")
    assert sim.pose == p
    sim.set_pose(Pose(4, 12, 1, PITCH_RANGE[1]))
    assert not sim.step(7).ok  # cannot look further down


@pytest.mark.parametrize("steps,interact", [(10_000, None), (6_000, 0.5)])
def test_random_actions_keep_the_world_sound(steps, interact):
    """Random actions (valid 80 % of the time), or random valid actions half of them interactions
    (so that things go into plates, pots and pans, and those get carried about)."""
    sim = KitchenSim()
    rng = np.random.default_rng(8)
    sim.reset(rng)
    storage = {b for b in sim.sliced_body.values()}
    carrying, lying = 0, {}
    for k in range(steps):
        if k % 150 == 0:
            sim.reset(rng)
            storage, lying = set(sim.sliced_body.values()), {}
        mask = sim.action_mask()
        valid = np.flatnonzero(mask)
        if interact is None:
            a = int(rng.choice(valid)) if rng.random() < 0.8 else int(rng.integers(NUM_ACTIONS))
        else:
            inter = valid[valid >= world.NUM_NAV]
            a = int(rng.choice(inter if len(inter) and rng.random() < interact else valid[valid < world.NUM_NAV]))
        r = sim.step(a)
        assert r.ok == mask[a], (world.describe_action(a), r.reason)
        assert not r.physics_error, r.physics_error
        if r.event and r.event[0] == "pickup":  # what a picked-up receptacle carries keeps its place in it
            carrying += bool(sim.carried)
            held_body = sim.obj_body[sim.held]
            lying = {c: relative_to(sim, sim.obj_body[c], held_body) for c in sim.carried}
        for c, (pos0, rot0) in lying.items() if sim.held else ():
            pos, rot = relative_to(sim, sim.obj_body[c], held_body)
            np.testing.assert_allclose(pos, pos0, atol=1e-9)
            np.testing.assert_allclose(rot, rot0, atol=1e-9)
        if r.event and r.event[0] == "slice":
            storage.discard(sim.obj_body[r.event[1]])
            storage.add(sim.model.body(OBJECTS[r.event[1] - 1].name).id)
        d = sim.data
        assert np.isfinite(d.qpos).all() and not d.warning.number.any()
        for b in sim.free_bodies:
            x, y, z = d.xpos[b]
            if b in storage:
                assert z < -1.5
            else:
                assert -0.01 <= x <= 5.01 and -0.01 <= y <= 4.01 and z > -0.01, (k, sim.model.body(b).name, d.xpos[b])
    if interact:
        assert carrying >= 5, carrying
    sim.close()


def _episode(sim, seed, steps=300):
    rng = np.random.default_rng(seed)
    sim.reset(rng)
    frames = []
    for _ in range(steps):
        sim.step(int(rng.choice(np.flatnonzero(sim.action_mask()))))
        frames.append(sim.frame().rgb.copy())
    return np.stack(frames), sim.data.qpos.copy(), sim.pose


def test_same_seed_same_actions_same_frames_bit_for_bit():
    a, b = KitchenSim(frame_cache=0), KitchenSim(frame_cache=4096)
    fa, qa, pa = _episode(a, 11)
    fb, qb, pb = _episode(b, 11)
    fb2, qb2, pb2 = _episode(b, 11)  # again on the same sim: the cache serves many frames now
    for f, q, p in ((fb, qb, pb), (fb2, qb2, pb2)):
        np.testing.assert_array_equal(fa, f)
        np.testing.assert_array_equal(qa, q)
        assert pa == p
    a.close()
    b.close()


def test_reset_restores_the_canonical_layout_without_rebuilding(sim):
    model = sim.model
    sim.reset(np.random.default_rng(12))
    q0, rgba0, group0 = sim.data.qpos.copy(), model.geom_rgba.copy(), model.geom_group.copy()
    go_where_visible(sim, ID["faucet"])
    do(sim, "toggle_on", "faucet")
    go_where_visible(sim, ID["apple"])
    do(sim, "pickup", "apple")
    go_where_visible(sim, ID["sink"])
    do(sim, "place", "sink")
    assert not np.array_equal(sim.data.qpos, q0)
    sim.reset(np.random.default_rng(13))
    assert sim.model is model
    np.testing.assert_array_equal(sim.data.qpos, q0)
    np.testing.assert_array_equal(model.geom_rgba, rgba0)
    np.testing.assert_array_equal(model.geom_group, group0)
    assert sim.held == 0 and not any(sim.on.values()) and not any(sim.sliced.values())
    assert not sim.data.eq_active.any()


def test_start_pose_is_drawn_from_free_cells_by_the_seed(sim):
    poses = []
    for seed in range(8):
        sim.reset(np.random.default_rng(seed))
        poses.append(sim.pose)
        assert sim._grid_free[sim.pose.i, sim.pose.j]
    sim.reset(np.random.default_rng(3))
    assert sim.pose == poses[3]
    assert len(set(poses)) >= 6


@pytest.mark.parametrize("bad", [True, False, np.bool_(True), 1.0, 3.5, -1, NUM_ACTIONS, 10**9, "1", None, [1],
                                 np.float32(2)])
def test_bad_action_raises_naming_the_range_and_changes_nothing(bad):
    core = KitchenCore(split="train", task="pickup apple")
    core.reset(np.random.default_rng(0))
    q, pose, rgb = core.sim.data.qpos.copy(), core.sim.pose, core.sim.frame().rgb.copy()
    with pytest.raises(ValueError, match=rf"\[0, {NUM_ACTIONS - 1}\]"):
        core.step(bad)
    np.testing.assert_array_equal(core.sim.data.qpos, q)
    assert core.sim.pose == pose and core.steps == 0
    np.testing.assert_array_equal(core.sim.frame().rgb, rgb)
    core.close()


def test_numpy_integer_actions_are_accepted():
    assert check_action(np.int64(3)) == 3 and check_action(np.array(5)) == 5 and check_action(np.uint8(0)) == 0


def test_physics_trouble_ends_the_episode_instead_of_a_silent_reset():
    core = KitchenCore(split="train", task="place apple in plate")
    core.reset(np.random.default_rng(0))
    sim = core.sim
    go_where_visible(sim, ID["apple"])
    core.step(action_index("pickup", "apple"))
    go_where_visible(sim, ID["plate"])
    lettuce = sim.obj_body[ID["lettuce"]]
    sim.data.qvel[sim.vadr[lettuce]] = np.nan  # something goes badly wrong somewhere in the room
    obs, reward, terminated, truncated, info = core.step(action_index("place", "plate"))
    assert truncated and not terminated
    assert "physics_error" in info and info["physics_error"]
    with pytest.raises(RuntimeError, match="reset"):
        core.step(0)
    core.close()


def test_bad_gl_backend_names_both_backends():
    out = subprocess.run([sys.executable, "-c", "import kitchen_mj"], env={**os.environ, "MUJOCO_GL": "nonsense"},
                         capture_output=True, text=True)
    assert out.returncode != 0
    assert "MUJOCO_GL=egl" in out.stderr and "MUJOCO_GL=osmesa" in out.stderr and "libosmesa6" in out.stderr


def test_gl_off_still_simulates_and_a_blank_value_picks_a_headless_backend():
    """MUJOCO_GL=disable (a value mujoco accepts) imports and simulates without rendering, and a
    renderer asked for anyway fails saying why; a blank MUJOCO_GL is as if unset."""
    code = ("import os, numpy as np\n"
            "import kitchen_mj\n"
            "from kitchen_mj.rendering import RenderingUnavailable\n"
            "from kitchen_mj.sim import KitchenSim\n"
            "s = KitchenSim(render=False); s.reset(np.random.default_rng(0)); s.step(0)\n"
            "print('backend', os.environ['MUJOCO_GL'])\n"
            "try:\n"
            "    KitchenSim()\n"
            "    print('rendered')\n"
            "except RenderingUnavailable as e:\n"
            "    print('refused:', e)\n")
    env = {k: v for k, v in os.environ.items() if k != "PYOPENGL_PLATFORM"}
    off = subprocess.run([sys.executable, "-c", code], env={**env, "MUJOCO_GL": "disable"},
                         capture_output=True, text=True, timeout=120)
    assert off.returncode == 0, off.stderr[-2000:]
    assert "backend disable" in off.stdout and "refused:" in off.stdout
    assert "turns mujoco's rendering off" in off.stdout
    blank = subprocess.run([sys.executable, "-c", code], env={**env, "MUJOCO_GL": " "},
                           capture_output=True, text=True, timeout=120)
    assert blank.returncode == 0, blank.stderr[-2000:]
    assert "backend egl" in blank.stdout and "rendered" in blank.stdout


def test_osmesa_renders_the_same_frame_as_egl():
    code = ("import kitchen_mj, numpy as np, sys\n"
            "from kitchen_mj.sim import KitchenSim, Pose\n"
            "s = KitchenSim(); s.reset(np.random.default_rng(0), pose=Pose(8, 12, 1, 1))\n"
            "sys.stdout.write(s.frame().rgb.tobytes().hex())\n")
    frames = {}
    for backend in ("egl", "osmesa"):
        env = {k: v for k, v in os.environ.items() if k != "PYOPENGL_PLATFORM"}  # set by mujoco in this process
        out = subprocess.run([sys.executable, "-c", code], env={**env, "MUJOCO_GL": backend},
                             capture_output=True, text=True, timeout=120)
        assert out.returncode == 0, out.stderr
        frames[backend] = np.frombuffer(bytes.fromhex(out.stdout), np.uint8).reshape(84, 84, 3)
    assert frames["egl"].std() > 10
    # both are Mesa's llvmpipe here; allow tiny rasteriser differences
    assert np.mean(frames["egl"] != frames["osmesa"]) < 0.01


def test_recorded_piles_in_a_pan_settle_without_launching_anything():
    """Two training episodes (pickup stage) that ended with 'butterknife left the room' and
    'spoon left the room': thin objects dropped onto a pile in the pan sank into each other and
    were pushed apart at ~100 m/s. With the settling speed limit, both replay without a physics
    error and every free body stays in the room."""
    import json
    from pathlib import Path

    from kitchen_mj.core import KitchenCore
    from kitchen_mj.sim import ROOM

    path = Path(__file__).parent / "data" / "pile_in_pan.jsonl"
    records = [json.loads(line) for line in path.read_text().splitlines()]
    assert [r["error"] for r in records] == ["butterknife left the room", "spoon left the room"]
    for rec in records:
        core, steps = KitchenCore.replay(rec["record"])
        try:
            assert len(steps) == len(rec["record"]["actions"])
            errors = [s[4]["physics_error"] for s in steps if s[4].get("physics_error")]
            assert not errors, errors
            places = [s[4]["action"] for s in steps if s[4]["action_ok"] and s[4]["action"].startswith("place")]
            assert len(places) >= 3, places  # the piles were built again
            sim = core.sim
            for b in sim.free_bodies:
                x, y, z = sim.data.xpos[b]
                if z > -1.0:  # bodies parked below the floor (the unsliced halves) aside
                    assert -0.05 <= x <= ROOM[0] + 0.05 and -0.05 <= y <= ROOM[1] + 0.05 and z > -0.05, \
                        sim.model.body(b).name
        finally:
            core.close()


def test_the_agent_sees_only_visual_geoms(sim):
    """The egocentric renderer draws the visual geoms (group 2) and static scenery, never the
    collision geoms (group 3) nor hidden ones (group 5): checked on the segmentation render of the
    same scene the agent's frame uses, from poses all over the kitchen."""
    m = sim.model
    sim.reset(np.random.default_rng(11))
    poses = all_poses(sim)
    drawn_groups = set()
    r = sim._renderer
    for p in poses[:: max(1, len(poses) // 40)]:
        sim.set_pose(p)
        r.update_scene(sim.data, camera=sim.cam_id)
        r.enable_segmentation_rendering()
        seg = r.render()
        r.disable_segmentation_rendering()
        geoms = np.unique(seg[:, :, 0][seg[:, :, 1] == mujoco.mjtObj.mjOBJ_GEOM])
        drawn_groups |= set(m.geom_group[geoms].tolist())
    assert 2 in drawn_groups
    assert not drawn_groups & {3, 5}, drawn_groups
    assert (m.geom_group == 3).sum() > 50  # there are collision geoms to leave out


def test_a_fresh_sim_renders_its_pose_and_caches_nothing_wrong():
    """Before any reset the camera is at the sim's pose: a frame rendered then is the one that
    pose shows after a reset, and the frame cache does not keep a different one under its key."""
    fresh, plain = KitchenSim(), KitchenSim(frame_cache=0)
    try:
        first = fresh.frame().rgb.copy()
        fresh.reset(np.random.default_rng(0), pose=fresh.pose)
        plain.reset(np.random.default_rng(0), pose=fresh.pose)
        assert np.array_equal(first, plain.frame().rgb)
        assert np.array_equal(fresh.frame().rgb, plain.frame().rgb)
    finally:
        fresh.close()
        plain.close()
