"""One leaderboard that ranks every method: clean positioning and grasping beside the stress suite.

Built only from files a benchmark and a stress run wrote into a results folder: Table II's and
Table III's csv (the "Total", "Known total" and "Unseen total" rows, each method's column by its
registered title) and the stress suite's ``stress_long.csv``. Per method: known-object successes
within 5, 10 and 70 mm with the mean error over successes; Table III known / unseen; and over the
image-side stress factors (what the camera sees: lighting, table, camera, image, object
appearance, distractors) the mean success within 10 mm at levels 1-2 (all of them, then split
into the factors the method's training randomized, ``world_model.augment.SEEN_FACTORS`` of its
``engine.methods.training_augment`` level, and those it never saw) and at levels 3-4 (blank for a
method the stress run did not include: "not run"), and its worst factor at levels 1-2. Ranked by
:data:`RANK_RULE` (:func:`ranked`); Wilson 95% CIs on the pooled counts.
"""
from __future__ import annotations

import json
import math
import re
from pathlib import Path
from typing import Any, Iterable, Mapping

import matplotlib
import numpy as np
import pandas as pd

from cnvae_suite.bench.engine.methods import registered_methods, registered_privileged, registered_title, training_augment
from cnvae_suite.bench.report.provenance import run_metadata
from cnvae_suite.bench.report.stats import wilson_interval
from cnvae_suite.bench.report.tables import ERROR_MM, SUCCESSES, write_table
from cnvae_suite.envs.perturbations import factor_of
from cnvae_suite.errors import CnvaeError
from cnvae_suite.io_utils import write_png_atomic
from cnvae_suite.world_model.augment import SEEN_FACTORS

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402  (after the headless backend is chosen)

IMAGE_SIDE_GROUPS = ("lighting", "table", "camera", "image", "object_appearance", "distractor")


def is_image_side(name: str) -> bool:
    """Whether a stress factor, built-in or a user's ``module:attribute``, changes what the camera sees (its group)."""
    try:
        return factor_of(name).group in IMAGE_SIDE_GROUPS
    except CnvaeError:
        return False
STEM = "leaderboard"
BOARD_FILES = tuple(f"{STEM}.{ext}" for ext in ("csv", "md", "json", "png"))
# The ranking rule (:func:`ranked`). A method must first position: below CLEAN_GATE_PCT clean success
# within the task's threshold it ranks after every method above it, however its stress cells came out
# (a method that never moves fails no perturbation, since it does nothing a perturbation can spoil).
# Then a method whose stress cells ran ranks before one whose did not ("not run"). Then the test suite,
# every image-side factor of the development suite, the ones of those its training did not randomize (a
# robust model's set is smaller) and clean success within 10 mm, higher first; ties by the clean mean
# error, lower first.
CLEAN_GATE_PCT = 90.0
# The headline is the held-out test suite (stress_test/, envs/heldout_suite.py); a board without one ranks by
# the development suite (stress/) alone.
TEST_SUITE_FOLDER = "stress_test"
HEADLINE = "test_L1_2_pct"
SORTED_BY = [HEADLINE, "stress_all_L1_2_pct", "stress_heldout_L1_2_pct", "clean_below_10_mm_pct"]
# The pixel ceiling: where it fails, a factor is one of calibration, shown apart and left out of the headline.
PIXEL_CEILING = "pixel_oracle"
PIXEL_CEILING_HOLDS = 0.95
AIM_RATE = 0.9  # a test factor a method holds: at least this share within 10 mm at levels 1-2 (the benchmark's aim)
TIERS = ("image", "privileged")  # a method that reads the object's true state ranks in its own tier, after the image methods
RANK_RULE = (f"Ranked within each tier (image methods, then privileged ones that read the object's true state, the "
             f"oracle's tier): methods with at least {CLEAN_GATE_PCT:.0f}% clean success within the task's threshold (70 mm) "
             "first, then the rest; within each, methods whose stress cells ran before those whose did not ('not run'); "
             "then by the held-out test suite's mean at levels 1-2 (the headline), the development suite's image-side "
             "mean at levels 1-2, its part the method's training did not randomize, and clean success within 10 mm "
             "(higher first); ties by the clean mean error (lower first).")
NOTE = ("Clean: Table II, known objects, every training and data seed pooled [95% Wilson CI]; 'Error over data "
        "seeds': the mean error's mean ± std over data seeds (each one's first training seed); grasps: Table III "
        "(strict rule) with the 2F-140 (known / unseen) and the 2F-85 (its objects). "
        "Test suite (the headline): mean success within 10 mm over the 14 held-out factors (envs/heldout_suite.py, "
        "designed apart from every training recipe; levels set by image distance) at levels 1-2 and 3-4, and how many "
        "of its factors the method holds (at least 90% within 10 mm at levels 1-2, the benchmark's aim). "
        "Dev suite: the same over the development suite's image-side factors (lighting, table, camera, image, object "
        "appearance, distractors); 'seen' are the factors the method's training randomized, 'unseen' the rest. "
        + RANK_RULE)


def leaderboard_table(results_dir: Path, titles: Mapping[str, str] | None = None, privileged: Iterable[str] = (),
                      calibration: tuple[str, ...] | None = None) -> tuple[pd.DataFrame, dict[str, Any]]:
    """(the leaderboard, the sources it read with their commits); CnvaeError naming a missing file.

    One row per method of `titles` (name -> its column title in the tables; default: every registered
    method) that Table II has a column for. A method is in the privileged tier when it is registered so or named
    in `privileged` (engine/observations.py). `calibration`: the factors left out of the stress means (default:
    :func:`calibration_factors` of this folder's stress run).
    """
    table2 = read_table_csv(results_dir / "table2_positioning.csv")
    table3 = read_table_csv(results_dir / "table3_grasping.csv")
    table3_2f85 = read_table_csv(results_dir / "table3_grasping_2f85.csv") if (results_dir / "table3_grasping_2f85.csv").exists() else None
    stress = read_table_csv(results_dir / "stress" / "stress_long.csv")
    test_path = results_dir / TEST_SUITE_FOLDER / "stress_long.csv"
    test = read_table_csv(test_path) if test_path.exists() else None
    if titles is None:
        titles = {method: registered_title(method) for method in registered_methods()}
    if calibration is None:
        calibration = calibration_factors(stress) + (calibration_factors(test) if test is not None else ())
    calibration = tuple(calibration)
    lines = [{**_row(method, title, table2, table3, table3_2f85, stress, calibration),
              **_test_row(method, test, calibration),
              "tier": TIERS[1] if method in set(privileged) or registered_privileged(method) else TIERS[0]}
             for method, title in titles.items() if f"{title}: {SUCCESSES}" in table2]
    board = ranked(pd.DataFrame(lines))
    read = ("table2_positioning.json", "table3_grasping.json", *(("table3_grasping_2f85.json",) if table3_2f85 is not None
                                                                  else ()), "stress/stress.json",
            *((f"{TEST_SUITE_FOLDER}/stress.json",) if test is not None else ()))
    sources = {name: source_commit(results_dir / name) for name in read}
    return board, sources


def ranked(board: pd.DataFrame) -> pd.DataFrame:
    """`board`'s rows in the order of :data:`RANK_RULE`, numbered from 1 in "rank", with each row's "standing"
    ("" where it passed the gate and its stress cells ran, else why it ranks below those)."""
    board = board.drop(columns=["rank", "standing"], errors="ignore").reset_index(drop=True)
    if "tier" not in board:
        board["tier"] = TIERS[0]
    if board.empty:
        return board.assign(rank=pd.Series(dtype=int), standing=pd.Series(dtype=str))
    passed = board["clean_below_70_mm"].map(_percent_of_count) >= CLEAN_GATE_PCT
    has_test = HEADLINE in board and board[HEADLINE].notna().any()
    ran = board[HEADLINE].notna() if has_test else board["stress_all_L1_2_pct"].notna()
    keys = pd.DataFrame({"image": (board["tier"] == TIERS[0]).astype(int), "passed": passed.astype(int), "ran": ran.astype(int),
                         **{column: (board[column] if column in board else pd.Series(math.nan, index=board.index))
                            .astype(float).fillna(-1.0) for column in SORTED_BY},
                         "error": -pd.to_numeric(board["clean_error_mm"], errors="coerce").fillna(float("inf"))})
    order = keys.sort_values(list(keys.columns), ascending=False, kind="stable").index
    standing = [", ".join(why for why, failed in ((f"clean < {CLEAN_GATE_PCT:.0f}% within 70 mm", not p), ("stress not run", not r))
                          if failed) for p, r in zip(passed, ran)]
    board = board.assign(standing=standing).loc[order].reset_index(drop=True)
    board.insert(0, "rank", board.groupby("tier", sort=False).cumcount() + 1)
    return board


def _percent_of_count(text: str) -> float:
    """'12/15' -> 80.0; 0 for anything else (no trials)."""
    try:
        done, total = (int(part) for part in str(text).split("/"))
    except ValueError:
        return 0.0
    return 100.0 * done / total if total else 0.0


def write_leaderboard(results_dir: Path, command: list[str]) -> dict[str, Path]:
    """results/leaderboard.{csv,md,json}; the sidecar names the command and each source's commit."""
    board, sources = leaderboard_table(results_dir)
    sidecar = run_metadata(command, {"seed": sources["table2_positioning.json"].get("seed"),
                                     "train_seeds": sources["table2_positioning.json"].get("train_seeds"),
                                     "sources": sources})
    return write_board(board, results_dir, sidecar)


def write_board(board: pd.DataFrame, out_dir: Path, sidecar: dict[str, Any]) -> dict[str, Path]:
    """`board` as out_dir/leaderboard.{csv,md,json,png}, atomically (tables.write_table)."""
    return write_table(board, out_dir, STEM, sidecar, markdown=leaderboard_markdown(board),
                       plot=lambda path: leaderboard_plot(board, path))


def leaderboard_plot(board: pd.DataFrame, path: Path) -> Path:
    """Per method with stress rows: clean success within 10 mm beside the stress means (test L1-2; dev L1-2 all and
    unseen; dev L3-4)."""
    shown = board[board["stress_trials"] > 0] if "stress_trials" in board else board.iloc[:0]
    bars = (("clean < 10 mm", shown["clean_below_10_mm_pct"]), ("test L1-2", _column(shown, HEADLINE)),
            ("dev L1-2, all", shown["stress_all_L1_2_pct"]), ("dev L1-2, unseen", shown["stress_heldout_L1_2_pct"]),
            ("dev L3-4", shown["stress_L3_4_pct"]))
    fig, ax = plt.subplots(figsize=(max(6.0, 1.4 * len(shown) + 2), 3.8))
    positions = np.arange(len(shown))
    for offset, (label, values) in enumerate(bars):
        ax.bar(positions + (offset - 2) * 0.16, np.nan_to_num(values.to_numpy(dtype=float)), width=0.16, label=label)
    ax.set_xticks(positions, shown["method"], rotation=20, ha="right", fontsize=8)
    ax.set_ylabel("success within 10 mm (%)")
    ax.set_ylim(0, 125)  # room above the bars for the legend
    ax.legend(fontsize=7, ncol=5, loc="upper center")
    ax.set_title("Leaderboard: clean positioning, the held-out test suite and the development suite", fontsize=10)
    fig.tight_layout()
    write_png_atomic(fig, path, dpi=100)
    return Path(path)


def leaderboard_markdown(board: pd.DataFrame) -> str:
    """The leaderboard as Markdown: counts with their CIs, stress means in percent."""
    factors = board["calibration_factors"].iloc[0] if "calibration_factors" in board and len(board) else "-"
    calibration = (f"Calibration factors (the pixel ceiling below {100 * PIXEL_CEILING_HOLDS:.0f}% within 10 mm at "
                   f"levels 1-2; shown apart, not in the stress means): {factors}." if factors != "-" else
                   "Calibration factors: none found (the stress run has no pixel-ceiling rows, or it held every factor).")
    return leaderboard_view(board).to_markdown(index=False) + "\n\n" + NOTE + " " + calibration + "\n"


def leaderboard_view(board: pd.DataFrame) -> pd.DataFrame:
    """The leaderboard as people read it (Markdown, the report page): titles, counts with CIs, percentages."""
    return pd.DataFrame({
        "Rank": board["rank"], "Tier": board["tier"] if "tier" in board else TIERS[0], "Method": board["title"],
        "< 5 mm": board["clean_below_5_mm"], "< 10 mm": [f"{c} [{ci}]" for c, ci in zip(board["clean_below_10_mm"], board["clean_below_10_mm_ci"])],
        "< 70 mm": board["clean_below_70_mm"], "Error (mm)": board["clean_error_mm"],
        "Error over data seeds (mm)": board["clean_error_data_seeds"] if "clean_error_data_seeds" in board else "-",
        "Grasps known / unseen": [f"{k} / {u}" for k, u in zip(board["grasp_known"], board["grasp_unseen"])],
        "Grasps 2F-85": board["grasp_2f85"] if "grasp_2f85" in board else "-",
        "Standing": board["standing"] if "standing" in board else "",
        "Test L1-2 (%)": _column(board, HEADLINE).map(stress_text),
        "Test L1-2 pooled [95% CI]": board["test_L1_2_ci"] if "test_L1_2_ci" in board else "-",
        "Test factors held": board["test_factors_held"] if "test_factors_held" in board else "-",
        "Test L3-4 (%)": _column(board, "test_L3_4_pct").map(stress_text),
        "Test worst, L1-2": board["test_worst_factor_L1_2"] if "test_worst_factor_L1_2" in board else "-",
        "Dev L1-2, all (%)": board["stress_all_L1_2_pct"].map(stress_text),
        "Dev L1-2, unseen (%)": board["stress_heldout_L1_2_pct"].map(stress_text),
        "Dev L1-2, seen (%)": board["stress_seen_L1_2_pct"].map(stress_text),
        "Dev L3-4, all (%)": board["stress_L3_4_pct"].map(stress_text),
        "Calibration L1-2 (%)": board["stress_calibration_L1_2_pct"].map(stress_text)
        if "stress_calibration_L1_2_pct" in board else "not run",
        "Dev worst, L1-2": board["worst_factor_L1_2"],
    })


COMPACT_LEGEND = ("Clean: success within 10 mm on the known objects [95% Wilson CI] and the mean final error; grasps: "
                  "Table III with the 2F-140, known / unseen objects. Test: the held-out test suite, mean success within "
                  "10 mm at levels 1-2 (the headline; [95% Wilson CI of the pooled trials]) and 3-4; held: its factors at 90% or "
                  "more at levels 1-2. Dev: the development suite's image-side factors at levels "
                  "1-2 (all; those the method's training did not randomize) and 3-4. Calib.: the calibration factors "
                  "(where the pixel ceiling fails), apart from the means.")


def compact_view(board: pd.DataFrame) -> pd.DataFrame:
    """The ranking columns only, with short headers (the report page's first table; COMPACT_LEGEND explains them)."""
    def pct(counts: str) -> str:
        done, total = count_of(counts) if "/" in str(counts) else (0, 0)
        return f"{100 * done / total:.0f}" if total else "-"

    return pd.DataFrame({
        "#": board["rank"], "Tier": board["tier"] if "tier" in board else TIERS[0], "Method": board["method"],
        "Clean <10 mm %": [f"{pct(c)} [{ci.replace('%', '')}]" for c, ci in zip(board["clean_below_10_mm"],
                                                                             board["clean_below_10_mm_ci"])],
        "Error mm": board["clean_error_mm"],
        "Grasp % known / unseen": [f"{pct(k)} / {pct(u)}" for k, u in zip(board["grasp_known"], board["grasp_unseen"])],
        "Test L1-2": [text if text == "not run" or ci in ("-", None) else f"{text} [{str(ci).replace('%', '')}]"
                      for text, ci in zip(_column(board, HEADLINE).map(stress_text),
                                          board["test_L1_2_ci"] if "test_L1_2_ci" in board else ["-"] * len(board))],
        "Test held": board["test_factors_held"] if "test_factors_held" in board else "-",
        "Test L3-4": _column(board, "test_L3_4_pct").map(stress_text),
        "Dev L1-2": board["stress_all_L1_2_pct"].map(stress_text),
        "Dev unseen": board["stress_heldout_L1_2_pct"].map(stress_text),
        "Dev L3-4": board["stress_L3_4_pct"].map(stress_text),
        "Calib.": _column(board, "stress_calibration_L1_2_pct").map(stress_text),
        "Standing": board["standing"] if "standing" in board else "",
    })


def _column(board: pd.DataFrame, name: str) -> pd.Series:
    """A numeric column of the board, NaN where a board made without it lacks it."""
    return board[name].astype(float) if name in board else pd.Series(math.nan, index=board.index)


def calibration_factors(stress: pd.DataFrame) -> tuple[str, ...]:
    """The image-side factors where the pixel ceiling (method ``pixel_oracle``) is below PIXEL_CEILING_HOLDS within
    10 mm at levels 1-2: no goal-image method can hold them, since the image does not show the change (a tilted or
    shifted camera). Empty where the stress run has no pixel-ceiling rows."""
    ceiling = stress[(stress["method"] == PIXEL_CEILING) & stress["factor"].map(is_image_side)
                     & stress["level"].isin([1, 2])]
    rates = ceiling.groupby("factor", sort=False)["rate_10mm"].mean()
    return tuple(factor for factor, rate in rates.items() if rate < PIXEL_CEILING_HOLDS)


def _row(method: str, title: str, table2: pd.DataFrame, table3: pd.DataFrame, table3_2f85: pd.DataFrame | None,
         stress: pd.DataFrame, calibration: tuple[str, ...] = ()) -> dict[str, Any]:
    total = table_line(table2, "Total")
    successes, n = count_of(total[f"{title}: {SUCCESSES}"])
    below = {t: count_of(total[f"{title}: {SUCCESSES} < {t} mm"]) for t in (5, 10)}
    image_side = stress[(stress["method"] == method) & stress["factor"].map(is_image_side)]
    calibrating = image_side[image_side["factor"].isin(calibration) & image_side["level"].isin([1, 2])]
    mine = image_side[~image_side["factor"].isin(calibration)]
    seen = SEEN_FACTORS.get(training_augment(method), ())
    low_levels = mine[mine["level"].isin([1, 2])]
    by_factor = low_levels.groupby("factor")["rate_10mm"].mean()
    grasp = {label: table_cell(table3, f"{label} total", f"{title}: {SUCCESSES}") for label in ("Known", "Unseen")}
    return {
        "method": method, "title": title,
        "clean_below_5_mm": "{}/{}".format(*below[5]), "clean_below_10_mm": "{}/{}".format(*below[10]),
        "clean_below_10_mm_pct": 100.0 * below[10][0] / below[10][1],
        "clean_below_10_mm_ci": wilson_range_text(*below[10]),
        "clean_below_70_mm": f"{successes}/{n}", "clean_error_mm": str(total[f"{title}: {ERROR_MM}"]).split(" ")[0],
        # mean ± std over data seeds (each one's first training seed), where the run had several
        "clean_error_data_seeds": _data_seed_spread(total, f"{title}: Error over data seeds (x10^-3 m)"),
        "grasp_known": grasp["Known"], "grasp_unseen": grasp["Unseen"],
        "grasp_2f85": "-" if table3_2f85 is None else table_cell(table3_2f85, "Known total", f"{title}: {SUCCESSES}"),
        "stress_all_L1_2_pct": _mean_pct(low_levels),
        "stress_heldout_L1_2_pct": _mean_pct(low_levels[~low_levels["factor"].isin(seen)]),
        "stress_seen_L1_2_pct": _mean_pct(low_levels[low_levels["factor"].isin(seen)]),
        "stress_L3_4_pct": _mean_pct(mine[mine["level"].isin([3, 4])]),
        "worst_factor_L1_2": f"{by_factor.idxmin()} {100 * by_factor.min():.0f}%" if len(by_factor) else "-",
        "stress_calibration_L1_2_pct": _mean_pct(calibrating),
        "calibration_factors": ", ".join(calibration) or "-",
        "stress_trials": int(image_side["n"].sum()) if len(image_side) else 0,
    }


def _test_row(method: str, test: pd.DataFrame | None, calibration: tuple[str, ...]) -> dict[str, Any]:
    """The test-suite columns of a method's row (NaN, shown "not run", where the board or the method has none)."""
    if test is None:
        mine = pd.DataFrame(columns=["factor", "level", "rate_10mm", "n"])
    else:
        mine = test[(test["method"] == method) & ~test["factor"].isin(calibration)]
    low = mine[mine["level"].isin([1, 2])]
    by_factor = low.groupby("factor")["rate_10mm"].mean()
    held = int((by_factor >= AIM_RATE).sum())
    pooled = (int(low["successes_10mm"].sum()), int(low["n"].sum())) if "successes_10mm" in low and len(low) else (0, 0)
    return {"test_L1_2_pct": _mean_pct(low),
            "test_L1_2_ci": wilson_range_text(*pooled) if pooled[1] else "-", "test_L3_4_pct": _mean_pct(mine[mine["level"].isin([3, 4])]),
            "test_worst_factor_L1_2": f"{by_factor.idxmin()} {100 * by_factor.min():.0f}%" if len(by_factor) else "-",
            "test_factors_held": f"{held}/{len(by_factor)}" if len(by_factor) else "-",
            "test_trials": int(mine["n"].sum()) if len(mine) else 0}


def _data_seed_spread(total: pd.Series, column: str) -> str:
    """A Table II "over data seeds" cell without its count ("4.07 ± 0.39"), or "-" for a method or run without one."""
    value = total.get(column)
    return "-" if value is None or pd.isna(value) else str(value).split(" (")[0]


def read_table_csv(path: Path) -> pd.DataFrame:
    """A results table a board reads; CnvaeError naming it when it is missing."""
    if not path.exists():
        raise CnvaeError(f"the leaderboard reads {path}, which does not exist; run the command that writes it first "
                         "(benchmark, stress or fourdof)")
    return pd.read_csv(path)


def table_line(table: pd.DataFrame, label: str) -> pd.Series:
    """The row of `table` whose Object is `label`; CnvaeError when there is none."""
    found = table[table["Object"] == label]
    if found.empty:
        raise CnvaeError(f"no {label!r} row in a table the leaderboard reads")
    return found.iloc[0]


def table_cell(table: pd.DataFrame, label: str, column: str) -> str:
    """The count in row `label`, `column` as "k/n", or "-" where the table has no such cell."""
    if column not in table or table[table["Object"] == label].empty:
        return "-"
    return "{}/{}".format(*count_of(table_line(table, label)[column]))


def count_of(text: Any) -> tuple[int, int]:
    """"451/1500 (30.1%)" -> (451, 1500)."""
    found = re.match(r"\s*(\d+)/(\d+)", str(text))
    if not found:
        raise CnvaeError(f"the leaderboard expected a count such as 451/1500, got {text!r}")
    return int(found.group(1)), int(found.group(2))


def _mean_pct(rows: pd.DataFrame) -> float:
    return float(100.0 * rows["rate_10mm"].mean()) if len(rows) else math.nan


def wilson_range_text(successes: int, n: int) -> str:
    """A count's Wilson 95% CI as the boards show it: '81.4-87.7%'."""
    low, high = wilson_interval(successes, n)
    return f"{100 * low:.1f}-{100 * high:.1f}%"


def stress_text(value: float) -> str:
    """A stress mean on a board: '97', or 'not run' where the method has no stress cells."""
    return "not run" if value != value else f"{value:.0f}"


def percent_text(value: float) -> str:
    """A stress mean as the boards show it: '97', or '-' where there is none."""
    return "-" if value != value else f"{value:.0f}"


def source_commit(path: Path) -> dict[str, Any]:
    """A source table's provenance (commit, dirty flag, command, seeds) from its json sidecar."""
    try:
        sidecar = json.loads(path.read_text())
    except (OSError, ValueError):
        return {"path": str(path), "git_commit": None}
    return {"path": str(path), **{key: sidecar.get(key) for key in ("git_commit", "git_dirty", "command_line", "seed",
                                                                      "train_seeds")}}
