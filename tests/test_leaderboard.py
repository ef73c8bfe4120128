"""The leaderboard: one row per method from a results folder's Tables II/III and stress suite, ranked."""
from __future__ import annotations

import json

import pandas as pd
import pytest

from cnvae_suite.bench.report.leaderboard import leaderboard_table, write_leaderboard
from cnvae_suite.bench.report.stress_report import long_table
from cnvae_suite.bench.report.tables import TIGHT_THRESHOLDS_MM, grasping_table, positioning_table
from cnvae_suite.errors import CnvaeError

# method -> (final error mm of its clean trials, its error under every perturbed stress cell or per factor)
METHODS = {"oracle": (0.3, 0.3), "blob": (0.8, 3.0), "cnvae": (0.5, 40.0),
           "cnvae.robust": (0.5, {"light_intensity": 3.0, "table_texture": 3.0, "camera_tilt": 40.0})}
FACTORS = ("light_intensity", "table_texture", "camera_tilt")


def rows_of(method: str, error_mm: float, task: str, object_set: str = "known", n: int = 4, **extra) -> list[dict]:
    name = "mustard_bottle" if object_set == "known" else "soup_can"
    return [{"method": method, "trial_id": f"{task}/{object_set}/{name}/{i}", "task": task, "object_name": name,
             "object_set": object_set, "condition": "mustard_bottle", "success": error_mm < 70,
             "final_error_m": error_mm / 1000, **extra} for i in range(n)]


def write_results(folder, methods, positioning, grasping, stress, factors, levels) -> None:
    """Tables II and III and a stress run's long table and sidecar in `folder`, as the benchmark and stress write them."""
    display = {"mustard_bottle": "Mustard bottle", "soup_can": "Soup can"}
    positioning_table(positioning, list(methods), display, ["mustard_bottle"],
                      thresholds_mm=TIGHT_THRESHOLDS_MM).to_csv(folder / "table2_positioning.csv", index=False)
    grasping_table(grasping, display, ["mustard_bottle"], ["soup_can"], methods=list(methods),
                   thresholds_mm=TIGHT_THRESHOLDS_MM).to_csv(folder / "table3_grasping.csv", index=False)
    (folder / "stress").mkdir()
    long_table(stress, factors, levels, list(methods), 70.0).to_csv(folder / "stress" / "stress_long.csv", index=False)
    (folder / "stress" / "stress.json").write_text(json.dumps({"git_commit": "abc1234", "git_dirty": False}))


@pytest.fixture
def results(tmp_path):
    positioning, grasping, stress = [], [], []
    for method, (clean, perturbed) in METHODS.items():
        positioning += rows_of(method, clean, "positioning")
        grasping += rows_of(method, clean, "grasping") + rows_of(method, clean, "grasping", "unseen")
        stress += [{**row, "factor": "none", "level": 0} for row in rows_of(method, clean, "positioning")]
        for factor in FACTORS:
            error = perturbed[factor] if isinstance(perturbed, dict) else perturbed
            for level in (1, 2, 3):
                stress += [{**row, "factor": factor, "level": level, "trial_id": f"{factor}/{level}/{row['trial_id']}"}
                           for row in rows_of(method, error, "positioning")]
    write_results(tmp_path, METHODS, positioning, grasping, stress, FACTORS, (0, 1, 2, 3))
    return tmp_path


def test_the_leaderboard_ranks_by_the_stress_factors_then_clean_success(results):
    board, sources = leaderboard_table(results)
    # the oracle reads the true state: it ranks first in its own tier, after the image methods
    assert list(board["method"]) == ["blob", "cnvae.robust", "cnvae", "oracle"]
    assert list(board["tier"]) == ["image", "image", "image", "privileged"] and list(board["rank"]) == [1, 2, 3, 1]
    cnvae = board.set_index("method").loc["cnvae"]
    assert cnvae["clean_below_10_mm"] == "4/4" and cnvae["grasp_known"] == "4/4" and cnvae["grasp_unseen"] == "4/4"
    assert cnvae["stress_heldout_L1_2_pct"] == 0.0 and cnvae["stress_L3_4_pct"] == 0.0
    assert board.set_index("method").loc["blob", "stress_heldout_L1_2_pct"] == 100.0
    # the robust model's training randomized light and table (augment level 2); camera tilt it never saw
    robust = board.set_index("method").loc["cnvae.robust"]
    assert robust["stress_seen_L1_2_pct"] == 100.0 and robust["stress_heldout_L1_2_pct"] == 0.0
    assert robust["stress_all_L1_2_pct"] == pytest.approx(200 / 3) and robust["worst_factor_L1_2"] == "camera_tilt 0%"
    assert sources["stress/stress.json"]["git_commit"] == "abc1234"


def board_row(method: str, clean_70: str, stress: float | None, error_mm: float, clean_10_pct: float = 100.0) -> dict:
    nan = float("nan")
    return {"method": method, "title": method, "clean_below_70_mm": clean_70, "clean_below_10_mm_pct": clean_10_pct,
            "clean_error_mm": f"{error_mm:.2f}", "stress_all_L1_2_pct": nan if stress is None else stress,
            "stress_heldout_L1_2_pct": nan if stress is None else stress}


def test_a_method_that_does_nothing_ranks_last_and_missing_stress_ranks_after_the_ones_that_ran():
    from cnvae_suite.bench.report.leaderboard import ranked

    board = ranked(pd.DataFrame([
        board_row("do_nothing", "0/15", 0.0, 100.0, clean_10_pct=0.0),  # fails nothing it never tried
        board_row("no_stress", "15/15", None, 1.0),
        board_row("noisy_oracle", "15/15", 100.0, 8.7),
        board_row("oracle", "15/15", 100.0, 0.26),
        board_row("half", "7/15", 90.0, 30.0),
        board_row("learned", "14/15", 60.0, 3.0),
    ]))
    assert list(board["method"]) == ["oracle", "noisy_oracle", "learned", "no_stress", "half", "do_nothing"]
    assert list(board["rank"]) == [1, 2, 3, 4, 5, 6]
    standing = dict(zip(board["method"], board["standing"]))
    assert standing["oracle"] == "" and standing["no_stress"] == "stress not run"
    assert standing["do_nothing"] == "clean < 90% within 70 mm"


def test_the_shipped_board_ranks_stay_last_and_a_do_nothing_row_after_it():
    from pathlib import Path

    from cnvae_suite.bench.report.leaderboard import ranked

    shipped = Path(__file__).resolve().parents[1] / "results"
    board, _ = leaderboard_table(shipped)
    image = board[board["tier"] == "image"]
    assert image["method"].iloc[-1] == "stay" and board.set_index("method").loc["oracle", "tier"] == "privileged"
    nothing = board[board["method"] == "stay"].assign(method="do_nothing")  # never moves, so no stress cell fails it
    again = ranked(pd.concat([board, nothing.assign(stress_all_L1_2_pct=100.0, stress_heldout_L1_2_pct=100.0)],
                             ignore_index=True))
    again_image = again[again["tier"] == "image"]
    assert set(again_image["method"].iloc[-2:]) == {"stay", "do_nothing"} and len(again) == len(board) + 1
    assert set(again_image["rank"].iloc[-2:]) == {len(image), len(image) + 1}


def test_the_leaderboard_files_carry_the_command_and_a_missing_input_is_named(results, tmp_path):
    paths = write_leaderboard(results, ["cnvae-suite", "leaderboard"])
    text = " ".join(paths["md"].read_text().split())
    assert "| 1 | image | Blob servoing (no learning)" in text and "| 1 | privileged | Oracle (true state)" in text
    assert json.loads(paths["json"].read_text())["command_line"] == "cnvae-suite leaderboard"
    assert len(pd.read_csv(paths["csv"])) == 4 and paths["png"].stat().st_size > 0
    (results / "stress" / "stress_long.csv").unlink()
    with pytest.raises(CnvaeError, match="stress_long.csv, which does not exist"):
        leaderboard_table(results)


def test_the_leaderboard_quotes_the_error_spread_over_data_seeds_where_table_ii_has_one(results):
    from cnvae_suite.bench.engine.methods import registered_title
    from cnvae_suite.bench.report.leaderboard import leaderboard_markdown

    table2 = pd.read_csv(results / "table2_positioning.csv")
    column = f"{registered_title('cnvae')}: Error over data seeds (x10^-3 m)"
    table2[column] = ["0.49 ± 0.06 (3 data seeds)" if obj == "Total" else "" for obj in table2["Object"]]
    table2.to_csv(results / "table2_positioning.csv", index=False)
    board = leaderboard_table(results)[0].set_index("method")
    assert board.loc["cnvae", "clean_error_data_seeds"] == "0.49 ± 0.06"
    assert board.loc["oracle", "clean_error_data_seeds"] == "-"  # a run or method without data seeds
    assert "| 0.49 ± 0.06 " in leaderboard_markdown(board.reset_index())


def pose_rows(method: str, outcomes: list[tuple[float, float]], task: str = "positioning", name: str = "cracker_box") -> list[dict]:
    """4-DoF rows: (planar error mm, yaw error deg) per trial, height on the spot."""
    return [{"method": method, "trial_id": f"{task}/known/{name}/{i}", "task": task, "object_name": name, "object_set": "known",
             "success": error_mm < 70 and abs(yaw) < 15, "final_error_m": error_mm / 1000, "yaw_error_deg": yaw,
             "height_error_m": 0.001, "yaw_scored": True} for i, (error_mm, yaw) in enumerate(outcomes)]


def test_the_4dof_board_ranks_by_tight_pose_success_and_the_command_writes_it_beside_the_leaderboard(results):
    from cnvae_suite.bench.report.fourdof_tables import grasping_table_4dof, positioning_table_4dof
    from cnvae_suite.bench.report.leaderboard_4dof import leaderboard_4dof_table
    from cnvae_suite.cli import main

    assert main(["leaderboard", "--results", str(results)]) == 0
    assert not (results / "leaderboard_4dof.md").exists()  # no 4-DoF run in the folder: no 4-DoF board
    outcomes = {"oracle.4dof": [(0.2, 0.0)] * 4, "cnvae.4dof": [(1.0, 1.0), (2.0, 2.0), (30.0, 8.0), (90.0, 1.0)],
                "nvae.4dof": [(1.0, 6.0), (2.0, 7.0), (3.0, 8.0), (4.0, 1.0)]}
    rows = [row for method, trials in outcomes.items() for row in pose_rows(method, trials) + pose_rows(method, trials, "grasping")]
    methods, display = list(outcomes), {"cracker_box": "Cracker box"}
    positioning_table_4dof(rows, methods, display, ["cracker_box"]).to_csv(results / "table2_4dof.csv", index=False)
    grasping_table_4dof(rows, methods, display, ["cracker_box"], {"cracker_box": [66, 160]}).to_csv(results / "table3_4dof.csv", index=False)
    board = leaderboard_4dof_table(results)[0]
    assert list(board["method"]) == ["oracle.4dof", "cnvae.4dof", "nvae.4dof"]  # tight 4, 2, 1 of 4
    cnvae = board.set_index("method").loc["cnvae.4dof"]
    assert (cnvae["pose"], cnvae["tight"], cnvae["grasp_elongated"]) == ("3/4", "2/4", "3/4")
    assert cnvae["tight_ci"] == "15.0-85.0%" and cnvae["grasp_2f85"] == "-"  # the run grasped with no 2F-85
    grasps_2f85 = [{**row, "task": "grasping_2f85", "success": method != "nvae.4dof"}
                   for method, trials in outcomes.items() for row in pose_rows(method, trials)]
    grasping_table_4dof(grasps_2f85, methods, display, ["cracker_box"], {"cracker_box": [66, 160]},
                        task="grasping_2f85").to_csv(results / "table3_4dof_2f85.csv", index=False)
    board = leaderboard_4dof_table(results)[0].set_index("method")
    assert board.loc["cnvae.4dof", "grasp_2f85"] == "4/4" and board.loc["nvae.4dof", "grasp_2f85"] == "0/4"
    assert main(["leaderboard", "--results", str(results), "--overwrite"]) == 0
    text = (results / "leaderboard_4dof.md").read_text()
    assert "Conditional NewtonianVAE 4-DoF" in text and "2/4 [15.0-85.0%]" in text
    assert json.loads((results / "leaderboard_4dof.json").read_text())["command_line"].startswith("cnvae-suite leaderboard")


def test_factors_the_pixel_ceiling_fails_are_calibration_shown_apart_and_left_out_of_the_headline(tmp_path):
    from cnvae_suite.bench.report.leaderboard import calibration_factors, leaderboard_markdown

    positioning, grasping, stress = [], [], []
    # camera_tilt moves what the image shows: the pixel ceiling ends off like every image method
    errors = {"pixel_oracle": (0.3, {"light_intensity": 0.3, "camera_tilt": 12.0}),
              "cnvae": (0.5, {"light_intensity": 3.0, "camera_tilt": 12.0})}
    for method, (clean, perturbed) in errors.items():
        positioning += rows_of(method, clean, "positioning")
        grasping += rows_of(method, clean, "grasping") + rows_of(method, clean, "grasping", "unseen")
        stress += [{**row, "factor": "none", "level": 0} for row in rows_of(method, clean, "positioning")]
        for factor, error in perturbed.items():
            for level in (1, 2):
                stress += [{**row, "factor": factor, "level": level, "trial_id": f"{factor}/{level}/{row['trial_id']}"}
                           for row in rows_of(method, error, "positioning")]
    write_results(tmp_path, errors, positioning, grasping, stress, ("light_intensity", "camera_tilt"), (0, 1, 2))
    long = pd.read_csv(tmp_path / "stress" / "stress_long.csv")
    assert calibration_factors(long) == ("camera_tilt",)
    board, _ = leaderboard_table(tmp_path)
    cnvae = board.set_index("method").loc["cnvae"]
    assert cnvae["stress_all_L1_2_pct"] == 100.0 and cnvae["stress_calibration_L1_2_pct"] == 0.0
    assert cnvae["worst_factor_L1_2"] == "light_intensity 100%" and cnvae["calibration_factors"] == "camera_tilt"
    assert "not in the stress means): camera_tilt." in leaderboard_markdown(board)
    assert calibration_factors(long[long["method"] != "pixel_oracle"]) == ()  # no ceiling rows: none labelled



def test_the_test_suite_is_the_headline_and_a_method_without_its_cells_ranks_after_those_with_them(results):
    from cnvae_suite.bench.report.leaderboard import leaderboard_view

    # the held-out suite reverses the dev-suite order: blob breaks on a grey table, the robust model holds
    test_errors = {"blob": 40.0, "cnvae.robust": 3.0, "cnvae": 40.0, "oracle": 0.3}
    stress = []
    for method, error in test_errors.items():
        stress += [{**row, "factor": "none", "level": 0} for row in rows_of(method, 0.5, "positioning")]
        if method == "cnvae":
            continue  # its test cells were never run
        for level in (1, 2):
            stress += [{**row, "factor": "table_grey", "level": level, "trial_id": f"table_grey/{level}/{row['trial_id']}"}
                       for row in rows_of(method, error, "positioning")]
    (results / "stress_test").mkdir()
    long_table(stress, ("table_grey",), (0, 1, 2), list(test_errors), 70.0).to_csv(
        results / "stress_test" / "stress_long.csv", index=False)
    (results / "stress_test" / "stress.json").write_text(json.dumps({"git_commit": "def5678", "git_dirty": False}))
    board, sources = leaderboard_table(results)
    assert list(board["method"]) == ["cnvae.robust", "blob", "cnvae", "oracle"]
    mine = board.set_index("method")
    assert mine.loc["cnvae.robust", "test_L1_2_pct"] == 100.0 and mine.loc["blob", "test_L1_2_pct"] == 0.0
    assert mine.loc["cnvae", "standing"] == "stress not run" and mine.loc["blob", "test_worst_factor_L1_2"] == "table_grey 0%"
    assert mine.loc["cnvae.robust", "test_factors_held"] == "1/1" and mine.loc["blob", "test_factors_held"] == "0/1"
    assert mine.loc["cnvae.robust", "test_L1_2_ci"] == "67.6-100.0%"  # 4 of 4 trials at each level: 8/8 pooled
    assert sources["stress_test/stress.json"]["git_commit"] == "def5678"
    view = leaderboard_view(board).set_index(board["method"])
    assert view.loc["cnvae", "Test L1-2 (%)"] == "not run" and view.loc["blob", "Dev L1-2, all (%)"] == "100"
