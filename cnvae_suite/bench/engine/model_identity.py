"""Which model a trials file's rows were made with: a method's stored rows are reused only with that model.

A trials file keys its rows by (method, trial_id), so a model retrained in place (its checkpoint
deleted and trained again, on other data or with other settings, or a user's `evaluate
--checkpoint` file replaced) would otherwise resume onto the old model's rows. Beside each trials
file, `<name>.models.json` records the SHA256 of the artifact each method's rows came from; a
method whose artifact has changed since is refused in one line while its old rows are there;
`forget_method` (`cnvae-suite evaluate forget`) drops that method's rows and record so its trials run again.
"""
from __future__ import annotations

import json
from pathlib import Path

from cnvae_suite.bench.engine.store import TrialStore
from cnvae_suite.errors import CnvaeError
from cnvae_suite.io_utils import write_json_atomic
from cnvae_suite.objects.assets import sha256_of_file


def models_record_path(store_path: str | Path) -> Path:
    """The record beside a trials file: trials.jsonl -> trials.models.json."""
    path = Path(store_path)
    return path.with_name(f"{path.stem}.models.json")


def artifact_sha256(artifact: str | Path | None) -> str | None:
    """SHA256 of a method's artifact file (checkpoint, regressor, blob fit); None where there is no file
    (methods that learn nothing, or a reference an outside method resolves itself)."""
    if artifact is None:
        return None
    path = Path(artifact)
    return sha256_of_file(path) if path.is_file() else None


def check_rows_match_model(method: str, artifact: str | Path | None, store: TrialStore) -> None:
    """Refuse `method`'s stored rows in `store` if they were made with another artifact than `artifact`;
    otherwise record `artifact`'s SHA256 for the method beside the store.

    Rows stored before this record existed are taken as the artifact's (there is nothing to compare).
    """
    digest = artifact_sha256(artifact)
    if digest is None:
        return
    record_path = models_record_path(store.path)
    record = _read_record(record_path)
    known = record.get(method)
    stored = sum(1 for row_method, _ in store.done_keys() if row_method == method)
    if known is not None and known.get("sha256") != digest and stored:
        raise CnvaeError(
            f"{store.path} holds {stored} trial rows of method {method!r} made with another "
            f"{Path(artifact).name} (sha256 {str(known.get('sha256'))[:12]}, now {digest[:12]}): the model was "
            f"retrained or replaced; drop its rows to run its trials again (`cnvae-suite evaluate forget "
            f"--trials-file {store.path} --method {method}`), or use another output folder")
    if known is None or known.get("sha256") != digest:
        record[method] = {"artifact": str(artifact), "sha256": digest}
        write_json_atomic(record_path, record)


def forget_method(store_path: str | Path, method: str) -> int:
    """Drop `method`'s rows from the trials file at `store_path` and its entry in the record beside it, so
    its trials run again (with a retrained model, say); the other methods' rows stay. Returns the rows dropped."""
    path = Path(store_path)
    if not path.is_file():
        raise CnvaeError(f"--trials-file {path} does not exist; give a trials file a run wrote (e.g. runs/paper/trials.jsonl)")
    record_path = models_record_path(path)
    record = _read_record(record_path)  # an unreadable record is refused before any row is dropped
    dropped = TrialStore(path).drop_method(method)
    if method in record:
        del record[method]
        write_json_atomic(record_path, record)
    return dropped


def _read_record(path: Path) -> dict[str, dict]:
    if not path.exists():
        return {}
    try:
        record = json.loads(path.read_text())
    except (json.JSONDecodeError, UnicodeDecodeError):
        raise CnvaeError(f"{path} is not valid JSON; it records which model each method's trial rows came "
                         f"from: delete it together with the trials file beside it") from None
    if not isinstance(record, dict) or not all(isinstance(v, dict) for v in record.values()):
        raise CnvaeError(f"{path} is not a {{method: {{artifact, sha256}}}} record; delete it together with "
                         f"the trials file beside it")
    return record
