"""The runner: the pending trials of one method, in this process, a spawn pool or Ray actors.

Simulator-independent: the env-specific work is supplied by the caller, as a `trial_fn(spec) -> dict`
or as a WorkerRecipe for a worker object (engine/worker.py's TrialWorker). Each finished trial is
appended to the TrialStore as it arrives, so results do not depend on the worker count or the
executor, and a rerun resumes. A TrialPool keeps its workers
(and the envs they cache) from one method to the next.
"""
from __future__ import annotations

import concurrent.futures as cf
import contextlib
import dataclasses
import os
import pickle
import sys
import traceback
from concurrent.futures.process import BrokenProcessPool
from pathlib import Path
from typing import Any, Callable, Mapping, Sequence

from tqdm import tqdm

from cnvae_suite.bench.engine.manifest import TrialSpec, check_manifest, is_whole_number
from cnvae_suite.bench.engine.store import TrialError, TrialStore, check_store_matches_manifest, record_result
from cnvae_suite.errors import CnvaeError
from cnvae_suite.parallel import WorkerLost, call_worker, check_executor, make_executor, process_worker, start_worker
from cnvae_suite.runtime import MUJOCO_WARNINGS_FIELD, mujoco_warnings_of, record_mujoco_warnings


TrialFn = Callable[["TrialSpec"], dict]


@dataclasses.dataclass(frozen=True)
class WorkerRecipe:
    """The object each worker runs its trials with: built as `factory()`, set up with `configure(*args)`,
    then `run(spec) -> dict` per trial (`close()`, if it has one, when it is replaced).

    The object holds what a worker keeps between trials (envs, models). A worker given a recipe of the
    same factory again (a TrialPool's next method, or the next workers=1 run in this process)
    configures the object it has, so what it caches can outlive one method.
    """

    factory: type  # a top-level class, so that workers can import it
    args: tuple = ()


class FunctionWorker:
    """A trial function as a worker object: configure runs its worker_init, run calls it."""

    def __init__(self) -> None:
        self.trial_fn: TrialFn | None = None

    def configure(self, trial_fn: TrialFn, worker_init: Callable[..., Any] | None, init_args: tuple) -> None:
        self.trial_fn = trial_fn
        if worker_init is not None:
            worker_init(*init_args)

    def run(self, spec: TrialSpec) -> dict:
        return self.trial_fn(spec)


def worker_recipe(trial_fn: "TrialFn | WorkerRecipe", worker_init: Callable[..., Any] | None = None,
                  init_args: Sequence[Any] = ()) -> WorkerRecipe:
    """The recipe of a run: `trial_fn` when it is one, else the trial function and its worker_init as a FunctionWorker."""
    if not isinstance(trial_fn, WorkerRecipe):
        return WorkerRecipe(FunctionWorker, (trial_fn, worker_init, tuple(init_args)))
    if worker_init is not None or tuple(init_args):
        raise CnvaeError("a WorkerRecipe sets its workers up itself (configure); pass no worker_init or init_args with it")
    return trial_fn


def default_workers() -> int:
    """Cores this process may use (honours CPU affinity, unlike a bare os.cpu_count())."""
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except AttributeError:
        return max(1, os.cpu_count() or 1)


def run_trials(
    method: str,
    manifest: Sequence[TrialSpec],
    trial_fn: TrialFn | WorkerRecipe,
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
    runs once per worker process. Or `trial_fn` is a WorkerRecipe (and worker_init is None): each
    worker builds its object once and runs object.run(spec) per trial, the object holding the
    worker's state (its envs and models).
    workers: processes ("spawn" context, since MuJoCo/EGL and torch do not survive fork);
    1 runs in-process without a pool; default: the usable cores. Rows are appended in this process
    as results arrive. A raising trial stops the run with a TrialError naming it; rows already
    appended stay, and a rerun resumes.
    executor: "process" (the spawn pool) or "ray" (one Ray actor per worker, even for workers=1;
    Ray is started locally unless already initialised, or at ray_address / $RAY_ADDRESS).
    The rows do not depend on the executor.
    pool: a TrialPool kept across calls (its workers, executor and count replace the arguments):
    each worker sets up again only when the recipe (trial_fn, worker_init, init_args) changes, and
    keeps the object of a recipe of the same factory, so envs it caches survive from one method to
    the next. The rows are the same with or without it.
    """
    if not isinstance(method, str) or not method:
        raise CnvaeError(f"method is {method!r}; expected a non-empty name such as 'cnvae'")
    specs = check_manifest(manifest)
    workers = default_workers() if workers is None else _check_workers(workers)
    executor = check_executor(executor, ray_address)
    recipe = worker_recipe(trial_fn, worker_init, init_args)
    check_store_matches_manifest(method, specs, store)
    done = store.done_keys()
    pending = [spec for spec in specs if (method, spec.trial_id) not in done]
    if announce is not None:
        resumed = "" if len(pending) == len(specs) else f", {len(pending)} to run (the rest done)"
        print(f"{announce}: {len(specs)} trials{resumed}")
    bar = tqdm(total=len(specs), initial=len(specs) - len(pending), desc=f"{method} trials", unit="trial", disable=not progress)
    try:
        if pending and pool is not None:
            _run_in_pool(method, pending, recipe, store, pool, bar)
        elif pending and workers == 1 and executor == "process":
            _run_in_process(method, pending, recipe, store, bar)
        elif pending:
            pool = _PoolSpec(executor, min(workers, len(pending)), ray_address)
            _run_in_pool(method, pending, recipe, store, pool, bar)
    finally:
        bar.close()
    by_id = {row["trial_id"]: row for row in store.rows(method)}
    rows = [by_id[spec.trial_id] for spec in specs]
    _summarise_mujoco_warnings(method, rows)
    return rows


def _run_in_process(method: str, pending: list[TrialSpec], recipe: WorkerRecipe, store: TrialStore, bar: tqdm) -> None:
    """The trials in this process, on its own PoolWorker (kept, like a TrialPool worker, for the next run)."""
    local = process_worker(PoolWorker)
    try:
        local.configure(recipe)
    except Exception as exc:
        raise _init_error(method, store, _describe(exc)) from exc
    for spec in pending:
        try:
            result = run_counted(local.worker, spec)
        except Exception as exc:
            raise _trial_error(method, spec.trial_id, store, _describe(exc)) from exc
        record_result(method, spec, result, store)
        bar.update(1)


def run_counted(worker: Any, spec: TrialSpec) -> dict:
    """``worker.run(spec)``, in the process that runs the trial, with the MuJoCo warnings raised during it
    counted into the result (MUJOCO_WARNINGS_FIELD); a trial without one returns its result unchanged."""
    with mujoco_warnings_of(spec.trial_id) as warnings:
        result = worker.run(spec)
    if warnings and isinstance(result, Mapping):
        result = {**result, MUJOCO_WARNINGS_FIELD: int(result.get(MUJOCO_WARNINGS_FIELD) or 0) + len(warnings)}
    return result


def _summarise_mujoco_warnings(method: str, rows: list[dict[str, Any]], shown: int = 8) -> None:
    """One stderr line for the run's trials with MuJoCo warnings (resumed ones too), recorded for the sidecars."""
    counts = {row["trial_id"]: int(row[MUJOCO_WARNINGS_FIELD]) for row in rows if row.get(MUJOCO_WARNINGS_FIELD)}
    if not counts:
        return
    record_mujoco_warnings(method, counts)
    ids = list(counts)
    listed = ", ".join(ids[:shown]) + (f", ... ({len(ids) - shown} more)" if len(ids) > shown else "")
    total = sum(counts.values())
    print(f"[mujoco] {total} warning{'s' * (total != 1)} in {len(ids)} "
          f"trial{'s' * (len(ids) != 1)} of {method}: {listed}; each row counts its own in {MUJOCO_WARNINGS_FIELD}",
          file=sys.stderr)


@dataclasses.dataclass(frozen=True)
class _PoolSpec:
    """Which executor runs the trials, with how many workers."""

    executor: str
    n_workers: int
    ray_address: str | None = None


class TrialPool:
    """Workers kept for several `run_trials` calls (a context manager).

    A worker sets up once per distinct recipe in a row (run_trials' trial_fn, worker_init and
    init_args), not once per pool, and keeps the object of a recipe of the same factory, so a
    benchmark that runs method after method on the same envs starts its processes and builds its
    envs once instead of once per method.
    """

    def __init__(self, executor: str = "process", n_workers: int | None = None, ray_address: str | None = None):
        self.n_workers = default_workers() if n_workers is None else _check_workers(n_workers)
        self.executor_name = check_executor(executor, ray_address)
        self.ray_address = ray_address
        self._executor: cf.Executor | None = None

    def executor(self) -> cf.Executor:
        """The running executor (started on first use)."""
        if self._executor is None:
            self._executor = make_executor(self.executor_name, self.n_workers, start_worker, (PoolWorker,), self.ray_address)
        return self._executor

    def close(self) -> None:
        if self._executor is not None:
            self._executor.shutdown(wait=True, cancel_futures=True)
            self._executor = None

    def __enter__(self) -> "TrialPool":
        return self

    def __exit__(self, *exc: Any) -> None:
        self.close()


def _sendable(recipe: WorkerRecipe) -> bytes:
    """The pickled recipe; CnvaeError naming the part that cannot be sent to worker processes."""
    parts = zip(("trial_fn", "worker_init", "init_args"), recipe.args) if recipe.factory is FunctionWorker else [("worker", recipe)]
    for name, thing in parts:
        try:
            pickle.dumps(thing)
        except Exception as exc:
            raise CnvaeError(
                f"{name} {thing!r:.80} cannot be sent to worker processes ({exc}); use a top-level "
                f"function of an importable module, or workers=1"
            ) from None
    return pickle.dumps(recipe)


def _run_in_pool(
    method: str, pending: list[TrialSpec], recipe: WorkerRecipe, store: TrialStore, pool_spec: "_PoolSpec | TrialPool",
    bar: tqdm,
) -> None:
    sent = _sendable(recipe)
    failure: TrialError | None = None
    if isinstance(pool_spec, TrialPool):
        executor = contextlib.nullcontext(pool_spec.executor())
        submit = lambda pool, spec: pool.submit(call_worker, "run_with", sent, spec)  # noqa: E731
    else:
        executor = make_executor(pool_spec.executor, pool_spec.n_workers, start_worker, (PoolWorker, sent),
                                 pool_spec.ray_address)
        submit = lambda pool, spec: pool.submit(call_worker, "run", spec)  # noqa: E731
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

class PoolWorker:
    """The runner's side of one worker process (parallel.start_worker builds it there): the object its
    recipe built, the recipe it was set up for, and that set-up's failure.

    A failing set-up would make a concurrent.futures pool break with an anonymous error, so it is kept
    and reported by every trial of that worker. Exceptions travel back as text: one that cannot be
    pickled would otherwise be lost.
    """

    def __init__(self, recipe: bytes | None = None) -> None:
        self.worker: Any = None
        self._recipe: bytes | None = None
        self._failure: tuple[str, str] | None = None
        if recipe is not None:
            self.prepare(recipe)

    def configure(self, recipe: WorkerRecipe) -> None:
        """Set up for `recipe`: the object kept from before when it is of the recipe's factory, else a new one."""
        self._recipe, self._failure = None, None
        if type(self.worker) is not recipe.factory:
            self.close()
            self.worker = recipe.factory()
        self.worker.configure(*recipe.args)

    def prepare(self, recipe: bytes) -> None:
        """Set up for the pickled `recipe` unless it is the one set up last; a failure is kept for run."""
        if recipe == self._recipe:
            return
        try:
            self.configure(pickle.loads(recipe))
        except Exception as exc:
            self._failure = _describe(exc)
        self._recipe = recipe

    def run(self, spec: TrialSpec) -> tuple[str, Any]:
        """("ok", result), ("failed", description) or ("init_failed", the set-up's failure)."""
        if self._failure is not None:
            return "init_failed", self._failure
        try:
            return "ok", run_counted(self.worker, spec)
        except Exception as exc:
            return "failed", _describe(exc)

    def run_with(self, recipe: bytes, spec: TrialSpec) -> tuple[str, Any]:
        """A TrialPool call: set up for `recipe` when it differs from the last, then run."""
        self.prepare(recipe)
        return self.run(spec)

    def close(self) -> None:
        """Close the object (its envs), if it can be."""
        worker, self.worker = self.worker, None
        if worker is not None and hasattr(worker, "close"):
            worker.close()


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
