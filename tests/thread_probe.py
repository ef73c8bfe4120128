"""Prints, as JSON, numbers the benchmark computes, for tests/test_thread_count.py.

Run as `python thread_probe.py FOLDER` in a process whose parent environment sets some
OMP_NUM_THREADS (or none) or asks torch for AVX-512: the oracle trials in this process and in two
spawned workers, a small collection in two workers, the thread counts every numeric library runs
with there, the instruction set torch's kernels run on, and the weights of a seeded conv training.
"""
from __future__ import annotations

import json
import os
import sys
from pathlib import Path

import threadpoolctl

from cnvae_suite.bench.engine.manifest import make_manifest
from cnvae_suite.bench.engine.runner import run_trials
from cnvae_suite.bench.engine.store import TrialStore
from cnvae_suite.bench.engine.trial import TrialSettings, init_worker, run_trial, settings_dict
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


def cpu_capability() -> str | None:
    """The instruction set torch's kernels run on in this process."""
    import torch  # noqa: F401

    from cnvae_suite.runtime import torch_cpu_capability

    return torch_cpu_capability()


def conv_training_hash() -> str:
    """A hash of the weights after 20 seeded Adam steps of a small conv net (oneDNN convolutions, an MKL GEMM)."""
    import hashlib

    import torch

    torch.manual_seed(0)
    net = torch.nn.Sequential(torch.nn.Conv2d(3, 16, 4, 2), torch.nn.ReLU(), torch.nn.Conv2d(16, 32, 4, 2), torch.nn.ReLU(),
                              torch.nn.Flatten(), torch.nn.Linear(32 * 6 * 6, 2))
    optimiser = torch.optim.Adam(net.parameters(), 1e-3)
    generator = torch.Generator().manual_seed(1)
    images, targets = torch.rand(128, 3, 32, 32, generator=generator), torch.rand(128, 2, generator=generator)
    for _ in range(20):
        batch = torch.randint(0, 128, (32,), generator=generator)
        loss = (net(images[batch]) - targets[batch]).pow(2).mean()
        optimiser.zero_grad()
        loss.backward()
        optimiser.step()
    return hashlib.sha256(b"".join(p.detach().numpy().tobytes() for p in net.parameters())).hexdigest()


def oracle_rows(store: Path, workers: int) -> list[dict]:
    settings = TrialSettings(method="oracle", method_ref="oracle", env_meta=default_env_meta(), max_steps=20,
                             ycb_root=os.environ.get("CNVAE_YCB_ROOT"))
    starts = list(STARTS)
    manifest = make_manifest(GROUPS, seed=3, sample_start_offset=lambda rng: starts.pop(0))
    return run_trials("oracle", manifest, run_trial, TrialStore(store), workers=workers, worker_init=init_worker,
                      init_args=(settings_dict(settings),), progress=False)


def main(folder: Path) -> dict:
    with make_executor("process", 1) as pool:
        worker_threads = pool.submit(thread_counts).result()
        worker_capability = pool.submit(cpu_capability).result()
    return {
        "threads": {"main": thread_counts(), "worker": worker_threads},
        "cpu_capability": {"main": cpu_capability(), "worker": worker_capability},
        "conv_training": conv_training_hash(),
        "oracle_in_process": oracle_rows(folder / "serial.jsonl", workers=1),
        "oracle_two_workers": oracle_rows(folder / "pool.jsonl", workers=2),
        "collection": load_dataset(collect(folder / "data.hdf5", COLLECTION, progress=False, workers=2)).fingerprint,
    }


if __name__ == "__main__":
    print(json.dumps(main(Path(sys.argv[1]))))
