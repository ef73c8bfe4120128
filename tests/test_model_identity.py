"""A method's stored trial rows are resumed only with the model they were made with
(cnvae_suite.bench.engine.model_identity): a model retrained in place is refused in one line."""
from __future__ import annotations

import json

import pytest
from conftest import needs_ycb

from cnvae_suite.bench.engine.manifest import make_manifest, save_manifest
from cnvae_suite.bench.engine.model_identity import artifact_sha256, check_rows_match_model, forget_method, models_record_path
from cnvae_suite.bench.engine.store import TrialStore
from cnvae_suite.cli import main
from cnvae_suite.envs.factory import default_env_meta
from cnvae_suite.errors import CnvaeError


def stored(store: TrialStore, method: str, n: int) -> None:
    for i in range(n):
        store.append({"method": method, "trial_id": f"t/{i}", "success": True})


def test_rows_of_a_replaced_model_are_refused_and_the_record_is_kept(tmp_path):
    model = tmp_path / "checkpoint.pt"
    model.write_bytes(b"first model")
    store = TrialStore(tmp_path / "trials.jsonl")
    check_rows_match_model("cnvae", model, store)
    stored(store, "cnvae", 2)
    stored(store, "oracle", 1)
    record = json.loads(models_record_path(store.path).read_text())
    assert record == {"cnvae": {"artifact": str(model), "sha256": artifact_sha256(model)}}

    check_rows_match_model("cnvae", model, TrialStore(store.path))  # the same model resumes
    model.write_bytes(b"retrained model")
    with pytest.raises(CnvaeError) as refused:
        check_rows_match_model("cnvae", model, TrialStore(store.path))
    message = str(refused.value)
    assert "'cnvae'" in message and "2 trial rows" in message and str(store.path) in message
    assert len(message.splitlines()) == 1
    assert json.loads(models_record_path(store.path).read_text()) == record  # not replaced by the refusal


def test_a_replaced_model_runs_again_once_its_old_rows_are_gone(tmp_path):
    model = tmp_path / "regressor.pt"
    model.write_bytes(b"old")
    store_path = tmp_path / "trials_seed1.jsonl"
    check_rows_match_model("regressor", model, TrialStore(store_path))
    stored(TrialStore(store_path), "regressor", 1)
    model.write_bytes(b"new")
    store_path.unlink()
    check_rows_match_model("regressor", model, TrialStore(store_path))
    assert models_record_path(store_path).name == "trials_seed1.models.json"
    assert json.loads(models_record_path(store_path).read_text())["regressor"]["sha256"] == artifact_sha256(model)


def test_methods_without_an_artifact_file_and_rows_from_before_the_record_are_taken(tmp_path):
    store = TrialStore(tmp_path / "trials.jsonl")
    stored(store, "oracle", 1)
    check_rows_match_model("oracle", None, store)
    check_rows_match_model("outside", "some_package:weights", store)  # a reference, not a file
    assert not models_record_path(store.path).exists()
    stored(store, "cnvae", 1)  # a run from before the record existed
    model = tmp_path / "checkpoint.pt"
    model.write_bytes(b"model")
    check_rows_match_model("cnvae", model, store)
    assert set(json.loads(models_record_path(store.path).read_text())) == {"cnvae"}


def test_an_unreadable_record_is_a_one_line_error(tmp_path):
    model = tmp_path / "checkpoint.pt"
    model.write_bytes(b"model")
    store = TrialStore(tmp_path / "trials.jsonl")
    for text in ("{not json", "[1, 2]"):
        models_record_path(store.path).write_text(text)
        with pytest.raises(CnvaeError, match="trials.models.json"):
            check_rows_match_model("cnvae", model, store)


def test_forgetting_a_method_drops_its_rows_and_record_and_keeps_the_others_byte_for_byte(tmp_path):
    model = tmp_path / "checkpoint.pt"
    model.write_bytes(b"first model")
    store = TrialStore(tmp_path / "trials.jsonl")
    check_rows_match_model("cnvae", model, store)
    other = tmp_path / "nvae.pt"
    other.write_bytes(b"another model")
    check_rows_match_model("nvae", other, store)  # a second recorded method
    stored(store, "oracle", 2)
    stored(store, "cnvae", 3)
    store.append({"method": "oracle", "trial_id": "late", "success": False, "error": 0.125})
    lines = store.path.read_bytes().splitlines(keepends=True)
    assert forget_method(store.path, "cnvae") == 3
    assert store.path.read_bytes() == b"".join(line for line in lines if b'"cnvae"' not in line)
    assert [r["trial_id"] for r in TrialStore(store.path).rows()] == ["t/0", "t/1", "late"]
    assert set(json.loads(models_record_path(store.path).read_text())) == {"nvae"}
    model.write_bytes(b"retrained model")
    check_rows_match_model("cnvae", model, TrialStore(store.path))  # no old rows: taken, and recorded
    assert json.loads(models_record_path(store.path).read_text())["cnvae"]["sha256"] == artifact_sha256(model)


def test_forgetting_refuses_in_one_line_and_changes_nothing(tmp_path):
    path = tmp_path / "trials.jsonl"
    with pytest.raises(CnvaeError, match="does not exist"):
        forget_method(path, "cnvae")
    stored(TrialStore(path), "oracle", 1)
    before = path.read_bytes()
    with pytest.raises(CnvaeError) as refused:
        forget_method(path, "cnvae")
    assert "no rows of method 'cnvae'" in str(refused.value) and "'oracle'" in str(refused.value)
    models_record_path(path).write_text("{not json")
    with pytest.raises(CnvaeError, match="trials.models.json"):
        forget_method(path, "oracle")
    assert path.read_bytes() == before and not list(tmp_path.glob("*.tmp"))


@needs_ycb
def test_evaluate_refuses_to_resume_onto_rows_of_a_replaced_checkpoint(tmp_path, capsys):
    manifest_path = tmp_path / "manifest.json"
    manifest = make_manifest([("positioning", "known", "mustard_bottle", "mustard_bottle", 1)], seed=3,
                             sample_start_offset=lambda rng: (0.05, 0.03))
    save_manifest(manifest_path, manifest, {"seed": 3, "profile": "test", "env_meta": default_env_meta(), "max_steps": 10})
    model = tmp_path / "weights.bin"
    model.write_bytes(b"first")
    command = ["evaluate", "trials", "--manifest", str(manifest_path), "--method", "oracle", "--checkpoint", str(model),
               "--workers", "1", "--no-progress"]
    assert main(command) == 0
    rows = TrialStore(tmp_path / "trials.jsonl").rows()
    assert len(rows) == 1
    assert main(command) == 0  # the same file: its row is resumed, not run again
    assert TrialStore(tmp_path / "trials.jsonl").rows() == rows
    capsys.readouterr()
    model.write_bytes(b"second")
    assert main(command) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "'oracle'" in err and "weights.bin" in err
    assert TrialStore(tmp_path / "trials.jsonl").rows() == rows
    assert main(["evaluate", "forget", "--trials-file", str(tmp_path / "trials.jsonl"), "--name", "oracle"]) == 0
    assert "dropped 1 rows of method 'oracle'" in capsys.readouterr().out
    assert main(command) == 0  # run again, with the second model
    assert len(TrialStore(tmp_path / "trials.jsonl").rows()) == 1
    assert json.loads(models_record_path(tmp_path / "trials.jsonl").read_text())["oracle"]["sha256"] == artifact_sha256(model)
    assert main(["evaluate", "forget", "--trials-file", str(tmp_path / "none.jsonl"), "--name", "oracle"]) == 2
    assert "none.jsonl does not exist" in capsys.readouterr().err
