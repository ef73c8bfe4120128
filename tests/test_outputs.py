"""What cnvae-suite writes: files it claimed are its own even before their sidecar exists, a
stranger's file is refused, and every output gets the umask's permissions, still atomically."""
from __future__ import annotations

import json
import os
import stat

import pytest

from cnvae_suite.bench.engine.store import TrialStore
from cnvae_suite.errors import CnvaeError
from cnvae_suite.io_utils import (
    OUTPUTS_LEDGER,
    claimed_outputs,
    guard_results,
    outputs_transaction,
    write_json_atomic,
    write_text_atomic,
)

NAMES = ["table1_correlation.csv", "table1_correlation.md", "table1_correlation.json"]


def test_a_half_written_results_folder_is_ours_and_a_strangers_file_is_still_refused(tmp_path):
    results = tmp_path / "results"
    guard_results(results, NAMES, overwrite=False)
    assert claimed_outputs(results) == set(NAMES)
    write_text_atomic(results / "table1_correlation.csv", "x\n")  # a run killed here wrote no sidecar yet
    guard_results(results, NAMES, overwrite=False)  # the rerun takes it as its own
    (results / "stress.csv").write_text("mine\n")
    with pytest.raises(CnvaeError, match="stress.csv is an existing file that cnvae-suite did not write"):
        guard_results(results, ["stress.csv"], overwrite=False)
    assert (results / "stress.csv").read_text() == "mine\n" and "stress.csv" not in claimed_outputs(results)
    guard_results(results, ["stress.csv"], overwrite=True)
    assert "stress.csv" in claimed_outputs(results)


def test_a_second_command_into_a_folder_of_the_first_keeps_its_own_earlier_files(tmp_path):
    """results/ holds the benchmark's tables and the 4-DoF command's: a ledger the benchmark starts
    there must not turn the 4-DoF tables into a stranger's."""
    write_json_atomic(tmp_path / "table2_4dof.json", {"git_commit": "abc"})
    (tmp_path / "table2_4dof.csv").write_text("4-DoF\n")
    (tmp_path / "fig.png").write_text("a figure of the first command\n")
    guard_results(tmp_path, ["table2_positioning.csv"], overwrite=False)  # the first ledger adopts them
    assert claimed_outputs(tmp_path) == {"table2_positioning.csv", "table2_4dof.json", "table2_4dof.csv", "fig.png"}
    guard_results(tmp_path, ["table2_4dof.csv", "table2_4dof.json", "fig.png"], overwrite=False)
    (tmp_path / "table3_4dof.json").write_text(json.dumps({"git_commit": "abc"}))  # ours by its sidecar
    (tmp_path / "table3_4dof.md").write_text("x\n")
    guard_results(tmp_path, ["table3_4dof.md"], overwrite=False)
    (tmp_path / "notes.md").write_text("mine\n")  # came after the ledger, with no sidecar of ours
    with pytest.raises(CnvaeError, match="notes.md"):
        guard_results(tmp_path, ["notes.md"], overwrite=False)


def test_a_folder_from_before_the_ledger_is_ours_by_its_sidecar(tmp_path):
    write_json_atomic(tmp_path / "table2_positioning.json", {"git_commit": "abc"})
    (tmp_path / "table2_positioning.csv").write_text("old\n")
    guard_results(tmp_path, ["table2_positioning.csv"], overwrite=False)
    assert claimed_outputs(tmp_path) == {"table2_positioning.csv", "table2_positioning.json"}
    stranger = tmp_path / "other"
    stranger.mkdir()
    (stranger / "table2_positioning.csv").write_text("mine\n")
    with pytest.raises(CnvaeError, match="did not write"):
        guard_results(stranger, ["table2_positioning.csv"], overwrite=False)
    assert not (stranger / OUTPUTS_LEDGER).exists()


def tree(root) -> set[str]:
    return {str(p.relative_to(root)) for p in root.rglob("*")}


def test_a_failed_command_undoes_the_claims_it_wrote_nothing_after_and_keeps_the_others(tmp_path):
    (tmp_path / "kept").mkdir()
    (tmp_path / "kept" / "notes.md").write_text("mine\n")
    with pytest.raises(RuntimeError):
        with outputs_transaction():
            guard_results(tmp_path / "written", NAMES, overwrite=False)
            guard_results(tmp_path / "a" / "b" / "c", NAMES, overwrite=False)  # three folders made by the claim
            guard_results(tmp_path / "a" / "b", ["stress.csv"], overwrite=False)  # a second claim above it
            guard_results(tmp_path / "kept", NAMES, overwrite=False)  # a folder that was there
            write_text_atomic(tmp_path / "written" / NAMES[0], "x\n")  # half way: one output, no sidecar yet
            raise RuntimeError("the command fails")
    assert tree(tmp_path) == {"kept", "kept/notes.md", "written", f"written/{OUTPUTS_LEDGER}", f"written/{NAMES[0]}"}
    assert claimed_outputs(tmp_path / "written") == set(NAMES)  # the rerun still knows the half-written table


def test_a_failed_command_restores_a_ledger_it_added_to_and_a_finished_one_keeps_its_claims(tmp_path):
    guard_results(tmp_path, ["fig.png"], overwrite=False)
    ledger = (tmp_path / OUTPUTS_LEDGER).read_bytes()
    with pytest.raises(CnvaeError):
        with outputs_transaction():
            guard_results(tmp_path, NAMES, overwrite=False)
            raise CnvaeError("no data")
    assert (tmp_path / OUTPUTS_LEDGER).read_bytes() == ledger
    with outputs_transaction():
        guard_results(tmp_path / "new", NAMES, overwrite=False)  # a command that succeeds keeps what it claimed
    assert claimed_outputs(tmp_path / "new") == set(NAMES)
    guard_results(tmp_path / "outside", NAMES, overwrite=False)  # no command around it: as before, claimed at once
    assert claimed_outputs(tmp_path / "outside") == set(NAMES)


@pytest.fixture
def umask():
    def set_mask(mask: int) -> None:
        os.umask(mask)

    previous = os.umask(0o022)
    yield set_mask
    os.umask(previous)


def mode(path) -> int:
    return stat.S_IMODE(os.stat(path).st_mode)


def test_outputs_get_the_permissions_of_the_umask(tmp_path, umask):
    umask(0o022)
    write_text_atomic(tmp_path / "a.md", "a\n")
    write_json_atomic(tmp_path / "a.json", {"a": 1})
    TrialStore(tmp_path / "trials.jsonl").append({"method": "m", "trial_id": "t"})
    assert [mode(tmp_path / n) for n in ("a.md", "a.json", "trials.jsonl")] == [0o644] * 3
    umask(0o077)
    write_text_atomic(tmp_path / "b.md", "b\n")
    assert mode(tmp_path / "b.md") == 0o600
    assert json.loads((tmp_path / "a.json").read_text()) == {"a": 1}
    assert not [p.name for p in tmp_path.iterdir() if p.name.endswith(".tmp")]  # no temporary file left
