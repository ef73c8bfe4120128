"""Simulator trials (cnvae_suite.bench.trial): the rows do not depend on the number of workers."""
from __future__ import annotations

import os

from conftest import needs_ycb

from cnvae_suite.bench.harness import TrialStore, make_manifest, run_trials
from cnvae_suite.bench.trial import TrialSettings, init_worker, run_trial, settings_dict

pytestmark = needs_ycb

GROUPS = [
    ("positioning", "known", "mustard_bottle", "mustard_bottle", 2),
    ("grasping", "unseen", "soup_can", "tomato_soup_can", 1),
]
STARTS = [(0.09, 0.02), (-0.05, 0.07), (0.03, -0.08)]


def fixed_starts():
    """Start offsets in view for both objects, taken in turn (the manifest only stores them)."""
    queue = list(STARTS)
    return lambda rng: queue.pop(0)


def oracle_rows(tmp_path, workers: int) -> list[dict]:
    settings = TrialSettings(method="oracle", checkpoint=None, max_steps=20, ycb_root=os.environ.get("CNVAE_YCB_ROOT"))
    manifest = make_manifest(GROUPS, seed=3, sample_start_offset=fixed_starts())
    store = TrialStore(tmp_path / f"workers{workers}.jsonl")
    return run_trials("oracle", manifest, run_trial, store, workers=workers, worker_init=init_worker,
                      init_args=(settings_dict(settings),), progress=False)


def test_env_trials_give_identical_rows_with_one_or_two_workers(tmp_path):
    serial = oracle_rows(tmp_path, workers=1)
    parallel = oracle_rows(tmp_path, workers=2)
    assert serial == parallel
    assert [row["task"] for row in serial] == ["positioning", "positioning", "grasping"]
    assert all(row["success"] for row in serial), serial
    assert all(row["final_error_m"] < 0.002 for row in serial)
