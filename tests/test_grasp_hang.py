"""research/grasp_hang.py: how an object hangs in the oracle's grasp, and the power drill's pre-grasp point."""
from __future__ import annotations

import importlib.util
from pathlib import Path

import pytest
from conftest import needs_ycb

ROOT = Path(__file__).resolve().parents[1]
_spec = importlib.util.spec_from_file_location("grasp_hang", ROOT / "research" / "grasp_hang.py")
grasp_hang = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(grasp_hang)


def drill_held_at_its_centre_of_mass(tmp_path: Path) -> Path:
    """The packaged power drill's spec with its origin moved 30 mm along the handle, over its centre of mass."""
    text = (ROOT / "tasks" / "objects.toml").read_text()
    block = text[text.index("[objects.power_drill]"):text.index("# ---- unseen")]
    assert "origin_xy_m = [0.007, 0.012]" in block
    block = block.replace("[objects.power_drill]", "[objects.drill_at_com]").replace(
        "origin_xy_m = [0.007, 0.012]", "origin_xy_m = [0.007, 0.042]")
    path = tmp_path / "drill_at_com.toml"
    path.write_text(block)
    return path


@needs_ycb
def test_the_drill_held_at_its_handles_centre_swings_and_held_over_its_centre_of_mass_does_not(tmp_path):
    packaged = grasp_hang.hang("power_drill", [], [0.0], "Robotiq140Gripper")
    assert abs(packaged["centre_of_mass_in_object_frame_mm"][1]) > 25  # 30 mm along the handle from the origin
    (grasp,) = packaged["grasps"]
    assert grasp["success"] and grasp["tilt_deg"] > 15 and grasp["centre_offset_mm"] > 20
    moved = grasp_hang.hang("drill_at_com", [str(drill_held_at_its_centre_of_mass(tmp_path))], [0.0], "Robotiq140Gripper")
    assert abs(moved["centre_of_mass_in_object_frame_mm"][1]) < 2
    (level,) = moved["grasps"]
    assert level["success"] and level["tilt_deg"] < grasp["tilt_deg"] - 8
    assert level["centre_offset_mm"] < grasp["centre_offset_mm"] - 3


@pytest.mark.parametrize("yaws", ["", "0,a", "95", "-90.5"])
def test_bad_yaws_exit_with_one_line(yaws):
    with pytest.raises(SystemExit, match=r"--yaws .* must be comma-separated degrees in \[-90, 90\)"):
        grasp_hang.parse_yaws(yaws)
