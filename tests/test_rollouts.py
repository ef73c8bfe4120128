"""Why methods fail: which cell and methods a factor's rollouts show, and the sheet they are drawn on."""
from __future__ import annotations

import numpy as np
import pandas as pd
from PIL import Image

from cnvae_suite.bench.experiments.rollouts import differing_cells
from cnvae_suite.bench.report.rollout_sheet import LABEL_WIDTH, TILE, Rollout, key_frames, rollout_sheet, succeeded


def long_table(rates: dict[tuple[str, int, str], float], task: str = "positioning") -> pd.DataFrame:
    return pd.DataFrame([{"factor": f, "level": lv, "method": m, "task": task, "rate_10mm": r, "rate_grasp": r}
                         for (f, lv, m), r in rates.items()])


def test_the_cell_is_the_first_level_where_image_methods_differ_its_weakest_failing_its_strongest_succeeding():
    long = long_table({("fog", 2, "a"): 1.0, ("fog", 2, "b"): 1.0, ("fog", 3, "a"): 0.4, ("fog", 3, "b"): 0.9,
                       ("fog", 3, "oracle"): 0.0, ("fog", 1, "a"): 0.5, ("fog", 1, "b"): 0.5,
                       ("fog", 4, "a"): 0.2, ("fog", 4, "b"): 0.2})
    assert differing_cells(long, "fog", ["a", "b"]) == [(3, "a", "b"), (4, "a", None), (1, "a", None)]  # 2 ties at 100%
    alike = long_table({("ice", 2, "a"): 0.5, ("ice", 2, "b"): 0.5, ("ice", 3, "a"): 1.0, ("ice", 3, "b"): 1.0},
                       task="grasping")
    assert differing_cells(alike, "ice", ["a", "b"]) == [(2, "a", None)]  # all fail alike: a failing one alone
    clean = long_table({("fog", 2, "a"): 1.0, ("fog", 2, "b"): 1.0})
    assert differing_cells(clean, "fog", ["a", "b"]) == []


def test_success_is_ten_millimetres_for_positioning_and_the_grasp_for_grasping():
    assert succeeded({"final_error_m": 0.009}) and not succeeded({"final_error_m": 0.011})
    assert not succeeded({"final_error_m": 0.001, "grasp_success": False, "success": False})


def test_key_frames_are_start_middle_and_end_with_the_error_at_each():
    frames = [np.full((64, 64, 3), i, np.uint8) for i in range(7)]
    shots = key_frames(frames, [0.07, 0.06, 0.05, 0.04, 0.03, 0.02, 0.01])
    assert [int(f[0, 0, 0]) for f, _ in shots] == [0, 3, 6] and [e for _, e in shots] == [0.07, 0.04, 0.01]
    assert key_frames([], []) == []


def test_the_sheet_has_a_row_per_factor_and_two_rollouts_of_three_frames(tmp_path):
    frames = [np.full((64, 64, 3), 90, np.uint8)] * 5
    row = {"error_trace_m": [0.08, 0.05, 0.03, 0.02, 0.02], "final_error_m": 0.02, "success": False}
    good = {"error_trace_m": [0.08, 0.02, 0.01, 0.004, 0.002], "final_error_m": 0.002, "success": True}
    rollouts = [Rollout("fog", 2, [("a", row, frames), ("b", good, frames)]),
                Rollout("glare", None, [], note="every image method did equally at every level")]
    path = rollout_sheet(rollouts, tmp_path / "rollouts.jpg")
    with Image.open(path) as sheet:
        assert sheet.format == "JPEG" and sheet.width >= LABEL_WIDTH + 6 * TILE and sheet.height >= 2 * TILE
        pixels = np.asarray(sheet.convert("L"), dtype=float)
    assert pixels[:, LABEL_WIDTH:LABEL_WIDTH + 3 * TILE].std() > 10  # frames and their labels are drawn
