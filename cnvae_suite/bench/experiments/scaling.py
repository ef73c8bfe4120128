"""Scaling curves: NVAE against CNVAE as the number of training objects and the data grow.

Two axes through one shared point (docs/scaling.md):
- objects: 2, 5, 10, 20, 40 training objects at `count_axis_episodes` (10) episodes per object;
- data: 5, 10, 30 training episodes per object at `size_axis_objects` (10) objects.
The default size has 7 points (the shared 10 x 10 counted once) x 2 models. The objects are the
catalog's 10 YCB objects (tasks/objects.toml [sets].known, in its order) and after them the
procedural boxes and cylinders of family `seed` (objects/procedural.py), so the 2, 5 and 10
object points are YCB objects only and every smaller set is a prefix of every larger one.

One data set serves every point: all objects x (the largest episode count + the held-out ones,
33 for 30 with holdout_fraction 0.1). A point trains on the first n objects
(`TrainConfig.objects`) and the first k non-held-out episodes of each (`train_episodes_per_object`);
the held-out episodes are the same for every point, so Table I scores every model of n objects on
the same frames whatever k.

Training: a fixed update budget, not a fixed epoch count, so a small data set is not under-trained
for being small. Every model gets `update_budget` (1000) Adam updates of 8 sequences (about the
benchmark's paper profile: 30 epochs x 270 episodes / 8 = 1020; it was 40 epochs, 1350 updates,
when this study ran), i.e. epochs = ceil(budget /
ceil(n k / 8)), capped at `max_epochs` (300; only 2 objects x 10 episodes hits it, with 900
updates); the epochs and updates each model got are columns of the table. The paper profile's
`early_stop_patience` applies to every point (0 at the time of writing: every model trains its
epochs; with a patience, a model may stop earlier on a plateau, and `epochs_trained` says so).

Table I: each model's held-out |r| per axis (matched latent axis, bootstrap CI over episodes) on
the held-out episodes of its own n objects (bench/report/table1.py). Table II: positioning trials with
per-object goals ("nvae", "cnvae"), `trials_per_object` (10) per object on a frozen seeded
manifest (runs/<run>/manifest.json; trial k of an object is the same at every point); a point of
more than `max_trial_objects` (10) objects runs its trials on a fixed seeded sample of 10 of its
objects (the sample of each count is listed in the sidecar). Success < 70 mm with its Wilson CI,
successes below 5, 10 and 20 mm, error over successes and median error.

Everything resumes: the data set (shards), each model (per-epoch checkpoints), each trial (one
JSONL row per trial, one file per point). What the default size costs: docs/scaling.md.
"""
from __future__ import annotations

import math
import time
from collections.abc import Sequence
from dataclasses import asdict, dataclass, replace
from pathlib import Path

import numpy as np

from cnvae_suite.bench.engine.manifest import TrialSpec
from cnvae_suite.bench.experiments.benchmark import get_profile
from cnvae_suite.bench.experiments.options import RunOptions, ScalingOptions, compute_fields, results_folder
from cnvae_suite.bench.experiments.stages import (
    collect_dataset,
    frozen_manifest,
    run_method_trials,
    train_job,
    train_models,
    trial_pool,
)
from cnvae_suite.bench.report.provenance import fresh_run, run_metadata, wall_time_record
from cnvae_suite.bench.report.scaling_report import GOALS, MODELS, scaling_table, write_scaling
from cnvae_suite.bench.report.summary import command_summary
from cnvae_suite.bench.report.table1 import correlation_table
from cnvae_suite.data.dataset import SequenceDataset, load_dataset
from cnvae_suite.errors import CnvaeError
from cnvae_suite.io_utils import guard_results
from cnvae_suite.objects.procedural import procedural_objects, write_procedural_set
from cnvae_suite.objects.specs import load_object_specs
from cnvae_suite.world_model.checkpoint import load_world_model
from cnvae_suite.world_model.config import TrainConfig

SCALING_FILES = ("scaling.csv", "scaling.md", "scaling.json", "scaling.png")
PUBLISHED_SIZE = "default"  # its curves go to results/
AXES = ("objects", "episodes")


@dataclass(frozen=True)
class ScalingSize:
    """The sizes of one scaling run."""

    name: str
    object_counts: tuple[int, ...]  # the object-count axis
    episodes: tuple[int, ...]  # the data-size axis: training episodes per object
    count_axis_episodes: int  # training episodes per object along the object-count axis
    size_axis_objects: int  # training objects along the data-size axis
    ycb_objects: int  # the catalog's known objects first (at most this many), procedural ones after
    steps_per_episode: int
    update_budget: int  # Adam updates per model (batches of `batch_size` sequences)
    max_epochs: int
    trials_per_object: int
    max_trial_objects: int  # a point with more objects runs its trials on a seeded sample of this many
    max_steps: int  # control steps before a positioning trial gives up


SIZES = {
    # The study itself, the largest size: minutes, not seconds (its cost: docs/scaling.md).
    "default": ScalingSize("default", (2, 5, 10, 20, 40), (5, 10, 30), count_axis_episodes=10, size_axis_objects=10,
                           ycb_objects=10, steps_per_episode=15, update_budget=1000, max_epochs=300,
                           trials_per_object=10, max_trial_objects=10, max_steps=40),
    # Every stage wired end to end in seconds (tests; numbers mean nothing). One YCB object, so the
    # procedural ones are in the data too.
    "smoke": ScalingSize("smoke", (2, 3), (1, 2), count_axis_episodes=2, size_axis_objects=2, ycb_objects=1,
                         steps_per_episode=6, update_budget=2, max_epochs=2, trials_per_object=1, max_trial_objects=2,
                         max_steps=8),
}




@dataclass(frozen=True)
class Point:
    """One training configuration: n objects x k training episodes per object, on one or both axes."""

    objects: int
    episodes: int
    axes: tuple[str, ...]

    @property
    def key(self) -> str:
        return f"o{self.objects}_e{self.episodes}"


def resolve_size(options: ScalingOptions) -> ScalingSize:
    """The options' size with its overrides, validated (CnvaeError naming the option)."""
    if options.profile not in SIZES:
        raise CnvaeError(f"--profile {options.profile!r} is unknown; allowed: {', '.join(SIZES)}")
    size = SIZES[options.profile]
    overrides = {name: getattr(options, name) for name in
                 ("object_counts", "episodes", "count_axis_episodes", "size_axis_objects", "trials_per_object",
                  "update_budget") if getattr(options, name) is not None}
    size = replace(size, **overrides)
    for name in ("object_counts", "episodes"):
        values = getattr(size, name)
        flag = {"object_counts": "--object-counts", "episodes": "--episode-counts"}[name]
        if not values:
            raise CnvaeError(f"{flag} is empty; give at least one whole number")
        if any(isinstance(v, bool) or not isinstance(v, (int, np.integer)) or v < 1 for v in values):
            raise CnvaeError(f"{flag} {','.join(map(str, values))}: every value must be a whole number >= 1")
        if len(set(values)) != len(values):
            raise CnvaeError(f"{flag} {','.join(map(str, values))} lists a value twice")
    for name in ("count_axis_episodes", "size_axis_objects", "trials_per_object", "update_budget"):
        value = getattr(size, name)
        if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < 1:
            raise CnvaeError(f"--{name.replace('_', '-')} {value} must be a whole number >= 1")
    if isinstance(options.seed, bool) or not isinstance(options.seed, (int, np.integer)) or options.seed < 0:
        raise CnvaeError(f"--seed {options.seed} must be a whole number >= 0")
    if options.workers is not None and options.workers < 1:
        raise CnvaeError(f"--workers {options.workers} must be >= 1")
    return replace(size, object_counts=tuple(sorted(size.object_counts)), episodes=tuple(sorted(size.episodes)))


def scaling_points(size: ScalingSize) -> list[Point]:
    """The object-count axis, then the data-size axis; a point on both is listed once (first)."""
    axes: dict[tuple[int, int], list[str]] = {}
    for n in size.object_counts:
        axes.setdefault((n, size.count_axis_episodes), []).append("objects")
    for k in size.episodes:
        axes.setdefault((size.size_axis_objects, k), []).append("episodes")
    return [Point(n, k, tuple(names)) for (n, k), names in axes.items()]


def heldout_episodes(episodes: int, holdout_fraction: float) -> int:
    """Episodes per object that training holds out of `episodes` (world_model/training.split_episodes)."""
    n_hold = round(holdout_fraction * episodes)
    if holdout_fraction > 0 and episodes >= 2:
        n_hold = max(n_hold, 1)
    return min(n_hold, episodes - 1)


def data_episodes(max_train_episodes: int, holdout_fraction: float) -> int:
    """The fewest episodes per object that leave `max_train_episodes` after the held-out ones."""
    episodes = max_train_episodes
    while episodes - heldout_episodes(episodes, holdout_fraction) < max_train_episodes:
        episodes += 1
    return episodes


def epochs_for(train_episodes: int, update_budget: int, batch_size: int, max_epochs: int) -> int:
    """Epochs that give `update_budget` updates on `train_episodes` sequences (at most `max_epochs`)."""
    return max(1, min(max_epochs, math.ceil(update_budget / math.ceil(train_episodes / batch_size))))


def trial_objects(objects: Sequence[str], max_objects: int, seed: int) -> list[str]:
    """All of `objects` if at most `max_objects`, else a seeded sample of that many (in their order)."""
    if len(objects) <= max_objects:
        return list(objects)
    picked = set(np.random.default_rng([seed, len(objects)]).choice(len(objects), max_objects, replace=False).tolist())
    return [name for i, name in enumerate(objects) if i in picked]


def _train_key(point: Point, size: ScalingSize) -> str:
    """Folder name of a point's models and trials: another update budget or cap trains anew."""
    return f"{point.key}_u{size.update_budget}_max{size.max_epochs}"


def run_dir_for(options: ScalingOptions) -> Path:
    """runs/scaling (default size, seed 0), runs/scaling_<size>, with _seed<k> for other seeds."""
    name = "scaling" if options.profile == "default" else f"scaling_{options.profile}"
    return Path(options.runs_dir) / (name if options.seed == 0 else f"{name}_seed{options.seed}")


def run_scaling(options: ScalingOptions) -> dict:
    """Collect, train every point, run Table I and the trials, write scaling.*; returns the sidecar."""
    size = resolve_size(options)
    points = scaling_points(size)
    run_dir = run_dir_for(options)
    results_dir = results_folder(options, run_dir, options.profile == PUBLISHED_SIZE)
    fresh = fresh_run(run_dir)  # before guard_results claims files in a results folder inside it
    guard_results(results_dir, SCALING_FILES, options.overwrite)
    timings: dict[str, float] = {}
    started = time.perf_counter()

    # the objects: YCB first, then the procedural family of this seed
    n_objects = max(p.objects for p in points)
    ycb = tuple(load_object_specs([]).known[: min(size.ycb_objects, n_objects)])
    n_procedural = n_objects - len(ycb)
    objects_file: tuple[str, ...] = ()
    names = ycb
    if n_procedural:
        spec_file = write_procedural_set(run_dir / "objects", n_procedural, options.seed).resolve()
        objects_file = (str(spec_file),)
        names = ycb + tuple(o.name for o in procedural_objects(n_procedural, options.seed))
    defaults = TrainConfig()
    episodes_in_data = data_episodes(max(p.episodes for p in points), defaults.holdout_fraction)
    # every point stops by the paper profile's plateau rule (the default size), on its own objects
    patience = get_profile("paper").early_stop_patience if size.name == "default" else 0
    run = replace(options, objects_file=objects_file)  # the procedural objects are this run's object files

    data_path = run_dir / f"data_{n_objects}x{episodes_in_data}.hdf5"
    t0 = time.perf_counter()
    collect_dataset(data_path, names, episodes_in_data, size.steps_per_episode, run)
    timings["collect_s"] = time.perf_counter() - t0

    t0 = time.perf_counter()
    jobs, epochs = {}, {}
    for point in points:
        epochs[point] = epochs_for(point.objects * point.episodes, size.update_budget, defaults.batch_size, size.max_epochs)
        for model in MODELS:
            jobs[point, model] = train_job(
                run_dir / "models" / _train_key(point, size) / model, data_path, model, options.seed, epochs[point],
                objects=names[: point.objects], early_stop_patience=patience,
                fields={"train_episodes_per_object": point.episodes})
    checkpoints = train_models(jobs, run)
    timings["train_s"] = time.perf_counter() - t0

    dataset = load_dataset(data_path)
    t0 = time.perf_counter()
    correlations, training = _table1(checkpoints, dataset, options.seed)
    timings["table1_s"] = time.perf_counter() - t0
    env_meta = dataset.env_meta
    del dataset  # the images: about 250 MB at the default size

    t0 = time.perf_counter()
    per_point_objects = {p: trial_objects(names[: p.objects], size.max_trial_objects, options.seed) for p in points}
    wanted = [name for name in names if any(name in objs for objs in per_point_objects.values())]
    manifest = scaling_manifest(run_dir / "manifest.json", wanted, size, run, env_meta)
    rows = []
    with trial_pool(run) as pool:  # one set of workers and envs for every point
        for point in points:
            subset = [spec for spec in manifest if spec.object_name in set(per_point_objects[point])]
            for model in MODELS:
                for goal in GOALS:
                    method = model if goal == "per_object" else f"{model}.one_goal"
                    store = run_dir / "trials" / f"{_train_key(point, size)}.jsonl"
                    found = run_method_trials(method, checkpoints[point, model], subset, store, run, env_meta,
                                              size.max_steps, label=f" ({point.objects} objects x {point.episodes} episodes)",
                                              pool=pool)
                    rows += [{**row, "point": point.key, "model": model, "goal": goal} for row in found]
    timings["trials_s"] = time.perf_counter() - t0
    timings["total_s"] = time.perf_counter() - started

    table = scaling_table(points, rows, correlations, training, epochs, size.update_budget, per_point_objects)
    sidecar = _sidecar(options, size, patience, points, names, objects_file, data_path, checkpoints, per_point_objects,
                       timings, fresh)
    paths = write_scaling(table, results_dir, sidecar)
    print(command_summary(f"cnvae-suite scaling: size {size.name}, seed {options.seed}, {timings['total_s']:.0f} s "
                          f"({'fresh run' if fresh else 'resumed'})", scaling_lines(table), paths.values()))
    return sidecar


def _table1(checkpoints: dict, dataset: SequenceDataset, seed: int) -> tuple[dict, dict]:
    """Held-out |r| per axis with its CI, and what each model trained on, per (point, model)."""
    correlations, training = {}, {}
    for key, path in checkpoints.items():
        model = load_world_model(path)
        # one model per call: a point's interval does not depend on which other points ran
        row = correlation_table({key[0].key: model}, dataset, seed=seed).iloc[0]
        correlations[key] = {column: float(row[column]) for column in row.index if column.startswith("abs_corr_")}
        correlations[key].update(table1_episodes=int(row["episodes"]), table1_frames=int(row["frames"]))
        training[key] = {"train_episodes": len(model.train_keys), "epochs_trained": model.epoch,
                         "early_stop_epoch": (model.early_stop or {}).get("epoch")}
    return correlations, training


def scaling_manifest(path: Path, objects: Sequence[str], size: ScalingSize, options: RunOptions,
                     env_meta: dict) -> list[TrialSpec]:
    """The frozen positioning trials of `objects` (stages.frozen_manifest): trial k of an object is
    the same in any manifest of the seed, so a point's subset is the same trials at every size."""
    groups = [("positioning", "known", name, name, size.trials_per_object) for name in objects]
    meta = {"seed": options.seed, "profile": "scaling", "env_meta": env_meta}
    return frozen_manifest(path, groups, env_meta, options, meta, checked=("seed", "env_meta"))


def _sidecar(options: ScalingOptions, size: ScalingSize, patience: int, points: Sequence[Point], names: Sequence[str],
             objects_file: tuple[str, ...], data_path: Path, checkpoints: dict, per_point_objects: dict, timings: dict,
             fresh: bool) -> dict:

    return run_metadata(list(options.command), {**compute_fields(options),
        "size": asdict(size),
        "seed": options.seed,
        "early_stop_patience": patience,
        "points": [asdict(p) | {"key": p.key} for p in points],
        "objects": list(names),
        "procedural_objects_file": objects_file[0] if objects_file else None,
        "data": str(data_path),
        "checkpoints": {f"{p.key}/{m}": str(path) for (p, m), path in checkpoints.items()},
        "trial_objects": {p.key: objs for p, objs in per_point_objects.items()},
        **wall_time_record(timings, fresh),
    })


def scaling_lines(table) -> list[str]:
    """Per point: NVAE's and CNVAE's min-axis |r| and one-goal successes below 10 mm."""
    lines = [f"{'Point (min-axis |r|; one goal < 10 mm)':<40} {'NVAE':>20} {'CNVAE':>20}"]
    for point in dict.fromkeys(table["point"]):
        cells = []
        for model in MODELS:
            row = table[(table["point"] == point) & (table["model"] == model) & (table["goal"] == "one_goal")].iloc[0]
            cells.append(f"{row['min_abs_corr']:.3f}; {int(row['below_10_mm'])}/{int(row['trials'])}")
        lines.append(f"{point:<40} {cells[0]:>20} {cells[1]:>20}")
    return lines

