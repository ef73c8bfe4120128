"""The whole pipeline with one call: collect -> train -> Table I -> trials -> Tables II and III.

Every stage skips what is already done (data set, finished checkpoints, finished trials), so a
killed run resumes by rerunning the same command.
"""
from __future__ import annotations

import time
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Sequence

from cnvae_suite.errors import CnvaeError
from cnvae_suite.io_utils import guard_results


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


BUILTIN_METHODS = ("oracle", "nvae", "cnvae")  # run in this order
RESULT_FILES = (
    *(f"{stem}.{ext}" for stem in ("table1_correlation", "table2_positioning", "table3_grasping") for ext in ("csv", "md", "json")),
    "fig3_traversal_nvae_table1.png", "fig3_traversal_cnvae_table1.png", "positioning_error_over_steps.png",
    "trial_nvae.gif", "trial_cnvae.gif",
)
TABLE_METHODS = ("nvae", "cnvae", "oracle")  # the paper's column order, then the upper baseline

PROFILES = {
    # Quick: every stage at a size where the learned controllers already work (a few minutes).
    "quick": Profile("quick", ("mustard_bottle", "tomato_soup_can", "cracker_box"), 20, 15, 20, 5, 3,
                     table1_epochs=30),
    # Smoke: every stage wired end to end in about a minute (tests; numbers mean nothing).
    "smoke": Profile("smoke", ("mustard_bottle", "tomato_soup_can"), 4, 6, 2, 1, 1, max_steps=8, table1_epochs=2),
    "paper": Profile("paper", None, 30, 15, 40, 50, 20, max_steps=40, table1_epochs=60),
}


@dataclass
class BenchmarkOptions:
    """Where and how to run."""

    profile: str = "quick"
    seed: int = 0
    workers: int | None = None
    runs_dir: str = "runs"
    results_dir: str | None = None  # default: results/ for the paper profile, runs/<profile>/results otherwise
    objects_file: tuple[str, ...] = ()
    ycb_root: str | None = None
    epochs: int | None = None
    progress: bool = True
    overwrite: bool = False  # replace result files that cnvae-suite did not write
    command: Sequence[str] = field(default_factory=list)


def get_profile(name: str) -> Profile:
    if name not in PROFILES:
        raise CnvaeError(f"profile {name!r} is unknown; allowed: {', '.join(PROFILES)}")
    return PROFILES[name]


def run_benchmark(options: BenchmarkOptions) -> dict:
    """Run every stage; returns the sidecar metadata (also written beside each table)."""
    from cnvae_suite.objects.specs import load_object_specs

    profile = get_profile(options.profile)
    if options.epochs is not None:
        profile = replace(profile, epochs=options.epochs)
    catalog = load_object_specs(options.objects_file)
    known = tuple(profile.known or catalog.known)
    for name in known:
        catalog.get(name)
    unseen = tuple(n for n in catalog.unseen if catalog[n].similar_to in known)
    table1 = tuple(profile.table1_objects or catalog.table1)
    run_dir = Path(options.runs_dir) / profile.name
    results_dir = Path(options.results_dir or ("results" if profile.name == "paper" else run_dir / "results"))
    timings: dict[str, float] = {}
    started = time.perf_counter()

    data_path = run_dir / "data.hdf5"
    guard_results(results_dir, RESULT_FILES, options.overwrite)
    timings["collect_s"] = _timed(lambda: _collect(data_path, known, profile, options))
    models: dict[str, Path] = {}
    t0 = time.perf_counter()
    for model_name in ("nvae", "cnvae"):
        models[model_name] = _train(run_dir / "models" / model_name, data_path, model_name, (), profile, options)
        models[f"{model_name}_table1"] = _train(
            run_dir / "models" / f"{model_name}_table1", data_path, model_name, table1, profile, options
        )
    timings["train_s"] = time.perf_counter() - t0
    t0 = time.perf_counter()
    table1_df = _table1(models, data_path, table1, results_dir, options)
    timings["table1_s"] = time.perf_counter() - t0
    t0 = time.perf_counter()
    from cnvae_suite.data.dataset import load_dataset

    env_meta = load_dataset(data_path).env_meta
    rows = _trials(run_dir, models, known, unseen, catalog, profile, options, env_meta)
    timings["trials_s"] = time.perf_counter() - t0
    t0 = time.perf_counter()
    _media(rows, models, results_dir, known, options, env_meta)
    timings["media_s"] = time.perf_counter() - t0
    timings["total_s"] = time.perf_counter() - started
    sidecar = _sidecar(options, profile, models, timings, known, unseen)
    _write_tables(rows, catalog, known, unseen, results_dir, sidecar, table1_df)
    return sidecar


def _timed(fn) -> float:
    t0 = time.perf_counter()
    fn()
    return time.perf_counter() - t0


def _collect(data_path: Path, known, profile: Profile, options: BenchmarkOptions) -> None:
    from cnvae_suite.bench.harness import default_workers
    from cnvae_suite.data.collection import CollectionConfig, collect
    from cnvae_suite.data.dataset import load_dataset

    if data_path.exists():
        dataset = load_dataset(data_path)
        if list(dataset.object_names) != list(known):
            raise CnvaeError(f"{data_path} holds objects {list(dataset.object_names)}, expected {list(known)}; move it away")
        print(f"[collect] {data_path} exists: skipped")
        return
    print(f"[collect] {len(known)} objects x {profile.episodes_per_object} episodes -> {data_path}")
    config = CollectionConfig(
        objects=known,
        episodes_per_object=profile.episodes_per_object,
        steps_per_episode=profile.steps_per_episode,
        seed=options.seed,
        objects_file=tuple(options.objects_file),
        ycb_root=options.ycb_root,
    )
    collect(data_path, config, progress=options.progress, workers=options.workers or default_workers())


def _train(out_dir: Path, data_path: Path, model: str, objects, profile: Profile, options) -> Path:
    from cnvae_suite.world_model.checkpoint import CHECKPOINT_NAME, load_world_model
    from cnvae_suite.world_model.config import TrainConfig
    from cnvae_suite.world_model.training import train

    epochs = (profile.table1_epochs or profile.epochs) if objects else profile.epochs
    checkpoint = out_dir / CHECKPOINT_NAME
    if checkpoint.exists():
        try:
            world_model = load_world_model(checkpoint)
            if world_model.epoch >= epochs:
                print(f"[train] {checkpoint} is finished: skipped")
                return checkpoint
        except CnvaeError:
            pass  # unfinished: resume below
    print(f"[train] {model} on {list(objects) or 'all objects'} -> {checkpoint}")
    config = TrainConfig(model=model, seed=options.seed, epochs=epochs, objects=list(objects))
    return train(config, data_path, out_dir, resume=checkpoint.exists(), progress=options.progress,
                 overrides={"epochs"})


def _table1(models, data_path, table1, results_dir, options):
    from cnvae_suite.bench.fig3 import traversal_figures
    from cnvae_suite.bench.table1 import correlation_table, write_correlation_table
    from cnvae_suite.data.dataset import load_dataset
    from cnvae_suite.world_model.checkpoint import load_world_model

    dataset = load_dataset(data_path)
    loaded = {name: load_world_model(path) for name, path in models.items()}
    table = correlation_table(loaded, dataset, seed=options.seed)
    write_correlation_table(table, results_dir)
    traversal_figures({k: v for k, v in loaded.items() if k.endswith("_table1")}, results_dir)
    print(table.to_string(index=False))
    return table


def trial_manifest(run_dir: Path, known, unseen, catalog, profile: Profile, options, env_meta: dict) -> list:
    """The run's frozen manifest (made once from the seed, then read back), with the env it runs in."""
    from cnvae_suite.bench.harness import load_manifest, make_manifest, save_manifest
    from cnvae_suite.envs.factory import make_env

    manifest_path = run_dir / "manifest.json"
    if manifest_path.exists():
        return load_manifest(manifest_path)
    groups = [("positioning", "known", n, n, profile.positioning_trials) for n in known]
    groups += [("grasping", "known", n, n, profile.grasping_trials) for n in known]
    groups += [("grasping", "unseen", n, catalog[n].similar_to, profile.grasping_trials) for n in unseen]
    manifest, samplers = [], {}
    # The start distribution depends on the object (it must be fully in view), so draw per object.
    for group in groups:
        name = group[2]
        if name not in samplers:
            samplers[name] = make_env(env_meta, object=name, objects_file=list(options.objects_file) or None,
                                      ycb_root=options.ycb_root, use_camera_obs=False, has_offscreen_renderer=False,
                                      ignore_done=True)
        env = samplers[name]
        manifest += make_manifest([group], options.seed, lambda rng, env=env: tuple(env.sample_start_offset(rng)))
    for env in samplers.values():
        env.close()
    save_manifest(manifest_path, manifest, {"seed": options.seed, "profile": profile.name, "env_meta": env_meta,
                                           "max_steps": profile.max_steps})
    return manifest


def _trials(run_dir, models, known, unseen, catalog, profile: Profile, options, env_meta: dict) -> list[dict]:
    from cnvae_suite.bench.harness import TrialStore, run_trials
    from cnvae_suite.bench.trial import TrialSettings, init_worker, run_trial, settings_dict

    manifest = trial_manifest(run_dir, known, unseen, catalog, profile, options, env_meta)
    store = TrialStore(run_dir / "trials.jsonl")
    rows: list[dict] = []
    for method in BUILTIN_METHODS:
        settings = TrialSettings(
            method=method,
            method_ref=method,
            env_meta=env_meta,
            checkpoint=None if method == "oracle" else str(models[method]),
            max_steps=profile.max_steps,
            objects_file=tuple(options.objects_file),
            ycb_root=options.ycb_root,
        )
        print(f"[trials] {method}: {len(manifest)} trials")
        rows += run_trials(method, manifest, run_trial, store, workers=options.workers,
                           worker_init=init_worker, init_args=(settings_dict(settings),), progress=options.progress)
    return rows


def _sidecar(options, profile, models, timings, known, unseen) -> dict:
    from dataclasses import asdict

    from cnvae_suite.bench.provenance import run_metadata

    return run_metadata(list(options.command), {
        "profile": asdict(profile),
        "seed": options.seed,
        "workers": options.workers,
        "checkpoints": {k: str(v) for k, v in models.items()},
        "wall_time_s": {k: round(v, 1) for k, v in timings.items()},
        "objects_known": list(known),
        "objects_unseen": list(unseen),
    })


def _write_tables(rows, catalog, known, unseen, results_dir, sidecar, table1_df) -> None:
    from cnvae_suite.bench.tables import grasping_table, positioning_table, write_table
    from cnvae_suite.io_utils import write_json_atomic

    display = {name: catalog[name].display_name for name in list(known) + list(unseen)}
    positioning = [r for r in rows if r["task"] == "positioning"]
    grasping = [r for r in rows if r["task"] == "grasping"]
    table2 = positioning_table(positioning, TABLE_METHODS, display, list(known))
    table3 = grasping_table(grasping, display, list(known), list(unseen), methods=TABLE_METHODS)
    write_table(table2, results_dir, "table2_positioning", sidecar)
    write_table(table3, results_dir, "table3_grasping", sidecar)
    write_json_atomic(Path(results_dir) / "table1_correlation.json", sidecar)
    print(table2.to_markdown(index=False))
    print(table3.to_markdown(index=False))


def _media(rows, models, results_dir, known, options, env_meta) -> None:
    from cnvae_suite.bench.media import error_plot, trial_video

    error_plot(rows, Path(results_dir) / "positioning_error_over_steps.png")
    for method in ("nvae", "cnvae"):
        trial_video(method, models[method], known[0], Path(results_dir) / f"trial_{method}.gif",
                    env_meta, seed=options.seed, objects_file=options.objects_file, ycb_root=options.ycb_root)
