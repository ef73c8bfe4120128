"""The ablation ladder: from the paper-exact variant to our default, one change at a time.

Each rung changes one thing from the rung before (RUNGS); every rung trains NVAE and CNVAE on the
benchmark profile's data set (runs/<profile>/data.hdf5, collected if missing) and reports, per
model and goal protocol (per_object, one_goal): Table I's held-out |r| per axis with bootstrap CIs
and Table II's positioning at `trials_per_object` trials per known object (success < 70 mm with a
Wilson CI, success below 5, 10 and 20 mm, error over successes, median error), beside the paper's
published numbers. Every rung trains under runs/<profile>/ablation/<rung>/<model> (rungs that only
change the control share the models of the rung before) with the same stopping rule: at most
MAX_EPOCHS (40, `--epochs`), stopped on a plateau of held-out |r| and loss (`early_stop_patience`, default 5;
world_model/training.early_stop_reason), so that the full-resolution decoder of the paper rung
(about 9x the cost per image) does not set the ladder's wall time. The benchmark's own models
train every epoch, so the default rung here is not the benchmark's checkpoint.
Trials are the first `trials_per_object` of the benchmark's per-object trials (trial k is the
same whatever the count, bench/harness.make_manifest), frozen in runs/<profile>/ablation/manifest.json.
"""
from __future__ import annotations

import time
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from cnvae_suite.bench import paper_numbers
from cnvae_suite.bench.pipeline import BenchmarkOptions, get_profile
from cnvae_suite.bench.provenance import fresh_run
from cnvae_suite.bench.stats import wilson_interval
from cnvae_suite.bench.tables import TIGHT_THRESHOLDS_MM, positioning_summary
from cnvae_suite.errors import CnvaeError

MODELS = ("nvae", "cnvae")
GOALS = ("per_object", "one_goal")
ABLATION_FILES = ("ablation.csv", "ablation.md", "ablation.json", "ablation.png")
SUCCESS_THRESHOLD_MM = 70.0


@dataclass(frozen=True)
class Rung:
    """One rung: a training config (variant + fields) and a control."""

    name: str
    change: str  # what differs from the rung before
    variant: str = "default"
    fields: tuple[tuple[str, Any], ...] = ()
    control: str = "ls_map"

    @property
    def train_key(self) -> str:
        """Rungs with the same training config share their models."""
        return "default" if self.variant == "default" and not self.fields else \
            "-".join([self.variant, *(f"{k}={v}" for k, v in self.fields)])


# The full-resolution decoder is changed first: it is the costly one (about 9x per image), so only
# the first training rung pays for it.
RUNGS = (
    Rung("paper", "the paper's Eq. (1)-(6): --variant paper, Eq. (6) in latent units", variant="paper", control="latent_units"),
    Rung("ls_map", "control by the least-squares map W instead of the signed permutation", variant="paper"),
    Rung("decoder_s4", "decoder broadcast at 16x16 + upsampling (decoder_downsample 4)",
         fields=(("transition", "acceleration"), ("initial_prior_std", 0.0))),
    Rung("damped", "damped transition (B learned) instead of A = B = 0, C_u = I", fields=(("initial_prior_std", 0.0),)),
    Rung("default", "x_0 prior N(0, 0.3^2): our default"),
)


@dataclass
class AblationOptions:
    """One `cnvae-suite ablation` run: the benchmark's options plus the trial count."""

    benchmark: BenchmarkOptions = field(default_factory=lambda: BenchmarkOptions(profile="paper"))
    trials_per_object: int = 10
    early_stop_patience: int = 5  # every rung's stopping rule (0: every epoch up to the cap)


# Every rung's epoch cap unless --epochs sets one: the benchmark's count when the ladder was
# measured (results/ablation.*, f78676e); the paper profile has trained 30 since.
MAX_EPOCHS = 40


def method_name(model: str, goal: str, control: str) -> str:
    """The registered method (bench/methods.py) of a model, goal protocol and control."""
    return f"{model}{'.latent_units' if control == 'latent_units' else ''}{'.one_goal' if goal == 'one_goal' else ''}"


def run_ablation(options: AblationOptions) -> dict:
    """Train every rung, run Table I and the trials, write results/ablation.*; returns the sidecar."""
    from cnvae_suite.bench import pipeline
    from cnvae_suite.data.dataset import load_dataset
    from cnvae_suite.io_utils import guard_results
    from cnvae_suite.objects.specs import load_object_specs

    bench = options.benchmark
    if options.trials_per_object < 1:
        raise CnvaeError(f"--trials-per-object {options.trials_per_object} must be >= 1")
    if options.early_stop_patience < 0:
        raise CnvaeError(f"--early-stop-patience {options.early_stop_patience} must be >= 0")
    profile = replace(get_profile(bench.profile), early_stop_patience=options.early_stop_patience,
                      epochs=MAX_EPOCHS if bench.epochs is None else bench.epochs)
    catalog = load_object_specs(bench.objects_file)
    known = tuple(profile.known or catalog.known)
    run_dir = Path(bench.runs_dir) / profile.name
    results_dir = Path(bench.results_dir or ("results" if profile.name == "paper" else run_dir / "results"))
    guard_results(results_dir, ABLATION_FILES, bench.overwrite)
    fresh = fresh_run(run_dir)
    timings: dict[str, float] = {}
    started = time.perf_counter()
    data_path = run_dir / "data.hdf5"
    pipeline._collect(data_path, known, profile, bench)
    t0 = time.perf_counter()
    checkpoints = _train_rungs(run_dir, data_path, profile, bench)
    timings["train_s"] = time.perf_counter() - t0
    dataset = load_dataset(data_path)
    t0 = time.perf_counter()
    correlations = _correlations(checkpoints, dataset, bench.seed)
    timings["table1_s"] = time.perf_counter() - t0
    t0 = time.perf_counter()
    trial_profile = replace(profile, positioning_trials=options.trials_per_object, grasping_trials=0)
    manifest = pipeline.trial_manifest(run_dir / "ablation", known, (), catalog, trial_profile, bench, dataset.env_meta)
    rows = _trials(run_dir, checkpoints, manifest, trial_profile, bench, dataset.env_meta)
    timings["trials_s"] = time.perf_counter() - t0
    timings["total_s"] = time.perf_counter() - started
    table = ablation_table(rows, correlations)
    sidecar = _sidecar(bench, profile, options, checkpoints, timings, fresh, known)
    write_ablation(table, results_dir, sidecar)
    print(ablation_markdown(table))
    return sidecar


def _train_rungs(run_dir: Path, data_path: Path, profile, bench: BenchmarkOptions) -> dict[tuple[str, str], Path]:
    """Checkpoint per (train_key, model), each under the first rung that trains its config."""
    from cnvae_suite.bench import pipeline

    jobs = {}
    for rung in RUNGS:
        for model in MODELS:
            key = (rung.train_key, model)
            if key in jobs:
                continue
            # named after the first rung that trains this config
            folder = run_dir / "ablation" / rung.name
            jobs[key] = pipeline.train_job(folder / model, data_path, model, (), profile, bench,
                                           variant=rung.variant, fields=dict(rung.fields))
    return pipeline.train_models(jobs, bench)


def _correlations(checkpoints: dict[tuple[str, str], Path], dataset, seed: int) -> dict[tuple[str, str], dict]:
    """Table I's held-out |r| per axis with its bootstrap CI, per (train_key, model)."""
    from cnvae_suite.bench.table1 import correlation_table
    from cnvae_suite.world_model.checkpoint import load_world_model

    keys = list(checkpoints)
    table = correlation_table({f"{k}/{m}": load_world_model(checkpoints[k, m]) for k, m in keys}, dataset, seed=seed)
    columns = [c for c in table.columns if c.startswith("abs_corr_")]
    return {key: {c: float(table.iloc[i][c]) for c in columns} for i, key in enumerate(keys)}


def _trials(run_dir: Path, checkpoints, manifest, profile, bench: BenchmarkOptions, env_meta: dict) -> list[dict]:
    """Every rung x model x goal protocol on the ablation manifest; rows carry rung, model and goal."""
    from cnvae_suite.bench.pipeline import run_method_trials, trial_pool

    rows: list[dict] = []
    with trial_pool(bench) as pool:  # one set of workers and envs for every rung
        for rung in RUNGS:
            for model in MODELS:
                for goal in GOALS:
                    method = method_name(model, goal, rung.control)
                    store = run_dir / "ablation" / rung.name / "trials.jsonl"
                    found = run_method_trials(method, checkpoints[rung.train_key, model], manifest, store, profile, bench,
                                              env_meta, label=f" (rung {rung.name})", pool=pool)
                    rows += [{**row, "rung": rung.name, "model": model, "goal": goal} for row in found]
    return rows


def ablation_table(rows: list[dict], correlations: dict[tuple[str, str], dict]) -> pd.DataFrame:
    """One row per rung x model x goal protocol, then the paper's published rows."""
    lines = []
    for index, rung in enumerate(RUNGS):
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
        lines.append({"rung_index": len(RUNGS), "rung": "published", "change": "the paper's Tables I (2 objects) and II",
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


def write_ablation(table: pd.DataFrame, out_dir: Path, sidecar: dict) -> dict[str, Path]:
    """ablation.csv, .md, .png and the .json sidecar (written last: its presence means the rest is whole)."""
    from cnvae_suite.bench.tables import write_table

    return write_table(table, out_dir, "ablation", sidecar, markdown=ablation_markdown(table),
                       plot=lambda path: ablation_plot(table, path), with_rows=True)


def ablation_plot(table: pd.DataFrame, path: Path) -> Path:
    """Three panels over the rungs: min-axis |r|, success below 10 mm, median error (log)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from cnvae_suite.io_utils import write_png_atomic

    ours = table[table["rung"] != "published"]
    fig, axes = plt.subplots(1, 3, figsize=(14, 3.8))
    ticks = [f"{i}. {name}" for i, name in enumerate(r.name for r in RUNGS)]
    for model in MODELS:
        for goal, style in zip(GOALS, ("-", "--")):
            part = ours[(ours["model"] == model) & (ours["goal"] == goal)].sort_values("rung_index")
            label = f"{model}, {goal}"
            axes[0].plot(part["rung_index"], np.minimum(part["abs_corr_x"], part["abs_corr_y"]), style, marker="o", label=label)
            axes[1].plot(part["rung_index"], 100.0 * part["below_10_mm"] / part["trials"], style, marker="o", label=label)
            axes[2].plot(part["rung_index"], part["error_mm_median"], style, marker="o", label=label)
    for ax, title in zip(axes, ("held-out min-axis |r| (Table I)", "positioned < 10 mm (%)", "median final error (mm)")):
        ax.set_xticks(range(len(RUNGS)), ticks, rotation=30, ha="right", fontsize=8)
        ax.set_title(title, fontsize=10)
    axes[2].set_yscale("log")
    axes[0].legend(fontsize=8)
    fig.tight_layout()
    write_png_atomic(fig, path, dpi=100)
    return Path(path)


def _sidecar(bench: BenchmarkOptions, profile, options: AblationOptions, checkpoints, timings, fresh: bool, known) -> dict:
    from dataclasses import asdict

    from cnvae_suite.bench.provenance import run_metadata, wall_time_record

    return run_metadata(list(bench.command), {
        "profile": asdict(profile),
        "seed": bench.seed,
        "trials_per_object": options.trials_per_object,
        "rungs": [asdict(rung) | {"train_key": rung.train_key} for rung in RUNGS],
        "checkpoints": {f"{k}/{m}": str(v) for (k, m), v in checkpoints.items()},
        **wall_time_record(timings, fresh),
        "objects_known": list(known),
    })
