"""The 4-DoF leaderboard: every method of a `cnvae-suite fourdof` run ranked on the pose it reaches.

Built only from the run's tables in a results folder: ``table2_4dof.csv`` (its "Total" row: pose
successes within the task's thresholds and the tight ones, the mean errors) and ``table3_4dof.csv``
(its "Elongated objects" row: grasps at random yaw, where an xy-only pre-grasp may close along the
long side) and, where the run has it, ``table3_4dof_2f85.csv`` (its "Total" row: the Robotiq
2F-85's). Ranked by tight pose success, then by pose success at the task's thresholds; Wilson 95%
CIs on the counts. A yaw-symmetric object's yaw (a can's) counts in neither (report/fourdof_tables.py).
"""
from __future__ import annotations

from pathlib import Path
from typing import Any

import pandas as pd

from cnvae_suite.bench.engine.methods import registered_methods, registered_title
from cnvae_suite.bench.report.fourdof_tables import TIGHT_LABEL
from cnvae_suite.bench.report.leaderboard import (
    count_of,
    read_table_csv,
    source_commit,
    table_cell,
    table_line,
    wilson_range_text,
)
from cnvae_suite.bench.report.provenance import run_metadata
from cnvae_suite.bench.report.tables import write_table

STEM = "leaderboard_4dof"
BOARD_4DOF_FILES = tuple(f"{STEM}.{ext}" for ext in ("csv", "md", "json"))
SOURCES = ("table2_4dof.csv", "table3_4dof.csv")
SOURCE_2F85 = "table3_4dof_2f85.csv"  # read where it exists
SORTED_BY = ["tight_pct", "pose_pct"]
NOTE = ("4-DoF pre-grasp (x, y, z and yaw; `cnvae-suite fourdof`): pose successes over every object's trials with "
        f"per-object goals unless the method says one goal, within the task's 70 mm / 15 deg / 20 mm and {TIGHT_LABEL} "
        "[95% Wilson CI]; a can's yaw is not scored. Errors: mean over every trial where the policy stopped. "
        "Grasps: the elongated objects at random yaw with the 2F-140, and the 2F-85's objects with the 2F-85. "
        "Sorted by the tight success, then the task's.")


def has_fourdof_tables(results_dir: Path) -> bool:
    """Whether `results_dir` holds a 4-DoF run's tables (the board is written only then)."""
    return all((Path(results_dir) / name).exists() for name in SOURCES)


def leaderboard_4dof_table(results_dir: Path) -> tuple[pd.DataFrame, dict[str, Any]]:
    """(the 4-DoF board, the sources it read with their commits); CnvaeError naming a missing file."""
    table2 = read_table_csv(Path(results_dir) / SOURCES[0])
    table3 = read_table_csv(Path(results_dir) / SOURCES[1])
    path_2f85 = Path(results_dir) / SOURCE_2F85
    table3_2f85 = read_table_csv(path_2f85) if path_2f85.exists() else None
    lines = [_row(method, title, table2, table3, table3_2f85) for method in registered_methods()
             if f"{(title := registered_title(method))}: Successes" in table2]
    board = pd.DataFrame(lines).sort_values(SORTED_BY, ascending=False, kind="stable").reset_index(drop=True)
    board.insert(0, "rank", range(1, len(board) + 1))
    read = (*SOURCES, *((SOURCE_2F85,) if table3_2f85 is not None else ()))
    sources = {name: source_commit(Path(results_dir) / name.replace(".csv", ".json")) for name in read}
    return board, sources


def write_leaderboard_4dof(results_dir: Path, command: list[str]) -> dict[str, Path]:
    """results/leaderboard_4dof.{csv,md,json}, atomically; the sidecar names the command and each source's commit."""
    board, sources = leaderboard_4dof_table(results_dir)
    markdown = leaderboard_4dof_view(board).to_markdown(index=False) + "\n\n" + NOTE + "\n"
    return write_table(board, Path(results_dir), STEM, run_metadata(command, {"sources": sources}), markdown=markdown)


def leaderboard_4dof_view(board: pd.DataFrame) -> pd.DataFrame:
    """The 4-DoF board as people read it: titles, counts with their CIs, errors."""
    return pd.DataFrame({
        "Rank": board["rank"], "Method": board["title"],
        "Pose, 70 mm / 15 deg / 20 mm": [f"{c} [{ci}]" for c, ci in zip(board["pose"], board["pose_ci"])],
        f"Pose, {TIGHT_LABEL}": [f"{c} [{ci}]" for c, ci in zip(board["tight"], board["tight_ci"])],
        "Position error (mm)": board["position_error_mm"], "Yaw error (deg)": board["yaw_error_deg"],
        "Height error (mm)": board["height_error_mm"], "Grasps, elongated": board["grasp_elongated"],
        "Grasps, 2F-85": board["grasp_2f85"],
    })


def _row(method: str, title: str, table2: pd.DataFrame, table3: pd.DataFrame,
         table3_2f85: pd.DataFrame | None) -> dict[str, Any]:
    total = table_line(table2, "Total")
    counts = {key: count_of(total[column]) for key, column in (("pose", f"{title}: Successes"),
                                                             ("tight", f"{title}: Successes {TIGHT_LABEL}"))}
    row: dict[str, Any] = {"method": method, "title": title}
    for key, (successes, n) in counts.items():
        row.update({key: f"{successes}/{n}", f"{key}_pct": 100.0 * successes / n,
                    f"{key}_ci": wilson_range_text(successes, n)})
    for key, column in (("position_error_mm", "Position error (mm)"), ("yaw_error_deg", "Yaw error (deg)"),
                        ("height_error_mm", "Height error (mm)")):
        row[key] = str(total[f"{title}: {column}"])
    row["grasp_elongated"] = table_cell(table3, "Elongated objects", f"{title}: Successes")
    row["grasp_2f85"] = "-" if table3_2f85 is None else table_cell(table3_2f85, "Total", f"{title}: Successes")
    return row
