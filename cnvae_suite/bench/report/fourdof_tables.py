"""The 4-DoF Tables I, II and III: the latents' |r|; pose success with position, yaw and height errors;
grasps at random yaw.

Per object and in total, per method; the elongated objects (where an xy-only gripper may close
along the long side) are flagged and pooled. Pose success is counted at the task's thresholds (the
row's ``success``: 70 mm, 15 deg, 20 mm by default) and at the tight :data:`TIGHT_POSE`. Success
rates carry their Wilson 95% CI. A yaw-symmetric object's yaw (a can's) is not scored
(PreGrasp4DoF.yaw_scored): neither success counts it, and the yaw error columns leave it out.
Rows of a method trained with several seeds (their `train_seed`) are pooled in the counts and CIs,
and a last column per such method gives the mean and spread of its success rate over the seeds.
Table I gives each 4-D latent's |r| per axis, walk set and training seed, with the mean over seeds,
and how far the lowest axis is from :data:`LATENT_TARGET`.
"""
from __future__ import annotations

from typing import Any, Mapping, Sequence

import numpy as np
import pandas as pd

from cnvae_suite.bench.engine.methods import registered_title
from cnvae_suite.bench.report.seed_groups import by_seed, seed_spread
from cnvae_suite.bench.report.stats import wilson_interval
from cnvae_suite.bench.report.tables import count_cell
from cnvae_suite.errors import CnvaeError
from cnvae_suite.objects.assets import resolve_ycb_root
from cnvae_suite.objects.mjcf import build_object_model
from cnvae_suite.objects.specs import load_object_specs

# The elongated objects: at a random yaw an xy-only gripper may close along their long side.
ELONGATED = ("power_drill", "cracker_box", "mustard_bottle")
# The tight pose thresholds: planar position (m), |yaw| (deg), |height| (m), each strictly below.
TIGHT_POSE = (0.010, 5.0, 0.010)
TIGHT_LABEL = "within 10 mm, 5 deg, 10 mm"
# The |r| every axis of a 4-D latent should reach (issue 24), and the walk sets it is read on.
LATENT_TARGET = 0.95
LATENT_WALKS = {"held-out": "held-out walks", "test": "test walks"}


def display_names(objects_file: Sequence[str], objects: Sequence[str]) -> dict[str, str]:
    """Each object's display name in the tables."""
    catalog = load_object_specs(objects_file)
    return {name: catalog[name].display_name for name in objects}


def footprints_mm(objects_file: Sequence[str], ycb_root: str | None, objects: Sequence[str]) -> dict[str, list[int]]:
    """Each object's collision footprint (x across the fingers when aligned, y along them), mm."""
    catalog, out = load_object_specs(objects_file), {}
    for name in objects:
        spec = catalog[name]
        needs_ycb = any(str(getattr(spec, f) or "").startswith("ycb:") for f in ("mesh", "texture"))
        geometry = build_object_model(spec, resolve_ycb_root(ycb_root) if needs_ycb else None, name="object").geometry
        out[name] = [round(1000 * (high - low)) for low, high in zip(geometry.bounds_min_m[:2], geometry.bounds_max_m[:2])]
    return out


def _titles(methods: Sequence[str]) -> dict[str, str]:
    return {m: registered_title(m) or m for m in methods}


def _cells(rows: Sequence[dict], task: str, methods: Sequence[str], objects: Sequence[str]) -> dict[tuple[str, str], list]:
    cells: dict[tuple[str, str], list] = {(m, n): [] for m in methods for n in objects}
    for row in rows:
        if row["task"] == task and (row["method"], row["object_name"]) in cells:
            cells[row["method"], row["object_name"]].append(row)
    missing = [f"{m}/{n}" for (m, n), cell in cells.items() if not cell]
    if missing:
        raise CnvaeError(f"no 4-DoF {task} rows for {', '.join(missing[:4])}; run those trials first")
    return cells


def _ci(cell: list, success=lambda row: bool(row["success"])) -> str:
    low, high = wilson_interval(sum(success(r) for r in cell), len(cell))
    return f"{100 * low:.0f}-{100 * high:.0f} %"


def yaw_scored(row: dict) -> bool:
    """Whether a row's yaw counts: false for a yaw-symmetric object (PreGrasp4DoF.yaw_scored); rows
    written before the flag existed count every yaw."""
    return bool(row.get("yaw_scored", True))


def tight_success(row: dict) -> bool:
    """Whether a positioning row's final pose is within :data:`TIGHT_POSE` on every scored axis."""
    position_m, yaw_deg, height_m = TIGHT_POSE
    return bool(row["final_error_m"] < position_m and (not yaw_scored(row) or abs(row["yaw_error_deg"]) < yaw_deg)
                and abs(row["height_error_m"]) < height_m)


def yaw_errors(cell: Sequence[dict]) -> list[float]:
    """The yaw errors (deg) of the rows whose yaw is scored."""
    return [r["yaw_error_deg"] for r in cell if yaw_scored(r)]


def _mean_std(values: Sequence[float], digits: int = 1) -> str:
    values = np.abs(np.asarray(values, dtype=float))
    if not len(values):
        return "not scored"
    return f"{values.mean():.{digits}f} ± {values.std():.{digits}f}"


def _seeds_cell(cell: Sequence[dict], success=lambda row: bool(row["success"])) -> str:
    """The mean ± spread of `success` over the cell's training seeds (seed_groups.seed_spread)."""
    return seed_spread([[{"success": success(r)} for r in group] for group in by_seed(list(cell)).values()])


def several_seeds(rows: Sequence[dict], methods: Sequence[str]) -> list[str]:
    """The methods whose rows come from more than one training seed."""
    return [m for m in methods if len({r.get("train_seed") for r in rows if r["method"] == m}) > 1]


def positioning_table_4dof(rows: Sequence[dict], methods: Sequence[str], display: dict[str, str], objects: Sequence[str]) -> pd.DataFrame:
    """Table II (4-DoF): per object and in total, per method: pose successes at the task's thresholds
    and at the tight ones, and the mean ± std over every trial (successful or not) of the planar
    position error (mm), |yaw error| (degrees, mod 180; scored objects only: "not scored" for a
    yaw-symmetric one) and |height error| (mm) where the policy stopped; then the Wilson 95% CIs of
    both success rates, and for a method with several training seeds both rates' mean ± spread over them."""
    titles, cells = _titles(methods), _cells(rows, "positioning", methods, objects)
    seeded = several_seeds([r for r in rows if r["task"] == "positioning"], methods)
    table = []
    for label, names in [*((display.get(n, n), [n]) for n in objects), ("Total", list(objects))]:
        line = {"Object": label}
        for m in methods:
            cell = [r for n in names for r in cells[m, n]]
            line[f"{titles[m]}: Successes"] = count_cell(cell)
            line[f"{titles[m]}: Successes {TIGHT_LABEL}"] = f"{sum(map(tight_success, cell))}/{len(cell)}"
            line[f"{titles[m]}: Position error (mm)"] = _mean_std([1000 * r["final_error_m"] for r in cell])
            line[f"{titles[m]}: Yaw error (deg)"] = _mean_std(yaw_errors(cell))
            line[f"{titles[m]}: Height error (mm)"] = _mean_std([1000 * r["height_error_m"] for r in cell])
        for m in methods:
            cell = [r for n in names for r in cells[m, n]]
            line[f"{titles[m]}: Success 95% CI"] = _ci(cell)
            line[f"{titles[m]}: Success {TIGHT_LABEL} 95% CI"] = _ci(cell, tight_success)
        for m in seeded:
            cell = [r for n in names for r in cells[m, n]]
            line[f"{titles[m]}: Success over seeds"] = _seeds_cell(cell)
            line[f"{titles[m]}: Success {TIGHT_LABEL} over seeds"] = _seeds_cell(cell, tight_success)
        table.append(line)
    return pd.DataFrame(table)


def grasping_table_4dof(rows: Sequence[dict], methods: Sequence[str], display: dict[str, str], objects: Sequence[str],
                        footprint_mm: dict[str, Sequence[int]], task: str = "grasping") -> pd.DataFrame:
    """Table III (4-DoF) of `task`'s rows ("grasping", or "grasping_2f85" for the 2F-85's): grasp
    successes at random yaw per object, the elongated ones flagged, then the elongated objects pooled
    and every object pooled; per method the count and its Wilson 95% CI, and the mean |yaw error| at
    the grasp; for a method with several training seeds the rate's mean ± spread over them."""
    titles, cells = _titles(methods), _cells(rows, task, methods, objects)
    seeded = several_seeds([r for r in rows if r["task"] == task], methods)
    elongated = [n for n in objects if n in ELONGATED]
    groups = [(display.get(n, n), [n], n) for n in objects]
    groups += [("Elongated objects", elongated, None)] if elongated else []
    groups += [("Total", list(objects), None)]
    table = []
    for label, names, single in groups:
        line = {"Object": label,
                "Elongated": ("yes" if single in ELONGATED else "no") if single else "",
                "Footprint (mm)": " x ".join(map(str, footprint_mm.get(single, []))) if single else ""}
        for m in methods:
            cell = [r for n in names for r in cells[m, n]]
            line[f"{titles[m]}: Successes"] = count_cell(cell)
            line[f"{titles[m]}: Yaw error (deg)"] = _mean_std(yaw_errors(cell))
        for m in methods:
            line[f"{titles[m]}: Success 95% CI"] = _ci([r for n in names for r in cells[m, n]])
        for m in seeded:
            line[f"{titles[m]}: Success over seeds"] = _seeds_cell([r for n in names for r in cells[m, n]])
        table.append(line)
    return pd.DataFrame(table)


def latent_table_4dof(measured: Mapping[int, Mapping[str, Mapping[str, Mapping[str, Any]]]], titles: Mapping[str, str],
                      axes: Sequence[str], target: float = LATENT_TARGET) -> pd.DataFrame:
    """Table I (4-DoF): each latent's |r| on every axis, per walk set and training seed.

    `measured` is {training seed: {model: {walk set: latent_correlation's record}}} and `titles`
    {model: its title}, in the order shown. With several seeds each model and walk set ends with a
    "mean over k seeds" line (mean ± sample std per axis). "Lowest axis" names the weakest axis, and
    the target column says "met" or by how much that axis misses `target`.
    """
    seeds = list(measured)
    table = []
    for model, title in titles.items():
        walk_sets = [w for w in LATENT_WALKS if all(w in measured[s][model] for s in seeds)]
        for walks in walk_sets:
            readings = {s: measured[s][model][walks] for s in seeds}
            for seed, found in readings.items():
                values = {a: float(found["abs_r"][a]) for a in axes}
                table.append(_latent_line(title, walks, found["frames"], str(seed),
                                          {a: f"{v:.3f}" for a, v in values.items()}, values, target))
            if len(seeds) > 1:
                stacked = {a: np.array([float(r["abs_r"][a]) for r in readings.values()]) for a in axes}
                means = {a: float(v.mean()) for a, v in stacked.items()}
                shown = {a: f"{means[a]:.3f} ± {float(v.std(ddof=1)):.3f}" for a, v in stacked.items()}
                table.append(_latent_line(title, walks, readings[seeds[0]]["frames"], f"mean over {len(seeds)} seeds",
                                          shown, means, target))
    return pd.DataFrame(table)


def _latent_line(title: str, walks: str, frames: int, seed: str, shown: Mapping[str, str], values: Mapping[str, float],
                 target: float) -> dict[str, Any]:
    lowest = min(values, key=values.get)
    gap = target - values[lowest]
    short = f"{gap:.3f}" if round(gap, 3) > 0 else f"{gap:.4f}"  # a gap below 0.0005 would read 0.000
    return {"Latent": title, "Walks": f"{LATENT_WALKS[walks]} ({frames} frames)", "Training seed": seed,
            **{f"{axis} |r|": text for axis, text in shown.items()},
            "Lowest axis": f"{lowest} {values[lowest]:.3f}",
            f"Target {target:g} on every axis": "met" if gap <= 0 else f"short by {short} ({lowest})"}
