"""The lines every long command ends with: read in seconds, at most ~20, under 120 characters each.

`benchmark`: per method, positioning successes under 70, 10 and 5 mm, the mean error over the
successes (training seeds pooled) and grasps of known and unseen objects; Table I's |r| per model.
The other commands (fourdof, stress, scaling, ablation, evaluate trials) give their own few lines
through :func:`command_summary`. Each ends with where the files went; the full tables stay in them.
"""
from __future__ import annotations

from pathlib import Path
from typing import Any, Iterable, Mapping, Sequence

import numpy as np
import pandas as pd

from cnvae_suite.bench.engine.methods import registered_title
from cnvae_suite.bench.report.fourdof_tables import tight_success, yaw_errors
from cnvae_suite.bench.report.tables import positioning_summary

WIDTH = 119  # no summary line is longer
TITLE_WIDTH = 56  # the longest built-in title
TABLE1_MODELS = (("nvae", "NVAE"), ("cnvae", "CNVAE"))


def benchmark_summary(rows: Sequence[Mapping[str, Any]], methods: Sequence[str], table1: pd.DataFrame,
                      results_dir: str | Path, header: str) -> str:
    """The run's summary: ``header``, Table I, one line per method with trials, and where the files are."""
    lines = [_clip(header), *_table1_lines(table1), _method_header()]
    lines += [_method_line(method, rows) for method in methods if any(r["method"] == method for r in rows)]
    lines.append(_clip(f"Tables I-III, figures and sidecars: {results_dir}/"))
    return "\n".join(lines)


def _method_header() -> str:
    return (f"{'Positioning (Table II), grasping (Table III)':<{TITLE_WIDTH}} {'< 70 mm':>10} {'< 10 mm':>10} "
            f"{'< 5 mm':>10} {'error mm':>8} {'grasps known':>12} {'unseen':>7}")


def _method_line(method: str, rows: Iterable[Mapping[str, Any]]) -> str:
    mine = [r for r in rows if r["method"] == method]
    positioning = [r for r in mine if r["task"] == "positioning"]
    cells = ["-"] * 4
    if positioning:
        found = positioning_summary(positioning)
        n = found["trials"]
        error = found["error_mm_mean"]
        cells = [f"{found['successes']}/{n}", f"{found['below_10_mm']}/{n}", f"{found['below_5_mm']}/{n}",
                 "-" if error != error else f"{error:.2f}"]
    grasps = [_grasp_count([r for r in mine if r["task"] == "grasping" and r["object_set"] == group])
              for group in ("known", "unseen")]
    title = (registered_title(method) or method)[:TITLE_WIDTH]
    return _clip(f"{title:<{TITLE_WIDTH}} {cells[0]:>10} {cells[1]:>10} {cells[2]:>10} {cells[3]:>8} "
                 f"{grasps[0]:>12} {grasps[1]:>7}")


def _grasp_count(rows: list[Mapping[str, Any]]) -> str:
    return f"{sum(bool(r['success']) for r in rows)}/{len(rows)}" if rows else "-"


def _table1_lines(table: pd.DataFrame) -> list[str]:
    """"Table I |r| x/y ...": each model's |r| (the mean over training seeds where there are several)."""
    if table is None or "model" not in table:
        return []
    parts = []
    for suffix, label in (("", "trained objects"), ("_table1", "Table I's two objects")):
        shown = []
        for model, name in TABLE1_MODELS:
            found = table[table["model"] == model + suffix]
            if "train_seed" in found and len(found) > 1:
                found = found[found["train_seed"].astype(str).str.startswith("mean")]
            if len(found):
                row = found.iloc[0]
                shown.append(f"{name} {row['abs_corr_x']:.3f} / {row['abs_corr_y']:.3f}")
        if shown:
            parts.append(_clip(f"Table I, held-out |r| x / y, {label}: " + ", ".join(shown)))
    return parts


def _clip(line: str) -> str:
    return line if len(line) <= WIDTH else line[: WIDTH - 3] + "..."


def command_summary(header: str, lines: Iterable[str], paths: Iterable[str | Path]) -> str:
    """``header``, the command's own `lines`, and one line naming the folders its files were written to."""
    paths = [Path(p) for p in paths]
    folders = sorted({f"{p.parent}/" for p in paths})
    written = f"{len(paths)} files written to {', '.join(folders)}" if paths else "no files written"
    return "\n".join(_clip(line) for line in [header, *lines, written])


def positioning_lines(rows: Sequence[Mapping[str, Any]], methods: Sequence[str], label: str) -> list[str]:
    """A header and one line per method with rows: positioning successes under 70, 10 and 5 mm, mean error."""
    lines = [f"{label:<{TITLE_WIDTH}} {'< 70 mm':>10} {'< 10 mm':>10} {'< 5 mm':>10} {'error mm':>8}"]
    lines += [_method_line(m, rows)[: TITLE_WIDTH + 42] for m in methods if any(r["method"] == m for r in rows)]
    return lines


def _yaw_miss_note(measured: Mapping[str, Any]) -> str:
    """"(yaw within 45 deg 0.958, rms mod 180 13.7 deg)" for a latent record that has yaw_misses, else ""."""
    misses = measured.get("yaw_misses")
    if not misses or misses.get("abs_r_within_45_deg") is None:
        return ""
    return f" (yaw within 45 deg {misses['abs_r_within_45_deg']:.3f}, rms mod 180 {misses['rms_error_deg_mod_180']:.1f} deg)"


def fourdof_lines(rows: Sequence[Mapping[str, Any]], methods: Sequence[str], latent: Mapping[str, Any],
                  test_latent: Mapping[str, Any] | None = None) -> list[str]:
    """The 4-D latent's held-out |r| (and on the test walks, when measured), then per method: pose successes
    (the task's thresholds, then the tight ones), mean position and yaw errors, grasps with the 2F-140 and
    the 2F-85 ("-" where none ran)."""
    lines = [f"4-D latent, {label} |r|: " + ", ".join(f"{axis} {value:.3f}" for axis, value in measured["abs_r"].items())
             + _yaw_miss_note(measured) for label, measured in (("held-out", latent), ("test", test_latent)) if measured is not None]
    lines.append(f"{'4-DoF pose (Table II 4-DoF), grasps (Table III 4-DoF)':<{TITLE_WIDTH}} {'pose':>9} {'tight':>9} "
                 f"{'pos. mm':>8} {'yaw deg':>8} {'grasps':>8} {'2F-85':>8}")
    for method in methods:
        mine = [r for r in rows if r["method"] == method]
        positioning = [r for r in mine if r["task"] == "positioning"]
        if not positioning:
            continue
        error_mm = np.mean([1000.0 * r["final_error_m"] for r in positioning])
        scored = yaw_errors(positioning)
        yaw_deg = np.mean(np.abs(scored)) if scored else float("nan")
        title = (registered_title(method) or method)[:TITLE_WIDTH]
        tight = f"{sum(map(tight_success, positioning))}/{len(positioning)}"
        lines.append(f"{title:<{TITLE_WIDTH}} {_grasp_count(positioning):>9} {tight:>9} {error_mm:>8.1f} {yaw_deg:>8.1f} "
                     f"{_grasp_count([r for r in mine if r['task'] == 'grasping']):>8} "
                     f"{_grasp_count([r for r in mine if r['task'] == 'grasping_2f85']):>8}")
    return lines
