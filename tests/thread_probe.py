"""Prints, as JSON, numbers the benchmark computes, for tests/test_thread_count.py.

Run as `python thread_probe.py FOLDER` in a process whose parent environment sets some
OMP_NUM_THREADS (or none): the oracle trials in this process and in two spawned workers, a small
collection in two workers, and the thread counts every numeric library runs with there.
"""
from __future__ import annotations

import json
import os
import sys
from pathlib import Path

import threadpoolctl

from cnvae_suite.bench.engine.manifest import make_manifest
from cnvae_suite.bench.engine.runner import WorkerRecipe, run_trials
from cnvae_suite.bench.engine.store import TrialStore
from cnvae_suite.bench.engine.trial import TrialSettings, settings_dict
from cnvae_suite.bench.engine.worker import TrialWorker
from cnvae_suite.data.collection import CollectionConfig, collect
from cnvae_suite.data.dataset import load_dataset
from cnvae_suite.envs.factory import default_env_meta
from cnvae_suite.parallel import make_executor

GROUPS = [("positioning", "known", "mustard_bottle", "mustard_bottle", 2)]
STARTS = [(0.09, 0.02), (-0.05, 0.07)]
COLLECTION = CollectionConfig(objects=("tomato_soup_can", "cracker_box"), episodes_per_object=2, steps_per_episode=5, seed=3)


def thread_counts() -> list[int]:
    """The thread count of every BLAS / OpenMP library loaded in this process (torch's included)."""
    import numpy  # noqa: F401
    import torch

    return sorted({info["num_threads"] for info in threadpoolctl.threadpool_info()} | {torch.get_num_threads()})


def oracle_rows(store: Path, workers: int) -> list[dict]:
    settings = TrialSettings(method="oracle", method_ref="oracle", env_meta=default_env_meta(), max_steps=20,
                             ycb_root=os.environ.get("CNVAE_YCB_ROOT"))
    starts = list(STARTS)
    manifest = make_manifest(GROUPS, seed=3, sample_start_offset=lambda rng: starts.pop(0))
    return run_trials("oracle", manifest, WorkerRecipe(TrialWorker, (settings_dict(settings),)), TrialStore(store),
                      workers=workers, progress=False)


def main(folder: Path) -> dict:
    with make_executor("process", 1) as pool:
        worker_threads = pool.submit(thread_counts).result()
    return {
        "threads": {"main": thread_counts(), "worker": worker_threads},
        "oracle_in_process": oracle_rows(folder / "serial.jsonl", workers=1),
        "oracle_two_workers": oracle_rows(folder / "pool.jsonl", workers=2),
        "collection": load_dataset(collect(folder / "data.hdf5", COLLECTION, progress=False, workers=2)).fingerprint,
    }


if __name__ == "__main__":
    print(json.dumps(main(Path(sys.argv[1]))))
