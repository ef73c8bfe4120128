"""The stages every experiment calls: collect a data set, train models, freeze a manifest, run a method's trials.

Each stage skips what is done already (the data set, finished checkpoints, stored trial rows), so a
killed experiment resumes by rerunning its command. Every stage reads its workers, executor, object
files and progress from the experiment's :class:`RunOptions`.
"""
from __future__ import annotations

import contextlib
import dataclasses
from pathlib import Path
from typing import Any, ContextManager, Mapping, Sequence

from cnvae_suite.bench.engine.manifest import (
    TrialGroup,
    TrialSpec,
    check_manifest_meta,
    load_manifest,
    load_manifest_meta,
    make_manifest,
    manifest_groups,
    save_manifest,
)
from cnvae_suite.bench.engine.methods import BLOB_METHODS, REGRESSOR_METHODS
from cnvae_suite.bench.engine.model_identity import check_rows_match_model
from cnvae_suite.bench.engine.runner import TrialPool, WorkerRecipe, default_workers, run_trials
from cnvae_suite.bench.engine.store import TrialStore
from cnvae_suite.bench.engine.trial import TrialSettings, manifest_sampler, settings_dict
from cnvae_suite.bench.engine.worker import PerturbationHook, RowFieldsHook, TrialWorker
from cnvae_suite.bench.experiments.options import RunOptions
from cnvae_suite.data.collection import CollectionConfig, collect, existing_collection
from cnvae_suite.data.dataset import load_dataset
from cnvae_suite.envs.factory import make_env
from cnvae_suite.errors import CnvaeError
from cnvae_suite.policies.blob import BLOB_FILE, BlobModel, fit_blob, save_blob
from cnvae_suite.world_model.checkpoint import CHECKPOINT_NAME, load_world_model
from cnvae_suite.world_model.compute import resolve_device
from cnvae_suite.world_model.config import TrainConfig
from cnvae_suite.world_model.regressor import RegressorConfig, load_regressor
from cnvae_suite.world_model.train_many import RegressorJob, TrainJob, train_many


def workers_of(options: RunOptions) -> int:
    """The options' worker count, or the usable cores."""
    return options.workers or default_workers()


# ---- collect ---------------------------------------------------------------------------------------------
def collect_dataset(path: Path, objects: Sequence[str], episodes_per_object: int, steps_per_episode: int,
                    options: RunOptions, dof: int = 2, start_spread: tuple[float, float] = (0.0, 0.0)) -> None:
    """Collect the random walks of `objects` into `path` with the options' seed, unless it holds them already
    (`start_spread`: a 4-DoF walk's start yaw in degrees and height in metres from the target view,
    CollectionConfig.walk_start_yaw_deg and walk_start_height_m)."""
    config = CollectionConfig(objects=tuple(objects), episodes_per_object=episodes_per_object,
                              steps_per_episode=steps_per_episode, seed=options.seed, dof=dof,
                              objects_file=tuple(options.objects_file), ycb_root=options.ycb_root,
                              walk_start_yaw_deg=start_spread[0], walk_start_height_m=start_spread[1])
    if existing_collection(path, config):
        print(f"[collect] {path} exists: skipped")
        return
    what = "" if dof == 2 else f"{dof}-DoF: "
    print(f"[collect] {what}{len(objects)} objects x {episodes_per_object} episodes -> {path}")
    collect(path, config, progress=options.progress, workers=workers_of(options), executor=options.executor,
            ray_address=options.ray_address)


# ---- train -----------------------------------------------------------------------------------------------
def train_job(out_dir: Path, data_path: Path, model: str, seed: int, epochs: int, objects: Sequence[str] = (),
              early_stop_patience: int = 0, eval_every: int = 1, variant: str = "default",
              fields: Mapping[str, Any] | None = None) -> TrainJob:
    """One model to train: `model` ("nvae" or "cnvae") on `objects` of the data set (empty: all of them).

    A plateau rule (`early_stop_patience` > 0) reads held-out |r| every epoch; otherwise it is logged
    every `eval_every` epochs. `variant` and `fields` set the rest of its TrainConfig.
    """
    config = TrainConfig.for_variant(variant, model=model, seed=seed, epochs=epochs, objects=list(objects),
                                     early_stop_patience=early_stop_patience,
                                     eval_every=1 if early_stop_patience else eval_every, **dict(fields or {}))
    return TrainJob(config, str(data_path), str(out_dir))


def train_models(jobs: Mapping[Any, TrainJob | RegressorJob], options: RunOptions) -> dict[Any, Path]:
    """Train every job not trained yet, world models and regressors in one pool, `options.workers` at
    a time; {key: checkpoint path}.

    Each trains on one torch thread however many run at once, so the checkpoints do not depend on
    the worker count (world_model/train_many.py).
    """
    paths, pending = {}, {}
    fingerprints: dict[str, str] = {}  # data set -> fingerprint, read once for every regressor on it
    jobs = {key: with_compute(job, options) for key, job in jobs.items()}
    for key, job in jobs.items():
        if _trained(job, fingerprints):
            paths[key] = Path(job.out_dir) / CHECKPOINT_NAME if isinstance(job, TrainJob) else Path(job.out_dir)
            continue
        pending[key] = job
    trained = train_many(list(pending.values()), workers=workers_of(options), executor=options.executor,
                         ray_address=options.ray_address, progress=options.progress)
    paths.update({key: trained[job.out_dir] for key, job in pending.items()})
    return {key: paths[key] for key in jobs}


def with_compute(job: TrainJob | RegressorJob, options: RunOptions) -> TrainJob | RegressorJob:
    """A world model's job with the run's --device and --precision (regressors train on the CPU in fp32)."""
    if isinstance(job, RegressorJob):
        return job
    return dataclasses.replace(job, config=dataclasses.replace(job.config, device=options.device, precision=options.precision))


def _trained(job: TrainJob | RegressorJob, fingerprints: dict[str, str]) -> bool:
    """Whether the job's output is already there: a finished checkpoint, or a regressor trained with
    this config on this very data set (anything else is trained, or resumed, again). `fingerprints`
    caches each data set's fingerprint (loading a data set reads all of it). A checkpoint finished at
    another epoch count than the job's (no plateau stop) is refused in one line, not taken or extended:
    the run's trial rows would stay the old model's."""
    if isinstance(job, RegressorJob):
        path = Path(job.out_dir)
        try:
            record = load_regressor(path).record if path.exists() else {}
        except CnvaeError:
            record = {}  # unreadable: retrained
        if record and job.data_path not in fingerprints:
            fingerprints[job.data_path] = load_dataset(job.data_path).fingerprint
        done = bool(record) and (record.get("data_fingerprint") == fingerprints[job.data_path]
                                 and record.get("config") == dataclasses.asdict(job.config))
        if done:
            print(f"[regressor] {path} is trained: skipped")
        return done
    checkpoint = Path(job.out_dir) / CHECKPOINT_NAME
    try:
        model = load_world_model(checkpoint) if checkpoint.exists() else None
    except CnvaeError:
        return False  # unfinished: resumed
    if model is None or not model.finished:
        return False
    if model.early_stop is None and model.epoch != job.config.epochs:
        # a finished model of another length: its stored trial rows are not this request's either
        raise CnvaeError(f"{checkpoint} is trained for {model.epoch} epochs, not the {job.config.epochs} this run asks for; "
                         f"pass --epochs {model.epoch} to resume it, or start the run in another --runs-dir")
    print(f"[train] {checkpoint} is finished: skipped")
    return True


def fit_blob_model(data_path: Path, out_path: Path) -> Path:
    """The `blob` baseline's model (policies/blob.py), fitted on the data set unless `out_path` holds
    the fit of this very data set; returns its path."""
    dataset = load_dataset(data_path)
    if out_path.exists():
        try:
            if BlobModel.load(out_path).fit.get("data_fingerprint") == dataset.fingerprint:
                print(f"[blob] {out_path} is fitted on this data set: skipped")
                return out_path
        except CnvaeError:
            pass  # not a blob model of ours: refit below (the ledger guards foreign files in results/, not runs/)
    model = fit_blob(dataset)
    print(f"[blob] fitted on {data_path}: motion R^2 {model.fit['motion_r2']:.3f} -> {out_path}")
    return save_blob(model, out_path)


def artifact_dir(models_dir: Path, name: str) -> Path:
    """Where a run keeps what model or baseline `name` trains (a key of engine.methods.WORLD_MODELS, a
    regressor method): models/<name, '.' as '_'>."""
    return models_dir / name.replace(".", "_")


def baseline_artifact(models_dir: Path, method: str) -> Path | None:
    """Where a run keeps a baseline's artifact: models/blob.json, models/<regressor>/regressor.pt; None for others."""
    if method in BLOB_METHODS:
        return models_dir / BLOB_FILE
    if method in REGRESSOR_METHODS:
        return artifact_dir(models_dir, method) / "regressor.pt"
    return None


def regressor_jobs(data_path: Path, models_dir: Path, seed: int, epochs: int) -> dict[str, RegressorJob]:
    """Both regressors (with and without augmentation) on the data set, as jobs for :func:`train_models`; {method: job}."""
    return {method: RegressorJob(RegressorConfig(epochs=epochs, seed=seed, augment=augment), str(data_path),
                                 str(baseline_artifact(models_dir, method)))
            for method, augment in REGRESSOR_METHODS.items()}


# ---- freeze the trial manifest ---------------------------------------------------------------------------
def frozen_manifest(path: Path, groups: Sequence[TrialGroup], env_meta: dict, options: RunOptions,
                    meta: Mapping[str, Any], checked: Sequence[str] = ("seed", "max_steps", "env_meta")) -> list[TrialSpec]:
    """The run's frozen manifest: made once from the options' seed, then read back.

    A saved manifest whose `checked` meta differ is refused: the trials already run would not be
    this run's. One with other trial counts is remade from the seed: trial i of a group is the same
    trial whatever the count (engine.manifest.make_manifest), so the rows already run stay valid.
    Start offsets are drawn per object, by the task's own rule (engine.trial.manifest_sampler).
    """
    groups = [tuple(group) for group in groups if group[4] > 0]
    if path.exists():
        saved = load_manifest(path)
        check_manifest_meta(path, load_manifest_meta(path), {key: meta[key] for key in checked})
        if manifest_groups(saved) == groups:
            return saved
        print(f"[trials] {path} holds other trial counts: remade from seed {options.seed}; the trials both share keep their rows")
    manifest: list[TrialSpec] = []
    envs: dict[str, Any] = {}
    for group in groups:
        name = group[2]
        if name not in envs:
            envs[name] = make_env(env_meta, object=name, objects_file=list(options.objects_file) or None,
                                  ycb_root=options.ycb_root, use_camera_obs=False, has_offscreen_renderer=False,
                                  ignore_done=True)
        manifest += make_manifest([group], options.seed, manifest_sampler(envs[name]))
    for env in envs.values():
        env.close()
    save_manifest(path, manifest, dict(meta))
    return manifest


# ---- run a method's trials -------------------------------------------------------------------------------
def trial_pool(options: RunOptions) -> ContextManager[TrialPool | None]:
    """A TrialPool for the options' executor and workers, or a null context where trials run in this process."""
    workers = workers_of(options)
    if workers == 1 and options.executor == "process":
        return contextlib.nullcontext(None)
    return TrialPool(options.executor, workers, options.ray_address)


def run_method_trials(method: str, checkpoint: Path | str | None, manifest: Sequence[TrialSpec], store_path: Path,
                      options: RunOptions, env_meta: dict, max_steps: int, label: str = "", pool: TrialPool | None = None,
                      reuse_results: dict | None = None, method_ref: str | None = None,
                      perturbation_for: PerturbationHook | None = None, row_fields: RowFieldsHook | None = None) -> list[dict]:
    """One method's trials of `manifest` (resuming from the rows in `store_path`, if they were made with
    this `checkpoint`: engine/model_identity.py); its rows in manifest order.

    `method_ref` finds the method (default: `method`, a registered name); `reuse_results`: trial_id ->
    result of the method's same_rollout_as on `checkpoint` (TrialSettings). The TrialWorker hooks
    `perturbation_for` and `row_fields` serve experiments that choose each trial's perturbation and
    add fields to its row (the stress cells).
    """
    settings = TrialSettings(method=method, method_ref=method_ref or method, env_meta=env_meta,
                             checkpoint=None if checkpoint is None else str(checkpoint), max_steps=max_steps,
                             objects_file=tuple(options.objects_file), ycb_root=options.ycb_root,
                             reuse_results=reuse_results, device=resolve_device(options.device))
    store = TrialStore(store_path)
    check_rows_match_model(method, checkpoint, store)  # rows of a model retrained in place are not resumed onto
    if reuse_results:
        print(f"[trials] {method} reuses the rows it would repeat where its condition is the trial's")
    recipe = WorkerRecipe(TrialWorker, (settings_dict(settings), perturbation_for, row_fields))
    return run_trials(method, manifest, recipe, store, workers=options.workers,
                      executor=options.executor, ray_address=options.ray_address, progress=options.progress, pool=pool,
                      announce=f"[trials] {method}{label}")


def first_seed_rows(rows: Sequence[dict], first_seed: int) -> list[dict]:
    """The rows of the first training seed and of the methods that learn nothing (no train_seed)."""
    return [row for row in rows if row.get("train_seed") in (None, first_seed)]


def training_seeds(train_seeds: Sequence[int], seed: int) -> tuple[int, ...]:
    """A run's training seeds: `train_seeds`, or its `seed` alone; CnvaeError on a repeated one."""
    seeds = tuple(int(s) for s in train_seeds) or (seed,)
    if len(set(seeds)) != len(seeds):
        raise CnvaeError(f"--train-seeds lists a seed twice: {','.join(map(str, seeds))}")
    return seeds


def model_folder(run_dir: Path, seed: int, run_seed: int) -> Path:
    """Folder of the models of training seed `seed` (the single-seed path for the run's own seed)."""
    return run_dir / "models" if seed == run_seed else run_dir / "models" / f"seed{seed}"


def trials_file(run_dir: Path, seed: int | None, run_seed: int) -> Path:
    """Trial rows of training seed `seed` (None: methods that learn nothing, e.g. the oracle)."""
    return run_dir / "trials.jsonl" if seed in (None, run_seed) else run_dir / f"trials_seed{seed}.jsonl"
