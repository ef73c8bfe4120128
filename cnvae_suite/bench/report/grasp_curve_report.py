"""The grasp-vs-error curve's table, Markdown and figure (rows: experiments/grasp_curve.py)."""
from __future__ import annotations

from pathlib import Path
from typing import Any, Mapping, Sequence

import matplotlib
import pandas as pd

from cnvae_suite.bench.report.stats import wilson_interval
from cnvae_suite.bench.report.tables import write_table
from cnvae_suite.errors import CnvaeError
from cnvae_suite.io_utils import write_png_atomic

matplotlib.use("Agg")
import matplotlib.pyplot as plt # noqa: E402 (after the headless backend is chosen)

STEM = "grasp_curve"
RESULT_FILES = tuple(f"{STEM}.{ext}" for ext in ("csv", "md", "png", "json"))
GRIPPER_TITLES = {"Robotiq140Gripper": "Robotiq 2F-140", "Robotiq85Gripper": "Robotiq 2F-85"}
HOLDS_AT = 0.95  # the success rate below which the grasp "starts to fail"
PARTS = (("grasp_lifted", "Lifted"), ("grasp_pads_contact", "Both pads"), ("grasp_centred", "Centred"),
         ("grasp_held_after_shake", "Held after shake"))


def grasp_curve_table(rows: Sequence[Mapping[str, Any]]) -> pd.DataFrame:
    """One line per gripper and injected error: grasps, successes, rate with its Wilson 95% CI, and
    how many passed each part of the strict rule (envs.pregrasp_grasping)."""
    if not rows:
        raise CnvaeError("the grasp curve has no rows")
    frame = pd.DataFrame([{"gripper": r["gripper"], "error_mm": round(float(r["injected_error_mm"]), 3),
                           "success": bool(r["success"]), **{k: bool(r[k]) for k, _ in PARTS}} for r in rows])
    lines = []
    for (gripper, error_mm), group in frame.groupby(["gripper", "error_mm"], sort=True):
        n, wins = len(group), int(group["success"].sum())
        low, high = wilson_interval(wins, n)
        lines.append({"Gripper": GRIPPER_TITLES.get(gripper, gripper), "Injected error (mm)": f"{error_mm:g}",
                      "Grasps": n, "Successes": wins, "Success (%)": round(100.0 * wins / n, 1),
                      "Success 95% CI": f"[{100 * low:.1f}%, {100 * high:.1f}%]",
                      **{title: int(group[key].sum()) for key, title in PARTS}})
    return pd.DataFrame(lines)


def holds_up_to_mm(table: pd.DataFrame) -> dict[str, float | None]:
    """Per gripper, the largest injected error up to which every tested error succeeds at least 95%
    (None: not even at zero)."""
    out: dict[str, float | None] = {}
    for gripper, group in table.groupby("Gripper", sort=False):
        best = None
        for error, rate in sorted((float(e), r) for e, r in zip(group["Injected error (mm)"], group["Success (%)"])):
            if rate < 100.0 * HOLDS_AT:
                break
            best = error
        out[str(gripper)] = best
    return out


def write_grasp_curve(table: pd.DataFrame, rows: Sequence[Mapping[str, Any]], results_dir: Path,
                      sidecar: Mapping[str, Any]) -> list[Path]:
    """grasp_curve.csv, .md (the table and where each gripper starts to fail), .png and .json."""
    holds = holds_up_to_mm(table)
    notes = [f"- {gripper}: at least {100 * HOLDS_AT:.0f}% of grasps succeed up to "
             + (f"{mm:g} mm of pre-grasp error" if mm is not None else "no error tested (not even at 0 mm)")
             for gripper, mm in holds.items()]
    markdown = table.to_markdown(index=False) + "\n\n" + "\n".join(notes) + "\n"
    paths = write_table(table, results_dir, STEM, {**dict(sidecar), "holds_up_to_mm": holds}, markdown=markdown,
                        plot=lambda path: _plot(table, path))
    return list(paths.values())


def _plot(table: pd.DataFrame, path: Path) -> None:
    fig, ax = plt.subplots(figsize=(6.4, 3.8))
    for gripper, group in table.groupby("Gripper", sort=False):
        errors = group["Injected error (mm)"].astype(float)
        rates = group["Success (%)"].astype(float)
        bounds = [wilson_interval(int(s), int(n)) for s, n in zip(group["Successes"], group["Grasps"])]
        ax.plot(errors, rates, marker="o", label=f"{gripper} ({int(group['Grasps'].iloc[0])} grasps a point)")
        ax.fill_between(errors, [100 * lo for lo, _ in bounds], [100 * hi for _, hi in bounds], alpha=0.2)
    ax.axhline(100 * HOLDS_AT, color="grey", linestyle=":", linewidth=1)
    ax.set_xlabel("pre-grasp error injected into the oracle (mm, random direction)")
    ax.set_ylabel("grasp success, strict rule (%)")
    ax.set_ylim(-2, 102)
    ax.legend(loc="lower left", fontsize=8)
    ax.set_title("Where the grasp starts to fail (Wilson 95% CI)")
    fig.tight_layout()
    write_png_atomic(fig, path, dpi=100)
    plt.close(fig)
