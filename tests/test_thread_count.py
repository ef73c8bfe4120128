"""Numbers do not depend on the machine's thread count: the same oracle rows and data set whatever
OMP_NUM_THREADS the parent's environment sets, in this process or in workers, and on Ray."""
from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest
from conftest import needs_ycb

pytestmark = needs_ycb
PROBE = Path(__file__).resolve().parent / "thread_probe.py"


def probe(tmp_path: Path, omp: str | None) -> dict:
    folder = tmp_path / f"omp_{omp}"
    folder.mkdir()
    env = {k: v for k, v in os.environ.items() if k not in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS")}
    if omp is not None:
        env["OMP_NUM_THREADS"] = env["OPENBLAS_NUM_THREADS"] = omp
    done = subprocess.run([sys.executable, str(PROBE), str(folder)], capture_output=True, text=True, env=env, timeout=600)
    assert done.returncode == 0, done.stderr[-3000:]
    return json.loads(done.stdout.strip().splitlines()[-1])


@pytest.fixture(scope="module")
def probes(tmp_path_factory) -> dict:
    tmp = tmp_path_factory.mktemp("threads")
    return {omp: probe(tmp, omp) for omp in (None, "1", "3")}


def test_every_process_runs_its_numeric_libraries_on_one_thread_whatever_the_environment(probes):
    for omp, found in probes.items():
        assert found["threads"] == {"main": [1], "worker": [1]}, (omp, found["threads"])


def test_oracle_rows_are_the_same_for_any_thread_setting_and_worker_count(probes):
    reference = probes[None]["oracle_in_process"]
    assert len(reference) == 2 and all(row["success"] for row in reference)
    for omp, found in probes.items():
        assert found["oracle_in_process"] == reference, omp
        assert found["oracle_two_workers"] == reference, omp


def test_a_collection_is_the_same_data_set_for_any_thread_setting(probes):
    assert len({found["collection"] for found in probes.values()}) == 1


def test_ray_gives_the_rows_and_data_set_of_the_probes(probes, tmp_path):
    pytest.importorskip("ray")
    import thread_probe

    from cnvae_suite.bench.engine.store import TrialStore
    from cnvae_suite.bench.engine.manifest import make_manifest
    from cnvae_suite.bench.engine.runner import WorkerRecipe, run_trials
    from cnvae_suite.bench.engine.trial import TrialSettings, settings_dict
    from cnvae_suite.bench.engine.worker import TrialWorker
    from cnvae_suite.data.collection import collect
    from cnvae_suite.data.dataset import load_dataset
    from cnvae_suite.envs.factory import default_env_meta

    settings = TrialSettings(method="oracle", method_ref="oracle", env_meta=default_env_meta(), max_steps=20,
                             ycb_root=os.environ.get("CNVAE_YCB_ROOT"))
    starts = list(thread_probe.STARTS)
    manifest = make_manifest(thread_probe.GROUPS, seed=3, sample_start_offset=lambda rng: starts.pop(0))
    on_ray = run_trials("oracle", manifest, WorkerRecipe(TrialWorker, (settings_dict(settings),)),
                        TrialStore(tmp_path / "ray.jsonl"), workers=2, executor="ray", progress=False)
    assert on_ray == probes[None]["oracle_in_process"]
    data = collect(tmp_path / "ray.hdf5", thread_probe.COLLECTION, progress=False, workers=2, executor="ray")
    assert load_dataset(data).fingerprint == probes[None]["collection"]
