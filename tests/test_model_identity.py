"""A method's stored trial rows are resumed only with the model they were made with
(cnvae_suite.bench.engine.model_identity): a model retrained in place is refused in one line."""
from __future__ import annotations

import json

import pytest
from conftest import needs_ycb

from cnvae_suite.bench.engine.manifest import make_manifest, save_manifest
from cnvae_suite.bench.engine.model_identity import artifact_sha256, check_rows_match_model, models_record_path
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
