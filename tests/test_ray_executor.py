"""executor="ray": the same rows (and data set) as the process pool, one worker_init per worker."""
from __future__ import annotations

import os
import sys
import time
from pathlib import Path

import pytest

ray = pytest.importorskip("ray")

TESTS_DIR = Path(__file__).resolve().parent
if str(TESTS_DIR) not in sys.path:  # Ray workers get the driver's sys.path, so trial_fns imports there
    sys.path.insert(0, str(TESTS_DIR))

import trial_fns
from conftest import needs_ycb

from cnvae_suite.bench.engine.manifest import make_manifest
from cnvae_suite.bench.engine.runner import run_trials
from cnvae_suite.bench.engine.store import TrialError, TrialStore
from cnvae_suite.parallel import RayExecutor

GROUPS = [
    ("positioning", "known", "mustard_bottle", "mustard_bottle", 4),
    ("grasping", "unseen", "tennis_ball", "baseball", 3),
]


@pytest.fixture(scope="session", autouse=True)
def ray_session():
    """One local Ray for the whole session (its start-up takes seconds); shut down at the end."""
    started = not ray.is_initialized()
    if started:
        ray.init(num_cpus=2, include_dashboard=False)
    yield ray
    if started:
        ray.shutdown()


@pytest.fixture(autouse=True)
def reset_toy_settings():
    yield
    trial_fns.configure()


def toy_rows(tmp_path: Path, name: str, **kwargs) -> list[dict]:
    manifest = make_manifest(GROUPS, 7, trial_fns.uniform_offset)
    return run_trials("cnvae", manifest, trial_fns.toy_trial, TrialStore(tmp_path / f"{name}.jsonl"),
                      progress=False, **kwargs)


def test_toy_trials_give_the_same_rows_on_ray_as_in_the_process_pool(tmp_path):
    pool = toy_rows(tmp_path, "pool", workers=2)
    on_ray = toy_rows(tmp_path, "ray", workers=2, executor="ray")
    assert on_ray == pool == toy_rows(tmp_path, "serial", workers=1)
    assert on_ray[0]["numpy_scalar"] == 0.25
    # One worker on Ray is still a Ray worker, and gives the same rows.
    assert toy_rows(tmp_path, "ray1", workers=1, executor="ray") == pool


def test_worker_init_runs_once_per_ray_worker(tmp_path):
    toy_rows(tmp_path, "ray", workers=2, executor="ray", worker_init=trial_fns.announce_pid, init_args=(str(tmp_path),))
    pids = [p.name for p in tmp_path.iterdir() if p.name.isdigit()]
    assert len(pids) == 2 and str(os.getpid()) not in pids


def test_a_failing_trial_on_ray_names_it_and_a_rerun_resumes(tmp_path):
    manifest = make_manifest(GROUPS, 7, trial_fns.uniform_offset)
    store = TrialStore(tmp_path / "r.jsonl")
    with pytest.raises(TrialError, match="toy simulator exploded") as info:
        run_trials("cnvae", manifest, trial_fns.toy_trial, store, workers=2, executor="ray",
                   worker_init=trial_fns.configure, init_args=(manifest[3].trial_id,), progress=False)
    assert info.value.trial_id == manifest[3].trial_id
    resumed = run_trials("cnvae", manifest, trial_fns.toy_trial, TrialStore(store.path), workers=2,
                         executor="ray", progress=False)
    assert resumed == toy_rows(tmp_path, "serial", workers=1)


def test_a_ray_worker_that_dies_stops_the_run_without_hanging(tmp_path):
    manifest = make_manifest(GROUPS, 7, trial_fns.uniform_offset)
    with pytest.raises(TrialError, match="died abruptly") as info:
        run_trials("cnvae", manifest, trial_fns.toy_trial, TrialStore(tmp_path / "r.jsonl"), workers=2,
                   executor="ray", worker_init=trial_fns.configure, init_args=(None, manifest[2].trial_id),
                   progress=False)
    assert "__main__" not in str(info.value)  # the spawn-only hint is left out


def test_ray_workers_end_with_their_executor():
    from test_parallel import alive

    with RayExecutor(2) as pool:
        pids = pool.worker_pids()
        assert len(set(pids)) == 2 and os.getpid() not in pids
    deadline = time.monotonic() + 10
    while time.monotonic() < deadline and any(alive(pid) for pid in pids):
        time.sleep(0.05)
    assert not any(alive(pid) for pid in pids)


def test_a_failing_worker_init_on_ray_is_reported():
    with RayExecutor(1, initializer=trial_fns.failing_init) as pool:
        with pytest.raises(FileNotFoundError, match="checkpoint"):
            pool.submit(abs, -1).result(timeout=300)  # a Ray actor on a loaded machine can take minutes to start


# --- the simulator --------------------------------------------------------------------------

SIM_GROUPS = [
    ("positioning", "known", "mustard_bottle", "mustard_bottle", 2),
    ("positioning", "known", "tomato_soup_can", "tomato_soup_can", 1),
]
SIM_STARTS = [(0.09, 0.02), (-0.05, 0.07), (0.03, -0.08)]


def oracle_rows(tmp_path: Path, executor: str) -> list[dict]:
    from cnvae_suite.bench.engine.runner import WorkerRecipe
    from cnvae_suite.bench.engine.trial import TrialSettings, settings_dict
    from cnvae_suite.bench.engine.worker import TrialWorker
    from cnvae_suite.envs.factory import default_env_meta

    settings = TrialSettings(method="oracle", method_ref="oracle", env_meta=default_env_meta(), max_steps=20,
                             ycb_root=os.environ.get("CNVAE_YCB_ROOT"))
    starts = list(SIM_STARTS)
    manifest = make_manifest(SIM_GROUPS, seed=3, sample_start_offset=lambda rng: starts.pop(0))
    return run_trials("oracle", manifest, WorkerRecipe(TrialWorker, (settings_dict(settings),)),
                      TrialStore(tmp_path / f"{executor}.jsonl"), workers=2, progress=False, executor=executor)


@needs_ycb
def test_oracle_trials_give_identical_rows_on_ray_and_in_the_process_pool(tmp_path):
    on_ray = oracle_rows(tmp_path, "ray")
    assert on_ray == oracle_rows(tmp_path, "process")
    assert [row["object_name"] for row in on_ray] == ["mustard_bottle", "mustard_bottle", "tomato_soup_can"]
    assert all(row["success"] for row in on_ray), on_ray


@needs_ycb
def test_collection_on_ray_writes_the_same_data_set_as_the_process_pool(tmp_path):
    from cnvae_suite.data.collection import CollectionConfig, collect
    from cnvae_suite.data.dataset import load_dataset

    config = CollectionConfig(objects=("tomato_soup_can", "cracker_box"), episodes_per_object=2, steps_per_episode=5,
                              seed=3)
    on_ray = load_dataset(collect(tmp_path / "ray.hdf5", config, progress=False, workers=2, executor="ray"))
    pool = load_dataset(collect(tmp_path / "pool.hdf5", config, progress=False, workers=2))
    assert on_ray.fingerprint == pool.fingerprint
    assert on_ray.attrs["env_args"] == pool.attrs["env_args"]


STALE_CLUSTER_PROBE = """
import ray
from cnvae_suite.parallel import ensure_ray
try:
    ray.init(num_cpus=1, include_dashboard=False)
    print("plain init joined")
except ValueError:
    print("plain init refused")
ray.shutdown()
print("ensure_ray", ensure_ray(1).cluster_resources().get("CPU"))
"""


def test_without_an_address_a_stale_cluster_file_is_not_joined():
    """`ray start` leaves ray_current_cluster behind; without an address the project starts its own local Ray."""
    import shutil
    import subprocess
    import tempfile

    temp = Path(tempfile.mkdtemp(prefix="rs", dir="/tmp"))  # short: Ray's socket paths must fit AF_UNIX's 107 bytes
    try:
        (temp / "ray").mkdir()
        (temp / "ray" / "ray_current_cluster").write_text("127.0.0.1:59999\n")  # a cluster long gone
        env = {**os.environ, "RAY_TMPDIR": str(temp)}
        env.pop("RAY_ADDRESS", None)
        done = subprocess.run([sys.executable, "-c", STALE_CLUSTER_PROBE], capture_output=True, text=True,
                              timeout=300, env=env)
    finally:
        shutil.rmtree(temp, ignore_errors=True)
    assert done.returncode == 0, done.stderr[-2000:]
    assert "plain init refused" in done.stdout  # what a plain ray.init does with that file
    assert "ensure_ray 1.0" in done.stdout
