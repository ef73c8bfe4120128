"""The ablation ladder's table, Markdown and figure: one row per rung x model x goal protocol, then the paper's rows.

The rungs themselves (what each changes, how it trains) are the experiment's (experiments/ablation.py).
"""
from __future__ import annotations

from pathlib import Path
from typing import Sequence

import matplotlib
import numpy as np
import pandas as pd

from cnvae_suite.bench.report import paper_numbers
from cnvae_suite.bench.report.stats import wilson_interval
from cnvae_suite.bench.report.tables import TIGHT_THRESHOLDS_MM, positioning_summary, write_table
from cnvae_suite.errors import CnvaeError
from cnvae_suite.io_utils import write_png_atomic

matplotlib.use("Agg")
import matplotlib.pyplot as plt # noqa: E402 (after the headless backend is chosen)

MODELS = ("nvae", "cnvae")
GOALS = ("per_object", "one_goal")
SUCCESS_THRESHOLD_MM = 70.0


def ablation_table(rungs: Sequence, rows: list[dict], correlations: dict[tuple[str, str], dict]) -> pd.DataFrame:
    """One row per rung x model x goal protocol, then the paper's published rows."""
    lines = []
    for index, rung in enumerate(rungs):
        for model in MODELS:
            for goal in GOALS:
                own = [r for r in rows if r["rung"] == rung.name and r["model"] == model and r["goal"] == goal]
                if not own:
                    raise CnvaeError(f"no ablation trials for rung {rung.name!r}, {model}, {goal}; rerun the ablation")
                lines.append({"rung_index": index, "rung": rung.name, "change": rung.change, "model": model, "goal": goal,
                              "control": rung.control, "variant": rung.variant, "fields": dict(rung.fields) or "",
                              **correlations[rung.train_key, model], **positioning_summary(own, SUCCESS_THRESHOLD_MM)})
    for model, (x, y) in paper_numbers.TABLE1_ABS_CORR.items():
        total = paper_numbers.TABLE2_TOTAL[model]
        low, high = wilson_interval(total.successes, total.trials)
        lines.append({"rung_index": len(rungs), "rung": "published", "change": "the paper's Tables I (2 objects) and II",
                      "model": model, "goal": "per_object", "control": "latent_units", "variant": "paper",
                      "abs_corr_x": x, "abs_corr_y": y, "trials": total.trials, "successes": total.successes,
                      "success_low": low, "success_high": high})
    return pd.DataFrame(lines)


def ablation_markdown(table: pd.DataFrame) -> str:
    """The ladder as a Markdown table: |r| with CIs, successes with CIs, tighter thresholds, errors."""
    def corr(r, axis):
        low = r.get(f"abs_corr_{axis}_low")
        value = f"{r[f'abs_corr_{axis}']:.3f}"
        return value if low is None or pd.isna(low) else f"{value} [{low:.3f}, {r[f'abs_corr_{axis}_high']:.3f}]"

    view = pd.DataFrame({
        "Rung": [f"{r['rung_index']}. {r['rung']}" for _, r in table.iterrows()],
        "Change": table["change"], "Model": table["model"], "Goal": table["goal"],
        "abs X": [corr(r, "x") for _, r in table.iterrows()], "abs Y": [corr(r, "y") for _, r in table.iterrows()],
        "< 70 mm": [f"{r['successes']}/{r['trials']} [{100 * r['success_low']:.0f}%, {100 * r['success_high']:.0f}%]"
                    for _, r in table.iterrows()],
    })
    for t in TIGHT_THRESHOLDS_MM:
        column = f"below_{t:g}_mm"
        view[f"< {t:g} mm"] = ["-" if pd.isna(r.get(column)) else f"{int(r[column])}/{r['trials']}" for _, r in table.iterrows()]
    view["Error (mm, successes)"] = ["-" if pd.isna(r.get("error_mm_mean")) else f"{r['error_mm_mean']:.2f} ± {r['error_mm_std']:.2f}"
                                     for _, r in table.iterrows()]
    view["Median error (mm)"] = ["-" if pd.isna(r.get("error_mm_median")) else f"{r['error_mm_median']:.2f}" for _, r in table.iterrows()]
    note = ("\n\nEach rung changes one thing from the rung before (Change). abs X / abs Y: held-out |Pearson r| "
            "(Table I, all objects) [95% bootstrap CI]; < 70 mm: positioning successes [95% Wilson CI]; the "
            "'published' rows are the paper's Table I (two objects) and Table II (10 objects x 50 trials).\n")
    return view.to_markdown(index=False) + note


def write_ablation(table: pd.DataFrame, rungs: Sequence, out_dir: Path, sidecar: dict) -> dict[str, Path]:
    """ablation.csv, .md, .png and the .json sidecar (written last: its presence means the rest is whole)."""
    return write_table(table, out_dir, "ablation", sidecar, markdown=ablation_markdown(table),
                       plot=lambda path: ablation_plot(table, rungs, path), with_rows=True)


def ablation_plot(table: pd.DataFrame, rungs: Sequence, path: Path) -> Path:
    """Three panels over the rungs: min-axis |r|, success below 10 mm, median error (log)."""
    ours = table[table["rung"] != "published"]
    fig, axes = plt.subplots(1, 3, figsize=(14, 3.8))
    ticks = [f"{i}. {name}" for i, name in enumerate(r.name for r in rungs)]
    for model in MODELS:
        for goal, style in zip(GOALS, ("-", "--")):
            part = ours[(ours["model"] == model) & (ours["goal"] == goal)].sort_values("rung_index")
            label = f"{model}, {goal}"
            axes[0].plot(part["rung_index"], np.minimum(part["abs_corr_x"], part["abs_corr_y"]), style, marker="o", label=label)
            axes[1].plot(part["rung_index"], 100.0 * part["below_10_mm"] / part["trials"], style, marker="o", label=label)
            axes[2].plot(part["rung_index"], part["error_mm_median"], style, marker="o", label=label)
    for ax, title in zip(axes, ("held-out min-axis |r| (Table I)", "positioned < 10 mm (%)", "median final error (mm)")):
        ax.set_xticks(range(len(rungs)), ticks, rotation=30, ha="right", fontsize=8)
        ax.set_title(title, fontsize=10)
    axes[2].set_yscale("log")
    axes[0].legend(fontsize=8)
    fig.tight_layout()
    write_png_atomic(fig, path, dpi=100)
    return Path(path)
