"""The benchmark harness: identical manifests for every method, resumable and parallel trials."""
from __future__ import annotations

import json
import math
import os
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import pytest

TESTS_DIR = Path(__file__).resolve().parent
REPO_ROOT = TESTS_DIR.parent
# Spawned workers copy the parent's sys.path, so this makes `trial_fns` importable there too,
# whatever pytest's import mode.
if str(TESTS_DIR) not in sys.path:
    sys.path.insert(0, str(TESTS_DIR))

import trial_fns

from cnvae_suite.bench.engine.runner import TrialPool, run_trials
from cnvae_suite.bench.engine.store import TrialError, TrialStore
from cnvae_suite.bench.engine.manifest import (
    TrialSpec,
    load_manifest,
    load_manifest_meta,
    make_manifest,
    save_manifest,
)
from cnvae_suite.bench.report.stats import wilson_interval
from cnvae_suite.errors import CnvaeError

GROUPS = [
    ("positioning", "known", "mustard_bottle", "mustard_bottle", 4),
    ("positioning", "known", "tomato_soup_can", "tomato_soup_can", 4),
    ("grasping", "known", "baseball", "baseball", 3),
    ("grasping", "unseen", "tennis_ball", "baseball", 3),
]


def small_manifest(seed: int = 7) -> list[TrialSpec]:
    return make_manifest(GROUPS, seed, trial_fns.uniform_offset)


@pytest.fixture(autouse=True)
def reset_toy_settings():
    """workers=1 runs worker_init in this process; undo it after each test."""
    yield
    trial_fns.configure()


# --- manifests ------------------------------------------------------------------------------


def test_manifest_is_deterministic_from_its_seed():
    first, second = small_manifest(), small_manifest()
    assert first == second
    assert len(first) == 14 and len({s.trial_id for s in first}) == 14
    assert first[0].trial_id == "positioning/known/mustard_bottle/000"
    assert small_manifest(seed=8) != first


def test_trial_does_not_depend_on_other_groups_their_order_or_group_size():
    full = {s.trial_id: s for s in small_manifest()}
    alone = make_manifest([GROUPS[3]], 7, trial_fns.uniform_offset)
    reordered = make_manifest(list(reversed(GROUPS)), 7, trial_fns.uniform_offset)
    bigger = make_manifest([GROUPS[0][:4] + (50,)], 7, trial_fns.uniform_offset)
    assert all(full[s.trial_id] == s for s in alone + reordered)
    assert bigger[:4] == [full[f"positioning/known/mustard_bottle/{i:03d}"] for i in range(4)]


def test_unseen_object_is_conditioned_on_its_similar_object():
    spec = next(s for s in small_manifest() if s.object_name == "tennis_ball")
    assert (spec.object_set, spec.condition) == ("unseen", "baseball")


@pytest.mark.parametrize(
    "group, words",
    [
        (("pushing", "known", "lock", "lock", 2), "'pushing'"),
        (("grasping", "seen", "lock", "lock", 2), "'seen'"),
        (("grasping", "known", "lock", "string", 2), "'string'"),
        (("grasping", "known", "lock", "lock", 0), "n_trials is 0"),
        (("grasping", "known", "lock"), "must be (task"),
    ],
)
def test_bad_trial_groups_are_refused_with_the_bad_value(group, words):
    with pytest.raises(CnvaeError, match=words.replace("(", r"\(")):
        make_manifest([group], 0, trial_fns.uniform_offset)


def test_duplicate_group_and_bad_seed_and_bad_sampler_are_refused():
    with pytest.raises(CnvaeError, match="listed twice"):
        make_manifest([GROUPS[0], GROUPS[0]], 0, trial_fns.uniform_offset)
    with pytest.raises(CnvaeError, match="seed is -1"):
        make_manifest(GROUPS, -1, trial_fns.uniform_offset)
    with pytest.raises(CnvaeError, match="start_offset_xy_m"):
        make_manifest(GROUPS, 0, lambda rng: (0.1, float("nan")))


def test_manifest_round_trips_through_its_file(tmp_path):
    manifest = small_manifest()
    path = tmp_path / "run" / "manifest.json"
    save_manifest(path, manifest, {"seed": 7, "profile": "quick"})
    assert load_manifest(path) == manifest
    assert load_manifest_meta(path) == {"seed": 7, "profile": "quick"}
    assert [p.name for p in path.parent.iterdir()] == ["manifest.json"]  # no temp file left


@pytest.mark.parametrize(
    "corrupt, words",
    [
        (lambda text: text[: len(text) // 2], "not valid JSON"),
        (lambda text: text.replace('"seed": ', '"sead": '), "missing fields"),
        (lambda text: text.replace('"task": "grasping"', '"task": "juggling"'), "'juggling'"),
        (lambda text: text.replace('"format"', '"fmt"'), "not a trial manifest"),
    ],
)
def test_corrupt_manifest_errors_clearly(tmp_path, corrupt, words):
    path = tmp_path / "manifest.json"
    save_manifest(path, small_manifest(), {"seed": 7})
    path.write_text(corrupt(path.read_text()))
    with pytest.raises(CnvaeError, match=words) as info:
        load_manifest(path)
    assert str(path) in str(info.value) and "\n" not in str(info.value)


# --- results store --------------------------------------------------------------------------


def test_store_drops_a_torn_last_line_says_so_in_one_line_and_keeps_appending(tmp_path, capsys):
    path = tmp_path / "results.jsonl"
    store = TrialStore(path)
    store.append({"method": "cnvae", "trial_id": "a", "success": True})
    store.append({"method": "cnvae", "trial_id": "b", "success": False})
    assert capsys.readouterr().err == ""
    with open(path, "ab") as handle:
        handle.write(b'{"method": "cnvae", "trial_id": "c", "succ')  # killed mid-write
    reopened = TrialStore(path)
    assert reopened.torn_line_dropped
    said = capsys.readouterr().err.strip().splitlines()
    assert len(said) == 1 and str(path) in said[0] and "trial 'c' of method 'cnvae'" in said[0], said
    assert reopened.done_keys() == {("cnvae", "a"), ("cnvae", "b")}
    reopened.append({"method": "cnvae", "trial_id": "c", "success": True})
    lines = path.read_text().splitlines()
    assert [json.loads(line)["trial_id"] for line in lines] == ["a", "b", "c"]


def test_store_keeps_a_whole_last_row_whose_newline_was_lost(tmp_path):
    path = tmp_path / "results.jsonl"
    path.write_text('{"method": "nvae", "trial_id": "a"}\n{"method": "nvae", "trial_id": "b"}')
    store = TrialStore(path)
    assert not store.torn_line_dropped and len(store) == 2
    store.append({"method": "nvae", "trial_id": "c"})
    assert len(TrialStore(path)) == 3


def test_store_refuses_duplicates_and_a_corrupt_middle_line(tmp_path):
    path = tmp_path / "results.jsonl"
    store = TrialStore(path)
    store.append({"method": "nvae", "trial_id": "a"})
    with pytest.raises(CnvaeError, match="already in"):
        store.append({"method": "nvae", "trial_id": "a"})
    path.write_text('{"method": "nvae", "trial_id": "a"}\nnot json\n{"method": "nvae", "trial_id": "b"}\n')
    with pytest.raises(CnvaeError, match="line 2 is not valid JSON"):
        TrialStore(path)
    path.write_text('{"method": "nvae", "trial_id": "a"}\n{"method": "nvae", "trial_id": "a"}\n')
    with pytest.raises(CnvaeError, match="twice"):
        TrialStore(path)


# --- running trials -------------------------------------------------------------------------


def uninterrupted_rows(tmp_path: Path, manifest) -> list[dict]:
    return run_trials("cnvae", manifest, trial_fns.toy_trial, TrialStore(tmp_path / "reference.jsonl"), workers=1, progress=False)


def test_rows_carry_the_spec_and_result_in_manifest_order(tmp_path):
    manifest = small_manifest()
    rows = uninterrupted_rows(tmp_path, manifest)
    assert [r["trial_id"] for r in rows] == [s.trial_id for s in manifest]
    first = rows[0]
    assert first["method"] == "cnvae" and first["condition"] == "mustard_bottle"
    assert first["start_offset_xy_m"] == list(manifest[0].start_offset_xy_m)
    assert isinstance(first["success"], bool) and first["numpy_scalar"] == 0.25


def test_results_do_not_depend_on_the_number_of_workers(tmp_path):
    manifest = small_manifest()
    serial = uninterrupted_rows(tmp_path, manifest)
    parallel_store = TrialStore(tmp_path / "parallel.jsonl")
    parallel = run_trials("cnvae", manifest, trial_fns.toy_trial, parallel_store, workers=2, progress=False)
    assert parallel == serial
    # The file is in completion order, but holds the same rows.
    on_disk = sorted(TrialStore(tmp_path / "parallel.jsonl").rows(), key=lambda r: r["trial_id"])
    assert on_disk == sorted(serial, key=lambda r: r["trial_id"])


@pytest.mark.parametrize("workers", [1, 2])
def test_a_failing_trial_stops_the_run_naming_it_and_a_rerun_resumes(tmp_path, workers):
    manifest = small_manifest()
    bad = manifest[5].trial_id
    store = TrialStore(tmp_path / "results.jsonl")
    with pytest.raises(TrialError, match="toy simulator exploded") as info:
        run_trials("cnvae", manifest, trial_fns.toy_trial, store, workers=workers,
                   worker_init=trial_fns.configure, init_args=(bad,), progress=False)
    assert info.value.trial_id == bad and repr(bad) in str(info.value)
    assert "ValueError" in info.value.traceback_text
    kept = store.done_keys()
    assert ("cnvae", bad) not in kept and len(kept) >= (5 if workers == 1 else 1)
    resumed = run_trials("cnvae", manifest, trial_fns.toy_trial, TrialStore(store.path),
                         workers=workers, worker_init=trial_fns.configure, progress=False)
    assert resumed == uninterrupted_rows(tmp_path, manifest)
    assert len(TrialStore(store.path)) == len(manifest)  # no duplicates


def test_a_worker_that_dies_stops_the_run_without_hanging_and_a_rerun_resumes(tmp_path):
    manifest = small_manifest()
    store = TrialStore(tmp_path / "results.jsonl")
    with pytest.raises(TrialError, match="died abruptly"):
        run_trials("cnvae", manifest, trial_fns.toy_trial, store, workers=2,
                   worker_init=trial_fns.configure, init_args=(None, manifest[6].trial_id), progress=False)
    resumed = run_trials("cnvae", manifest, trial_fns.toy_trial, TrialStore(store.path), workers=2, progress=False)
    assert resumed == uninterrupted_rows(tmp_path, manifest)
    assert len(TrialStore(store.path)) == len(manifest)


KILLED_RUN = textwrap.dedent(
    """
    import sys
    import trial_fns
    from cnvae_suite.bench.engine.store import TrialStore
    from cnvae_suite.bench.engine.manifest import load_manifest
    from cnvae_suite.bench.engine.runner import run_trials
    run_trials("cnvae", load_manifest(sys.argv[1]), trial_fns.toy_trial, TrialStore(sys.argv[2]),
               workers=1, worker_init=trial_fns.configure, init_args=(None, None, 0.05), progress=False)
    """
)


def test_resume_after_the_run_is_killed_loses_and_duplicates_no_trial(tmp_path):
    manifest = make_manifest([GROUPS[0][:4] + (40,)], 3, trial_fns.uniform_offset)
    manifest_path, results_path = tmp_path / "manifest.json", tmp_path / "results.jsonl"
    save_manifest(manifest_path, manifest, {"seed": 3})
    env = dict(os.environ, PYTHONPATH=os.pathsep.join([str(REPO_ROOT), str(TESTS_DIR), os.environ.get("PYTHONPATH", "")]))
    run = subprocess.Popen([sys.executable, "-c", KILLED_RUN, str(manifest_path), str(results_path)], env=env)
    deadline = time.monotonic() + 30
    while time.monotonic() < deadline and run.poll() is None:
        if results_path.exists() and results_path.read_bytes().count(b"\n") >= 5:
            break
        time.sleep(0.01)
    run.send_signal(signal.SIGKILL)
    run.wait()
    assert run.returncode == -signal.SIGKILL, "the run finished before it could be killed"
    n_before = len(TrialStore(results_path))
    assert 5 <= n_before < len(manifest)
    resumed = run_trials("cnvae", load_manifest(manifest_path), trial_fns.toy_trial, TrialStore(results_path), workers=1, progress=False)
    assert resumed == uninterrupted_rows(tmp_path, manifest)
    assert len(TrialStore(results_path)) == len(manifest)


def test_resume_refuses_a_results_file_from_another_manifest(tmp_path):
    store = TrialStore(tmp_path / "results.jsonl")
    run_trials("cnvae", small_manifest(seed=1), trial_fns.toy_trial, store, workers=1, progress=False)
    with pytest.raises(CnvaeError, match="different manifest"):
        run_trials("cnvae", small_manifest(seed=2), trial_fns.toy_trial, store, workers=1, progress=False)


@pytest.mark.parametrize("workers", [0, -2, 1.5, True, "2"])
def test_workers_must_be_a_whole_number_of_at_least_one(tmp_path, workers):
    with pytest.raises(CnvaeError, match="workers is"):
        run_trials("cnvae", small_manifest(), trial_fns.toy_trial, TrialStore(tmp_path / "r.jsonl"), workers=workers, progress=False)


def test_unpicklable_trial_fn_and_failing_worker_init_error_clearly(tmp_path):
    store = TrialStore(tmp_path / "r.jsonl")
    with pytest.raises(CnvaeError, match="cannot be sent to worker processes"):
        run_trials("cnvae", small_manifest(), lambda spec: {}, store, workers=2, progress=False)
    with pytest.raises(TrialError, match="worker_init .* FileNotFoundError: checkpoint"):
        run_trials("cnvae", small_manifest(), trial_fns.toy_trial, store, workers=2,
                   worker_init=trial_fns.failing_init, progress=False)
    with pytest.raises(TrialError, match="returned list, expected a dict"):
        run_trials("cnvae", small_manifest(), trial_fns.not_a_dict_trial, store, workers=1, progress=False)
    assert len(store) == 0


# --- statistics -----------------------------------------------------------------------------

Z95 = 1.959963984540054  # the 97.5% standard normal quantile


def wilson_by_hand(successes: int, n: int) -> tuple[float, float]:
    p, z2 = successes / n, Z95**2
    centre = (successes + z2 / 2) / (n + z2)
    half = Z95 * math.sqrt(n * p * (1 - p) + z2 / 4) / (n + z2)
    return centre - half, centre + half


@pytest.mark.parametrize("successes, n", [(0, 20), (20, 20), (83, 100), (5, 500), (495, 500)])
def test_wilson_interval_matches_the_textbook_formula(successes, n):
    assert wilson_interval(successes, n) == pytest.approx(wilson_by_hand(successes, n), abs=1e-12)


def test_wilson_interval_known_values():
    assert wilson_interval(0, 20) == (0.0, pytest.approx(Z95**2 / (20 + Z95**2)))  # 0.1611
    assert wilson_interval(20, 20) == (pytest.approx(20 / (20 + Z95**2)), 1.0)  # 0.8389
    low, high = wilson_interval(83, 100)
    assert (round(low, 4), round(high, 4)) == (0.7445, 0.8911)
    assert wilson_interval(83, 100, confidence=0.99)[0] < low


@pytest.mark.parametrize("args", [(3, 0), (21, 20), (-1, 20), (1, 20, 1.0)])
def test_wilson_interval_refuses_impossible_counts(args):
    with pytest.raises(CnvaeError):
        wilson_interval(*args)


def test_a_kept_pool_gives_the_same_rows_and_reinitialises_per_method(tmp_path):
    manifest = small_manifest()
    serial = uninterrupted_rows(tmp_path, manifest)
    pids = tmp_path / "pids"
    pids.mkdir()
    with TrialPool("process", 2) as pool:
        kept = run_trials("cnvae", manifest, trial_fns.toy_trial, TrialStore(tmp_path / "a.jsonl"), progress=False, pool=pool)
        # another init for the next method: a trial that failed under the first init now fails
        with pytest.raises(TrialError, match="toy simulator exploded"):
            run_trials("nvae", manifest, trial_fns.toy_trial, TrialStore(tmp_path / "b.jsonl"), progress=False, pool=pool,
                       worker_init=trial_fns.configure, init_args=(manifest[0].trial_id,))
        again = run_trials("oracle", manifest, trial_fns.toy_trial, TrialStore(tmp_path / "c.jsonl"), progress=False,
                           pool=pool, worker_init=trial_fns.configure, init_args=())
    assert kept == serial
    assert [r["final_error_m"] for r in again] == [r["final_error_m"] for r in serial]
