"""A command that fails leaves the tree as it was: no results folder holding only its ledger
(io_utils.outputs_transaction, which cli.main runs every command in).

The commands run with as few flags as they allow (report, leaderboard and score read and write
their default folders below the working directory), so the tests follow the CLI's flag names.
"""
from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

from cnvae_suite.cli import main
from cnvae_suite.io_utils import OUTPUTS_LEDGER, claimed_outputs, guard_results, write_json_atomic

REPO_ROOT = Path(__file__).resolve().parents[1]


def tree(root: Path) -> set[str]:
    return {str(p.relative_to(root)) for p in root.rglob("*")}


def fails_in_one_line(capsys, argv: list[str]) -> str:
    assert main(argv) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and err.startswith("cnvae-suite: error:"), err
    return err


@pytest.mark.parametrize("command", ["report", "leaderboard"])
def test_report_and_leaderboard_on_a_missing_or_empty_results_folder_leave_nothing(command, tmp_path, monkeypatch, capsys):
    monkeypatch.chdir(tmp_path)  # their default results folder: results/ here
    fails_in_one_line(capsys, [command])
    assert tree(tmp_path) == set()
    (tmp_path / "results").mkdir()
    fails_in_one_line(capsys, [command])
    assert tree(tmp_path) == {"results"}


def test_a_failure_in_a_folder_with_earlier_outputs_leaves_its_files_and_ledger_as_they_were(tmp_path, monkeypatch, capsys):
    monkeypatch.chdir(tmp_path)
    results = tmp_path / "results"
    guard_results(results, ["table1_correlation.csv"], overwrite=False)  # an earlier command's claim and output
    (results / "table1_correlation.csv").write_text("x\n")
    (results / "notes.md").write_text("mine\n")
    ledger = (results / OUTPUTS_LEDGER).read_bytes()
    before = tree(tmp_path)
    fails_in_one_line(capsys, ["leaderboard"])
    assert tree(tmp_path) == before and (results / OUTPUTS_LEDGER).read_bytes() == ledger
    assert claimed_outputs(results) == {"table1_correlation.csv"}
    assert (results / "notes.md").read_text() == "mine\n"


def test_evaluate_correlation_with_a_missing_or_bad_checkpoint_leaves_nothing(tmp_path, capsys):
    bad = tmp_path / "bad.pt"
    bad.write_bytes(b"not a checkpoint")
    data = tmp_path / "data.hdf5"
    data.write_bytes(b"not read: the checkpoint is loaded first")
    before = tree(tmp_path)
    for checkpoint in (tmp_path / "missing.pt", bad):
        err = fails_in_one_line(capsys, ["evaluate", "correlation", "--checkpoint", f"cnvae={checkpoint}", "--data",
                                         str(data), "--results-dir", str(tmp_path / "out" / "table1")])
        assert str(checkpoint) in err
        assert tree(tmp_path) == before


def test_evaluate_correlation_that_fails_leaves_nothing_as_a_process(tmp_path):
    before = tree(tmp_path)
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([str(REPO_ROOT), os.environ.get("PYTHONPATH", "")])}
    done = subprocess.run([sys.executable, "-m", "cnvae_suite", "evaluate", "correlation", "--checkpoint",
                           "cnvae=missing.pt", "--data", "missing.hdf5", "--results-dir", "results/table1"],
                          cwd=tmp_path, capture_output=True, text=True, timeout=300, env=env)
    assert done.returncode == 2
    err = done.stderr.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("cnvae-suite: error:") and "missing.pt" in err[0], done.stderr
    assert tree(tmp_path) == before


def test_score_that_fails_after_claiming_its_folder_leaves_nothing(tmp_path, monkeypatch, capsys):
    """A board and a run good enough to get past the checks before the claim (runs/paper/results/score/oracle,
    three folders deep), whose manifest then fails: every folder the claim made goes again."""
    from cnvae_suite.bench.engine.manifest import MANIFEST_FORMAT, MANIFEST_VERSION

    monkeypatch.chdir(tmp_path)  # score's defaults: --run runs/paper, --board results
    write_json_atomic(tmp_path / "runs" / "paper" / "manifest.json", {
        "format": MANIFEST_FORMAT, "version": MANIFEST_VERSION, "trials": [], "meta": {"profile": "smoke", "seed": 0}})
    write_json_atomic(tmp_path / "results" / "table2_positioning.json", {"profile": {"name": "smoke"}, "seed": 0, "git_commit": "x"})
    write_json_atomic(tmp_path / "results" / "stress" / "stress.json", {
        "seed": 0, "factors": ["light_intensity"], "levels": [0, 1], "trials_per_object": 1,
        "objects": ["tomato_soup_can"], "status": "complete", "git_commit": "x"})
    before = tree(tmp_path)
    assert "env_meta" in fails_in_one_line(capsys, ["score", "--method", "oracle"])
    assert tree(tmp_path) == before
    assert "env_meta" in fails_in_one_line(capsys, ["score", "--method", "oracle", "--results-dir", "mine/score"])
    assert tree(tmp_path) == before
    assert "unknown" in fails_in_one_line(capsys, ["score", "--method", "no_such_method"])
    assert tree(tmp_path) == before
    assert json.loads((tmp_path / "results" / "stress" / "stress.json").read_text())["status"] == "complete"
