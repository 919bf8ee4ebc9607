"""The scene as data: it compiles and steps without warnings, its catalog matches the MJCF, and bad
files give errors that name them."""

import os
import shutil

os.environ.setdefault("MUJOCO_GL", "egl")

import mujoco  # noqa: E402
import numpy as np  # noqa: E402
import pytest  # noqa: E402

from kitchen_mj import world  # noqa: E402
from kitchen_mj.world import NUM_ACTIONS, NUM_OBJECTS, OBJECTS  # noqa: E402


@pytest.fixture(scope="module")
def model():
    return world.load_model()


def test_compiles_and_steps_without_warnings(model):
    data = mujoco.MjData(model)
    mujoco.mj_step(model, data, nstep=500)
    assert not data.warning.number.any(), [mujoco.mjtWarning(i).name for i in np.flatnonzero(data.warning.number)]
    assert np.isfinite(data.qpos).all()


def test_autoreset_is_off_and_render_settings_are_cheap(model):
    assert model.opt.disableflags & mujoco.mjtDisableBit.mjDSBL_AUTORESET
    assert model.vis.quality.shadowsize == 0 and model.vis.quality.offsamples == 0
    assert not model.light_castshadow.any()
    assert model.vis.global_.offwidth >= 480 and model.vis.global_.offheight >= 360


def test_every_element_is_named(model):
    for kind, n in ((mujoco.mjtObj.mjOBJ_GEOM, model.ngeom), (mujoco.mjtObj.mjOBJ_BODY, model.nbody),
                    (mujoco.mjtObj.mjOBJ_SITE, model.nsite), (mujoco.mjtObj.mjOBJ_EQUALITY, model.neq),
                    (mujoco.mjtObj.mjOBJ_CAMERA, model.ncam), (mujoco.mjtObj.mjOBJ_LIGHT, model.nlight)):
        first = 1 if kind == mujoco.mjtObj.mjOBJ_BODY else 0  # the world body
        unnamed = [i for i in range(first, n) if not mujoco.mj_id2name(model, kind, i)]
        assert not unnamed, f"unnamed {kind.name}: {unnamed}"


def test_visual_and_collision_geoms_are_apart(model):
    visual = model.geom_group == 2
    collision = model.geom_group == 3
    # visual geoms never collide (that collision geoms are never drawn: test_sim.test_the_agent_sees_only_visual_geoms)
    floor_and_walls = np.array([mujoco.mj_id2name(model, mujoco.mjtObj.mjOBJ_GEOM, g).startswith(("floor", "wall"))
                                for g in range(model.ngeom)])
    assert not (model.geom_contype[visual & ~floor_and_walls]).any()
    assert collision.sum() > 50


def test_catalog_contract():
    assert [o.id for o in OBJECTS] == list(range(1, NUM_OBJECTS + 1))
    assert len({o.name for o in OBJECTS}) == NUM_OBJECTS
    assert NUM_ACTIONS == 8 + 7 * NUM_OBJECTS
    for name in ("apple", "knife", "butterknife", "plate", "pot", "pan", "stove_burner_front_left"):
        assert world.object_by_name(name).name == name
    assert world.action_index("pickup", "apple") == 8
    assert world.action_index("turn_off", NUM_OBJECTS) == NUM_ACTIONS - 1
    assert world.describe_action(world.action_index("slice", "bread")) == "slice(bread)"
    # ids as the observations carry them (numpy integers) index the same action; a bool is no id
    assert world.action_index("pickup", np.int64(1)) == world.action_index("pickup", np.int16(1)) == 8
    for bad in (True, np.bool_(True), 1.0, None):
        with pytest.raises(TypeError, match="name or an integer id"):
            world.action_index("pickup", bad)
    with pytest.raises(ValueError, match="out of range"):
        world.action_index("pickup", np.int64(0))
    with pytest.raises(ValueError, match="known"):
        world.object_by_name("avocado")


def test_hollow_receptacles_have_compound_collision(model):
    for body in ("plate", "pot", "pan", "sink", "trashcan"):
        b = model.body(body).id
        n = int(((model.geom_bodyid == b) & (model.geom_group == 3)).sum())
        assert n >= 5, f"{body} has {n} collision geoms"


def _copy_tree(tmp_path):
    shutil.copytree(world.MJCF_DIR, tmp_path / "mjcf")
    shutil.copytree(world.ASSETS_DIR, tmp_path / "assets")
    return tmp_path / "mjcf" / "kitchen.xml"


def test_missing_asset_is_named(tmp_path):
    xml = _copy_tree(tmp_path)
    (tmp_path / "assets" / "meshes" / "apple.stl").unlink()
    with pytest.raises(world.KitchenModelError, match=r"apple\.stl"):
        world.load_model(xml)


def test_missing_included_file_is_named(tmp_path):
    xml = _copy_tree(tmp_path)
    (tmp_path / "mjcf" / "objects" / "pot.xml").unlink()
    with pytest.raises(world.KitchenModelError, match=r"pot\.xml"):
        world.load_model(xml)


def test_corrupt_mjcf_is_named(tmp_path):
    xml = _copy_tree(tmp_path)
    (tmp_path / "mjcf" / "fixtures" / "stove.xml").write_text("<mujoco><geom name=")
    with pytest.raises(world.KitchenModelError, match=r"stove\.xml"):
        world.load_model(xml)


def test_corrupt_mesh_is_named(tmp_path):
    xml = _copy_tree(tmp_path)
    (tmp_path / "assets" / "meshes" / "knife_blade.stl").write_bytes(b"\x00garbage" * 3)
    with pytest.raises(world.KitchenModelError, match=r"knife_blade"):
        world.load_model(xml)
