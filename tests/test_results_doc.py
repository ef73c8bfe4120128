"""docs/results.md is built only from results/: commands, seeds, commits and tables as the sidecars record them."""
from __future__ import annotations

import argparse
import json
from pathlib import Path

import pytest

from cnvae_suite.bench.report.results_doc import render_results_doc, write_results_doc
from cnvae_suite.cli import results_doc_cmd
from cnvae_suite.errors import CnvaeError

TABLE2 = "| Object | Successes |\n|:--|:--|\n| Mustard bottle | 149/150 |\n"
SCALING = "### Number of training objects\n\n| Objects | abs X |\n|--:|:--|\n| 2 | 0.81 |\n"


def fake_results(root: Path) -> Path:
    """results/ with Table II (command_line, train seeds, total wall time, a picture) and scaling (a command list)."""
    results = root / "results"
    results.mkdir(parents=True)
    (results / "table2_positioning.json").write_text(json.dumps({
        "command_line": "cnvae-suite benchmark --profile paper --train-seeds 0,1,2", "seed": 7, "train_seeds": [0, 1, 2],
        "git_commit": "305d36d07919c17faa735338697d48d152b3222f", "git_dirty": False,
        "wall_time_s": {"train_s": 574.9, "total_s": 1033.4}}))
    (results / "table2_positioning.md").write_text(TABLE2)
    (results / "positioning_error_over_steps.png").write_bytes(b"\x89PNG\r\n\x1a\n")
    (results / "scaling.json").write_text(json.dumps({
        "command": ["cnvae-suite", "scaling", "--workers", "2"], "seed": 3,
        "git_commit": "c23f8afbec290a12246a17c158e025cfbb238a7d", "git_dirty": True}))
    (results / "scaling.md").write_text(SCALING)
    return results


def test_the_doc_names_command_seed_commit_and_inlines_the_tables(tmp_path):
    doc = render_results_doc(fake_results(tmp_path), tmp_path)
    assert "`cnvae-suite results-doc`" in doc.split("\n## ")[0] and "do not edit" in doc.lower()
    assert "### Table II: positioning" in doc and "### Scaling curves" in doc
    assert "- Command: `cnvae-suite benchmark --profile paper --train-seeds 0,1,2`" in doc
    assert "- Command: `cnvae-suite scaling --workers 2`" in doc  # the command list, joined
    assert "- Seed: 7; training seeds: 0, 1, 2" in doc and "- Seed: 3\n" in doc
    assert "- Commit: `305d36d`; git_dirty: false" in doc and "- Commit: `c23f8af`; git_dirty: true" in doc
    assert "305d36d0" not in doc
    assert "- Wall time: 1033.4 s in total" in doc
    assert TABLE2.strip() in doc
    assert "#### Number of training objects" in doc  # an inlined heading sits below its section
    assert "![positioning_error_over_steps.png](../results/positioning_error_over_steps.png)" in doc
    assert doc.index("Table II: positioning") < doc.index("Scaling curves")  # the paper profile first


def test_the_doc_is_byte_identical_on_a_second_render(tmp_path):
    results = fake_results(tmp_path)
    first = write_results_doc(results, tmp_path / "docs" / "results.md").read_bytes()
    second = write_results_doc(results, tmp_path / "docs" / "results.md").read_bytes()
    assert first == second
    assert first.decode() == render_results_doc(results, tmp_path)


def test_a_sidecar_that_is_not_json_names_the_file(tmp_path):
    results = fake_results(tmp_path)
    (results / "scaling.json").write_text("{not json")
    with pytest.raises(CnvaeError, match="scaling.json is not valid JSON") as err:
        render_results_doc(results, tmp_path)
    assert "\n" not in str(err.value)


def test_a_set_with_missing_files_is_skipped(tmp_path):
    results = fake_results(tmp_path)
    (results / "scaling.md").unlink()
    (results / "stress").mkdir()
    (results / "stress" / "stress.json").write_text("{}")  # stress without its summary.md
    doc = render_results_doc(results, tmp_path)
    assert "Table II: positioning" in doc
    assert "Scaling" not in doc and "Stress" not in doc and "Table III" not in doc


def test_the_command_writes_the_doc_and_says_where(tmp_path, capsys):
    parser = argparse.ArgumentParser()
    results_doc_cmd.register(parser.add_subparsers())
    out = tmp_path / "docs" / "results.md"
    args = parser.parse_args(["results-doc", "--results", str(fake_results(tmp_path)), "--doc-out", str(out)])
    assert args.func(args) == 0
    assert capsys.readouterr().out == f"wrote {out}\n"
    assert "### Table II: positioning" in out.read_text()
