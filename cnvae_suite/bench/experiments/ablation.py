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
same whatever the count, bench/engine/manifest.make_manifest), frozen in runs/<profile>/ablation/manifest.json.
"""
from __future__ import annotations

import time
from dataclasses import asdict, dataclass, replace
from pathlib import Path
from typing import Any

from cnvae_suite.bench.experiments.benchmark import PUBLISHED_PROFILE, Profile, get_profile, profile_train_job, trial_manifest
from cnvae_suite.bench.experiments.options import AblationOptions, compute_fields, results_folder
from cnvae_suite.bench.experiments.stages import collect_dataset, run_method_trials, train_models, trial_pool
from cnvae_suite.bench.report.ablation_report import GOALS, MODELS, ablation_table, write_ablation
from cnvae_suite.bench.report.provenance import fresh_run, run_metadata, wall_time_record
from cnvae_suite.bench.report.summary import command_summary
from cnvae_suite.bench.report.table1 import correlation_table
from cnvae_suite.data.dataset import SequenceDataset, load_dataset
from cnvae_suite.errors import CnvaeError
from cnvae_suite.io_utils import guard_results
from cnvae_suite.objects.specs import load_object_specs
from cnvae_suite.world_model.checkpoint import load_world_model

ABLATION_FILES = ("ablation.csv", "ablation.md", "ablation.json", "ablation.png")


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




# Every rung's epoch cap unless --epochs sets one: the benchmark's count when the ladder in
# results/ablation.* was run (docs/history.md); the paper profile has trained 30 since.
MAX_EPOCHS = 40


def method_name(model: str, goal: str, control: str) -> str:
    """The registered method (bench/engine/methods.py) of a model, goal protocol and control."""
    return f"{model}{'.latent_units' if control == 'latent_units' else ''}{'.one_goal' if goal == 'one_goal' else ''}"


def run_ablation(options: AblationOptions) -> dict:
    """Train every rung, run Table I and the trials, write results/ablation.*; returns the sidecar."""
    if options.trials_per_object < 1:
        raise CnvaeError(f"--trials-per-object {options.trials_per_object} must be >= 1")
    if options.early_stop_patience < 0:
        raise CnvaeError(f"--early-stop-patience {options.early_stop_patience} must be >= 0")
    profile = replace(get_profile(options.profile), early_stop_patience=options.early_stop_patience,
                      epochs=MAX_EPOCHS if options.epochs is None else options.epochs)
    catalog = load_object_specs(options.objects_file)
    known = tuple(profile.known or catalog.known)
    run_dir = Path(options.runs_dir) / profile.name
    results_dir = results_folder(options, run_dir, profile.name == PUBLISHED_PROFILE)
    fresh = fresh_run(run_dir)  # before guard_results claims files in a results folder inside it
    guard_results(results_dir, ABLATION_FILES, options.overwrite)
    timings: dict[str, float] = {}
    started = time.perf_counter()
    data_path = run_dir / "data.hdf5"
    collect_dataset(data_path, known, profile.episodes_per_object, profile.steps_per_episode, options)
    t0 = time.perf_counter()
    checkpoints = _train_rungs(run_dir, data_path, profile, options)
    timings["train_s"] = time.perf_counter() - t0
    dataset = load_dataset(data_path)
    t0 = time.perf_counter()
    correlations = _correlations(checkpoints, dataset, options.seed)
    timings["table1_s"] = time.perf_counter() - t0
    t0 = time.perf_counter()
    trial_profile = replace(profile, positioning_trials=options.trials_per_object, grasping_trials=0)
    manifest = trial_manifest(run_dir / "ablation", known, (), catalog, trial_profile, options, dataset.env_meta)
    rows = _trials(run_dir, checkpoints, manifest, trial_profile, options, dataset.env_meta)
    timings["trials_s"] = time.perf_counter() - t0
    timings["total_s"] = time.perf_counter() - started
    table = ablation_table(RUNGS, rows, correlations)
    sidecar = _sidecar(options, profile, checkpoints, timings, fresh, known)
    paths = write_ablation(table, RUNGS, results_dir, sidecar)
    print(command_summary(f"cnvae-suite ablation: profile {profile.name}, seed {options.seed}, "
                          f"{timings['total_s']:.0f} s ({'fresh run' if fresh else 'resumed'})",
                          ablation_lines(table), paths.values()))
    return sidecar


def _train_rungs(run_dir: Path, data_path: Path, profile: Profile, options: AblationOptions) -> dict[tuple[str, str], Path]:
    """Checkpoint per (train_key, model), each under the first rung that trains its config."""
    jobs = {}
    for rung in RUNGS:
        for model in MODELS:
            key = (rung.train_key, model)
            if key in jobs:
                continue
            # named after the first rung that trains this config
            folder = run_dir / "ablation" / rung.name
            jobs[key] = profile_train_job(folder / model, data_path, model, (), profile, options.seed,
                                          variant=rung.variant, fields=dict(rung.fields))
    return train_models(jobs, options)


def _correlations(checkpoints: dict[tuple[str, str], Path], dataset: SequenceDataset, seed: int) -> dict[tuple[str, str], dict]:
    """Table I's held-out |r| per axis with its bootstrap CI, per (train_key, model)."""
    keys = list(checkpoints)
    table = correlation_table({f"{k}/{m}": load_world_model(checkpoints[k, m]) for k, m in keys}, dataset, seed=seed)
    columns = [c for c in table.columns if c.startswith("abs_corr_")]
    return {key: {c: float(table.iloc[i][c]) for c in columns} for i, key in enumerate(keys)}


def _trials(run_dir: Path, checkpoints: dict[tuple[str, str], Path], manifest: list, profile: Profile,
            options: AblationOptions, env_meta: dict) -> list[dict]:
    """Every rung x model x goal protocol on the ablation manifest; rows carry rung, model and goal."""
    rows: list[dict] = []
    with trial_pool(options) as pool:  # one set of workers and envs for every rung
        for rung in RUNGS:
            for model in MODELS:
                for goal in GOALS:
                    method = method_name(model, goal, rung.control)
                    store = run_dir / "ablation" / rung.name / "trials.jsonl"
                    found = run_method_trials(method, checkpoints[rung.train_key, model], manifest, store, options,
                                              env_meta, profile.max_steps, label=f" (rung {rung.name})", pool=pool)
                    rows += [{**row, "rung": rung.name, "model": model, "goal": goal} for row in found]
    return rows


def _sidecar(options: AblationOptions, profile: Profile, checkpoints: dict, timings: dict, fresh: bool,
             known: tuple[str, ...]) -> dict:

    return run_metadata(list(options.command), {**compute_fields(options),
        "profile": asdict(profile),
        "seed": options.seed,
        "trials_per_object": options.trials_per_object,
        "rungs": [asdict(rung) | {"train_key": rung.train_key} for rung in RUNGS],
        "checkpoints": {f"{k}/{m}": str(v) for (k, m), v in checkpoints.items()},
        **wall_time_record(timings, fresh),
        "objects_known": list(known),
    })


def ablation_lines(table) -> list[str]:
    """Per rung: NVAE's and CNVAE's one-goal successes below 10 mm and their min-axis |r|."""
    ours = table[table["rung"] != "published"]
    lines = [f"{'Rung (one goal, < 10 mm; min-axis |r|)':<44} {'NVAE':>16} {'CNVAE':>16}"]
    for index, rung in enumerate(RUNGS):
        cells = []
        for model in MODELS:
            row = ours[(ours["rung"] == rung.name) & (ours["model"] == model) & (ours["goal"] == "one_goal")].iloc[0]
            cells.append(f"{int(row['below_10_mm'])}/{int(row['trials'])}; {min(row['abs_corr_x'], row['abs_corr_y']):.3f}")
        lines.append(f"{f'{index}. {rung.name}':<44} {cells[0]:>16} {cells[1]:>16}")
    return lines

