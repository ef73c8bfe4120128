"""The whole pipeline with one command: every stage's output, its time in the sidecar, a clean log,
resuming without redoing anything, and refusing to overwrite what it did not write."""
from __future__ import annotations

import json
import os
import signal
import stat
import subprocess
import sys
from pathlib import Path

import pytest
from conftest import needs_ycb

pytestmark = needs_ycb

STAGES = ("collect_s", "train_s", "table1_s", "trials_s", "media_s", "total_s")


def benchmark(tmp: Path, *extra: str, env: dict | None = None) -> subprocess.CompletedProcess:
    command = [sys.executable, "-m", "cnvae_suite", "benchmark", "--profile", "smoke", "--workers", "2",
               "--runs-dir", str(tmp / "runs"), "--results-dir", str(tmp / "results"), "--no-progress", *extra]
    return subprocess.run(command, capture_output=True, text=True, timeout=900, env={**os.environ, **(env or {})})


@pytest.fixture(scope="module")
def smoke_run(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("smoke")
    done = benchmark(tmp)
    assert done.returncode == 0, done.stderr[-3000:]
    return tmp, done


def test_the_pipeline_writes_every_table_and_picture_with_each_stage_timed(smoke_run):
    tmp, _ = smoke_run
    results = tmp / "results"
    for name in ("table1_correlation.csv", "table2_positioning.csv", "table3_grasping.md", "positioning_error_over_steps.png",
                 "trial_cnvae.gif", "trial_nvae.gif", "fig3_traversal_cnvae_table1.png"):
        assert (results / name).stat().st_size > 0, name
    sidecar = json.loads((results / "table2_positioning.json").read_text())
    assert set(STAGES) <= set(sidecar["wall_time_s"]), sidecar["wall_time_s"]
    assert sidecar["command"][:3] == ["cnvae-suite", "benchmark", "--profile"] and sidecar["seed"] == 0
    manifest = json.loads((tmp / "runs" / "smoke" / "manifest.json").read_text())
    assert manifest["meta"]["env_meta"]["env_name"] == "PreGraspPositioning"


def test_the_automatic_condition_runs_in_the_benchmark_and_its_picks_are_reported(smoke_run):
    tmp, _ = smoke_run
    results = tmp / "results"
    from cnvae_suite.bench.engine.methods import registered_title

    title = registered_title("cnvae.auto")
    assert f"{title}: Successes" in (results / "table2_positioning.csv").read_text()
    assert f"{title}: Successes" in (results / "table3_grasping.csv").read_text()
    rows = [json.loads(line) for line in (tmp / "runs" / "smoke" / "trials.jsonl").read_text().splitlines()]
    auto = [r for r in rows if r["method"] == "cnvae.auto"]
    assert auto and all(r["condition_used"] in ("mustard_bottle", "tomato_soup_can") for r in auto)
    hand = [r for r in rows if r["method"] == "cnvae"]
    assert all(r["condition_used"] == r["condition"] for r in hand)
    report = (results / "auto_condition.md").read_text()
    assert "Confusion matrix" in report and "Trials with the automatic condition" in report
    sidecar = json.loads((results / "auto_condition.json").read_text())
    assert {t["object"] for t in sidecar["trials"]} == {r["object_name"] for r in auto}


def test_the_automatic_condition_takes_cnvaes_row_exactly_where_it_picks_the_trials_condition(smoke_run):
    """cnvae.auto is cnvae once its pick is the trial's condition (Method.same_rollout_as); the run
    takes cnvae's row there, and a trial rolled out anew gives the row the run stored."""
    from dataclasses import asdict, replace

    from cnvae_suite.bench.engine import trial
    from cnvae_suite.bench.engine.worker import TrialWorker
    from cnvae_suite.bench.engine.manifest import load_manifest, load_manifest_meta
    from cnvae_suite.bench.engine.store import row_result
    from cnvae_suite.bench.experiments.benchmark import get_profile

    tmp, _ = smoke_run
    run = tmp / "runs" / "smoke"
    rows = [json.loads(line) for line in (run / "trials.jsonl").read_text().splitlines()]
    auto = {r["trial_id"]: r for r in rows if r["method"] == "cnvae.auto"}
    specs = load_manifest(run / "manifest.json")
    assert set(auto) == {spec.trial_id for spec in specs}
    settings = trial.TrialSettings(method="cnvae.auto", method_ref="cnvae.auto",
                                   env_meta=load_manifest_meta(run / "manifest.json")["env_meta"],
                                   checkpoint=str(run / "models" / "cnvae" / "checkpoint.pt"),
                                   max_steps=get_profile("smoke").max_steps)
    worker = TrialWorker(trial.settings_dict(settings))
    for spec in specs:  # no reuse: every trial rolled out gives its stored row
        row = {"method": "cnvae.auto", **asdict(spec), **worker.run(spec)}
        assert json.loads(json.dumps(row)) == auto[spec.trial_id]
    worker.configure(trial.settings_dict(replace(settings, method="cnvae", method_ref="cnvae")))
    for spec in specs:  # cnvae given the auto pick rolls out the same
        picked = auto[spec.trial_id]["condition_used"]
        given = replace(spec, object_set="unseen", condition=picked)  # a known object's condition is itself
        assert worker.run(given) == row_result(auto[spec.trial_id])
    marked = {spec.trial_id: {"marked": spec.trial_id} for spec in specs}
    worker.configure(trial.settings_dict(replace(settings, reuse_results=marked)))
    for spec in specs:  # the stored row is taken where the pick is the trial's condition, and only there
        picked = auto[spec.trial_id]["condition_used"]
        other = next(name for name in ("mustard_bottle", "tomato_soup_can") if name != picked)
        assert worker.run(replace(spec, object_set="unseen", condition=picked)) == {"marked": spec.trial_id}
        assert worker.run(replace(spec, object_set="unseen", condition=other)) == row_result(auto[spec.trial_id])
    worker.close()


def test_the_run_ends_with_a_summary_a_person_reads_in_seconds(smoke_run):
    tmp, done = smoke_run
    lines = done.stdout.strip().splitlines()
    start = max(i for i, line in enumerate(lines) if line.startswith("cnvae-suite benchmark: profile smoke, seed 0"))
    summary = lines[start:]
    assert len(summary) <= 20 and max(map(len, summary)) < 120, summary
    oracle = next(line for line in summary if line.startswith("Oracle (true state)"))
    assert oracle.split()[3:6] == ["2/2", "2/2", "2/2"], oracle  # < 70, < 10 and < 5 mm
    assert any(line.startswith("Conditional NewtonianVAE (Proposed), automatic condition") for line in summary)
    # the classical baseline, fitted on the smoke data set and learning nothing, positions within 10 mm
    blob = next(line for line in summary if line.startswith("Blob servoing (no learning)  "))
    assert blob.split()[4:6] == ["2/2", "2/2"], blob
    assert summary[-1].endswith(f"{tmp / 'results'}/")


def test_the_run_prints_no_robosuite_noise_in_any_process(smoke_run):
    _, done = smoke_run
    log = done.stdout + done.stderr
    assert "[robosuite WARNING]" not in log and "[robosuite INFO]" not in log, log[-2000:]


def test_a_rerun_resumes_without_redoing_and_gives_the_same_tables(smoke_run):
    tmp, _ = smoke_run
    before = (tmp / "results" / "table2_positioning.csv").read_text()
    sidecar = tmp / "results" / "table2_positioning.json"
    assert json.loads(sidecar.read_text())["fresh_run"] is True  # its stage times are the whole run's
    again = benchmark(tmp)
    assert again.returncode == 0, again.stderr[-3000:]
    assert "exists: skipped" in again.stdout and "is finished: skipped" in again.stdout
    assert (tmp / "results" / "table2_positioning.csv").read_text() == before
    assert json.loads(sidecar.read_text())["fresh_run"] is False  # only what this rerun did is timed


TABLE_FILES = [f"{stem}.{ext}" for stem in ("table1_correlation", "table2_positioning", "table3_grasping")
               for ext in ("csv", "md")] + ["auto_condition.csv"]
# Where the run is killed (faults.POINTS), in stage order; "train:2": at a model's second epoch.
KILL_POINTS = ("collect", "train:2", "table1", "trials:3", "tables", "media")


def test_a_run_killed_in_any_stage_finishes_with_the_same_command_and_the_same_tables(smoke_run, tmp_path):
    run, results = tmp_path / "runs" / "smoke", tmp_path / "results"
    for point in KILL_POINTS:
        killed = benchmark(tmp_path, env={"CNVAE_KILL_AT": point})
        assert killed.returncode == -signal.SIGKILL, (point, killed.returncode, killed.stderr[-3000:])
        if point == "collect":
            assert not (run / "data.hdf5").exists() and list(run.glob("data.hdf5.parts/*.npz"))
        if point == "trials:3":
            assert len((run / "trials.jsonl").read_text().splitlines()) == 3
        if point == "tables":  # Table II written, Table III and Table I's sidecar not yet
            assert (results / "table2_positioning.json").exists() and not (results / "table3_grasping.csv").exists()
            assert not (results / "table1_correlation.json").exists()
    done = benchmark(tmp_path)
    assert done.returncode == 0, done.stderr[-3000:]
    reference = smoke_run[0] / "results"
    for name in TABLE_FILES:
        assert (results / name).read_text() == (reference / name).read_text(), name
    trials = [json.loads(line) for line in (run / "trials.jsonl").read_text().splitlines()]
    untouched = [json.loads(line) for line in (smoke_run[0] / "runs" / "smoke" / "trials.jsonl").read_text().splitlines()]
    assert sorted(trials, key=lambda r: (r["method"], r["trial_id"])) == sorted(untouched, key=lambda r: (r["method"], r["trial_id"]))


def test_every_output_gets_the_umasks_permissions(smoke_run):
    tmp, _ = smoke_run
    mask = os.umask(0o022)
    os.umask(mask)
    run, results = tmp / "runs" / "smoke", tmp / "results"
    outputs = [run / "data.hdf5", run / "manifest.json", run / "trials.jsonl", run / "models" / "cnvae" / "checkpoint.pt",
               results / "table2_positioning.csv", results / "table2_positioning.json", results / "trial_cnvae.gif",
               results / "positioning_error_over_steps.png"]
    assert {path.name: stat.S_IMODE(path.stat().st_mode) for path in outputs} == {path.name: 0o666 & ~mask for path in outputs}


@pytest.fixture
def copied_run(smoke_run, tmp_path):
    """A copy of the smoke run's folders, to add methods to without touching the shared run."""
    import shutil

    for folder in ("runs", "results"):
        shutil.copytree(smoke_run[0] / folder, tmp_path / folder)
    return tmp_path


def evaluate(run: Path, *extra: str) -> int:
    from cnvae_suite.cli import main

    return main(["evaluate", "trials", "--manifest", str(run / "runs" / "smoke" / "manifest.json"), "--results-dir",
                 str(run / "results"), "--workers", "1", "--no-progress", *extra])


def test_a_method_added_to_the_tables_keeps_the_benchmarks_provenance_and_titles(copied_run):
    results = copied_run / "results"
    before = {stem: json.loads((results / f"{stem}.json").read_text()) for stem in ("table2_positioning", "table3_grasping")}
    headers = (results / "table2_positioning.csv").read_text().splitlines()[0].split(",")
    assert evaluate(copied_run, "--method", "oracle", "--name", "oracle_again") == 0
    assert evaluate(copied_run, "--method", "cnvae.auto", "--checkpoint",
                    str(copied_run / "runs" / "smoke" / "models" / "cnvae" / "checkpoint.pt")) == 0  # its rows exist
    for stem, old in before.items():
        new = json.loads((results / f"{stem}.json").read_text())
        for key in ("command", "git_commit", "per_seed", "train_seeds", "wall_time_s", "checkpoints", "profile"):
            assert new[key] == old[key], (stem, key)
        added = new["evaluated_methods"]
        assert set(added) == {"oracle_again", "cnvae.auto"}
        assert added["oracle_again"]["command"][:3] == ["cnvae-suite", "evaluate", "trials"]
        assert added["oracle_again"]["git_commit"] and added["cnvae.auto"]["checkpoint"].endswith("checkpoint.pt")
    table2 = (results / "table2_positioning.csv").read_text().splitlines()[0].split(",")
    assert set(headers) <= set(table2)  # every column title the benchmark wrote, the automatic condition's too
    assert "oracle_again: Successes" in table2 and "Oracle (true state): Successes" in table2


def test_a_failed_evaluation_leaves_the_tables_as_they_were(copied_run, monkeypatch):
    from cnvae_suite.bench.experiments import evaluate as evaluation
    from cnvae_suite.errors import CnvaeError

    results = copied_run / "results"
    before = {path.name: path.read_bytes() for path in results.iterdir()}

    def broken(*args, **kwargs):
        raise CnvaeError("Table III cannot be built")

    monkeypatch.setattr(evaluation, "grasping_table", broken)
    assert evaluate(copied_run, "--method", "oracle", "--name", "oracle_again") == 2
    assert {path.name: path.read_bytes() for path in results.iterdir()} == before


def test_results_over_a_foreign_file_are_refused_unless_overwrite(tmp_path):
    results = tmp_path / "results"
    results.mkdir()
    (results / "table2_positioning.csv").write_text("mine\n")
    done = benchmark(tmp_path)
    assert done.returncode == 2
    assert "did not write" in done.stderr and "--overwrite" in done.stderr and len(done.stderr.strip().splitlines()) == 1
    assert (results / "table2_positioning.csv").read_text() == "mine\n"


def test_two_training_seeds_share_data_and_manifest_and_report_the_spread(tmp_path):
    done = benchmark(tmp_path, "--train-seeds", "0,1")
    assert done.returncode == 0, done.stderr[-3000:]
    run = tmp_path / "runs" / "smoke"
    assert (run / "models" / "cnvae" / "checkpoint.pt").exists() and (run / "models" / "seed1" / "cnvae" / "checkpoint.pt").exists()
    first = [json.loads(line) for line in (run / "trials.jsonl").read_text().splitlines()]
    second = [json.loads(line) for line in (run / "trials_seed1.jsonl").read_text().splitlines()]
    learned = {f"{model}{robust}{goal}" for model in ("nvae", "cnvae") for robust in ("", ".robust") for goal in ("", ".one_goal")}
    assert {r["method"] for r in second} == learned  # no oracle, no baselines, no auto
    assert "cnvae.auto" in {r["method"] for r in first} and "oracle" in {r["method"] for r in first}
    assert (run / "models" / "seed1" / "cnvae_robust" / "checkpoint.pt").exists()
    for model in ("nvae", "cnvae"):  # the robust models train under the cell randomization, recorded with them
        assert json.loads((run / "models" / f"{model}_robust" / "config.json").read_text())["augment"] == 2
        assert json.loads((run / "models" / model / "config.json").read_text())["augment"] == 0
    # Every learned method positions for every seed and grasps for the first seed only.
    for method in learned:
        assert {r["task"] for r in first if r["method"] == method} == {"positioning", "grasping", "grasping_2f85"}
        assert {r["task"] for r in second if r["method"] == method} == {"positioning"}
    ids = {r["trial_id"] for r in first if r["method"] == "cnvae" and r["task"] == "positioning"}
    assert ids == {r["trial_id"] for r in second if r["method"] == "cnvae"}  # the same frozen manifest
    sidecar = json.loads((tmp_path / "results" / "table2_positioning.json").read_text())
    assert sidecar["train_seeds"] == [0, 1] and "seed1/cnvae" in sidecar["checkpoints"]
    assert "Success over seeds" in (tmp_path / "results" / "table2_positioning.md").read_text()


def test_a_second_data_seed_resumes_the_first_and_the_tables_report_the_spread_over_data_seeds(smoke_run):
    tmp, _ = smoke_run
    run = tmp / "runs" / "smoke"
    before = (run / "trials.jsonl").read_bytes()
    done = benchmark(tmp, "--data-seeds", "0,1", "--results-dir", str(tmp / "results_data"))
    assert done.returncode == 0, done.stderr[-3000:]
    assert (run / "trials.jsonl").read_bytes() == before  # data seed 0: every trial reused
    second = tmp / "runs" / "smoke_seed1"
    assert (second / "data.hdf5").exists() and (second / "models" / "cnvae" / "checkpoint.pt").exists()
    first_manifest = json.loads((run / "manifest.json").read_text())
    second_manifest = json.loads((second / "manifest.json").read_text())
    assert second_manifest["meta"]["seed"] == 1 and first_manifest["meta"]["seed"] == 0
    results = tmp / "results_data"
    sidecar = json.loads((results / "table2_positioning.json").read_text())
    assert sidecar["data_seeds"] == [0, 1] and "data1/cnvae" in sidecar["checkpoints"]
    assert "data1/1" in sidecar["per_seed"]["cnvae"]["positioning"]  # data seed 1 trains with training seed 1
    table2 = (results / "table2_positioning.md").read_text()
    assert "Success over data seeds" in table2 and "(2 data seeds)" in table2
    assert "Total" in table2 and "4/4" in table2  # the oracle: 2 trials on each data seed
    assert "mean of 2" in (results / "table1_correlation.md").read_text()
    assert (results / "table3_grasping_2f85.md").exists()


def test_a_saved_manifest_is_remade_for_new_counts_and_refused_for_another_seed_or_max_steps(tmp_path):
    from dataclasses import replace

    from cnvae_suite.bench.engine.manifest import manifest_groups
    from cnvae_suite.bench.experiments.benchmark import BenchmarkOptions, get_profile, trial_manifest
    from cnvae_suite.envs.factory import default_env_meta
    from cnvae_suite.errors import CnvaeError
    from cnvae_suite.objects.specs import load_object_specs

    catalog, env_meta = load_object_specs(), default_env_meta()
    profile = replace(get_profile("smoke"), positioning_trials=2, grasping_trials=0)
    options = BenchmarkOptions(profile="smoke", seed=3)
    first = trial_manifest(tmp_path, ("mustard_bottle",), (), catalog, profile, options, env_meta)
    assert manifest_groups(first) == [("positioning", "known", "mustard_bottle", "mustard_bottle", 2)]
    assert trial_manifest(tmp_path, ("mustard_bottle",), (), catalog, profile, options, env_meta) == first  # read back
    more = trial_manifest(tmp_path, ("mustard_bottle",), (), catalog, replace(profile, positioning_trials=3), options, env_meta)
    assert len(more) == 3 and more[:2] == first  # the trials already made are the same trials
    saved = json.loads((tmp_path / "manifest.json").read_text())
    assert len(saved["trials"]) == 3
    with pytest.raises(CnvaeError, match=r"seed 3 \(4 now\)"):
        trial_manifest(tmp_path, ("mustard_bottle",), (), catalog, profile, replace(options, seed=4), env_meta)
    with pytest.raises(CnvaeError, match="max_steps"):
        trial_manifest(tmp_path, ("mustard_bottle",), (), catalog, replace(profile, max_steps=9), options, env_meta)
    assert json.loads((tmp_path / "manifest.json").read_text()) == saved  # a refused run leaves it as it was


def test_score_ranks_a_method_from_a_file_outside_the_repo_among_the_boards(smoke_run, tmp_path):
    """A user's method and a user's stress factor, both in a file outside the repo, through stress and score."""
    tmp, _ = smoke_run
    run, board = tmp / "runs" / "smoke", tmp_path / "board"
    import shutil

    shutil.copytree(tmp / "results", board)  # the shipped board: the smoke run's tables, a stress run and its leaderboard
    elsewhere = tmp_path / "elsewhere"
    elsewhere.mkdir()
    (elsewhere / "my_method.py").write_text(
        "import numpy as np\n"
        "from cnvae_suite.envs.perturbations import Factor\n\n"
        "class Halfway:\n"
        "    def __init__(self, step):\n        self.step, self.n = step, 0\n"
        "    def reset(self):\n        self.n = 0\n"
        "    def __call__(self, obs):\n        self.n += 1\n"
        "        return np.clip(0.5 * np.asarray(obs['object_rel_xy']) / self.step, -1, 1)\n"
        "    def done(self, obs):\n        return self.n >= 6\n\n"
        "def factory(context):\n    return Halfway(context.max_step_m)\n\n"
        "factory.privileged = True  # it reads the true state\n\n"
        "def _grey(scene, grey, rng):\n    scene.set_table_rgb([grey] * 3)\n\n"
        "grey_table = Factor('grey_table', 'table', (0.0, 0.45, 0.3, 0.6, 0.15), 'grey', 'a grey table', on_reset=_grey)\n")
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([str(elsewhere), os.environ.get("PYTHONPATH", "")])}
    cli = [sys.executable, "-m", "cnvae_suite"]
    stress = [*cli, "stress", "--run", str(run), "--methods", "oracle,cnvae", "--levels", "0,1", "--trials-per-object", "1",
              "--factors", "light_intensity,object_yaw,my_method:grey_table", "--workers", "2",
              "--results-dir", str(board / "stress"), "--no-progress"]
    test_suite = [*cli, "stress", "--run", str(run), "--suite", "test", "--methods", "oracle,cnvae,nvae", "--levels", "0,1",
                  "--trials-per-object", "1", "--factors", "table_grey,camouflage", "--workers", "2",
                  "--results-dir", str(board / "stress_test"), "--no-progress"]
    rollouts = [*cli, "rollouts", "--stress", str(board / "stress_test"), "--no-progress"]
    for command in (stress, test_suite, rollouts, [*cli, "leaderboard", "--results", str(board)]):
        done = subprocess.run(command, capture_output=True, text=True, timeout=900, env=env)
        assert done.returncode == 0, done.stderr[-3000:]
    # a rollout per factor where the image methods part: the failing one missed, the succeeding one made it
    picks = json.loads((board / "stress_test" / "rollouts.json").read_text())["rollouts"]
    assert [pick["factor"] for pick in picks] == ["table_grey", "camouflage"]
    for pick in picks:
        outcomes = [m["success"] for m in pick.get("methods", {}).values()]
        assert (pick["trial_id"] is None and pick["why"]) or outcomes[0] is False, pick
        assert all(m in ("cnvae", "nvae") for m in pick.get("methods", {}))
    assert (board / "stress_test" / "rollouts.jpg").stat().st_size > 1000
    score = [*cli, "score", "--run", str(run), "--method", "my_method:factory", "--name", "halfway", "--board", str(board),
             "--workers", "2", "--no-progress"]
    done = subprocess.run(score, capture_output=True, text=True, timeout=900, env=env)
    assert done.returncode == 0, done.stderr[-3000:]
    out = run / "results" / "score" / "halfway"
    import pandas as pd

    shipped, ranked = pd.read_csv(board / "leaderboard.csv"), pd.read_csv(out / "leaderboard.csv")
    assert set(ranked["method"]) == set(shipped["method"]) | {"halfway"}
    for _, tier in ranked.groupby("tier"):
        assert list(tier["rank"]) == list(range(1, len(tier) + 1))
    mine = ranked.set_index("method").loc["halfway"]
    assert mine["tier"] == "privileged"  # declared: ranked with the oracle, not among the image methods
    assert mine["clean_below_70_mm"].endswith("/2") and mine["grasp_known"].endswith("/2") and mine["stress_trials"] > 0
    # the board's stress size, on the image-side factors alone (object_yaw is a dynamics factor), the user's one too
    sidecar = json.loads((out / "stress" / "stress.json").read_text())
    assert sidecar["factors"] == ["light_intensity", "my_method:grey_table"] and sidecar["levels"] == [0, 1]
    assert sidecar["trials_per_object"] == 1
    # and the board's held-out test suite, the headline column
    test_sidecar = json.loads((out / "stress_test" / "stress.json").read_text())
    assert test_sidecar["factors"] == ["table_grey", "camouflage"] and test_sidecar["levels"] == [0, 1]
    assert 0.0 <= mine["test_L1_2_pct"] <= 100.0 and shipped.set_index("method").loc["cnvae", "test_L1_2_pct"] >= 0
    assert "-> " in done.stdout and "halfway" in done.stdout and max(map(len, done.stdout.splitlines())) < 120
    trials = (out / "trials.jsonl").read_text()
    again = subprocess.run(score, capture_output=True, text=True, timeout=900, env=env)
    assert again.returncode == 0 and (out / "trials.jsonl").read_text() == trials  # resumed: nothing ran twice
    (board / "stress" / "stress.json").unlink()
    refused = subprocess.run(score, capture_output=True, text=True, timeout=900, env=env)
    assert refused.returncode == 2 and "no readable stress sidecar" in refused.stderr
