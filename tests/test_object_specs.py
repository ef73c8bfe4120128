"""Object specs: the packaged set is the paper's, users add objects with no code, bad entries say why."""
from __future__ import annotations

import os
import re
import textwrap
import xml.etree.ElementTree as ET
from pathlib import Path

import pytest

from cnvae_suite.errors import CnvaeError
from cnvae_suite.objects.specs import load_object_specs

SHARED_YCB = Path(__file__).resolve().parents[2] / "shared" / "assets" / "ycb_sim"
TABLE_II = [  # the paper's Table II, in its order
    ("mustard_bottle", "Mustard bottle", "006"),
    ("tomato_soup_can", "Tomato soup can", "005"),
    ("cracker_box", "Cracker box", "003"),
    ("master_chef_can", "Master chef can", "002"),
    ("gelatin_box", "Gelatin box", "009"),
    ("pudding_box", "Pudding box", "008"),
    ("sugar_box", "Sugar box", "004"),
    ("tuna_fish_can", "Tuna fish can", "007"),
    ("potted_meat_can", "Potted meat can", "010"),
    ("power_drill", "Power drill", "035"),
]


def ycb_root() -> Path | None:
    root = Path(os.environ.get("CNVAE_YCB_ROOT") or SHARED_YCB)
    return root if root.is_dir() else None


def test_packaged_known_objects_are_table_ii_in_condition_order():
    catalog = load_object_specs()
    assert list(catalog.known) == [name for name, _, _ in TABLE_II]
    for index, (name, display_name, ycb_id) in enumerate(TABLE_II):
        spec = catalog[name]
        assert (spec.display_name, spec.ycb_id, spec.similar_to) == (display_name, ycb_id, None)
        assert catalog.condition_index(name) == index
    assert catalog.table1 == ("mustard_bottle", "tomato_soup_can")


def test_packaged_unseen_objects_are_conditioned_on_a_known_one():
    catalog = load_object_specs()
    assert len(catalog.unseen) == 5 and len(catalog) == 15
    kinds = set()
    for name in catalog.unseen:
        spec = catalog[name]
        assert spec.similar_to in catalog.known
        assert catalog.condition_index(name) == catalog.known.index(spec.similar_to)
        kinds.add(spec.kind)
    assert kinds == {"mesh", "primitive"}  # both ways of making a new object are exercised
    assert catalog["ketchup_bottle"].similar_to == "mustard_bottle"
    assert catalog["soup_can"].similar_to == "tomato_soup_can"
    assert catalog["cookie_box"].similar_to == "cracker_box"


def test_known_objects_carry_ycb_sim_mass_and_mesh_offset():
    root = ycb_root()
    if root is None:
        pytest.skip("no YCB folder: set CNVAE_YCB_ROOT (shared/assets/ycb_sim is absent)")
    catalog = load_object_specs()
    for name in catalog.known:
        spec = catalog[name]
        body_xml = next((root / "includes").glob(f"body_{spec.ycb_id}_*.xml"))
        geoms = ET.parse(body_xml).getroot().findall("geom")
        visual = next(g for g in geoms if g.get("class") == "ycb_viz")
        collision = next(g for g in geoms if g.get("class") == "ycb_col")
        assert spec.mass_kg == pytest.approx(float(collision.get("mass"))), name
        assert spec.mesh_pos_m == pytest.approx([float(v) for v in visual.get("pos").split()]), name
        euler = [float(v) for v in visual.get("euler", "0 0 0").split()]
        assert spec.mesh_euler_rad == pytest.approx(euler), name
        assert spec.mesh == f"ycb:meshes/{visual.get('mesh')}.msh"
        if collision.get("type") != "mesh":  # primitives are kept as YCB_sim has them
            assert spec.collision[0].shape == collision.get("type")
            assert spec.collision[0].size_m == pytest.approx([float(v) for v in collision.get("size").split()])


def test_unknown_object_name_lists_the_valid_ones():
    catalog = load_object_specs()
    with pytest.raises(CnvaeError, match=r"unknown object 'banana'; valid objects: mustard_bottle, .*tea_box"):
        catalog.get("banana")
    with pytest.raises(CnvaeError):
        catalog["banana"]
    assert "banana" not in catalog and "tea_box" in catalog


def write_spec(folder: Path, text: str, name: str = "my_objects.toml") -> Path:
    path = folder / name
    path.write_text(textwrap.dedent(text))
    return path


def test_a_user_file_adds_a_primitive_and_a_mesh_object(tmp_path):
    (tmp_path / "assets").mkdir()
    (tmp_path / "assets" / "mug.obj").write_text("v 0 0 0\nv 1 0 0\nv 0 1 0\nv 0 0 1\nf 1 2 3\nf 1 2 4\n")
    (tmp_path / "assets" / "mug.png").write_bytes(b"not checked until built")
    spec_file = write_spec(tmp_path, """
        [objects.tennis_ball]
        display_name = "Tennis ball"
        kind = "primitive"
        similar_to = "tomato_soup_can"
        shape = "sphere"
        size_m = [0.033]
        rgba = [0.8, 0.9, 0.2]
        mass_kg = 0.058

        [objects.mug]
        display_name = "Mug"
        kind = "mesh"
        mesh = "assets/mug.obj"
        texture = "assets/mug.png"
        collision = [{ shape = "cylinder", size_m = [0.04, 0.05], pos_m = [0, 0, 0.05] }]
        mass_kg = 0.3
        similar_to = "master_chef_can"

        [objects.cracker_box]   # replaces the packaged entry as a whole
        display_name = "Big cracker box"
        kind = "primitive"
        shape = "box"
        size_m = [0.04, 0.1, 0.12]
        mass_kg = 0.5
    """)
    catalog = load_object_specs([spec_file])
    assert catalog.unseen[-2:] == ("tennis_ball", "mug")  # appended: existing entries keep their place
    assert catalog.known == load_object_specs().known  # the condition order is unchanged
    assert catalog["tennis_ball"].rgba == (0.8, 0.9, 0.2, 1.0)
    assert catalog["mug"].asset_path("mesh", None) == tmp_path / "assets" / "mug.obj"
    assert catalog["cracker_box"].kind == "primitive" and catalog["cracker_box"].display_name == "Big cracker box"


def test_a_user_file_can_replace_the_sets(tmp_path):
    spec_file = write_spec(tmp_path, """
        [sets]
        known = ["tomato_soup_can", "mustard_bottle"]
        unseen = ["soup_can"]
    """)
    catalog = load_object_specs([spec_file])
    assert catalog.known == ("tomato_soup_can", "mustard_bottle") and catalog.unseen == ("soup_can",)
    assert catalog.condition_index("soup_can") == 0


GOOD_PRIMITIVE = """
    [objects.block]
    display_name = "Block"
    kind = "primitive"
    shape = "box"
    size_m = [0.03, 0.03, 0.03]
    mass_kg = 0.1
"""

MALFORMED = {
    "unknown field": (GOOD_PRIMITIVE + "colour = 'red'\n", "block", "colour", "unknown field"),
    "missing field": (GOOD_PRIMITIVE.replace("mass_kg = 0.1", ""), "block", "mass_kg", "missing"),
    "wrong type": (GOOD_PRIMITIVE.replace("0.1", '"heavy"'), "block", "mass_kg", "must be a number"),
    "non-positive mass": (GOOD_PRIMITIVE.replace("0.1", "0"), "block", "mass_kg", "must be > 0"),
    "non-positive scale": (GOOD_PRIMITIVE + "scale = [1, -1, 1]\n", "block", "scale", "must be > 0"),
    "bad size length": (GOOD_PRIMITIVE.replace("[0.03, 0.03, 0.03]", "[0.03]"), "block", "size_m", "3 numbers"),
    "unknown kind": (GOOD_PRIMITIVE.replace('"primitive"', '"blob"'), "block", "kind", "mesh, primitive"),
    "unknown shape": (GOOD_PRIMITIVE.replace('"box"', '"cone"'), "block", "shape", "box, cylinder, sphere"),
    "bad similar_to": (GOOD_PRIMITIVE + 'similar_to = "banana"\n', "block", "similar_to", "not a known object"),
    "rgba out of range": (GOOD_PRIMITIVE + "rgba = [2, 0, 0, 1]\n", "block", "rgba", "[0, 1]"),
    "missing mesh file": ("""
        [objects.vase]
        display_name = "Vase"
        kind = "mesh"
        mesh = "nowhere/vase.obj"
        texture = "nowhere/vase.png"
        collision = [{ shape = "box", size_m = [0.03, 0.03, 0.1], pos_m = [0, 0, 0.1] }]
        mass_kg = 0.2
    """, "vase", "mesh", "vase.obj does not exist"),
    "bad collision shape": ("""
        [objects.vase]
        display_name = "Vase"
        kind = "mesh"
        mesh = "ycb:meshes/006_mustard_bottle.msh"
        texture = "ycb:textures/006_mustard_bottle.png"
        collision = [{ shape = "cone", size_m = [0.03], pos_m = [0, 0, 0.1] }]
        mass_kg = 0.2
    """, "vase", "collision[0].shape", "must be one of"),
    "collision without size": ("""
        [objects.vase]
        display_name = "Vase"
        kind = "mesh"
        mesh = "ycb:meshes/006_mustard_bottle.msh"
        texture = "ycb:textures/006_mustard_bottle.png"
        collision = [{ shape = "box", pos_m = [0, 0, 0.1] }]
        mass_kg = 0.2
    """, "vase", "collision[0].size_m", "missing"),
    "yaw_symmetric not a flag": (GOOD_PRIMITIVE + 'yaw_symmetric = "yes"\n', "block", "yaw_symmetric", "must be true or false"),
    "sphere scaled unevenly": (GOOD_PRIMITIVE.replace('"box"', '"sphere"').replace("[0.03, 0.03, 0.03]", "[0.03]")
                               + "scale = [1, 1, 2]\n", "block", "scale", "uniform"),
}


@pytest.mark.parametrize("case", list(MALFORMED))
def test_a_malformed_entry_names_the_entry_and_the_field(tmp_path, case):
    text, entry, field, problem = MALFORMED[case]
    spec_file = write_spec(tmp_path, text)
    with pytest.raises(CnvaeError) as error:
        load_object_specs([spec_file])
    message = str(error.value)
    assert str(spec_file) in message and "\n" not in message
    assert f"object '{entry}', field '{field}'" in message, message
    assert problem in message, message


@pytest.mark.parametrize(
    "text, pattern",
    [
        ("[objects.a\nkind = 1\n", "not valid TOML"),
        ("[sets]\nknown = ['banana']\n", r"'known' names 'banana', which no \[objects.banana\] entry defines"),
        ("[sets]\nunseen = ['cracker_box']\n", "has no 'similar_to'"),
        ("[sets]\ntable1 = ['soup_can']\n", "is unseen"),
        ("[extras]\nx = 1\n", "unknown top-level table 'extras'"),
        ("[objects]\nbad-name = { kind = 'primitive' }\n", "object name 'bad-name'"),
    ],
)
def test_malformed_files_and_sets_say_what_is_wrong(tmp_path, text, pattern):
    spec_file = write_spec(tmp_path, text)
    with pytest.raises(CnvaeError, match=pattern):
        load_object_specs([spec_file])


def test_a_missing_spec_file_is_named(tmp_path):
    with pytest.raises(CnvaeError, match=re.escape(str(tmp_path / "nope.toml"))):
        load_object_specs([tmp_path / "nope.toml"])


def test_the_cans_are_yaw_symmetric_and_nothing_else_is(tmp_path):
    catalog = load_object_specs()
    symmetric = sorted(name for name in catalog.known + catalog.unseen if catalog[name].yaw_symmetric)
    assert symmetric == ["chips_can", "master_chef_can", "soup_can", "tomato_soup_can", "tuna_fish_can"]
    user = load_object_specs([write_spec(tmp_path, GOOD_PRIMITIVE + "yaw_symmetric = true\n")])
    assert user["block"].yaw_symmetric and not catalog["cracker_box"].yaw_symmetric
