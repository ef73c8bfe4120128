"""The "paper_real" object set (the paper's Table III): it loads with the paper's conditions, every
object is seen at the start, positioned by the oracle and grasped, the balls stay where they are put,
and composite entries with bad fields say which one."""
from __future__ import annotations

import textwrap
import xml.etree.ElementTree as ET
from pathlib import Path

import numpy as np
import pytest
from conftest import needs_ycb

from cnvae_suite.envs import PreGraspGrasping
from cnvae_suite.envs.pregrasp_positioning import eye_in_hand_image
from cnvae_suite.errors import CnvaeError
from cnvae_suite.objects.mjcf import build_object_model
from cnvae_suite.objects.specs import load_object_specs, object_set_file
from cnvae_suite.policies.oracle import OraclePolicy

pytestmark = needs_ycb

SET_FILE = object_set_file("paper_real")
CATALOG = load_object_specs([SET_FILE])
TABLE_III_KNOWN = [  # (name, display name, YCB id or None for a proxy), in the table's order
    ("mustard_bottle", "Mustard bottle", "006"),
    ("chocolate_box", "Chocolate box", "008"),
    ("string", "String (proxy)", None),
    ("tomato_soup_can", "Tomato soup can", "005"),
    ("baseball", "Baseball (proxy)", None),
    ("sugar_box", "Sugar box", "004"),
    ("pringles", "Pringles (proxy)", None),
    ("cracker_box", "Cracker box", "003"),
    ("screwdriver", "Screwdriver (proxy)", None),
    ("lock", "Lock (proxy)", None),
]
TABLE_III_UNSEEN = {  # name -> the paper's condition
    "tennis_ball": "baseball",
    "chip_star": "pringles",
    "pringles_b": "pringles",
    "soup_can": "tomato_soup_can",
    "cookie_box": "tomato_soup_can",
}
ALL_OBJECTS = [name for name, _, _ in TABLE_III_KNOWN] + list(TABLE_III_UNSEEN)
BALLS = ["baseball", "tennis_ball"]


def test_the_set_is_table_iii_with_the_papers_conditions():
    assert list(CATALOG.known) == [name for name, _, _ in TABLE_III_KNOWN]
    assert {name: CATALOG[name].similar_to for name in CATALOG.unseen} == TABLE_III_UNSEEN
    for index, (name, display_name, ycb_id) in enumerate(TABLE_III_KNOWN):
        spec = CATALOG[name]
        assert (spec.display_name, spec.ycb_id, spec.similar_to) == (display_name, ycb_id, None)
        assert (spec.kind == "mesh") == (ycb_id is not None), name
        assert CATALOG.condition_index(name) == index
    for name, condition in TABLE_III_UNSEEN.items():
        spec = CATALOG[name]
        assert CATALOG.condition_index(name) == CATALOG.known.index(condition)
        assert spec.display_name.endswith(" (proxy)") == (spec.kind != "mesh"), name
    assert CATALOG.table1 == ("mustard_bottle", "tomato_soup_can")


def test_an_unknown_object_set_lists_the_allowed_ones():
    with pytest.raises(CnvaeError, match=r"unknown object set 'paper_sim'; allowed: paper_real$"):
        object_set_file("paper_sim")


def empty_table_image(env: PreGraspGrasping) -> np.ndarray:
    """The eye-in-hand view at the home pose with the object moved far out of view."""
    env.reset(start_offset_xy_m=(0.0, 0.0))
    env.place_object(env.home_pos_world[:2] + np.array([0.5, 0.5]))
    return env.render_eye_in_hand(64, 64).astype(int)


def differing_pixels(image: np.ndarray, empty: np.ndarray, tolerance: int = 8) -> np.ndarray:
    """Pixels where `image` is not the empty table."""
    return np.abs(image.astype(int) - empty).max(axis=2) > tolerance


def touches_the_border(mask: np.ndarray) -> bool:
    return bool(mask[0].any() or mask[-1].any() or mask[:, 0].any() or mask[:, -1].any())


def run_oracle(env: PreGraspGrasping, obs: dict) -> dict:
    """Position with the oracle until it stops (at most the horizon); returns the last info."""
    policy = OraclePolicy(env.controller.max_step_m)
    info: dict = {}
    for _ in range(env.horizon):
        obs, _, _, info = env.step(policy(obs))
        if policy.done(obs):
            break
    return info


def make_env(name: str, **kwargs) -> PreGraspGrasping:
    return PreGraspGrasping(object=name, objects_file=SET_FILE, seed=11, **kwargs)


@pytest.mark.parametrize("name", ALL_OBJECTS)
def test_object_is_in_view_then_positioned_and_grasped(name):
    env = make_env(name, camera_heights=64, camera_widths=64)
    try:
        empty = empty_table_image(env)
        obs = env.reset()  # a random start, 70 to 120 mm from the target
        blob = differing_pixels(eye_in_hand_image(obs), empty)
        assert blob.sum() > 10, f"{name} is not seen at the start"
        assert not touches_the_border(blob), f"{name} is not fully inside the frame at the start"
        info = run_oracle(env, obs)
        assert info["pregrasp_success"] and info["pregrasp_error_m"] < 0.005, (name, info["pregrasp_error_m"])
        result = env.grasp()
        assert result["grasp_success"], (name, result)
    finally:
        env.close()


@pytest.mark.parametrize("name", BALLS)
def test_a_ball_stays_where_it_was_placed(name):
    """At rest it must not move (< 1 mm in 20 control steps); pushed at 0.1 m/s it stops within 1 mm
    (the hidden contact patch: a bare sphere would roll on)."""
    env = make_env(name, use_camera_obs=False, has_offscreen_renderer=False)
    try:
        env.reset()
        placed = env.object_pos().copy()
        for _ in range(20):
            env.step(np.zeros(2))
        assert np.linalg.norm(env.object_pos() - placed) < 0.001
        env.reset(start_offset_xy_m=(0.1, 0.0))
        placed = env.object_pos().copy()
        env.sim.data.set_joint_qvel(env.object_joint, np.array([0.1, 0.0, 0.0, 0.0, 0.0, 0.0]))
        env.advance(20)
        assert np.linalg.norm(env.object_pos()[:2] - placed[:2]) < 0.001
        assert np.linalg.norm(env.sim.data.get_joint_qvel(env.object_joint)) < 1e-3
    finally:
        env.close()


def test_composite_parts_become_collision_visual_and_seam_geoms(tmp_path, monkeypatch):
    monkeypatch.setenv("CNVAE_CACHE_DIR", str(tmp_path))
    obj = build_object_model(CATALOG["baseball"], None, name="ball")
    geoms = ET.parse(obj.file).getroot().findall("./worldbody/body/body[@name='object']/geom")
    by_group = {group: [g for g in geoms if g.get("group") == group] for group in ("0", "1")}
    assert [g.get("type") for g in by_group["0"]] == ["sphere", "box"]  # the ball and its hidden patch
    seam = [g for g in by_group["1"] if g.get("name").startswith("seam")]
    assert len(by_group["1"]) == 1 + len(seam) and len(seam) > 10  # no visual for the patch
    assert sum(float(g.get("mass")) for g in by_group["0"]) == pytest.approx(0.145, rel=1e-4)
    geometry = build_object_model(CATALOG["screwdriver"], None).geometry
    # the hexagonal handle lies on a flat: 30 mm high, 34.6 mm across its corners, origin at its centre
    assert geometry.height_m == pytest.approx(0.030, abs=1e-4)
    assert geometry.grasp_width_x_m == pytest.approx(0.0346, abs=2e-4)
    assert geometry.bounds_min_m[1] == pytest.approx(-0.05, abs=1e-4)


COMPOSITE = """
    [objects.thing]
    display_name = "Thing"
    kind = "composite"
    mass_kg = 0.1
    parts = [{ shape = "sphere", size_m = [0.03], pos_m = [0, 0, 0.03] }]
"""
BAD_COMPOSITES = {
    "no parts": ("parts = [{", "parts = [] #", "parts", "non-empty list"),
    "unknown part field": ("pos_m = [0, 0, 0.03]", "pos_m = [0, 0, 0.03], colour = 1", "parts[0].colour", "unknown"),
    "unknown shape": ('"sphere"', '"cone"', "parts[0].shape", "capsule"),
    "bad size": ("size_m = [0.03]", "size_m = [0.03, 0.01]", "parts[0].size_m", "1 numbers"),
    "missing pos": (", pos_m = [0, 0, 0.03]", "", "parts[0].pos_m", "missing"),
    "bad euler": ("pos_m = [0, 0, 0.03]", "pos_m = [0, 0, 0.03], euler_rad = [1]", "parts[0].euler_rad", "3 numbers"),
    "bad role": ("pos_m = [0, 0, 0.03]", 'pos_m = [0, 0, 0.03], role = "ghost"', "parts[0].role", "solid, visual"),
    "nothing collides": ("pos_m = [0, 0, 0.03]", 'pos_m = [0, 0, 0.03], role = "visual"', "parts", "no part collides"),
    "bad part rgba": ("pos_m = [0, 0, 0.03]", "pos_m = [0, 0, 0.03], rgba = [2, 0, 0]", "parts[0].rgba", "[0, 1]"),
    "seam on a box": ('"sphere", size_m = [0.03]', '"box", size_m = [0.03, 0.03, 0.03]', "parts[0].seam_rgba",
                      "visible sphere"),
    "bad seam width": ("pos_m = [0, 0, 0.03]", "pos_m = [0, 0, 0.03], seam_rgba = [1, 0, 0], seam_width_m = 0",
                       "parts[0].seam_width_m", "> 0"),
    "uneven scale": ("mass_kg = 0.1", "mass_kg = 0.1\nscale = [1, 1, 2]", "scale", "uniform"),
}


@pytest.mark.parametrize("case", list(BAD_COMPOSITES))
def test_a_malformed_composite_names_the_entry_and_the_field(tmp_path, case):
    old, new, field, problem = BAD_COMPOSITES[case]
    text = textwrap.dedent(COMPOSITE)
    if case == "seam on a box":
        text = text.replace("pos_m = [0, 0, 0.03]", "pos_m = [0, 0, 0.03], seam_rgba = [1, 0, 0]")
    assert old in text, case
    path = Path(tmp_path, "bad.toml")
    path.write_text(text.replace(old, new))
    with pytest.raises(CnvaeError) as error:
        load_object_specs([path])
    message = str(error.value)
    assert "\n" not in message and str(path) in message
    assert f"object 'thing', field '{field}'" in message and problem in message, message
