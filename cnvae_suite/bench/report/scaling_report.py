"""The scaling curves' table, Markdown and figure: one row per point x model x goal protocol.

A point is the experiment's (experiments/scaling.py): its `key`, `objects`, `episodes` and `axes`.
"""
from __future__ import annotations

import math
from pathlib import Path
from typing import Any, Sequence

import matplotlib
import numpy as np
import pandas as pd

from cnvae_suite.bench.report.stats import wilson_interval
from cnvae_suite.bench.report.tables import TIGHT_THRESHOLDS_MM, positioning_summary, write_table
from cnvae_suite.errors import CnvaeError
from cnvae_suite.io_utils import write_png_atomic
from cnvae_suite.world_model.config import TrainConfig

matplotlib.use("Agg")
import matplotlib.pyplot as plt # noqa: E402 (after the headless backend is chosen)

MODELS = ("nvae", "cnvae")
GOALS = ("per_object", "one_goal")  # the goal protocols (engine/methods.py): the object's own goal, or one for all
SUCCESS_THRESHOLD_MM = 70.0


def _positioning(rows: list[dict]) -> dict[str, Any]:
    """tables.positioning_summary at the paper's 70 mm, with the success rate the plot draws."""
    summary = positioning_summary(rows, SUCCESS_THRESHOLD_MM)
    head = {k: summary.pop(k) for k in ("trials", "successes")}  # the csv keeps its column order
    return {**head, "success_rate": head["successes"] / head["trials"], **summary}


def scaling_table(points: Sequence, rows: list[dict], correlations: dict, training: dict, epochs: dict,
                  update_budget: int, per_point_objects: dict) -> pd.DataFrame:
    """One row per point x model x goal protocol: where it sits on the axes, what it trained on, Table I
    (the model's) and Table II (the model under that goal protocol)."""
    batch = TrainConfig().batch_size
    lines = []
    for point in points:
        for model in MODELS:
            for goal in GOALS:
                own = [r for r in rows if r["point"] == point.key and r["model"] == model and r.get("goal", "per_object") == goal]
                if not own:
                    raise CnvaeError(f"no scaling trials for {point.key}, {model}, {goal}; rerun the scaling command")
                trained = training[point, model]
                corr = correlations[point, model]
                lines.append({
                    "point": point.key, "axes": "+".join(point.axes), "model": model, "goal": goal, "objects": point.objects,
                    "train_episodes_per_object": point.episodes, "train_episodes": trained["train_episodes"],
                    "epochs": epochs[point], "epochs_trained": trained["epochs_trained"],
                    "updates": trained["epochs_trained"] * math.ceil(trained["train_episodes"] / batch),
                    "update_budget": update_budget,
                    **corr, "min_abs_corr": min(corr["abs_corr_x"], corr["abs_corr_y"]),
                    "trial_objects": len(per_point_objects[point]), **_positioning(own),
                })
    return pd.DataFrame(lines)


def on_axis(table: pd.DataFrame, axis: str) -> pd.DataFrame:
    """The rows of the points on `axis` ("objects" or "episodes")."""
    return table[[axis in axes.split("+") for axes in table["axes"]]]


def scaling_markdown(table: pd.DataFrame) -> str:
    """Both axes as Markdown tables: |r| with CIs, successes with CIs, tighter thresholds, errors."""
    def corr(r, axis):
        return f"{r[f'abs_corr_{axis}']:.3f} [{r[f'abs_corr_{axis}_low']:.3f}, {r[f'abs_corr_{axis}_high']:.3f}]"

    sections = []
    for axis, title, column in (("objects", "Number of training objects", "objects"),
                                ("episodes", "Training episodes per object", "train_episodes_per_object")):
        part = on_axis(table, axis).sort_values([column, "model", "goal"])
        if part.empty:
            continue
        fixed = part.iloc[0]["train_episodes_per_object" if axis == "objects" else "objects"]
        fixed_text = f"{fixed} episodes per object" if axis == "objects" else f"{fixed} objects"
        view = pd.DataFrame({
            title: part[column].tolist(), "Model": part["model"].tolist(), "Goal": part["goal"].tolist(),
            "abs X": [corr(r, "x") for _, r in part.iterrows()], "abs Y": [corr(r, "y") for _, r in part.iterrows()],
            "< 70 mm": [f"{r['successes']}/{r['trials']} [{100 * r['success_low']:.0f}%, {100 * r['success_high']:.0f}%]"
                        for _, r in part.iterrows()],
        })
        for t in TIGHT_THRESHOLDS_MM:
            view[f"< {t:g} mm"] = [f"{int(r[f'below_{t:g}_mm'])}/{r['trials']}" for _, r in part.iterrows()]
        view["Error (mm, successes)"] = ["-" if pd.isna(r["error_mm_mean"]) else f"{r['error_mm_mean']:.2f} ± {r['error_mm_std']:.2f}"
                                         for _, r in part.iterrows()]
        view["Median error (mm)"] = [f"{r['error_mm_median']:.2f}" for _, r in part.iterrows()]
        view["Trial objects"] = part["trial_objects"].tolist()
        view["Epochs (updates)"] = [f"{r['epochs_trained']} ({r['updates']})" for _, r in part.iterrows()]
        sections.append(f"### {title} (at {fixed_text})\n\n" + view.to_markdown(index=False))
    note = ("\n\nabs X / abs Y: held-out |Pearson r| (Table I) over the model's own training objects [95% bootstrap CI "
            "over episodes]; < 70 mm: positioning successes (Table II) [95% Wilson CI] with the goal latent of the trial's "
            "own object (per_object) or one goal for every object (one_goal); error over the successes. Points with "
            "more objects than trial objects run their trials on a fixed seeded sample. "
            "Every model gets the same update budget (epochs = budget / updates per epoch, capped).\n")
    return "\n\n".join(sections) + note


def write_scaling(table: pd.DataFrame, out_dir: Path, sidecar: dict) -> dict[str, Path]:
    """scaling.csv, .md, .png and the .json sidecar (written last: its presence means the rest is whole)."""
    return write_table(table, out_dir, "scaling", sidecar, markdown=scaling_markdown(table),
                       plot=lambda path: scaling_plot(table, path), with_rows=True)


def scaling_plot(table: pd.DataFrame, path: Path) -> Path:
    """Two rows (object count, episodes per object) x three panels: min-axis |r| (one line per model),
    success below 10 mm and median error (log), one line per model and goal protocol (dotted: one goal)."""
    fig, axes = plt.subplots(2, 3, figsize=(13, 7), squeeze=False)
    for row_axes, (axis, column, label) in zip(axes, (("objects", "objects", "training objects"),
                                                     ("episodes", "train_episodes_per_object", "training episodes per object"))):
        part = on_axis(table, axis)
        for model, marker in zip(MODELS, ("o", "s")):
            for goal, style in zip(GOALS, ("-", ":")):
                own = part[(part["model"] == model) & (part["goal"] == goal)].sort_values(column)
                if own.empty:
                    continue
                name = f"{model}, {goal}"
                if goal == GOALS[0]:  # |r| belongs to the model, not the goal protocol
                    row_axes[0].plot(own[column], own["min_abs_corr"], marker=marker, label=model)
                rate = own["below_10_mm"] / own["trials"]
                low_high = np.array([wilson_interval(int(s), int(n)) for s, n in zip(own["below_10_mm"], own["trials"])])
                row_axes[1].errorbar(own[column], 100 * rate, yerr=100 * np.abs(low_high.T - rate.to_numpy()),
                                     marker=marker, linestyle=style, capsize=3, label=f"{name} < 10 mm")
                row_axes[2].plot(own[column], own["error_mm_median"], marker=marker, linestyle=style, label=name)
        for ax, title in zip(row_axes, ("held-out min-axis |r| (Table I)", "positioned (%, < 10 mm with Wilson CI)",
                                        "median final error (mm)")):
            ax.set_xscale("log")
            values = sorted(part[column].unique())
            ax.set_xticks(values, [str(v) for v in values])
            ax.minorticks_off()
            ax.set_xlabel(label)
            ax.set_title(title, fontsize=10)
        row_axes[2].set_yscale("log")
        row_axes[0].legend(fontsize=8)
        row_axes[1].legend(fontsize=7)
        row_axes[2].legend(fontsize=7)
    fig.tight_layout()
    write_png_atomic(fig, path, dpi=100)
    return Path(path)
