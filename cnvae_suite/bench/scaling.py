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
the held-out episodes of its own n objects (bench/table1.py). Table II: positioning trials with
per-object goals ("nvae", "cnvae"), `trials_per_object` (10) per object on a frozen seeded
manifest (runs/<run>/manifest.json; trial k of an object is the same at every point); a point of
more than `max_trial_objects` (10) objects runs its trials on a fixed seeded sample of 10 of its
objects (the sample of each count is listed in the sidecar). Success < 70 mm with its Wilson CI,
successes below 5, 10 and 20 mm, error over successes and median error.

Everything resumes: the data set (shards), each model (per-epoch checkpoints), each trial (one
JSONL row per trial, one file per point). Cost of the default size on the 2-core CPU: see
docs/scaling.md.
"""
from __future__ import annotations

import math
import time
from collections.abc import Sequence
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from cnvae_suite.bench.provenance import fresh_run
from cnvae_suite.bench.stats import wilson_interval
from cnvae_suite.bench.tables import TIGHT_THRESHOLDS_MM
from cnvae_suite.errors import CnvaeError

MODELS = ("nvae", "cnvae")
GOALS = ("per_object", "one_goal")  # the goal protocols (bench/methods.py): the object's own goal, or one for all
SCALING_FILES = ("scaling.csv", "scaling.md", "scaling.json", "scaling.png")
SUCCESS_THRESHOLD_MM = 70.0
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
    # About 25 minutes on 2 cores (docs/scaling.md).
    "default": ScalingSize("default", (2, 5, 10, 20, 40), (5, 10, 30), count_axis_episodes=10, size_axis_objects=10,
                           ycb_objects=10, steps_per_episode=15, update_budget=1000, max_epochs=300,
                           trials_per_object=10, max_trial_objects=10, max_steps=40),
    # Every stage wired end to end in seconds (tests; numbers mean nothing). One YCB object, so the
    # procedural ones are in the data too.
    "smoke": ScalingSize("smoke", (2, 3), (1, 2), count_axis_episodes=2, size_axis_objects=2, ycb_objects=1,
                         steps_per_episode=6, update_budget=2, max_epochs=2, trials_per_object=1, max_trial_objects=2,
                         max_steps=8),
}


@dataclass
class ScalingOptions:
    """One `cnvae-suite scaling` run: a size, with any of its axes or counts replaced."""

    size: str = "default"
    object_counts: tuple[int, ...] | None = None  # None: the size's
    episodes: tuple[int, ...] | None = None
    count_axis_episodes: int | None = None
    size_axis_objects: int | None = None
    trials_per_object: int | None = None
    update_budget: int | None = None
    seed: int = 0
    workers: int | None = None
    executor: str = "process"
    ray_address: str | None = None
    runs_dir: str = "runs"
    results_dir: str | None = None  # default: results/ for the default size, the run folder's results/ otherwise
    ycb_root: str | None = None
    progress: bool = True
    overwrite: bool = False
    command: Sequence[str] = field(default_factory=list)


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
    if options.size not in SIZES:
        raise CnvaeError(f"--size {options.size!r} is unknown; allowed: {', '.join(SIZES)}")
    size = SIZES[options.size]
    overrides = {name: getattr(options, name) for name in
                 ("object_counts", "episodes", "count_axis_episodes", "size_axis_objects", "trials_per_object",
                  "update_budget") if getattr(options, name) is not None}
    size = replace(size, **overrides)
    for name in ("object_counts", "episodes"):
        values = getattr(size, name)
        flag = f"--{name.replace('_', '-')}"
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
    name = "scaling" if options.size == "default" else f"scaling_{options.size}"
    return Path(options.runs_dir) / (name if options.seed == 0 else f"{name}_seed{options.seed}")


def run_scaling(options: ScalingOptions) -> dict:
    """Collect, train every point, run Table I and the trials, write scaling.*; returns the sidecar."""
    from cnvae_suite.bench import pipeline
    from cnvae_suite.data.dataset import load_dataset
    from cnvae_suite.io_utils import guard_results
    from cnvae_suite.objects.procedural import procedural_objects, write_procedural_set
    from cnvae_suite.objects.specs import load_object_specs
    from cnvae_suite.world_model.config import TrainConfig

    size = resolve_size(options)
    points = scaling_points(size)
    run_dir = run_dir_for(options)
    results_dir = Path(options.results_dir or ("results" if options.size == "default" else run_dir / "results"))
    guard_results(results_dir, SCALING_FILES, options.overwrite)
    fresh = fresh_run(run_dir)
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
    # every point trains on a subset of the data set's objects, i.e. as a Table I model does in
    # pipeline.train_job: both patience fields are set, so every point stops by the same rule
    patience = pipeline.get_profile("paper").early_stop_patience if size.name == "default" else 0
    profile = pipeline.Profile("scaling", names, episodes_in_data, size.steps_per_episode, size.max_epochs,
                               positioning_trials=size.trials_per_object, grasping_trials=0, max_steps=size.max_steps,
                               early_stop_patience=patience, table1_early_stop_patience=patience)
    bench = pipeline.BenchmarkOptions(
        profile="scaling", seed=options.seed, workers=options.workers, executor=options.executor,
        ray_address=options.ray_address, runs_dir=options.runs_dir, results_dir=str(results_dir),
        objects_file=objects_file, ycb_root=options.ycb_root, progress=options.progress, overwrite=options.overwrite,
        command=list(options.command))

    data_path = run_dir / f"data_{n_objects}x{episodes_in_data}.hdf5"
    t0 = time.perf_counter()
    pipeline._collect(data_path, names, profile, bench)
    timings["collect_s"] = time.perf_counter() - t0

    t0 = time.perf_counter()
    jobs, epochs = {}, {}
    for point in points:
        epochs[point] = epochs_for(point.objects * point.episodes, size.update_budget, defaults.batch_size, size.max_epochs)
        point_profile = replace(profile, epochs=epochs[point], table1_epochs=epochs[point])
        for model in MODELS:
            jobs[point, model] = pipeline.train_job(
                run_dir / "models" / _train_key(point, size) / model, data_path, model, names[: point.objects],
                point_profile, bench, fields={"train_episodes_per_object": point.episodes})
    checkpoints = pipeline.train_models(jobs, bench)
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
    manifest = scaling_manifest(run_dir / "manifest.json", wanted, size.trials_per_object, bench, env_meta)
    rows = []
    with pipeline.trial_pool(bench) as pool:  # one set of workers and envs for every point
        for point in points:
            subset = [spec for spec in manifest if spec.object_name in set(per_point_objects[point])]
            for model in MODELS:
                for goal in GOALS:
                    method = model if goal == "per_object" else f"{model}.one_goal"
                    store = run_dir / "trials" / f"{_train_key(point, size)}.jsonl"
                    found = pipeline.run_method_trials(method, checkpoints[point, model], subset, store, profile, bench,
                                                       env_meta, label=f" ({point.objects} objects x {point.episodes} episodes)",
                                                       pool=pool)
                    rows += [{**row, "point": point.key, "model": model, "goal": goal} for row in found]
    timings["trials_s"] = time.perf_counter() - t0
    timings["total_s"] = time.perf_counter() - started

    table = scaling_table(points, rows, correlations, training, epochs, size, per_point_objects)
    sidecar = _sidecar(options, size, profile, points, names, objects_file, data_path, checkpoints, per_point_objects,
                       timings, fresh)
    write_scaling(table, results_dir, sidecar)
    print(scaling_markdown(table))
    return sidecar


def _table1(checkpoints: dict, dataset, seed: int) -> tuple[dict, dict]:
    """Held-out |r| per axis with its CI, and what each model trained on, per (point, model)."""
    from cnvae_suite.bench.table1 import correlation_table
    from cnvae_suite.world_model.checkpoint import load_world_model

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


def scaling_manifest(path: Path, objects: Sequence[str], trials_per_object: int, bench, env_meta: dict) -> list:
    """The frozen positioning trials of `objects`: read back if it holds exactly these, else made
    from the seed (trial k of an object is the same in any manifest of the seed) and saved."""
    from cnvae_suite.bench.harness import load_manifest, make_manifest, save_manifest
    from cnvae_suite.envs.factory import make_env

    width = max(3, len(str(trials_per_object - 1)))
    wanted = [f"positioning/known/{name}/{index:0{width}d}" for name in objects for index in range(trials_per_object)]
    if path.exists():
        manifest = load_manifest(path)
        if [spec.trial_id for spec in manifest] == wanted:
            return manifest
    manifest = []
    for name in objects:  # the start distribution depends on the object (it must be fully in view)
        env = make_env(env_meta, object=name, objects_file=list(bench.objects_file) or None, ycb_root=bench.ycb_root,
                       use_camera_obs=False, has_offscreen_renderer=False, ignore_done=True)
        try:
            manifest += make_manifest([("positioning", "known", name, name, trials_per_object)], bench.seed,
                                      lambda rng, env=env: tuple(env.sample_start_offset(rng)))
        finally:
            env.close()
    save_manifest(path, manifest, {"seed": bench.seed, "profile": "scaling", "env_meta": env_meta})
    return manifest


def _positioning(rows: list[dict]) -> dict[str, Any]:
    """tables.positioning_summary at the paper's 70 mm, with the success rate the plot draws."""
    from cnvae_suite.bench.tables import positioning_summary

    summary = positioning_summary(rows, SUCCESS_THRESHOLD_MM)
    head = {k: summary.pop(k) for k in ("trials", "successes")}  # the csv keeps its column order
    return {**head, "success_rate": head["successes"] / head["trials"], **summary}


def scaling_table(points: Sequence[Point], rows: list[dict], correlations: dict, training: dict, epochs: dict,
                  size: ScalingSize, per_point_objects: dict) -> pd.DataFrame:
    """One row per point x model x goal protocol: where it sits on the axes, what it trained on, Table I
    (the model's) and Table II (the model under that goal protocol)."""
    from cnvae_suite.world_model.config import TrainConfig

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
                    "update_budget": size.update_budget,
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
    from cnvae_suite.bench.tables import write_table

    return write_table(table, out_dir, "scaling", sidecar, markdown=scaling_markdown(table),
                       plot=lambda path: scaling_plot(table, path), with_rows=True)


def scaling_plot(table: pd.DataFrame, path: Path) -> Path:
    """Two rows (object count, episodes per object) x three panels: min-axis |r| (one line per model),
    success below 10 mm and median error (log), one line per model and goal protocol (dotted: one goal)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from cnvae_suite.io_utils import write_png_atomic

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


def _sidecar(options: ScalingOptions, size: ScalingSize, profile, points, names, objects_file, data_path, checkpoints,
             per_point_objects, timings, fresh: bool) -> dict:
    from cnvae_suite.bench.provenance import run_metadata, wall_time_record

    return run_metadata(list(options.command), {
        "size": asdict(size),
        "seed": options.seed,
        "profile": asdict(profile),
        "points": [asdict(p) | {"key": p.key} for p in points],
        "objects": list(names),
        "procedural_objects_file": objects_file[0] if objects_file else None,
        "data": str(data_path),
        "checkpoints": {f"{p.key}/{m}": str(path) for (p, m), path in checkpoints.items()},
        "trial_objects": {p.key: objs for p, objs in per_point_objects.items()},
        **wall_time_record(timings, fresh),
    })
