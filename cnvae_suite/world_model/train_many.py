"""Several training runs at once: one single-threaded run per worker (process pool or Ray).

A run is a world model (:class:`TrainJob`) or a regressor baseline (:class:`RegressorJob`); both
kinds share one pool, so a core that would idle while the other trains the last world model takes
a regressor instead.

On a small CPU two one-thread trainings side by side finish sooner than the same two run one
after the other with two threads each (the small convs use a second thread poorly), and one
thread per run keeps OpenMP from oversubscribing the cores. Every run is pinned to one torch
thread whatever the worker count, so a model is the same bit for bit whether it trained alone,
beside another, or on a Ray node.
"""
from __future__ import annotations

import concurrent.futures as cf
import dataclasses
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Sequence

from cnvae_suite.world_model.config import TrainConfig
from cnvae_suite.world_model.regressor import RegressorConfig


@dataclass(frozen=True)
class TrainJob:
    """One training run: its config, its data set and its output folder."""

    config: TrainConfig
    data_path: str
    out_dir: str

    @property
    def label(self) -> str:
        return f"{self.config.model} on {','.join(self.config.objects) or 'all objects'} (seed {self.config.seed})"


@dataclass(frozen=True)
class RegressorJob:
    """One regressor baseline's training (world_model/regressor.py): its config, its data set and its
    output file (``out_dir`` names the file: the key :func:`train_many` returns it under)."""

    config: RegressorConfig
    data_path: str
    out_dir: str

    @property
    def label(self) -> str:
        return f"regressor{' (augmented)' if self.config.augment else ''} (seed {self.config.seed})"


def pinned(job: TrainJob | RegressorJob) -> TrainJob | RegressorJob:
    """The job with one torch thread (the same arithmetic in every worker; a regressor always trains on one)."""
    if isinstance(job, RegressorJob):
        return job
    return dataclasses.replace(job, config=dataclasses.replace(job.config, num_threads=1))


def run_job(job: TrainJob | RegressorJob, resume: bool, progress: bool = False) -> tuple[str, float]:
    """Train one job (in whichever process calls it); (checkpoint path, seconds). A regressor starts
    afresh (it has no partial checkpoint), a world model resumes its folder when `resume`."""
    started = time.perf_counter()
    if isinstance(job, RegressorJob):
        from cnvae_suite.data.dataset import load_dataset
        from cnvae_suite.world_model.regressor import train_regressor

        path = train_regressor(job.config, load_dataset(job.data_path), job.out_dir, progress=progress)
    else:
        from cnvae_suite.world_model.training import train

        path = train(job.config, job.data_path, job.out_dir, resume=resume, progress=progress, overrides={"epochs"})
    return str(path), time.perf_counter() - started


def train_many(
    jobs: Sequence[TrainJob | RegressorJob],
    workers: int = 1,
    executor: str = "process",
    ray_address: str | None = None,
    progress: bool = True,
) -> dict[str, Path]:
    """Train (or resume) every job, `workers` at a time; {out_dir: checkpoint path}.

    A folder that already holds a checkpoint is resumed (a finished one returns at once). With
    workers == 1 and the process executor the runs go one after the other in this process, with
    their own progress bars; otherwise each worker trains one job at a time and a bar counts the
    finished jobs.
    """
    from tqdm import tqdm

    from cnvae_suite.parallel import make_executor
    from cnvae_suite.world_model.checkpoint import CHECKPOINT_NAME

    jobs = [pinned(job) for job in jobs]
    results: dict[str, Path] = {}
    if not jobs:
        return results
    resume = {job.out_dir: isinstance(job, TrainJob) and (Path(job.out_dir) / CHECKPOINT_NAME).exists() for job in jobs}
    if workers == 1 and executor == "process":
        for job in jobs:
            print(f"[train] {job.label} -> {job.out_dir}")
            path, _ = run_job(job, resume[job.out_dir], progress)
            results[job.out_dir] = Path(path)
        return results
    bar = tqdm(total=len(jobs), desc="models trained", unit="model", disable=not progress)
    with make_executor(executor, min(workers, len(jobs)), ray_address=ray_address) as pool:
        futures = {pool.submit(run_job, job, resume[job.out_dir], False): job for job in jobs}
        try:
            for future in cf.as_completed(futures):
                job = futures[future]
                path, seconds = future.result()
                results[job.out_dir] = Path(path)
                bar.write(f"[train] {job.label} -> {path} ({seconds:.0f} s)")
                bar.update(1)
        except BaseException:
            for future in futures:
                future.cancel()
            raise
        finally:
            bar.close()
    return results

