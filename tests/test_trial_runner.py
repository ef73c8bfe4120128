"""Simulator trials (cnvae_suite.bench.engine.trial): rows do not depend on the number of workers, and a
method defined outside the package runs on a frozen manifest and appears in Tables II and III."""
from __future__ import annotations

import os

import pandas as pd
import pytest
from conftest import needs_ycb

from cnvae_suite.bench.engine.manifest import make_manifest, save_manifest
from cnvae_suite.bench.engine.runner import WorkerRecipe, run_trials
from cnvae_suite.bench.engine.store import TrialStore
from cnvae_suite.bench.engine.trial import TrialSettings, settings_dict
from cnvae_suite.bench.engine.worker import TrialWorker
from cnvae_suite.cli import main
from cnvae_suite.envs.factory import default_env_meta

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
    settings = TrialSettings(method="oracle", method_ref="oracle", env_meta=default_env_meta(), max_steps=20,
                             ycb_root=os.environ.get("CNVAE_YCB_ROOT"))
    manifest = make_manifest(GROUPS, seed=3, sample_start_offset=fixed_starts())
    store = TrialStore(tmp_path / f"workers{workers}.jsonl")
    return run_trials("oracle", manifest, WorkerRecipe(TrialWorker, (settings_dict(settings),)), store,
                      workers=workers, progress=False)


def test_env_trials_give_identical_rows_with_one_or_two_workers(tmp_path):
    serial = oracle_rows(tmp_path, workers=1)
    parallel = oracle_rows(tmp_path, workers=2)
    assert serial == parallel
    assert [row["task"] for row in serial] == ["positioning", "positioning", "grasping"]
    assert all(row["success"] for row in serial), serial
    assert all(row["final_error_m"] < 0.002 for row in serial)


@pytest.fixture(scope="module")
def frozen_manifest(tmp_path_factory):
    path = tmp_path_factory.mktemp("run") / "manifest.json"
    groups = [("positioning", "known", "mustard_bottle", "mustard_bottle", 2),
              ("grasping", "known", "mustard_bottle", "mustard_bottle", 1)]
    manifest = make_manifest(groups, seed=3, sample_start_offset=fixed_starts())
    save_manifest(path, manifest, {"seed": 3, "profile": "test", "env_meta": default_env_meta(), "max_steps": 20})
    return path


def test_a_method_from_outside_the_package_runs_on_the_manifest_and_joins_the_tables(frozen_manifest, capsys):
    assert main(["evaluate", "trials", "--manifest", str(frozen_manifest), "--method", "oracle",
                 "--workers", "1", "--no-progress"]) == 0
    # Two workers: the spawned processes import the user's module by name, as any method is found.
    assert main(["evaluate", "trials", "--manifest", str(frozen_manifest), "--method", "user_methods:noisy_oracle",
                 "--name", "noisy", "--workers", "2", "--no-progress"]) == 0
    results = frozen_manifest.with_name("results")
    table2 = pd.read_csv(results / "table2_positioning.csv")
    table3 = pd.read_csv(results / "table3_grasping.csv")
    assert {"Oracle (true state): Successes", "noisy: Successes"} <= set(table2.columns)
    assert "noisy: Successes" in table3.columns and "Oracle (true state): Successes" in table3.columns
    rows = TrialStore(frozen_manifest.with_name("trials.jsonl")).rows()
    noisy = [r["final_error_m"] for r in rows if r["method"] == "noisy" and r["task"] == "positioning"]
    oracle = [r["final_error_m"] for r in rows if r["method"] == "oracle" and r["task"] == "positioning"]
    assert len(noisy) == len(oracle) == 2
    assert min(noisy) > max(oracle)  # the noise shows: it stops off, the oracle within 0.5 mm
    # Rerunning resumes: nothing left to run, the same rows, and it says so.
    capsys.readouterr()
    assert main(["evaluate", "trials", "--manifest", str(frozen_manifest), "--method", "user_methods:noisy_oracle",
                 "--name", "noisy", "--workers", "1", "--no-progress"]) == 0
    assert TrialStore(frozen_manifest.with_name("trials.jsonl")).rows() == rows
    assert "[trials] noisy: 3 trials, 0 to run (the rest done)" in capsys.readouterr().out


def test_an_unknown_method_is_a_one_line_error(frozen_manifest, capsys):
    assert main(["evaluate", "trials", "--manifest", str(frozen_manifest), "--method", "no_such_method"]) == 2
    err = capsys.readouterr().err.strip()
    assert "no_such_method" in err and "oracle" in err and len(err.splitlines()) == 1
    assert main(["evaluate", "trials", "--manifest", str(frozen_manifest), "--method", "user_methods:missing"]) == 2
    assert "has no attribute" in capsys.readouterr().err


def test_an_undeclared_read_of_a_privileged_observation_is_refused_in_one_line(frozen_manifest, tmp_path, capsys):
    argv = ["evaluate", "trials", "--manifest", str(frozen_manifest), "--method", "user_methods:peeking_oracle",
            "--workers", "1", "--no-progress", "--trials-file", str(tmp_path / "peek.jsonl"), "--results-dir", str(tmp_path / "r")]
    assert main(argv) == 2
    err = capsys.readouterr().err.strip()
    assert "read the privileged observation 'object_rel_xy'" in err and "privileged = True" in err
    assert len(err.splitlines()) == 1


def test_a_method_without_the_declaration_sees_the_image_and_proprioception_only():
    from cnvae_suite.bench.engine.observations import MethodObservation, privileged_keys
    from cnvae_suite.envs.factory import make_env

    env = make_env(default_env_meta(), object="mustard_bottle", ycb_root=os.environ.get("CNVAE_YCB_ROOT"))
    try:
        hidden = privileged_keys(env)
        seen = MethodObservation(env.reset(), hidden, "mine")
    finally:
        env.close()
    assert {"object_rel_xy", "pregrasp_error_m", "object-state"} <= hidden
    assert "robot0_eye_in_hand_image" in seen and "robot0_eef_pos" in seen and not hidden & set(seen)
    with pytest.raises(KeyError):
        seen["no_such_key"]

