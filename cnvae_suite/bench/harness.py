"""Trials of the benchmark: a manifest of starting states, a resumable results file, and a runner.

The pipeline's last stages are manifest -> trials -> tables. This module is simulator-independent:
the env-specific work is a `trial_fn(spec) -> dict` supplied by the caller. Every method runs the
identical manifest; each finished trial is appended (fsync'd) to a JSON-lines `TrialStore`, so a
killed run resumes with no lost or duplicated trial, and results do not depend on the worker count.
"""
from __future__ import annotations

import concurrent.futures as cf
import contextlib
import copy
import dataclasses
import hashlib
import json
import math
import numbers
import os
import pickle
import re
import sys
import traceback
from concurrent.futures.process import BrokenProcessPool
from pathlib import Path
from typing import Any, Callable, Iterable, Mapping, Sequence

import numpy as np
from tqdm import tqdm

from cnvae_suite.errors import CnvaeError
from cnvae_suite.faults import kill_point
from cnvae_suite.io_utils import write_json_atomic
from cnvae_suite.parallel import WorkerLost, check_executor, make_executor

TASKS = ("positioning", "grasping")
OBJECT_SETS = ("known", "unseen")
MANIFEST_FORMAT = "cnvae-suite trial manifest"
MANIFEST_VERSION = 1

# (task, object_set, object_name, condition, n_trials)
TrialGroup = tuple[str, str, str, str, int]
OffsetSampler = Callable[[np.random.Generator], "tuple[float, float]"]
TrialFn = Callable[["TrialSpec"], dict]


class TrialError(CnvaeError):
    """A trial (or a worker's set-up) raised; names the trial. `traceback_text` keeps the details."""

    def __init__(self, message: str, trial_id: str | None = None, traceback_text: str = ""):
        super().__init__(message)
        self.trial_id = trial_id
        self.traceback_text = traceback_text


# ----------------------------------------------------------------------------------------------
# Trial specs and manifests


@dataclasses.dataclass(frozen=True)
class TrialSpec:
    """Everything that determines one trial.

    trial_id: unique, stable name, "<task>/<object_set>/<object_name>/<index>".
    task: "positioning" or "grasping".  object_set: "known" or "unseen".
    condition: the object name given to the model as condition (the object itself when known,
        its `similar_to` object when unseen).
    start_offset_xy_m: where the object starts relative to the target pre-grasp place, metres.
    seed: seed for anything random inside the trial.
    """

    trial_id: str
    task: str
    object_name: str
    object_set: str
    condition: str
    start_offset_xy_m: tuple[float, float]
    seed: int

    def __post_init__(self) -> None:
        for name in ("trial_id", "object_name", "condition"):
            value = getattr(self, name)
            if not isinstance(value, str) or not value:
                raise CnvaeError(f"trial {self.trial_id!r}: {name} is {value!r}; expected a non-empty name")
        _check_choice(f"trial {self.trial_id!r}: task", self.task, TASKS)
        _check_choice(f"trial {self.trial_id!r}: object_set", self.object_set, OBJECT_SETS)
        if self.object_set == "known" and self.condition != self.object_name:
            raise CnvaeError(
                f"trial {self.trial_id!r}: a known object is conditioned on itself, "
                f"but condition is {self.condition!r} for object {self.object_name!r}"
            )
        object.__setattr__(self, "start_offset_xy_m", _as_offset_xy_m(self.start_offset_xy_m, self.trial_id))
        if not _is_int(self.seed) or self.seed < 0:
            raise CnvaeError(f"trial {self.trial_id!r}: seed is {self.seed!r}; expected a whole number >= 0")
        object.__setattr__(self, "seed", int(self.seed))

    def to_dict(self) -> dict[str, Any]:
        """The spec as a JSON-ready dict (the offset as a 2-element list)."""
        data = dataclasses.asdict(self)
        data["start_offset_xy_m"] = list(self.start_offset_xy_m)
        return data

    @classmethod
    def from_dict(cls, data: Mapping[str, Any]) -> "TrialSpec":
        """Rebuild a spec from `to_dict()` output; CnvaeError on missing or unknown fields."""
        if not isinstance(data, Mapping):
            raise CnvaeError(f"a trial spec is {type(data).__name__}; expected an object with fields {SPEC_FIELDS}")
        missing = [f for f in SPEC_FIELDS if f not in data]
        unknown = [k for k in data if k not in SPEC_FIELDS]
        if missing or unknown:
            raise CnvaeError(
                f"trial spec {data.get('trial_id', '?')!r} has missing fields {missing} / unknown fields "
                f"{unknown}; expected exactly {SPEC_FIELDS}"
            )
        return cls(**{f: data[f] for f in SPEC_FIELDS})


SPEC_FIELDS = tuple(f.name for f in dataclasses.fields(TrialSpec))


def make_manifest(groups: Iterable[Sequence[Any]], seed: int, sample_start_offset: OffsetSampler) -> list[TrialSpec]:
    """All trials of a run, deterministic from `seed`.

    groups: (task, object_set, object_name, condition, n_trials) per object and task.
    sample_start_offset(rng) -> (x, y) in metres, drawn from the trial's own generator.
    Each trial's generator is seeded from (sha256 of "<task>/<object_set>/<object_name>", its index,
    seed), so a trial's offset and seed depend neither on the other groups nor on their order,
    nor on n_trials (trial 7 is the same in a 10-trial and a 50-trial profile).
    """
    seed = _check_seed(seed)
    specs: list[TrialSpec] = []
    seen_keys: set[str] = set()
    for group in groups:
        task, object_set, object_name, condition, n_trials = _check_group(group)
        key = f"{task}/{object_set}/{object_name}"
        if key in seen_keys:
            raise CnvaeError(f"trial group {key!r} is listed twice; each (task, object set, object) once")
        seen_keys.add(key)
        key_words = _stable_words(key)
        width = max(3, len(str(n_trials - 1)))
        for index in range(n_trials):
            # Fixed-length prefix (8 key words, index) then the seed: no two groups share entropy.
            offset_seq, seed_seq = np.random.SeedSequence([*key_words, index, seed]).spawn(2)
            offset = sample_start_offset(np.random.default_rng(offset_seq))
            specs.append(
                TrialSpec(
                    trial_id=f"{key}/{index:0{width}d}",
                    task=task,
                    object_name=object_name,
                    object_set=object_set,
                    condition=condition,
                    start_offset_xy_m=offset,
                    seed=int(seed_seq.generate_state(1, np.uint32)[0]),
                )
            )
    return specs


def save_manifest(path: str | os.PathLike, manifest: Sequence[TrialSpec], meta: Mapping[str, Any]) -> None:
    """Write the manifest and its `meta` (seed, profile, ...) as JSON, atomically."""
    specs = _check_manifest(manifest)
    write_json_atomic(
        path,
        {
            "format": MANIFEST_FORMAT,
            "version": MANIFEST_VERSION,
            "meta": dict(meta),
            "trials": [spec.to_dict() for spec in specs],
        },
    )


def load_manifest(path: str | os.PathLike) -> list[TrialSpec]:
    """The trials of a saved manifest, in order; CnvaeError naming the problem if it is corrupt."""
    return _read_manifest(path)[0]


def load_manifest_meta(path: str | os.PathLike) -> dict[str, Any]:
    """The `meta` dict saved with a manifest."""
    return _read_manifest(path)[1]


def check_manifest_meta(path: str | os.PathLike, saved: Mapping[str, Any], wanted: Mapping[str, Any]) -> None:
    """CnvaeError naming the first key of `wanted` (seed, max_steps, env_meta, ...) whose value the saved
    manifest's meta does not share: its finished trials would not be this run's."""
    for key, value in wanted.items():
        if saved.get(key) != value:
            shown = "" if key == "env_meta" else f" {saved.get(key)!r} ({value!r} now)"
            raise CnvaeError(f"trial manifest {path} was made with another {key}{shown}, so its finished trials are "
                             f"not this run's; use another --runs-dir, or move that run folder away")


def manifest_groups(manifest: Sequence[TrialSpec]) -> list[tuple[str, str, str, str, int]]:
    """(task, object_set, object_name, condition, n_trials) per group of a manifest, in its order."""
    counts: dict[tuple[str, str, str, str], int] = {}
    for spec in manifest:
        key = (spec.task, spec.object_set, spec.object_name, spec.condition)
        counts[key] = counts.get(key, 0) + 1
    return [(*key, n) for key, n in counts.items()]


def _read_manifest(path: str | os.PathLike) -> tuple[list[TrialSpec], dict[str, Any]]:
    path = Path(path)
    advice = "delete it to generate a new one from the seed"
    try:
        data = json.loads(path.read_text())
    except FileNotFoundError:
        raise CnvaeError(f"no trial manifest at {path}") from None
    except (json.JSONDecodeError, UnicodeDecodeError) as exc:
        raise CnvaeError(f"trial manifest {path} is corrupt (not valid JSON: {exc}); {advice}") from None
    if not isinstance(data, dict) or data.get("format") != MANIFEST_FORMAT:
        raise CnvaeError(f"{path} is not a trial manifest (no \"format\": \"{MANIFEST_FORMAT}\"); {advice}")
    if data.get("version") != MANIFEST_VERSION:
        raise CnvaeError(f"trial manifest {path} has version {data.get('version')!r}; this code reads version {MANIFEST_VERSION}")
    if not isinstance(data.get("trials"), list) or not isinstance(data.get("meta"), dict):
        raise CnvaeError(f"trial manifest {path} is corrupt (\"trials\" must be a list and \"meta\" an object); {advice}")
    try:
        specs = _check_manifest([TrialSpec.from_dict(item) for item in data["trials"]])
    except CnvaeError as exc:
        raise CnvaeError(f"trial manifest {path} is corrupt: {exc}; {advice}") from None
    return specs, data["meta"]


# ----------------------------------------------------------------------------------------------
# Results file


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


# ----------------------------------------------------------------------------------------------
# Runner


def default_workers() -> int:
    """Cores this process may use (honours CPU affinity, unlike a bare os.cpu_count())."""
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except AttributeError:
        return max(1, os.cpu_count() or 1)


def run_trials(
    method: str,
    manifest: Sequence[TrialSpec],
    trial_fn: TrialFn,
    store: TrialStore,
    workers: int | None = None,
    worker_init: Callable[..., Any] | None = None,
    init_args: Sequence[Any] = (),
    progress: bool = True,
    executor: str = "process",
    ray_address: str | None = None,
    pool: "TrialPool | None" = None,
) -> list[dict[str, Any]]:
    """Run the trials of `manifest` not yet in `store` for `method`; return all its rows in manifest order.

    trial_fn(spec) -> dict of result fields (e.g. success, final_error_m); a picklable top-level
    function. Each stored row is {"method", the spec's fields, **result}. worker_init(*init_args)
    runs once per worker process (build the env/model there and cache it at module level).
    workers: processes ("spawn" context, since MuJoCo/EGL and torch do not survive fork);
    1 runs in-process without a pool; default: the usable cores. Rows are appended in this process
    as results arrive. A raising trial stops the run with a TrialError naming it; rows already
    appended stay, and a rerun resumes.
    executor: "process" (the spawn pool) or "ray" (one Ray actor per worker, even for workers=1;
    Ray is started locally unless already initialised, or at ray_address / $RAY_ADDRESS).
    The rows do not depend on the executor.
    pool: a TrialPool kept across calls (its workers, executor and count replace the arguments):
    each worker reruns worker_init only when init_args change, so envs it caches survive from
    one method to the next. The rows are the same with or without it.
    """
    if not isinstance(method, str) or not method:
        raise CnvaeError(f"method is {method!r}; expected a non-empty name such as 'cnvae'")
    specs = _check_manifest(manifest)
    workers = default_workers() if workers is None else _check_workers(workers)
    executor = check_executor(executor, ray_address)
    _check_store_matches_manifest(method, specs, store)
    done = store.done_keys()
    pending = [spec for spec in specs if (method, spec.trial_id) not in done]
    bar = tqdm(total=len(specs), initial=len(specs) - len(pending), desc=f"{method} trials", unit="trial", disable=not progress)
    try:
        if pending and pool is not None:
            _run_in_pool(method, pending, trial_fn, store, pool, worker_init, tuple(init_args), bar)
        elif pending and workers == 1 and executor == "process":
            _run_in_process(method, pending, trial_fn, store, worker_init, tuple(init_args), bar)
        elif pending:
            pool = _PoolSpec(executor, min(workers, len(pending)), ray_address)
            _run_in_pool(method, pending, trial_fn, store, pool, worker_init, tuple(init_args), bar)
    finally:
        bar.close()
    by_id = {row["trial_id"]: row for row in store.rows(method)}
    return [by_id[spec.trial_id] for spec in specs]


def _run_in_process(
    method: str, pending: list[TrialSpec], trial_fn: TrialFn, store: TrialStore,
    worker_init: Callable[..., Any] | None, init_args: tuple, bar: tqdm,
) -> None:
    if worker_init is not None:
        try:
            worker_init(*init_args)
        except Exception as exc:
            raise _init_error(method, store, _describe(exc)) from exc
    for spec in pending:
        try:
            result = trial_fn(spec)
        except Exception as exc:
            raise _trial_error(method, spec.trial_id, store, _describe(exc)) from exc
        _record(method, spec, result, store)
        bar.update(1)


@dataclasses.dataclass(frozen=True)
class _PoolSpec:
    """Which executor runs the trials, with how many workers."""

    executor: str
    n_workers: int
    ray_address: str | None = None


class TrialPool:
    """Workers kept for several `run_trials` calls (a context manager).

    A worker runs a call's worker_init once per distinct (worker_init, init_args) in a row, not
    once per pool, so a benchmark that runs method after method on the same envs starts its
    processes and builds its envs once instead of once per method.
    """

    def __init__(self, executor: str = "process", n_workers: int | None = None, ray_address: str | None = None):
        self.n_workers = default_workers() if n_workers is None else _check_workers(n_workers)
        self.executor_name = check_executor(executor, ray_address)
        self.ray_address = ray_address
        self._executor: cf.Executor | None = None

    def executor(self) -> cf.Executor:
        """The running executor (started on first use)."""
        if self._executor is None:
            self._executor = make_executor(self.executor_name, self.n_workers, None, (), self.ray_address)
        return self._executor

    def close(self) -> None:
        if self._executor is not None:
            self._executor.shutdown(wait=True, cancel_futures=True)
            self._executor = None

    def __enter__(self) -> "TrialPool":
        return self

    def __exit__(self, *exc: Any) -> None:
        self.close()


def _run_in_pool(
    method: str, pending: list[TrialSpec], trial_fn: TrialFn, store: TrialStore, pool_spec: "_PoolSpec | TrialPool",
    worker_init: Callable[..., Any] | None, init_args: tuple, bar: tqdm,
) -> None:
    for name, thing in (("trial_fn", trial_fn), ("worker_init", worker_init), ("init_args", init_args)):
        try:
            pickle.dumps(thing)
        except Exception as exc:
            raise CnvaeError(
                f"{name} {thing!r:.80} cannot be sent to worker processes ({exc}); use a top-level "
                f"function of an importable module, or workers=1"
            ) from None
    failure: TrialError | None = None
    if isinstance(pool_spec, TrialPool):
        init = pickle.dumps((worker_init, init_args))
        executor = contextlib.nullcontext(pool_spec.executor())
        submit = lambda pool, spec: pool.submit(_run_in_kept_worker, init, trial_fn, spec)  # noqa: E731
    else:
        executor = make_executor(pool_spec.executor, pool_spec.n_workers, _init_worker, (worker_init, init_args),
                                 pool_spec.ray_address)
        submit = lambda pool, spec: pool.submit(_run_in_worker, trial_fn, spec)  # noqa: E731
    with executor as pool:
        futures = {submit(pool, spec): spec for spec in pending}
        collected: set[cf.Future] = set()
        try:
            for future in cf.as_completed(futures):
                collected.add(future)
                recorded, failure = _collect(method, futures[future], future, store, pending)
                if failure is not None:
                    break
                bar.update(recorded)
        finally:
            for future in futures:
                future.cancel()
        if failure is not None:
            # Trials already running when the failure came finish; keep their results.
            running = [f for f in futures if not f.cancelled() and f not in collected]
            for future in cf.as_completed(running):
                bar.update(_collect(method, futures[future], future, store, pending)[0])
    if failure is not None:
        raise failure


# Spawned workers re-import the main script; an unguarded script makes every worker die at start.
_NO_START_HINT = (
    "; as no trial finished, the workers may not have started at all: a script that calls "
    "run_trials must do so under `if __name__ == \"__main__\":`"
)


def _collect(
    method: str, spec: TrialSpec, future: cf.Future, store: TrialStore, pending: list[TrialSpec],
) -> tuple[bool, TrialError | None]:
    """Record one finished future: (whether a row was appended, the TrialError to stop with)."""
    try:
        status, payload = future.result()
    except BrokenProcessPool as exc:  # WorkerLost too: a Ray worker that died
        unfinished = [s.trial_id for s in pending if (method, s.trial_id) not in store.done_keys()]
        shown = ", ".join(unfinished[:4]) + (", ..." if len(unfinished) > 4 else "")
        return False, TrialError(
            f"a worker process died abruptly (killed, out of memory, or a crash in native code such "
            f"as MuJoCo/EGL) while running one of the trials {shown} of method {method!r}; "
            f"{_kept(method, store)}; rerun with workers=1 to see the crash"
            + (_NO_START_HINT if len(unfinished) == len(pending) and not isinstance(exc, WorkerLost) else ""),
            trial_id=unfinished[0] if unfinished else None,
        )
    except Exception as exc:  # e.g. the result could not be pickled back
        return False, _trial_error(method, spec.trial_id, store, _describe(exc))
    if status == "init_failed":
        return False, _init_error(method, store, payload)
    if status == "failed":
        return False, _trial_error(method, spec.trial_id, store, payload)
    try:
        _record(method, spec, payload, store)
    except TrialError as exc:
        return False, exc
    return True, None


def row_result(row: Mapping[str, Any]) -> dict[str, Any]:
    """What the trial function returned for a stored row: the row without its method and spec fields."""
    spec_fields = {f.name for f in dataclasses.fields(TrialSpec)}
    return {k: v for k, v in row.items() if k != "method" and k not in spec_fields}


def _record(method: str, spec: TrialSpec, result: Any, store: TrialStore) -> None:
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


def _check_store_matches_manifest(method: str, specs: list[TrialSpec], store: TrialStore) -> None:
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


# Worker-process side. A failing initializer would make a concurrent.futures pool break with an
# anonymous error, so its failure is kept here and reported by the first trial of that worker.
_INIT_FAILURE: str | None = None


def _init_worker(worker_init: Callable[..., Any] | None, init_args: tuple) -> None:
    global _INIT_FAILURE
    if worker_init is None:
        return
    try:
        worker_init(*init_args)
    except Exception as exc:
        _INIT_FAILURE = _describe(exc)


_KEPT_INIT: bytes | None = None  # the (worker_init, init_args) a TrialPool worker last ran


def _run_in_kept_worker(init: bytes, trial_fn: TrialFn, spec: TrialSpec) -> tuple[str, Any]:
    """A TrialPool call: (re)initialise when the call's init differs from the last, then run."""
    global _KEPT_INIT, _INIT_FAILURE
    if init != _KEPT_INIT:
        _KEPT_INIT, _INIT_FAILURE = init, None
        _init_worker(*pickle.loads(init))
    return _run_in_worker(trial_fn, spec)


def _run_in_worker(trial_fn: TrialFn, spec: TrialSpec) -> tuple[str, Any]:
    # Exceptions travel back as text: an exception that cannot be pickled would otherwise be lost.
    if _INIT_FAILURE is not None:
        return "init_failed", _INIT_FAILURE
    try:
        return "ok", trial_fn(spec)
    except Exception as exc:
        return "failed", _describe(exc)


def _describe(exc: BaseException) -> tuple[str, str]:
    """(one-line summary with the innermost source line, full traceback text)."""
    frames = traceback.extract_tb(exc.__traceback__)
    where = f" (at {Path(frames[-1].filename).name}:{frames[-1].lineno})" if frames else ""
    summary = f"{type(exc).__name__}: {exc}".splitlines()[0] + where
    return summary, "".join(traceback.format_exception(exc))


def _kept(method: str, store: TrialStore) -> str:
    n_kept = sum(1 for m, _ in store.done_keys() if m == method)
    return f"{n_kept} finished trials of {method!r} are kept in {store.path}"


def _trial_error(method: str, trial_id: str, store: TrialStore, described: tuple[str, str]) -> TrialError:
    summary, details = described
    return TrialError(
        f"trial {trial_id!r} of method {method!r} failed with {summary}; {_kept(method, store)}; "
        f"fix the cause and rerun to resume",
        trial_id=trial_id, traceback_text=details)


def _init_error(method: str, store: TrialStore, described: tuple[str, str]) -> TrialError:
    summary, details = described
    return TrialError(
        f"worker_init for method {method!r} failed with {summary}; {_kept(method, store)}",
        traceback_text=details)


# ----------------------------------------------------------------------------------------------
# Validation helpers


def _is_int(value: Any) -> bool:
    return isinstance(value, numbers.Integral) and not isinstance(value, bool)


def _check_choice(what: str, value: Any, allowed: Sequence[str]) -> None:
    if value not in allowed:
        raise CnvaeError(f"{what} is {value!r}; expected one of {', '.join(allowed)}")


def _check_seed(seed: Any) -> int:
    if not _is_int(seed) or seed < 0:
        raise CnvaeError(f"seed is {seed!r}; expected a whole number >= 0")
    return int(seed)


def _check_workers(workers: Any) -> int:
    if not _is_int(workers) or workers < 1:
        raise CnvaeError(f"workers is {workers!r}; expected a whole number >= 1")
    return int(workers)


def _check_group(group: Any) -> TrialGroup:
    if isinstance(group, (str, bytes)) or not isinstance(group, Sequence) or len(group) != 5:
        raise CnvaeError(f"trial group {group!r} must be (task, object_set, object_name, condition, n_trials)")
    task, object_set, object_name, condition, n_trials = group
    _check_choice(f"trial group {tuple(group)!r}: task", task, TASKS)
    _check_choice(f"trial group {tuple(group)!r}: object_set", object_set, OBJECT_SETS)
    for what, name in (("object_name", object_name), ("condition", condition)):
        if not isinstance(name, str) or not name or "/" in name:
            raise CnvaeError(f"trial group {tuple(group)!r}: {what} is {name!r}; expected a name without '/'")
    if not _is_int(n_trials) or n_trials < 1:
        raise CnvaeError(f"trial group {tuple(group)!r}: n_trials is {n_trials!r}; expected a whole number >= 1")
    return task, object_set, object_name, condition, int(n_trials)


def _check_manifest(manifest: Any) -> list[TrialSpec]:
    specs = list(manifest)
    seen: set[str] = set()
    for spec in specs:
        if not isinstance(spec, TrialSpec):
            raise CnvaeError(f"manifest entry {spec!r:.80} is not a TrialSpec")
        if spec.trial_id in seen:
            raise CnvaeError(f"trial id {spec.trial_id!r} appears twice in the manifest; trial ids are unique")
        seen.add(spec.trial_id)
    return specs


def _as_offset_xy_m(value: Any, trial_id: str) -> tuple[float, float]:
    try:
        x_m, y_m = value
        offset = (float(x_m), float(y_m))
        ok = all(isinstance(v, numbers.Real) and not isinstance(v, bool) for v in (x_m, y_m))
    except (TypeError, ValueError):
        ok = False
    if not ok or not all(math.isfinite(v) for v in offset):
        raise CnvaeError(f"trial {trial_id!r}: start_offset_xy_m is {value!r}; expected two finite numbers (x, y) in metres")
    return offset


def _stable_words(text: str) -> list[int]:
    """Eight 32-bit words of sha256(text): the same on every machine and Python run, unlike hash()."""
    digest = hashlib.sha256(text.encode()).digest()
    return [int.from_bytes(digest[i:i + 4], "little") for i in range(0, 32, 4)]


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
