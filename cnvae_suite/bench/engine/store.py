"""The resumable trial store: an append-only, fsync'd JSON-lines file with one row per (method, trial).

A killed run loses at most the row being written; a torn last line is dropped with one line on
stderr. `record_result` turns a trial function's result into a row and checks it against the spec.
"""
from __future__ import annotations

import copy
import dataclasses
import json
import os
import re
import sys
from pathlib import Path
from typing import Any, Mapping

import numpy as np

from cnvae_suite.bench.engine.manifest import SPEC_FIELDS, TrialSpec
from cnvae_suite.errors import CnvaeError
from cnvae_suite.faults import kill_point
from cnvae_suite.io_utils import atomic_path


class TrialError(CnvaeError):
    """A trial (or a worker's set-up) raised; names the trial. `traceback_text` keeps the details."""

    def __init__(self, message: str, trial_id: str | None = None, traceback_text: str = ""):
        super().__init__(message)
        self.trial_id = trial_id
        self.traceback_text = traceback_text


class TrialStore:
    """Append-only JSON-lines file of finished trials: one row per (method, trial_id).

    Each row is `{"method": ..., "trial_id": ..., **fields}`. Appends are flushed and fsync'd, so a
    kill loses at most the row being written; on open, a torn last line (no newline, not valid JSON)
    is dropped and truncated away, with one line on stderr naming the file and the trial it held
    (`torn_line_dropped` tells too). One run at a time per file.
    """

    def __init__(self, path: str | os.PathLike):
        self.path = Path(path)
        self.torn_line_dropped = False
        self._rows: list[dict[str, Any]] = []
        self._line_of: dict[tuple[str, str], int] = {}
        self._load()

    def _load(self) -> None:
        if not self.path.exists():
            self.path.parent.mkdir(parents=True, exist_ok=True)
            return
        data = self.path.read_bytes()
        good_end = 0
        line_no = 0
        for raw in data.splitlines(keepends=True):
            line_no += 1
            complete = raw.endswith(b"\n")
            try:
                row = json.loads(raw) if raw.strip() else None
            except (json.JSONDecodeError, UnicodeDecodeError):
                if not complete:  # the last write of a killed run
                    self.torn_line_dropped = True
                    print(f"cnvae-suite: {self.path}: dropped its torn last line ({_torn_row_name(raw)}, cut off "
                          f"by a killed run); that trial runs again", file=sys.stderr)
                    break
                raise CnvaeError(
                    f"results file {self.path} line {line_no} is not valid JSON; only a torn last line is "
                    f"repaired automatically, so fix or delete that line by hand"
                ) from None
            if row is not None:
                self._add(row, f"line {line_no}", line_no)
            good_end += len(raw)
        if self.torn_line_dropped:
            with open(self.path, "r+b") as handle:
                handle.truncate(good_end)
                handle.flush()
                os.fsync(handle.fileno())
        elif data and not data.endswith(b"\n"):
            # The last row is whole but its newline was lost: restore it so the next append is a line.
            self._write_bytes(b"\n")

    def _add(self, row: Any, where: str, line_no: int) -> None:
        if not isinstance(row, dict) or not isinstance(row.get("method"), str) or not isinstance(row.get("trial_id"), str):
            raise CnvaeError(f"results file {self.path} {where} is not a row with string \"method\" and \"trial_id\"")
        key = (row["method"], row["trial_id"])
        if key in self._line_of:
            raise CnvaeError(
                f"results file {self.path} holds trial {key[1]!r} of method {key[0]!r} twice (lines "
                f"{self._line_of[key]} and {line_no}); two runs wrote it at once or it was edited"
            )
        self._line_of[key] = line_no
        self._rows.append(row)

    def _write_bytes(self, payload: bytes) -> None:
        created = not self.path.exists()
        fd = os.open(self.path, os.O_WRONLY | os.O_APPEND | os.O_CREAT, 0o666)  # the umask applies
        try:
            view = memoryview(payload)
            while view:
                view = view[os.write(fd, view):]
            os.fsync(fd)
        finally:
            os.close(fd)
        if created:  # make the new file's directory entry durable too
            dir_fd = os.open(self.path.parent, os.O_RDONLY)
            try:
                os.fsync(dir_fd)
            finally:
                os.close(dir_fd)

    def append(self, row: Mapping[str, Any]) -> dict[str, Any]:
        """Append one finished trial; CnvaeError if its (method, trial_id) is already stored.

        Returns the row as it will read back (JSON round trip: tuples become lists, numpy scalars
        become Python numbers).
        """
        if not isinstance(row.get("method"), str) or not isinstance(row.get("trial_id"), str):
            raise CnvaeError(f"a results row needs string \"method\" and \"trial_id\", got {dict(row)!r:.200}")
        key = (row["method"], row["trial_id"])
        if key in self._line_of:
            raise CnvaeError(f"trial {key[1]!r} of method {key[0]!r} is already in {self.path}; it is not run twice")
        try:
            line = json.dumps(dict(row), default=_jsonable)
        except (TypeError, ValueError) as exc:
            raise CnvaeError(f"trial {key[1]!r} of method {key[0]!r}: result is not JSON-serialisable ({exc})") from None
        stored = json.loads(line)
        self._write_bytes(line.encode() + b"\n")
        self._add(stored, "new row", len(self._rows) + 1)
        kill_point("trials")
        return copy.deepcopy(stored)

    def done_keys(self) -> set[tuple[str, str]]:
        """(method, trial_id) of every stored row."""
        return set(self._line_of)

    def rows(self, method: str | None = None) -> list[dict[str, Any]]:
        """Copies of the stored rows in file order, optionally of one method only."""
        return [copy.deepcopy(r) for r in self._rows if method is None or r["method"] == method]

    def __len__(self) -> int:
        return len(self._rows)

    def drop_method(self, method: str) -> int:
        """Rewrite the file without `method`'s rows (atomically: a kill leaves the old file or the new one,
        every other row byte for byte); returns how many rows were dropped. CnvaeError if it has none."""
        dropped = sum(1 for row in self._rows if row["method"] == method)
        if not dropped:
            held = sorted({row["method"] for row in self._rows})
            raise CnvaeError(f"{self.path} holds no rows of method {method!r}; it holds "
                             f"{', '.join(map(repr, held)) if held else 'no rows at all'}")
        kept = [raw for raw in self.path.read_bytes().splitlines(keepends=True)
                if raw.strip() and json.loads(raw)["method"] != method]
        with atomic_path(self.path) as tmp:
            with open(tmp, "wb") as handle:
                handle.write(b"".join(kept))
                handle.flush()
                os.fsync(handle.fileno())
        self._rows = [row for row in self._rows if row["method"] != method]
        self._line_of = {(row["method"], row["trial_id"]): number for number, row in enumerate(self._rows, 1)}
        return dropped


def row_result(row: Mapping[str, Any]) -> dict[str, Any]:
    """What the trial function returned for a stored row: the row without its method and spec fields."""
    spec_fields = {f.name for f in dataclasses.fields(TrialSpec)}
    return {k: v for k, v in row.items() if k != "method" and k not in spec_fields}


def record_result(method: str, spec: TrialSpec, result: Any, store: TrialStore) -> None:
    if not isinstance(result, Mapping):
        raise TrialError(
            f"trial {spec.trial_id!r} of method {method!r}: trial_fn returned {type(result).__name__}, "
            f"expected a dict of result fields", trial_id=spec.trial_id)
    row: dict[str, Any] = {"method": method, **spec.to_dict()}
    for key, value in result.items():
        if key in row and _normalised(value) != row[key]:
            raise TrialError(
                f"trial {spec.trial_id!r} of method {method!r}: result field {key!r}={value!r} contradicts "
                f"the trial spec ({row[key]!r}); spec fields are filled in by the runner", trial_id=spec.trial_id)
        row[key] = value
    try:
        store.append(row)
    except CnvaeError as exc:
        raise TrialError(str(exc), trial_id=spec.trial_id) from None


def check_store_matches_manifest(method: str, specs: list[TrialSpec], store: TrialStore) -> None:
    """A stored row must come from this very manifest, or resuming would mix two runs."""
    wanted = {spec.trial_id: spec.to_dict() for spec in specs}
    for row in store.rows(method):
        spec = wanted.get(row["trial_id"])
        if spec is None:
            continue  # another part of the run (e.g. the other task); not ours to judge
        for field in SPEC_FIELDS:
            if row.get(field) != spec[field]:
                raise CnvaeError(
                    f"results file {store.path} holds trial {row['trial_id']!r} of method {method!r} from a "
                    f"different manifest ({field} is {row.get(field)!r} there but {spec[field]!r} now); use a "
                    f"new results file, or the manifest it was made with"
                )


def _torn_row_name(raw: bytes) -> str:
    """Which trial a torn results line held, as far as its bytes tell ("trial ... of method ...")."""
    text = raw.decode("utf-8", errors="replace")
    found = {key: re.search(rf'"{key}": "((?:[^"\\]|\\.)*)"', text) for key in ("trial_id", "method")}
    method = f" of method {found['method'].group(1)!r}" if found["method"] else ""
    if found["trial_id"]:
        return f"trial {found['trial_id'].group(1)!r}{method}"
    return f"a trial{method} whose id was cut off"


def _jsonable(value: Any) -> Any:
    if isinstance(value, np.generic):
        return value.item()
    if isinstance(value, np.ndarray):
        return value.tolist()
    if isinstance(value, (tuple, set, frozenset)):
        return list(value)
    raise TypeError(f"{type(value).__name__} is not JSON-serialisable")


def _normalised(value: Any) -> Any:
    try:
        return json.loads(json.dumps(value, default=_jsonable))
    except (TypeError, ValueError):
        return value
