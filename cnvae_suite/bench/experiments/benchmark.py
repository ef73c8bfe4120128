"""The whole pipeline with one call: collect -> train -> Table I -> trials -> Tables II and III.

Every stage skips what is already done (data set, finished checkpoints, finished trials), so a
killed run resumes by rerunning the same command. The sidecars' wall_time_s then times only the
resumed part, and their fresh_run is false (bench.report.provenance.fresh_run).

Several training seeds (`train_seeds`): the same data set (collected with `seed`) and the same
frozen trial manifest; NVAE and CNVAE are trained and run once per training seed. The models and
trials of training seed == `seed` keep the single-seed paths (runs/<profile>/models/<model>,
trials.jsonl), so a single-seed run resumes into a multi-seed one; the others live under
runs/<profile>/models/seed<k>/<model> and trials_seed<k>.jsonl. The oracle learns nothing and
runs once; the grasps (Table III) and the automatic condition run for the first training seed
only (FIRST_SEED_ONLY_TASKS, FIRST_SEED_ONLY_METHODS). Tables pool every seed's trials (counts,
Wilson CI) and add the mean and spread over seeds; the sidecars hold the per-seed values.

Several data seeds (`data_seeds`, experiments/data_seeds.py): each its own data set, models and
manifest; the tables pool them too and add the spread over data seeds.
"""
from __future__ import annotations

import time
from dataclasses import asdict, dataclass, replace
from pathlib import Path

import pandas as pd

from cnvae_suite.bench.engine.manifest import TrialSpec
from cnvae_suite.bench.engine.methods import BLOB_METHODS, WORLD_MODELS, method_model, methods_where, resolve_method
from cnvae_suite.bench.engine.store import row_result
from cnvae_suite.bench.experiments.data_seeds import (
    DataSeedRun,
    combined_rows,
    combined_table1,
    data_run_dir,
    data_seeds_of,
)
from cnvae_suite.bench.experiments.options import BenchmarkOptions, choose_profile, compute_fields, results_folder
from cnvae_suite.bench.experiments.stages import (
    artifact_dir,
    baseline_artifact,
    collect_dataset,
    first_seed_rows,
    fit_blob_model,
    frozen_manifest,
    model_folder,
    regressor_jobs,
    run_method_trials,
    train_job,
    train_models,
    training_seeds,
    trial_pool,
    trials_file,
)
from cnvae_suite.bench.report.auto_condition_report import write_benchmark_auto_condition
from cnvae_suite.bench.report.fig3 import traversal_figures
from cnvae_suite.bench.report.media import error_plot, trial_video
from cnvae_suite.bench.report.provenance import fresh_run, run_metadata, wall_time_record
from cnvae_suite.bench.report.summary import benchmark_summary
from cnvae_suite.bench.report.table1 import correlation_table, seed_summary_rows, write_correlation_table
from cnvae_suite.bench.report.tables import (
    TIGHT_THRESHOLDS_MM,
    grasping_table,
    positioning_table,
    seed_summary,
    write_table,
)
from cnvae_suite.data.dataset import load_dataset
from cnvae_suite.faults import kill_point
from cnvae_suite.io_utils import guard_results, write_json_atomic
from cnvae_suite.objects.specs import ObjectCatalog, load_object_specs, object_set_file
from cnvae_suite.world_model.checkpoint import load_world_model
from cnvae_suite.world_model.train_many import TrainJob


@dataclass(frozen=True)
class Profile:
    """Sizes of one benchmark run."""

    name: str
    known: tuple[str, ...] | None  # None: every known object of the specs
    episodes_per_object: int
    steps_per_episode: int
    epochs: int
    positioning_trials: int  # per known object (Table II)
    grasping_trials: int  # per known and per unseen object (Table III)
    max_steps: int = 40  # control steps before a positioning trial gives up (the learned ones stop in about 10)
    table1_epochs: int | None = None  # the two-object models see 5x fewer updates per epoch
    table1_objects: tuple[str, ...] | None = None  # None: the specs' table1 set
    early_stop_patience: int = 0  # stop a training on a plateau of held-out |r| and loss (TrainConfig); 0: every epoch
    table1_early_stop_patience: int = 0  # the same for the Table I models
    eval_every: int = 1  # held-out |r| every this many epochs (and at the last) where no plateau rule reads it
    grasping_2f85_objects: tuple[str, ...] = ()  # known objects also grasped with the 2F-85 (its Table III)


# Both goal protocols (engine/methods.py): per-object goals ("nvae", "cnvae") and one goal for all.
# cnvae.auto: the condition inferred from the first image instead of hand-picked (issue 11).
# *.robust: the same models trained under the "cell" randomization (world_model/augment.py).
# The lists below come from the one table of methods (engine/method_specs.py: MethodSpec.benchmark, .table).
BUILTIN_METHODS = methods_where(benchmark=True)  # run in this order
RESULT_FILES = (
    *(f"{stem}.{ext}" for stem in ("table1_correlation", "table2_positioning", "table3_grasping",
                                   "table3_grasping_2f85") for ext in ("csv", "md", "json")),
    "auto_condition.csv", "auto_condition.md", "auto_condition.json",
    "fig3_traversal_nvae_table1.png", "fig3_traversal_cnvae_table1.png", "positioning_error_over_steps.png",
    "trial_nvae.gif", "trial_cnvae.gif",
)
# What runs for the first training seed only: every method's grasps (Table III) and every trial of
# the automatic condition (its report, results/auto_condition.*, reads that seed). Positioning
# (Table II, where the goal protocols part the models) runs for every seed. A grasp is a
# positioning plus about 730 physics substeps of scripted grasp, and it forgives nearly every
# positioning error, so grasps at more seeds cost time and tell little (docs/history.md).
FIRST_SEED_ONLY_TASKS = ("grasping", "grasping_2f85")
FIRST_SEED_ONLY_METHODS = methods_where(benchmark=True, first_seed_only=True)
TABLE_METHODS = methods_where(table=True)  # the paper's columns first, the floor and the ceiling last
# The known objects the Robotiq 2F-85 holds under the strict grasp rule at the task's fixed yaw once
# the oracle has positioned it (docs/history.md). Its fingers stop about 60 mm apart (robosuite
# 1.5.2's linkage collides with itself as it closes), so the narrower objects and the cans its
# fingertips pinch are left out, and so is the 66 mm cracker box, held at the home pose but by the
# pads in only some of its positioned grasps.
GRASPING_2F85_OBJECTS = ("pudding_box", "tuna_fish_can")
PROFILES = {
    # Quick: every stage at a size where the learned controllers already work (a few minutes).
    "quick": Profile("quick", ("mustard_bottle", "tomato_soup_can", "cracker_box"), 20, 15, 20, 5, 3,
                     table1_epochs=30, grasping_2f85_objects=GRASPING_2F85_OBJECTS),
    # Smoke: every stage wired end to end in about a minute (tests; numbers mean nothing).
    # Its 2F-85 object is one the gripper cannot hold: the smoke run wires the table, not its numbers.
    "smoke": Profile("smoke", ("mustard_bottle", "tomato_soup_can"), 4, 6, 2, 1, 1, max_steps=8, table1_epochs=2,
                     grasping_2f85_objects=("tomato_soup_can",)),
    # The 10-object models train every epoch: CNVAE's held-out |r| climbs to its plateau by epoch 30
    # and stays, while a plateau rule stopped it early and lower (docs/history.md). The two-object
    # models stop on a plateau. Their held-out |r| is logged every 5 epochs: it costs time and
    # changes no weight.
    "paper": Profile("paper", None, 30, 15, 30, 50, 20, max_steps=40, table1_epochs=60, table1_early_stop_patience=5,
                     eval_every=5, grasping_2f85_objects=GRASPING_2F85_OBJECTS),
}


PUBLISHED_PROFILE = "paper"  # its tables go to results/ (results/<object set> for an object set)




def get_profile(name: str, epochs: int | None = None) -> Profile:
    """The profile `name`, with `epochs` replaced when given."""
    return choose_profile(PROFILES, name, "profile", epochs)


def run_benchmark(options: BenchmarkOptions) -> dict:
    """Run every stage for every data seed; returns the sidecar metadata (also written beside each table)."""
    profile = get_profile(options.profile, options.epochs)
    if options.object_set is not None:
        options = replace(options, objects_file=(str(object_set_file(options.object_set)), *options.objects_file))
    catalog = load_object_specs(options.objects_file)
    known = tuple(profile.known or catalog.known)
    for name in known:
        catalog.get(name)
    unseen = tuple(n for n in catalog.unseen if catalog[n].similar_to in known)
    table1 = tuple(profile.table1_objects or catalog.table1)
    data_seeds = data_seeds_of(options.data_seeds, options.seed)
    options = replace(options, seed=data_seeds[0])
    run_name = profile.name if options.object_set is None else f"{profile.name}_{options.object_set}"
    run_dirs = {seed: data_run_dir(Path(options.runs_dir) / run_name, seed, options.seed) for seed in data_seeds}
    results_dir = results_folder(options, run_dirs[options.seed], profile.name == PUBLISHED_PROFILE,
                                 options.object_set or "")
    fresh = all(fresh_run(path) for path in run_dirs.values())
    timings: dict[str, float] = {}
    started = time.perf_counter()
    guard_results(results_dir, RESULT_FILES, options.overwrite)
    parts = []
    for index, seed in enumerate(data_seeds):
        # The first data seed trains every --train-seeds seed; the others one, their own (as `--seed d` would).
        part_options = options if index == 0 else replace(options, seed=seed, train_seeds=())
        parts.append(_data_seed_run(part_options, run_dirs[seed], profile, catalog, known, unseen, table1, results_dir,
                                    timings, figures=index == 0))
    first = parts[0]
    seeds = list(first.models_by_seed)
    t0 = time.perf_counter()
    _media(first_seed_rows(first.rows, seeds[0]), first.models_by_seed[seeds[0]], results_dir, known, options,
           first.env_meta)
    timings["media_s"] = time.perf_counter() - t0
    rows = combined_rows(parts)
    table1_df = combined_table1(parts)
    tables = _build_tables(rows, catalog, known, unseen, gripper_2f85_objects(profile, known))  # before any file is replaced
    t0 = time.perf_counter()
    _auto_condition(first.models_by_seed[seeds[0]]["cnvae"], first.data_path, first_seed_rows(first.rows, seeds[0]),
                    results_dir, _sidecar(options, profile, parts, timings, fresh, known, unseen))
    timings["auto_condition_s"] = time.perf_counter() - t0
    timings["total_s"] = time.perf_counter() - started
    sidecar = _sidecar(options, profile, parts, timings, fresh, known, unseen)
    _write_tables(tables, rows, results_dir, sidecar, table1_df)
    data_shown = "" if len(parts) == 1 else f", data seeds {','.join(str(p.seed) for p in parts)}"
    print(benchmark_summary(rows, TABLE_METHODS, table1_df, results_dir,
                            f"cnvae-suite benchmark: profile {profile.name}, seed {options.seed}{data_shown}, training "
                            f"seeds {','.join(map(str, seeds))}, {timings['total_s']:.0f} s "
                            f"({'fresh run' if fresh else 'resumed'})"))
    return sidecar


def _data_seed_run(options: BenchmarkOptions, run_dir: Path, profile: Profile, catalog: ObjectCatalog,
                   known: tuple[str, ...], unseen: tuple[str, ...], table1: tuple[str, ...], results_dir: Path,
                   timings: dict[str, float], figures: bool) -> DataSeedRun:
    """Collect, train, Table I and every trial of data seed `options.seed` in `run_dir`; stage times add to `timings`."""
    def add(key: str, seconds: float) -> None:
        timings[key] = timings.get(key, 0.0) + seconds

    data_path = run_dir / "data.hdf5"
    add("collect_s", _timed(lambda: collect_dataset(data_path, known, profile.episodes_per_object,
                                                    profile.steps_per_episode, options)))
    blob_path = fit_blob_model(data_path, baseline_artifact(run_dir / "models", "blob"))
    seeds = training_seeds(options.train_seeds, options.seed)
    t0 = time.perf_counter()
    jobs = {}
    for seed in seeds:
        folder = model_folder(run_dir, seed, options.seed)
        for name, (architecture, augment) in WORLD_MODELS.items():
            jobs[(seed, name)] = profile_train_job(artifact_dir(folder, name), data_path, architecture, (), profile, seed,
                                                   fields={"augment": augment} if augment else None)
        for name in ("nvae", "cnvae"):  # Table I's two-object models
            jobs[(seed, f"{name}_table1")] = profile_train_job(folder / f"{name}_table1", data_path, name, table1, profile, seed)
    # the regressors: trained once per data seed, on its seed (their rows carry no train_seed), in the same pool
    regressors = regressor_jobs(data_path, run_dir / "models", options.seed, profile.epochs)
    trained = train_models({**jobs, **regressors}, options)
    models_by_seed: dict[int, dict[str, Path]] = {}
    for seed, name in jobs:
        models_by_seed.setdefault(seed, {})[name] = trained[(seed, name)]
    fixed = {**{method: blob_path for method in BLOB_METHODS}, **{method: trained[method] for method in regressors}}
    add("train_s", time.perf_counter() - t0)
    t0 = time.perf_counter()
    table1_df = _table1(models_by_seed, data_path, table1, results_dir if figures else None, options)
    kill_point("table1")
    add("table1_s", time.perf_counter() - t0)
    t0 = time.perf_counter()
    env_meta = load_dataset(data_path).env_meta
    rows = _trials(run_dir, models_by_seed, fixed, known, unseen, catalog, profile, options, env_meta)
    add("trials_s", time.perf_counter() - t0)
    return DataSeedRun(options.seed, run_dir, data_path, env_meta, models_by_seed, fixed, rows, table1_df)


def _timed(fn) -> float:
    t0 = time.perf_counter()
    fn()
    return time.perf_counter() - t0


def profile_train_job(out_dir: Path, data_path: Path, model: str, objects: tuple[str, ...], profile: Profile,
                      seed: int, variant: str = "default", fields: dict | None = None) -> TrainJob:
    """The profile's TrainJob of one model: the Table I sizes where it trains on a subset of the objects."""
    return train_job(out_dir, data_path, model, seed,
                     epochs=(profile.table1_epochs or profile.epochs) if objects else profile.epochs, objects=objects,
                     early_stop_patience=profile.table1_early_stop_patience if objects else profile.early_stop_patience,
                     eval_every=profile.eval_every, variant=variant, fields=fields)


def _table1(models_by_seed: dict[int, dict[str, Path]], data_path: Path, table1: tuple[str, ...], results_dir: Path | None,
            options: BenchmarkOptions) -> pd.DataFrame:
    """Table I (written with the other tables once the run succeeds) and the Fig. 3 traversals (not without a
    results_dir)."""
    dataset = load_dataset(data_path)
    seeds = list(models_by_seed)
    if len(seeds) == 1:
        loaded = {name: load_world_model(path) for name, path in models_by_seed[seeds[0]].items()}
        table = correlation_table(loaded, dataset, seed=options.seed)
    else:  # one row per model and training seed, then each model's mean over seeds
        keys = [(name, seed) for name in models_by_seed[seeds[0]] for seed in seeds]
        loaded = {f"{name}@seed{seed}": load_world_model(models_by_seed[seed][name]) for name, seed in keys}
        table = correlation_table(loaded, dataset, seed=options.seed)
        table["model"] = [name for name, _ in keys]
        table.insert(1, "train_seed", [seed for _, seed in keys])
        table = seed_summary_rows(table)
    first = {name: loaded[name if len(seeds) == 1 else f"{name}@seed{seeds[0]}"] for name in models_by_seed[seeds[0]]}
    if results_dir is not None:
        traversal_figures({k: v for k, v in first.items() if k.endswith("_table1")}, results_dir)
    return table


def trial_manifest(run_dir: Path, known: tuple[str, ...], unseen: tuple[str, ...], catalog: ObjectCatalog,
                   profile: Profile, options: BenchmarkOptions, env_meta: dict) -> list[TrialSpec]:
    """The run's frozen manifest (stages.frozen_manifest): positioning of the known objects, grasps of
    the known and unseen ones, with the env it runs in."""
    groups = [("positioning", "known", n, n, profile.positioning_trials) for n in known]
    groups += [("grasping", "known", n, n, profile.grasping_trials) for n in known]
    groups += [("grasping", "unseen", n, catalog[n].similar_to, profile.grasping_trials) for n in unseen]
    groups += [("grasping_2f85", "known", n, n, profile.grasping_trials) for n in gripper_2f85_objects(profile, known)]
    meta = {"seed": options.seed, "profile": profile.name, "env_meta": env_meta, "max_steps": profile.max_steps}
    return frozen_manifest(run_dir / "manifest.json", groups, env_meta, options, meta)


def gripper_2f85_objects(profile: Profile, known: tuple[str, ...]) -> tuple[str, ...]:
    """The run's known objects that the profile also grasps with the 2F-85, in the known order."""
    return tuple(name for name in known if name in profile.grasping_2f85_objects)


def _trials(run_dir: Path, models_by_seed: dict[int, dict[str, Path]], fixed: dict[str, Path], known: tuple[str, ...],
            unseen: tuple[str, ...], catalog: ObjectCatalog, profile: Profile, options: BenchmarkOptions,
            env_meta: dict) -> list[dict]:
    """Every built-in method on the frozen manifest, once per training seed (the oracle and the baselines
    once, with their `fixed` artifacts; the grasps and the automatic condition for the first seed only);
    rows of the learned methods carry their `train_seed`."""
    manifest = trial_manifest(run_dir, known, unseen, catalog, profile, options, env_meta)
    rows: list[dict] = []
    stored: dict[tuple[str, int | None], list[dict]] = {}  # (method, seed) -> its rows as stored
    first = next(iter(models_by_seed))
    runs = [(m, seed) for m in BUILTIN_METHODS for seed in ([None] if method_model(m) is None else models_by_seed)]
    with trial_pool(options) as pool:  # one set of workers (and envs) for every method
        for method, seed in runs:
            specs = manifest
            if seed not in (None, first):
                specs = [] if method in FIRST_SEED_ONLY_METHODS else [s for s in manifest if s.task not in FIRST_SEED_ONLY_TASKS]
            if not specs:
                continue
            checkpoint = fixed.get(method) if seed is None else models_by_seed[seed][method_model(method)]
            label = "" if seed is None else f" (training seed {seed})"
            # cnvae.auto takes cnvae's row (same checkpoint) wherever it picks the hand-picked condition
            same_as = resolve_method(method).same_rollout_as
            reuse = {row["trial_id"]: row_result(row) for row in stored.get((same_as, seed), [])} or None
            stored[method, seed] = run_method_trials(method, checkpoint, specs, trials_file(run_dir, seed, options.seed), options,
                                                     env_meta, profile.max_steps, label, pool=pool, reuse_results=reuse)
            rows += [row if seed is None else {**row, "train_seed": seed} for row in stored[method, seed]]
    return rows


def _sidecar(options: BenchmarkOptions, profile: Profile, parts: list[DataSeedRun], timings: dict, fresh: bool,
             known: tuple[str, ...], unseen: tuple[str, ...]) -> dict:
    first = parts[0]
    checkpoints = {}
    for part in parts:
        prefix = "" if part is first else f"data{part.seed}/"
        for seed, models in part.models_by_seed.items():
            checkpoints.update({f"{prefix}{k if len(part.models_by_seed) == 1 else f'seed{seed}/{k}'}": str(v)
                                for k, v in models.items()})
        checkpoints.update({f"{prefix}{method}": str(path) for method, path in part.fixed.items()})
    return run_metadata(list(options.command), {**compute_fields(options),
        "profile": asdict(profile),
        "seed": options.seed,
        **({"data_seeds": [part.seed for part in parts]} if len(parts) > 1 else {}),
        "train_seeds": list(first.models_by_seed),
        "workers": options.workers,
        "checkpoints": checkpoints,
        **wall_time_record(timings, fresh),
        "objects_known": list(known),
        "objects_unseen": list(unseen),
    })


def _build_tables(rows: list[dict], catalog: ObjectCatalog, known: tuple[str, ...], unseen: tuple[str, ...],
                  known_2f85: tuple[str, ...]) -> dict:
    """Tables II and III (tighter thresholds, the spread over seeds, the paper's numbers beside ours), and
    Table III with the 2F-85 where the profile grasps with it."""
    display = {name: catalog[name].display_name for name in list(known) + list(unseen)}
    positioning = [r for r in rows if r["task"] == "positioning"]
    grasping = [r for r in rows if r["task"] == "grasping"]
    tables = {
        "table2_positioning": positioning_table(positioning, TABLE_METHODS, display, list(known),
                                                thresholds_mm=TIGHT_THRESHOLDS_MM, paper=True),
        "table3_grasping": grasping_table(grasping, display, list(known), list(unseen), methods=TABLE_METHODS,
                                          thresholds_mm=TIGHT_THRESHOLDS_MM, paper=True),
    }
    if known_2f85:
        tables["table3_grasping_2f85"] = grasping_table(
            [r for r in rows if r["task"] == "grasping_2f85"], display, list(known_2f85), [], methods=TABLE_METHODS,
            thresholds_mm=TIGHT_THRESHOLDS_MM, task="grasping_2f85")
    return tables


def _write_tables(tables: dict, rows: list[dict], results_dir: Path, sidecar: dict, table1_df: pd.DataFrame) -> None:
    """Tables I-III's files, once the run has succeeded; per-seed values in every sidecar, Table I's last."""
    columns = [c for c in ("model", "train_seed", "abs_corr_x", "abs_corr_y", "abs_corr_x_seed_std", "abs_corr_y_seed_std") if c in table1_df]
    sidecar = {**sidecar, "per_seed": seed_summary(rows, TABLE_METHODS),
               "table1_per_seed": table1_df[columns].astype(object).where(table1_df[columns].notna(), None).to_dict("records")}
    write_correlation_table(table1_df, results_dir, paper=True)
    for stem, table in tables.items():
        write_table(table, results_dir, stem, sidecar)
        kill_point("tables")
    write_json_atomic(Path(results_dir) / "table1_correlation.json", sidecar)


def _auto_condition(checkpoint: Path, data_path: Path, rows: list[dict], results_dir: Path, sidecar: dict) -> None:
    """results/auto_condition.*: held-out confusion of the first training seed's CNVAE and the picks of its trials."""
    paths = write_benchmark_auto_condition(load_world_model(checkpoint), load_dataset(data_path), rows,
                                           results_dir, {**sidecar, "checkpoint": str(checkpoint)})
    print(f"[auto condition] wrote {', '.join(str(p) for p in paths)}")


def _media(rows: list[dict], models: dict[str, Path], results_dir: Path, known: tuple[str, ...], options: BenchmarkOptions,
           env_meta: dict) -> None:

    error_plot(rows, Path(results_dir) / "positioning_error_over_steps.png")
    kill_point("media")
    for method in ("nvae", "cnvae"):
        trial_video(method, models[method], known[0], Path(results_dir) / f"trial_{method}.gif",
                    env_meta, seed=options.seed, objects_file=options.objects_file, ycb_root=options.ycb_root)
