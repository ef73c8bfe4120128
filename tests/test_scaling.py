"""Scaling curves: the smoke run trains NVAE and CNVAE on every point of both axes, on one data set
that holds procedural objects after the YCB ones, writes a row per point and model, and a rerun
resumes without redoing anything; the axes, epochs and trial objects follow their rules, and bad
options fail with one line."""
from __future__ import annotations

import json

import pandas as pd
import pytest
from conftest import needs_ycb

from cnvae_suite.bench.experiments.scaling import (
    Point,
    SIZES,
    ScalingOptions,
    data_episodes,
    epochs_for,
    heldout_episodes,
    run_scaling,
    scaling_points,
    trial_objects,
)
from cnvae_suite.cli import main
from cnvae_suite.errors import CnvaeError

SMOKE_COMMAND = ["cnvae-suite", "scaling", "--profile", "smoke", "--workers", "1"]


def smoke_options(tmp) -> ScalingOptions:
    return ScalingOptions(profile="smoke", workers=1, runs_dir=str(tmp / "runs"), progress=False, command=SMOKE_COMMAND)


@pytest.fixture(scope="module")
def smoke_run(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("scaling")
    sidecar = run_scaling(smoke_options(tmp))
    return tmp, tmp / "runs" / "scaling_smoke", sidecar


def files_with_times(folder):
    return {str(p.relative_to(folder)): p.stat().st_mtime_ns for p in folder.rglob("*") if p.is_file()}


@needs_ycb
def test_the_smoke_run_writes_a_row_per_point_model_and_goal_on_both_axes(smoke_run):
    _, run_dir, sidecar = smoke_run
    results = run_dir / "results"
    assert sorted(p.name for p in results.iterdir()) == [".cnvae-suite-outputs.json", "scaling.csv", "scaling.json",
                                                         "scaling.md", "scaling.png"]
    table = pd.read_csv(results / "scaling.csv")
    # smoke: objects 2, 3 at 2 episodes per object; episodes 1, 2 at 2 objects; (2, 2) is on both axes
    assert sorted(zip(table["point"], table["model"], table["goal"])) == sorted(
        (point, model, goal) for point in ("o2_e2", "o3_e2", "o2_e1") for model in ("nvae", "cnvae")
        for goal in ("per_object", "one_goal"))
    assert dict(zip(table["point"], table["axes"])) == {"o2_e2": "objects+episodes", "o3_e2": "objects", "o2_e1": "episodes"}
    for column in ("abs_corr_x", "abs_corr_x_low", "abs_corr_y_high", "min_abs_corr", "trials", "successes",
                   "success_low", "success_high", "below_5_mm", "below_10_mm", "below_20_mm", "error_mm_median",
                   "epochs_trained", "updates", "trial_objects"):
        assert column in table, column
    assert (table["train_episodes"] == table["objects"] * table["train_episodes_per_object"]).all()
    assert table["abs_corr_x"].between(0, 1).all() and table["abs_corr_y"].between(0, 1).all()
    # two trial objects at most (a seeded sample of the 3-object point), one trial each
    assert (table["trial_objects"] == 2).all() and (table["trials"] == 2).all()
    # one YCB object, then the procedural family of seed 0, all in the one data set
    assert sidecar["objects"] == ["mustard_bottle", "proc0_000", "proc0_001"]
    assert sidecar["data"].endswith("data_3x3.hdf5")
    assert sidecar["checkpoints"]["o3_e2/cnvae"].endswith("models/o3_e2_u2_max2/cnvae/checkpoint.pt")
    stored = json.loads((results / "scaling.json").read_text())
    assert stored["command"] == SMOKE_COMMAND and stored["seed"] == 0 and "git_commit" in stored
    assert len(stored["rows"]) == 12
    markdown = (results / "scaling.md").read_text()
    assert "### Number of training objects (at 2 episodes per object)" in markdown
    assert "### Training episodes per object (at 2 objects)" in markdown


@needs_ycb
def test_a_rerun_resumes_without_redoing_and_gives_the_same_table(smoke_run):
    tmp, run_dir, _ = smoke_run
    before = files_with_times(run_dir)
    table = (run_dir / "results" / "scaling.csv").read_text()
    run_scaling(smoke_options(tmp))
    after = files_with_times(run_dir)
    kept = [name for name in before if not name.startswith("results/")]
    assert {name: after[name] for name in kept} == {name: before[name] for name in kept}  # data, models, trials
    assert (run_dir / "results" / "scaling.csv").read_text() == table


def test_the_default_size_has_seven_points_and_one_shared():
    points = scaling_points(SIZES["default"])
    assert [(p.objects, p.episodes) for p in points] == [(2, 10), (5, 10), (10, 10), (20, 10), (40, 10), (10, 5), (10, 30)]
    assert points[2] == Point(10, 10, ("objects", "episodes"))


def test_the_data_holds_the_largest_episode_count_plus_the_held_out_ones():
    assert data_episodes(30, 0.1) == 33 and heldout_episodes(33, 0.1) == 3
    assert data_episodes(10, 0.1) == 11 and data_episodes(2, 0.1) == 3


def test_every_model_gets_the_same_update_budget_up_to_the_epoch_cap():
    # 10 objects x 30 episodes: 38 updates an epoch; 2 x 10: 3 an epoch, capped at 300 epochs
    assert epochs_for(300, 1000, 8, 300) == 27
    assert epochs_for(400, 1000, 8, 300) == 20
    assert epochs_for(20, 1000, 8, 300) == 300


def test_trial_objects_are_all_of_a_small_set_and_a_fixed_sample_of_a_large_one():
    names = [f"o{i}" for i in range(40)]
    assert trial_objects(names[:10], 10, seed=0) == names[:10]
    sample = trial_objects(names, 10, seed=0)
    assert len(sample) == 10 and sample == trial_objects(names, 10, seed=0)
    assert sample == sorted(sample, key=names.index) and sample != trial_objects(names, 10, seed=1)


@pytest.mark.parametrize("argv, message", [
    (["--object-counts", "2,x"], "cnvae-suite scaling: error: argument --object-counts: expected whole numbers "
                                 "separated by commas such as 2,5,10, got '2,x' (see cnvae-suite scaling --help)"),
    (["--episode-counts", "0,5"], "cnvae-suite: error: --episode-counts 0,5: every value must be a whole number >= 1"),
    (["--object-counts", "2,2"], "cnvae-suite: error: --object-counts 2,2 lists a value twice"),
    (["--profile", "huge"], "cnvae-suite: error: --profile 'huge' is unknown; allowed: default, smoke"),
    (["--trials-per-object", "0"], "cnvae-suite scaling: error: argument --trials-per-object: expected a whole "
                                   "number >= 1, got '0' (see cnvae-suite scaling --help)"),
    (["--workers", "0"], "cnvae-suite scaling: error: argument --workers: expected a whole number >= 1, got '0' "
                         "(see cnvae-suite scaling --help)"),
    (["--seed", "-1"], "cnvae-suite: error: --seed -1 must be >= 0"),
])
def test_bad_options_fail_with_one_line(tmp_path, monkeypatch, capsys, argv, message):
    monkeypatch.chdir(tmp_path)
    try:
        code = main(["scaling", *argv])
    except SystemExit as stop:  # argparse's own checks
        code = stop.code
    assert code == 2
    assert capsys.readouterr().err == f"{message}\n"
    assert not (tmp_path / "runs").exists()


def test_results_over_a_foreign_file_are_refused(tmp_path):
    results = tmp_path / "results"
    results.mkdir()
    (results / "scaling.csv").write_text("somebody's own table\n")
    with pytest.raises(CnvaeError, match="did not write; move it away or pass --overwrite"):
        run_scaling(ScalingOptions(profile="smoke", runs_dir=str(tmp_path / "runs"), results_dir=str(results)))
    assert not (tmp_path / "runs").exists()
