"""The runner: the pending trials of one method, in this process, a spawn pool or Ray actors.

Simulator-independent: the env-specific work is a `trial_fn(spec) -> dict` supplied by the caller
(engine/trial.py). Each finished trial is appended to the TrialStore as it arrives, so results do
not depend on the worker count or the executor, and a rerun resumes. A TrialPool keeps its workers
(and the envs they cache) from one method to the next.
"""
from __future__ import annotations

import concurrent.futures as cf
import contextlib
import dataclasses
import os
import pickle
import traceback
from concurrent.futures.process import BrokenProcessPool
from pathlib import Path
from typing import Any, Callable, Sequence

from tqdm import tqdm

from cnvae_suite.bench.engine.manifest import TrialSpec, check_manifest, is_whole_number
from cnvae_suite.bench.engine.store import TrialError, TrialStore, check_store_matches_manifest, record_result
from cnvae_suite.errors import CnvaeError
from cnvae_suite.parallel import WorkerLost, check_executor, make_executor


TrialFn = Callable[["TrialSpec"], dict]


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
    announce: str | None = None,
) -> list[dict[str, Any]]:
    """Run the trials of `manifest` not yet in `store` for `method`; return all its rows in manifest order.

    announce: printed first as "<announce>: N trials", with how many are left to run when some are done.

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
    specs = check_manifest(manifest)
    workers = default_workers() if workers is None else _check_workers(workers)
    executor = check_executor(executor, ray_address)
    check_store_matches_manifest(method, specs, store)
    done = store.done_keys()
    pending = [spec for spec in specs if (method, spec.trial_id) not in done]
    if announce is not None:
        resumed = "" if len(pending) == len(specs) else f", {len(pending)} to run (the rest done)"
        print(f"{announce}: {len(specs)} trials{resumed}")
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
        record_result(method, spec, result, store)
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
        record_result(method, spec, payload, store)
    except TrialError as exc:
        return False, exc
    return True, None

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


def _check_workers(workers: Any) -> int:
    if not is_whole_number(workers) or workers < 1:
        raise CnvaeError(f"workers is {workers!r}; expected a whole number >= 1")
    return int(workers)
