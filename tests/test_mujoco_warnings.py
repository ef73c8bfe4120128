"""MuJoCo's warnings reach stderr as one line each, never stdout or a MUJOCO_LOG.TXT in the working directory;
in a trial they are counted in its row, summarised at the end of the run and named in the sidecars."""
from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

TESTS_DIR = Path(__file__).resolve().parent
if str(TESTS_DIR) not in sys.path:  # spawned workers copy the parent's sys.path: trial_fns imports there too
    sys.path.insert(0, str(TESTS_DIR))

import trial_fns  # noqa: E402

from cnvae_suite.bench.engine.manifest import make_manifest  # noqa: E402
from cnvae_suite.bench.engine.runner import run_trials  # noqa: E402
from cnvae_suite.bench.engine.store import TrialStore  # noqa: E402
from cnvae_suite.bench.report.provenance import run_metadata  # noqa: E402
from cnvae_suite.runtime import clear_mujoco_warning_record  # noqa: E402

UNSTABLE_STEP = (
    "import cnvae_suite, mujoco\n"
    "m = mujoco.MjModel.from_xml_string('<mujoco><worldbody><body><joint/><geom size=\"1\"/></body></worldbody></mujoco>')\n"
    "d = mujoco.MjData(m)\n"
    "d.qvel[0] = 1e20\n"
    "mujoco.mj_step(m, d)\n"
    "print('stepped')\n")


def test_an_unstable_step_warns_on_stderr_only(tmp_path):
    done = subprocess.run([sys.executable, "-c", UNSTABLE_STEP], cwd=tmp_path, capture_output=True, text=True,
                          timeout=120, check=True)
    assert done.stdout.strip().splitlines()[-1] == "stepped" and "QVEL" not in done.stdout
    assert any(line.startswith("[mujoco] Nan, Inf or huge value in QVEL") for line in done.stderr.splitlines())
    assert not (tmp_path / "MUJOCO_LOG.TXT").exists()


# -- in trials: counted in the trial's row, summarised once, named in the command's sidecars --------------
@pytest.fixture
def fresh_record():
    clear_mujoco_warning_record()
    yield
    clear_mujoco_warning_record()  # the next test's sidecars name no trial of this one


def trial(i: int) -> str:
    return f"positioning/known/mustard_bottle/{i:03d}"


@pytest.mark.parametrize("workers", [1, 2])
def test_warnings_in_a_trial_are_counted_in_its_row_summarised_and_named_in_the_sidecar(workers, tmp_path, capfd, fresh_record):
    manifest = make_manifest([("positioning", "known", "mustard_bottle", "mustard_bottle", 4)], 7, trial_fns.uniform_offset)
    store = TrialStore(tmp_path / "trials.jsonl")
    rows = run_trials("cnvae", manifest, trial_fns.unstable_trial, store, workers=workers, progress=False)
    assert [row.get("mujoco_warnings") for row in rows] == [None, 1, 2, None]  # trial i warns i % 3 times
    assert all("mujoco_warnings" not in row for row in (rows[0], rows[3]))
    # a clean trial's row is byte for byte the row it was before warnings were counted
    clean = TrialStore(tmp_path / "clean.jsonl")
    run_trials("cnvae", manifest, trial_fns.toy_trial, clean, workers=1, progress=False)
    lines = {json.loads(line)["trial_id"]: line for line in store.path.read_text().splitlines()}
    clean_lines = {json.loads(line)["trial_id"]: line for line in clean.path.read_text().splitlines()}
    assert lines[trial(0)] == clean_lines[trial(0)] and lines[trial(3)] == clean_lines[trial(3)]
    assert '"mujoco_warnings": 2' in lines[trial(2)]

    err = capfd.readouterr().err.splitlines()
    summary = f"[mujoco] 3 warnings in 2 trials of cnvae: {trial(1)}, {trial(2)}; each row counts its own in mujoco_warnings"
    assert err.count(summary) == 1, err
    raised = [line for line in err if line.startswith("[mujoco] Nan, Inf or huge value in QACC")]
    assert raised == []  # inside trials they are counted, not printed one by one
    assert run_metadata(["cnvae-suite", "test"])["mujoco_warnings"] == {"cnvae": {trial(1): 1, trial(2): 2}}

    clear_mujoco_warning_record()
    assert "mujoco_warnings" not in run_metadata(["cnvae-suite", "test"])  # a command without any: no key
    resumed = run_trials("cnvae", manifest, trial_fns.unstable_trial, TrialStore(store.path), workers=workers, progress=False)
    assert resumed == rows and capfd.readouterr().err.splitlines().count(summary) == 1  # resumed rows count too
    assert run_metadata(["cnvae-suite", "test"])["mujoco_warnings"] == {"cnvae": {trial(1): 1, trial(2): 2}}
