"""Object models: every object compiles, stands upright where ObjectGeometry says, and builds once."""
from __future__ import annotations

import os
import threading
import xml.etree.ElementTree as ET
from pathlib import Path

import mujoco
import numpy as np
import pytest
from robosuite.models.world import MujocoWorldBase

from cnvae_suite.errors import CnvaeError
from cnvae_suite.objects import mjcf as object_models
from cnvae_suite.objects.mjcf import build_object_model, ensure_object_files, read_msh
from cnvae_suite.objects.specs import load_object_specs

SHARED_YCB = Path(__file__).resolve().parents[2] / "shared" / "assets" / "ycb_sim"
CATALOG = load_object_specs()
ALL_OBJECTS = list(CATALOG.known) + list(CATALOG.unseen)
GRIPPER_OPENING_M = 0.140  # Robotiq 2F-140
SETTLE_S = 1.0


@pytest.fixture(scope="module")
def ycb_root() -> Path:
    root = Path(os.environ.get("CNVAE_YCB_ROOT") or SHARED_YCB)
    if not (root / "meshes").is_dir():
        pytest.skip(f"no YCB meshes in {root}: set CNVAE_YCB_ROOT to a YCB_sim folder (cnvae-suite assets fetch)")
    return root


@pytest.fixture(scope="module", autouse=True)
def cache_dir(tmp_path_factory):
    """One fresh object cache for this module, so first builds really build."""
    with pytest.MonkeyPatch.context() as patch:
        path = tmp_path_factory.mktemp("cnvae_cache")
        patch.setenv("CNVAE_CACHE_DIR", str(path))
        yield path


def settle_on_floor(obj, seconds: float = SETTLE_S) -> tuple[mujoco.MjModel, mujoco.MjData, int]:
    """A robosuite world with a floor plane at z = 0 and `obj` dropped from 2 mm; returns its body id."""
    world = MujocoWorldBase()
    world.worldbody.append(ET.Element("geom", name="floor", type="plane", size="1 1 0.1", friction="1 0.005 0.0001"))
    body = obj.get_obj()
    body.set("pos", "0 0 0.002")
    world.merge_assets(obj)
    world.worldbody.append(body)
    model = world.get_model(mode="mujoco")
    data = mujoco.MjData(model)
    for _ in range(int(seconds / model.opt.timestep)):
        mujoco.mj_step(model, data)
    return model, data, mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, obj.root_body)


def collision_z_range(model: mujoco.MjModel, data: mujoco.MjData, body_id: int) -> tuple[float, float]:
    """Lowest and highest world z of the body's collision geoms (group 0)."""
    lows, highs = [], []
    for geom in np.flatnonzero((model.geom_bodyid == body_id) & (model.geom_group == 0)):
        rotation = data.geom_xmat[geom].reshape(3, 3)
        centre, size, kind = data.geom_xpos[geom], model.geom_size[geom], model.geom_type[geom]
        if kind == mujoco.mjtGeom.mjGEOM_MESH:
            mesh = model.geom_dataid[geom]
            start, count = model.mesh_vertadr[mesh], model.mesh_vertnum[mesh]
            z = (model.mesh_vert[start:start + count] @ rotation.T + centre)[:, 2]
            lows.append(z.min())
            highs.append(z.max())
            continue
        if kind == mujoco.mjtGeom.mjGEOM_BOX:
            half = np.abs(rotation[2]) @ size
        elif kind == mujoco.mjtGeom.mjGEOM_CYLINDER:
            half = abs(rotation[2, 2]) * size[1] + np.hypot(rotation[2, 0], rotation[2, 1]) * size[0]
        else:
            half = size[0]
        lows.append(centre[2] - half)
        highs.append(centre[2] + half)
    return min(lows), max(highs)


@pytest.mark.parametrize("name", ALL_OBJECTS)
def test_object_rests_upright_with_bottom_at_zero_and_top_at_its_height(ycb_root, name):
    obj = build_object_model(CATALOG[name], ycb_root, name=name)
    model, data, body_id = settle_on_floor(obj)
    up = data.xmat[body_id].reshape(3, 3)[:, 2]
    bottom_z, top_z = collision_z_range(model, data, body_id)
    assert np.degrees(np.arccos(np.clip(up[2], -1, 1))) < 3.0, f"{name} tipped over"
    assert abs(data.xpos[body_id, 2]) < 0.003, f"{name}: origin is not at its bottom"
    assert abs(bottom_z) < 0.003 and abs(top_z - obj.geometry.height_m) < 0.003, (name, bottom_z, top_z)
    assert np.linalg.norm(data.xpos[body_id, :2]) < 0.005, f"{name} slid or rolled away"
    assert np.linalg.norm(data.qvel[-6:]) < 0.02, f"{name} is still moving after {SETTLE_S} s"
    assert model.body_mass[body_id] == pytest.approx(CATALOG[name].mass_kg, rel=1e-4)
    assert np.allclose(obj.bottom_offset, 0) and obj.top_offset[2] == pytest.approx(obj.geometry.height_m)


@pytest.mark.parametrize("name", ALL_OBJECTS)
def test_object_fits_the_2f140_and_renders_cheaply(ycb_root, name):
    geometry = build_object_model(CATALOG[name], ycb_root, name=name).geometry
    assert 0.02 < geometry.grasp_width_x_m <= 0.110, "the fingers need room to close around it"
    assert geometry.grasp_width_x_m < GRIPPER_OPENING_M
    assert geometry.visual_face_count <= object_models.MAX_VISUAL_FACES


def test_geoms_follow_robosuite_conventions_and_materials_are_matte(ycb_root):
    obj = build_object_model(CATALOG["power_drill"], ycb_root, name="drill")
    root = ET.parse(obj.file).getroot()
    geoms = root.findall("./worldbody/body/body[@name='object']/geom")
    assert geoms and all(g.get("group") in ("0", "1") for g in geoms)
    assert {s.get("name") for s in root.findall("./worldbody/body/site")} == {
        "bottom_site", "top_site", "horizontal_radius_site"}
    assert obj.contact_geoms and obj.visual_geoms == ["drill_visual"]
    model, _, _ = settle_on_floor(obj, seconds=0.0)
    assert np.all(model.mat_reflectance == 0) and np.all(model.mat_specular <= 0.1)
    contact = model.geom_group == 0
    assert np.all(model.geom_friction[contact & (model.geom_bodyid > 0), 0] >= 1.0)
    assert set(model.tex_height) == {object_models.TEXTURE_SIZE_PX}


def test_rewritten_mesh_is_what_mujoco_compiles(ycb_root):
    spec = CATALOG["mustard_bottle"]
    folder = ensure_object_files(spec, ycb_root)
    source = read_msh(spec.asset_path("mesh", ycb_root))
    cached = read_msh(folder / "visual.msh")
    assert len(cached.vertices) == len(source.vertices) and np.array_equal(cached.faces, source.faces)
    model, _, _ = settle_on_floor(build_object_model(spec, ycb_root), seconds=0.0)
    assert list(model.mesh_vertnum) == [len(cached.vertices)]
    # The source scan is off-centre; the cached one has its bottom centre at the origin.
    low, high = cached.vertices.min(axis=0), cached.vertices.max(axis=0)
    assert np.allclose((low[:2] + high[:2]) / 2, 0, atol=0.002) and abs(low[2]) < 0.003
    assert np.linalg.norm((source.vertices.min(0)[:2] + source.vertices.max(0)[:2]) / 2) > 0.01


def test_second_build_reuses_the_cached_texture_and_mesh(ycb_root, monkeypatch):
    spec = CATALOG["sugar_box"]
    folder = ensure_object_files(spec, ycb_root)
    stamps = {p.name: p.stat().st_mtime_ns for p in folder.iterdir()}

    def must_not_run(*args, **kwargs):
        raise AssertionError("the texture was processed again")

    monkeypatch.setattr(object_models, "_prepare_texture", must_not_run)
    monkeypatch.setattr(object_models, "read_mesh", must_not_run)
    again = build_object_model(spec, ycb_root, name="again")
    assert Path(again.file).parent == folder
    assert {p.name: p.stat().st_mtime_ns for p in folder.iterdir()} == stamps
    from PIL import Image

    with Image.open(folder / "texture.png") as texture:
        assert texture.size == (object_models.TEXTURE_SIZE_PX, object_models.TEXTURE_SIZE_PX)


def test_racing_builds_of_one_object_both_succeed(ycb_root, tmp_path, monkeypatch):
    monkeypatch.setenv("CNVAE_CACHE_DIR", str(tmp_path))
    results, errors = [], []

    def build():
        try:
            results.append(ensure_object_files(CATALOG["tomato_soup_can"], ycb_root))
        except Exception as exc:  # noqa: BLE001 (reported below)
            errors.append(exc)

    threads = [threading.Thread(target=build) for _ in range(3)]
    for thread in threads:
        thread.start()
    for thread in threads:
        thread.join()
    assert not errors and len(set(results)) == 1
    assert [p.name for p in (tmp_path / "objects").iterdir()] == [results[0].name]  # no staging left


def test_hue_shift_gives_the_unseen_object_a_new_look(ycb_root):
    from PIL import Image

    def mean_rgb(name: str) -> np.ndarray:
        with Image.open(ensure_object_files(CATALOG[name], ycb_root) / "texture.png") as texture:
            return np.asarray(texture.convert("RGB"), dtype=float).reshape(-1, 3).mean(axis=0)

    mustard, ketchup = mean_rgb("mustard_bottle"), mean_rgb("ketchup_bottle")
    assert mustard[1] > 0.8 * mustard[0]  # yellow: as much green as red
    assert ketchup[0] > 1.5 * ketchup[1]  # red


def test_missing_ycb_file_names_it_and_the_fix(tmp_path):
    with pytest.raises(CnvaeError, match=r"mustard_bottle', field 'mesh': .*006_mustard_bottle.msh does not exist; "
                                         r"run `cnvae-suite assets fetch`"):
        build_object_model(CATALOG["mustard_bottle"], tmp_path)


@pytest.mark.parametrize("collision", [
    '{ shape = "box", size_m = [0.03, 0.03, 0.03], pos_m = [0.03, 0.03, 0.03] }',
    '{ shape = "mesh_hull" }',
])
def test_a_user_obj_mesh_object_builds_and_stands(tmp_path, collision):
    """A textured cube from a user's .obj file, 6 cm wide, colliding as a box or as its convex hull."""
    corners = [(x, y, z) for x in (0, 0.06) for y in (0, 0.06) for z in (0, 0.06)]
    quads = [(1, 3, 4, 2), (5, 6, 8, 7), (1, 2, 6, 5), (3, 7, 8, 4), (1, 5, 7, 3), (2, 4, 8, 6)]
    lines = [f"v {x} {y} {z}" for x, y, z in corners] + ["vt 0 0", "vt 1 0", "vt 1 1", "vt 0 1"]
    lines += ["f " + " ".join(f"{v}/{i + 1}" for i, v in enumerate(quad)) for quad in quads]
    (tmp_path / "cube.obj").write_text("\n".join(lines) + "\n")
    from PIL import Image

    Image.new("RGB", (64, 64), (200, 30, 30)).save(tmp_path / "cube.png")
    (tmp_path / "cube.toml").write_text(
        '[objects.cube]\ndisplay_name = "Cube"\nkind = "mesh"\nmesh = "cube.obj"\ntexture = "cube.png"\n'
        'mass_kg = 0.1\nsimilar_to = "gelatin_box"\n'
        f"collision = [{collision}]\n"
    )
    spec = load_object_specs([tmp_path / "cube.toml"])["cube"]
    obj = build_object_model(spec, None, name="cube")
    assert obj.geometry.height_m == pytest.approx(0.06) and obj.geometry.grasp_width_x_m == pytest.approx(0.06, abs=1e-3)
    model, data, body_id = settle_on_floor(obj)
    written = read_msh(Path(obj.file).parent / "visual.msh")
    assert list(model.mesh_vertnum) == [len(written.vertices)] == [20]  # one per (corner, texcoord) pair
    bottom_z, top_z = collision_z_range(model, data, body_id)
    assert abs(bottom_z) < 0.003 and abs(top_z - 0.06) < 0.003
    assert np.degrees(np.arccos(data.xmat[body_id, 8])) < 1.0
