"""The stress suite's tables, Markdown and figures: success per method, factor and level, and its drop.

Outputs (Colosseum style): ``stress_long.csv`` (one row per method, factor and level: success at
5, 10, 20 mm and the task's threshold with Wilson intervals, errors, grasp success),
``summary.csv`` / ``summary.md`` (success drop against level 0, and where the oracle stays
>= 95% while a learned method falls below 80%) and ``stress_<factor>.png``. The cells and their
trials are the experiment's (experiments/stress.py).
"""
from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import matplotlib
import numpy as np
import pandas as pd

from cnvae_suite.bench.report.stats import wilson_interval
from cnvae_suite.envs.perturbations import DYNAMICS_FACTORS, factor_of
from cnvae_suite.io_utils import write_png_atomic, write_text_atomic

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402  (after the headless backend is chosen)


BASELINE = "none"  # the level-0 cell every factor shares
THRESHOLDS_MM = (5.0, 10.0, 20.0)  # besides the task's own success threshold (70 mm)

ORACLE_STAYS, LEARNED_FALLS = 0.95, 0.80  # item 4: the oracle at or above, a learned method below

SIDECAR, LONG_CSV, SUMMARY = "stress.json", "stress_long.csv", "summary"


def factor_plot_name(factor: str) -> str:
    """The file name of a factor's plot: ``stress_<factor>.png``, a user factor's ``module:attribute`` with ':' as '__'."""
    return f"stress_{factor.replace(':', '__')}.png"


def cell_task(factor: str) -> tuple[str, ...]:
    """The tasks a cell runs: grasping for the dynamics factors, positioning else; both at level 0."""
    if factor == BASELINE:
        return ("positioning", "grasping")
    return ("grasping",) if factor in DYNAMICS_FACTORS else ("positioning",)

# ---- tables --------------------------------------------------------------------------------------------
def metric_names(threshold_mm: float) -> list[str]:
    """Success metrics: at each stress threshold and the task's, then the grasp."""
    return [_metric(t) for t in sorted({*THRESHOLDS_MM, threshold_mm})] + ["grasp"]


def _metric(threshold_mm: float) -> str:
    return f"{threshold_mm:g}mm"


def long_table(rows: Sequence[Mapping], factors: Sequence[str], levels: Sequence[int], methods: Sequence[str],
               threshold_mm: float):
    """One row per method, factor and level (level 0 from the shared cell, restricted to the factor's task)."""

    by_cell: dict[tuple, list[Mapping]] = {}
    for row in rows:
        by_cell.setdefault((row["method"], row["factor"], int(row["level"]), row["task"]), []).append(row)
    out = []
    for method in methods:
        for factor in factors:
            task = cell_task(factor)[0]
            for level in sorted(set(levels)):
                cell = by_cell.get((method, BASELINE if level == 0 else factor, level, task), [])
                if not cell:
                    continue
                errors_mm = np.array([1000.0 * r["final_error_m"] for r in cell])
                line: dict[str, Any] = {
                    "method": method, "factor": factor, "level": level, "magnitude": factor_of(factor).magnitudes[level],
                    "unit": factor_of(factor).unit, "task": task, "baseline_shared": level == 0, "n": len(cell),
                    "mean_error_mm": float(errors_mm.mean()), "median_error_mm": float(np.median(errors_mm))}
                for t in sorted({*THRESHOLDS_MM, threshold_mm}):
                    _rate_columns(line, _metric(t), int((errors_mm < t).sum()), len(cell), wilson_interval)
                if task == "grasping":
                    _rate_columns(line, "grasp", sum(bool(r["success"]) for r in cell), len(cell), wilson_interval)
                out.append(line)
    return pd.DataFrame(out)


def _rate_columns(line: dict, metric: str, successes: int, n: int, wilson) -> None:
    low, high = wilson(successes, n)
    line.update({f"successes_{metric}": successes, f"rate_{metric}": successes / n,
                 f"ci_low_{metric}": low, f"ci_high_{metric}": high})


def summary_table(long, threshold_mm: float):
    """Per factor, method and metric: success (%) at each level and its drop against level 0 (points)."""

    out = []
    for (factor, method), group in long.groupby(["factor", "method"], sort=False):
        by_level = group.set_index("level")
        for metric in metric_names(threshold_mm):
            column = f"rate_{metric}"
            if column not in by_level or by_level[column].isna().all():
                continue
            rates = {int(level): 100.0 * value for level, value in by_level[column].items() if not pd.isna(value)}
            line: dict[str, Any] = {"factor": factor, "method": method, "metric": metric}
            line.update({f"L{level}_pct": rates.get(level) for level in range(5)})
            drops = [rates[0] - rates[level] for level in rates if level > 0] if 0 in rates else []
            line["mean_drop_pp"] = sum(drops) / len(drops) if drops else None
            line["max_drop_pp"] = max(drops) if drops else None
            top = max(rates)
            line["change_at_top_level_pct"] = (100.0 * (rates[top] - rates[0]) / rates[0]
                                               if 0 in rates and top > 0 and rates[0] > 0 else None)
            out.append(line)
    return pd.DataFrame(out)


def separation(long, methods: Sequence[str], threshold_mm: float) -> list[dict[str, Any]]:
    """Per factor and metric: the levels above 0 where the oracle is >= 95% and a learned method below 80%.

    A learned method that is below 80% at level 0 already is not separated by the perturbation: it is
    listed in ``below_at_level_0`` instead.
    """
    if "oracle" not in methods or long.empty:
        return []
    learned = [m for m in methods if m != "oracle"]
    out = []
    for factor in dict.fromkeys(long["factor"]):
        rows = long[long["factor"] == factor]
        for metric in metric_names(threshold_mm):
            column = f"rate_{metric}"
            if column not in rows or rows[column].isna().all():
                continue
            rate = {(r.method, int(r.level)): getattr(r, column) for r in rows.itertuples()}
            below_at_0 = [m for m in learned if rate.get((m, 0), 1.0) < LEARNED_FALLS]
            hits = [(m, level, rate[("oracle", level)], rate[(m, level)])
                    for (m, level) in sorted(rate) if m in learned and m not in below_at_0 and level > 0
                    and ("oracle", level) in rate and rate[("oracle", level)] >= ORACLE_STAYS
                    and rate[(m, level)] < LEARNED_FALLS]
            out.append({"factor": factor, "metric": metric, "hits": hits, "below_at_level_0": below_at_0,
                        "oracle_min": min((v for (m, _), v in rate.items() if m == "oracle"), default=math.nan),
                        "learned_min": {m: min((v for (mm, _), v in rate.items() if mm == m), default=math.nan)
                                        for m in learned}})
    return out

# ---- files ---------------------------------------------------------------------------------------------
def write_outputs(long, summary, results_dir: Path, sidecar: dict, threshold_mm: float,
                  methods: Sequence[str]) -> dict[str, Path]:
    """stress_long.csv, summary.csv, summary.md and one PNG per factor."""
    paths = {"long": results_dir / LONG_CSV, "summary_csv": results_dir / f"{SUMMARY}.csv",
             "summary_md": results_dir / f"{SUMMARY}.md"}
    write_text_atomic(paths["long"], long.to_csv(index=False, float_format="%.6g"))
    write_text_atomic(paths["summary_csv"], summary.to_csv(index=False, float_format="%.4g"))
    write_text_atomic(paths["summary_md"], summary_markdown(long, summary, sidecar, threshold_mm, methods))
    for factor in dict.fromkeys(long["factor"]) if not long.empty else []:
        paths[f"png_{factor}"] = factor_plot(long[long["factor"] == factor], factor, results_dir / factor_plot_name(factor),
                                             threshold_mm, methods)
    return paths


def summary_markdown(long, summary, sidecar: dict, threshold_mm: float, methods: Sequence[str]) -> str:
    """The summary: drop tables per metric, then where the oracle and the learned methods separate."""
    provenance = (f"Run `{sidecar.get('run')}`, seed {sidecar.get('seed')}, commit {sidecar.get('git_commit')}"
                  f"{' (dirty)' if sidecar.get('git_dirty') else ''}; {sidecar.get('trials_per_object')} trials per "
                  f"object and task on {len(sidecar.get('objects', []))} objects; command "
                  f"`{sidecar.get('command_line')}`.")
    legend = ("Each cell: `L0 -> L4 (mean drop)`: success (%) at level 0 (shared by every factor) and at the highest "
              "level run, and the mean change in percentage points over the levels above 0. Positioning factors run "
              "positioning trials, the dynamics factors grasping trials (their error columns are the pre-grasp "
              "error before the grasp).")
    lines = ["# Stress suite: success against level 0 per factor", "", provenance, "", legend, ""]
    for metric in metric_names(threshold_mm):
        part = summary[summary["metric"] == metric] if not summary.empty else summary
        if part.empty:
            continue
        title = "grasp success" if metric == "grasp" else f"positioning success below {metric[:-2]} mm"
        lines += [f"## {title}", "", "| factor | " + " | ".join(methods) + " |", "|---|" + "---|" * len(methods)]
        for factor in dict.fromkeys(part["factor"]):
            cells_md = []
            for method in methods:
                row = part[(part["factor"] == factor) & (part["method"] == method)]
                cells_md.append(_drop_cell(row.iloc[0]) if len(row) else "-")
            lines.append(f"| {factor} | " + " | ".join(cells_md) + " |")
        lines.append("")
    lines += _separation_markdown(separation(long, methods, threshold_mm), methods)
    lines += ["## Factors", "", "| factor | levels 0..4 | unit | what changes |", "|---|---|---|---|"]
    for name in dict.fromkeys(long["factor"]) if not long.empty else []:
        f = factor_of(name)
        lines.append(f"| {name} | {', '.join(f'{m:g}' for m in f.magnitudes)} | {f.unit} | {f.description} |")
    return "\n".join(lines) + "\n"


def _drop_cell(row) -> str:

    levels = [level for level in range(5) if not pd.isna(row.get(f"L{level}_pct"))]
    if not levels:
        return "-"
    start, end = row.get("L0_pct"), row[f"L{max(levels)}_pct"]
    drop = row.get("mean_drop_pp")
    start_text = "?" if pd.isna(start) else f"{start:.0f}"
    drop_text = "" if drop is None or pd.isna(drop) else f" ({-drop:+.1f} pp)"
    return f"{start_text} -> {end:.0f}{drop_text}"


def _separation_markdown(found: list[dict[str, Any]], methods: Sequence[str]) -> list[str]:
    scope = (f"Levels above 0 only, for learned methods at or above {LEARNED_FALLS:.0%} at level 0 (else the "
             "perturbation is not what separates them).")
    lines = [f"## Where the oracle stays >= {ORACLE_STAYS:.0%} while a learned method falls below {LEARNED_FALLS:.0%}",
             "", scope, ""]
    if not found:
        return lines + ["Not evaluated: the oracle was not among the methods.", ""]
    hits = [f for f in found if f["hits"]]
    if hits:
        lines += ["| factor | metric | separating levels: method L<level> (oracle % / method %) |", "|---|---|---|"]
        for f in hits:
            by_method: dict[str, list[str]] = {}
            for m, level, oracle, value in f["hits"]:
                by_method.setdefault(m, []).append(f"L{level} ({100 * oracle:.0f} / {100 * value:.0f})")
            text = "; ".join(f"{m}: {', '.join(parts)}" for m, parts in by_method.items())
            lines.append(f"| {f['factor']} | {f['metric']} | {text} |")
        lines.append("")
    quiet = [f for f in found if not f["hits"]]
    if quiet:
        learned = [m for m in methods if m != "oracle"]
        metrics = list(dict.fromkeys(f["metric"] for f in quiet))
        lines += [("Nothing separates for any factor or metric. " if not hits else
                   "Nothing separates for these factors and metrics. ")
                  + f"Lowest success over the levels (%), oracle / {' / '.join(learned)}; * below "
                  f"{LEARNED_FALLS:.0%} at level 0 already:", "",
                  "| factor | " + " | ".join(metrics) + " |", "|---|" + "---|" * len(metrics)]
        for factor in dict.fromkeys(f["factor"] for f in quiet):
            cells_md = []
            for metric in metrics:
                f = next((q for q in quiet if q["factor"] == factor and q["metric"] == metric), None)
                cells_md.append("" if f is None else " / ".join(
                    [_pct(f["oracle_min"])] + [_pct(f["learned_min"].get(m)) + ("*" if m in f["below_at_level_0"] else "")
                                               for m in learned]))
            lines.append(f"| {factor} | " + " | ".join(cells_md) + " |")
        lines.append("")
    return lines


def _pct(value) -> str:
    return "-" if value is None or (isinstance(value, float) and math.isnan(value)) else f"{100 * value:.0f}"


def factor_plot(rows, factor: str, path: Path, threshold_mm: float, methods: Sequence[str]) -> Path:
    """Success vs level for one factor: one panel per metric, one line per method, Wilson 95% bands."""
    metrics = [m for m in metric_names(threshold_mm) if f"rate_{m}" in rows and not rows[f"rate_{m}"].isna().all()]
    fig, axes = plt.subplots(1, len(metrics), figsize=(3.2 * len(metrics), 3.0), sharey=True, squeeze=False)
    spec = factor_of(factor)
    for ax, metric in zip(axes[0], metrics):
        for method in methods:
            part = rows[rows["method"] == method].sort_values("level")
            if part.empty:
                continue
            (line,) = ax.plot(part["level"], 100 * part[f"rate_{metric}"], marker="o", label=method)
            ax.fill_between(part["level"], 100 * part[f"ci_low_{metric}"], 100 * part[f"ci_high_{metric}"],
                            color=line.get_color(), alpha=0.12)
        ax.set_title("grasp success" if metric == "grasp" else f"error < {metric[:-2]} mm")
        ax.set_xticks(range(5), [f"{level}\n{spec.magnitudes[level]:g}" for level in range(5)])
        ax.set_xlabel(f"level / {spec.unit}")
        ax.set_ylim(-3, 103)
    axes[0][0].set_ylabel("success (%)")
    axes[0][-1].legend(fontsize=8)
    fig.suptitle(f"{factor}: {spec.description}", fontsize=9)
    fig.tight_layout()
    write_png_atomic(fig, path, dpi=100)
    return path
