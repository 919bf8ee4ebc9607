"""Tests for the procedural asset generator (scripts/build_assets.py)."""
from __future__ import annotations

import importlib.util
import json
from pathlib import Path

import mujoco
import numpy as np
import pytest

REPO = Path(__file__).resolve().parents[2]
ASSETS = REPO / "assets"
SCRIPT = REPO / "scripts" / "build_assets.py"


def _load_builder():
    spec = importlib.util.spec_from_file_location("build_assets", SCRIPT)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


@pytest.fixture(scope="module")
def builder():
    return _load_builder()


@pytest.fixture(scope="module")
def built(builder, tmp_path_factory):
    out = tmp_path_factory.mktemp("assets")
    builder.build(out)
    return out


@pytest.fixture(scope="module")
def manifest():
    return json.loads((ASSETS / "manifest.json").read_text())


def _files(root: Path):
    return sorted(str(p.relative_to(root)) for p in root.rglob("*") if p.is_file())


def test_rebuild_is_byte_identical_to_committed(built):
    committed, fresh = _files(ASSETS), _files(built)
    assert committed == fresh, "file sets differ between assets/ and a fresh build"
    for rel in committed:
        assert (ASSETS / rel).read_bytes() == (built / rel).read_bytes(), rel


def test_manifest_lists_every_mesh(manifest):
    stls = sorted(p.stem for p in (ASSETS / "meshes").glob("*.stl"))
    assert sorted(manifest) == stls
    for name, entry in manifest.items():
        assert entry["file"] == f"meshes/{name}.stl"
        data = (ASSETS / entry["file"]).read_bytes()
        assert data[:80] == b"\0" * 80                     # constant STL header
        ntri = int.from_bytes(data[80:84], "little")
        assert ntri == entry["triangles"] and len(data) == 84 + 50 * ntri
        lo, hi = np.array(entry["bounds"])
        assert np.all(hi > lo), name
        assert len(entry["rgba"]) == 4
    raw = (ASSETS / "manifest.json").read_text()
    assert raw == json.dumps(manifest, sort_keys=True, indent=1) + "\n"


def test_textures_exist_and_small():
    import cv2
    for name in ("floor_tiles", "wall_paint", "granite", "wood"):
        img = cv2.imread(str(ASSETS / "textures" / f"{name}.png"))
        assert img is not None, name
        assert img.shape[0] <= 256 and img.shape[1] <= 256 and img.shape[2] == 3


def test_triangle_budgets(manifest, builder):
    total = sum(e["triangles"] for e in manifest.values())
    assert total <= builder.TOTAL_BUDGET
    for name, e in manifest.items():
        assert e["triangles"] <= builder.BUDGETS[e["category"]], (name, e["triangles"])


def test_meshes_closed_and_outward(builder):
    for name, (mesh, _, _) in builder.build_meshes().items():
        assert mesh.is_watertight, name
        assert mesh.is_winding_consistent, name
        assert mesh.volume > 0, name


def test_meshes_load_in_mujoco(manifest):
    names = sorted(manifest)
    assets = "".join(f'<mesh name="{n}" file="{manifest[n]["file"]}"/>' for n in names)
    bodies = "".join(f'<body name="b_{n}"><geom name="g_{n}" type="mesh" mesh="{n}"/></body>'
                     for n in names)
    xml = (f'<mujoco><compiler meshdir="{ASSETS}"/><asset>{assets}</asset>'
           f'<worldbody>{bodies}</worldbody></mujoco>')
    model = mujoco.MjModel.from_xml_string(xml)
    data = mujoco.MjData(model)
    mujoco.mj_forward(model, data)
    for n in names:
        mid = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_MESH, n)
        gid = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_GEOM, f"g_{n}")
        a, k = model.mesh_vertadr[mid], model.mesh_vertnum[mid]
        v = model.mesh_vert[a:a + k] @ data.geom_xmat[gid].reshape(3, 3).T + data.geom_xpos[gid]
        lo, hi = np.array(manifest[n]["bounds"])
        np.testing.assert_allclose(v.min(axis=0), lo, atol=2e-3, err_msg=n)
        np.testing.assert_allclose(v.max(axis=0), hi, atol=2e-3, err_msg=n)
