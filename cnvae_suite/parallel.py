"""The one way the project starts worker processes: a spawn pool, or Ray actors.

`make_executor(executor, n_workers, initializer, initargs)` returns a `concurrent.futures.Executor`
whose workers each run `initializer(*initargs)` once and then the submitted calls:

- "process" (default): a spawn-context ProcessPoolExecutor (MuJoCo/EGL and torch do not survive
  fork). Every worker first arms parent-death handling, so that a parent that dies, however it
  dies (even `kill -9`), takes its workers with it instead of leaving them idle with their
  envs and models in memory.
- "ray": one Ray actor per worker (num_cpus=1 each). Calls and results travel pickled, as in
  the pool, so results are the same bit for bit. Ray ends the actors of a driver that dies.

A worker that dies abruptly fails its call with `WorkerLost` (a BrokenProcessPool), like the pool.

What a worker keeps between calls (envs, models, settings) lives in one object per worker process:
pass `start_worker` and `(factory, *args)` as the initializer, then submit `call_worker` with the
name of the object's method to run (both executors run them the same way).
"""
from __future__ import annotations

import collections
import concurrent.futures as cf
import multiprocessing
import os
import pickle
import signal
import sys
import threading
import time
from concurrent.futures.process import BrokenProcessPool
from types import ModuleType
from typing import Any, Callable, Sequence

from cnvae_suite.errors import CnvaeError

EXECUTORS = ("process", "ray")
RAY_MISSING = "executor 'ray' needs Ray: pip install 'cnvae-suite[ray]'"
PARENT_POLL_S = 0.5
ORPHAN_EXIT_CODE = 70  # what a worker exits with when its parent is gone
_PR_SET_PDEATHSIG = 1  # from <linux/prctl.h>


class WorkerLost(BrokenProcessPool):
    """A worker process died abruptly (killed, out of memory, a crash in native code)."""


# ----------------------------------------------------------------------------------------------
# Choosing an executor


def check_executor(executor: Any, ray_address: str | None = None) -> str:
    """The executor name, checked; CnvaeError for an unknown name, or for Ray when it is missing."""
    if executor not in EXECUTORS:
        raise CnvaeError(f"executor is {executor!r}; expected one of {', '.join(EXECUTORS)}")
    if ray_address is not None and executor != "ray":
        raise CnvaeError(f"a Ray address ({ray_address!r}) needs executor 'ray', not {executor!r}")
    if executor == "ray":
        import_ray()
    return executor


def make_executor(
    executor: str,
    n_workers: int,
    initializer: Callable[..., Any] | None = None,
    initargs: Sequence[Any] = (),
    ray_address: str | None = None,
) -> cf.Executor:
    """An executor of `n_workers` workers that each run `initializer(*initargs)` once."""
    check_executor(executor, ray_address)
    if executor == "ray":
        return RayExecutor(n_workers, initializer, initargs, ray_address)
    return process_pool(n_workers, initializer, initargs)


# ----------------------------------------------------------------------------------------------
# One worker object per process: an executor runs only top-level functions in its workers, so the
# object that holds a worker's state sits here, in the process it serves.

_WORKER: Any = None  # this process's worker object (start_worker)


def start_worker(factory: Callable[..., Any], *args: Any) -> Any:
    """Build this process's worker object, `factory(*args)`, in place of the one before (closed); returns it."""
    global _WORKER
    previous, _WORKER = _WORKER, None
    if previous is not None and hasattr(previous, "close"):
        previous.close()
    _WORKER = factory(*args)
    return _WORKER


def process_worker(factory: type | None = None) -> Any:
    """This process's worker object; with a class `factory`, one built from it (start_worker) unless it is one already
    (of that very class: a subclass may run its calls differently)."""
    if factory is not None and type(_WORKER) is not factory:
        return start_worker(factory)
    if _WORKER is None:
        raise RuntimeError("this process has no worker object; start one with parallel.start_worker")
    return _WORKER


def call_worker(method: str, *args: Any, **kwargs: Any) -> Any:
    """Run `method` of this process's worker object: what callers submit to an executor."""
    return getattr(process_worker(), method)(*args, **kwargs)


# ----------------------------------------------------------------------------------------------
# Process pool, with workers that end when their parent dies


def process_pool(
    n_workers: int, initializer: Callable[..., Any] | None = None, initargs: Sequence[Any] = (),
) -> cf.ProcessPoolExecutor:
    """A spawn-context pool whose workers arm parent-death handling, then run `initializer`.

    Submit from a thread that outlives the pool (the callers submit and wait in one function):
    the pool spawns workers from the submitting thread, and PDEATHSIG fires when that thread ends.
    """
    return cf.ProcessPoolExecutor(
        n_workers,
        mp_context=multiprocessing.get_context("spawn"),
        initializer=_start_worker,
        initargs=(os.getpid(), initializer, tuple(initargs)),
    )


def _start_worker(parent_pid: int, initializer: Callable[..., Any] | None, initargs: tuple) -> None:
    arm_parent_death(parent_pid)
    if initializer is not None:
        initializer(*initargs)


def arm_parent_death(parent_pid: int, poll_s: float = PARENT_POLL_S) -> None:
    """End this process when `parent_pid` dies: PDEATHSIG (Linux) and a watchdog thread."""
    set_parent_death_signal()
    start_parent_watchdog(parent_pid, poll_s)


def set_parent_death_signal(sig: int = signal.SIGKILL) -> bool:
    """Ask Linux to send `sig` when the parent (its spawning thread) ends; False where unsupported."""
    if not sys.platform.startswith("linux"):
        return False
    try:
        import ctypes

        libc = ctypes.CDLL(None, use_errno=True)
        return libc.prctl(_PR_SET_PDEATHSIG, int(sig), 0, 0, 0) == 0
    except (OSError, AttributeError):
        return False


def start_parent_watchdog(parent_pid: int, poll_s: float = PARENT_POLL_S) -> threading.Thread:
    """A daemon thread that calls os._exit once `parent_pid` is gone (checked now, then every poll_s)."""
    original_ppid = os.getppid()
    if not _parent_alive(parent_pid, original_ppid):
        os._exit(ORPHAN_EXIT_CODE)  # the parent died before we could watch it
    thread = threading.Thread(target=_watch_parent, args=(parent_pid, original_ppid, poll_s),
                              name="cnvae-parent-watchdog", daemon=True)
    thread.start()
    return thread


def _watch_parent(parent_pid: int, original_ppid: int, poll_s: float) -> None:
    while _parent_alive(parent_pid, original_ppid):
        time.sleep(poll_s)
    os._exit(ORPHAN_EXIT_CODE)


def _parent_alive(parent_pid: int, original_ppid: int) -> bool:
    """False once this process was re-parented, or `parent_pid` no longer exists."""
    if os.getppid() != original_ppid:
        return False
    try:
        os.kill(parent_pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True


# ----------------------------------------------------------------------------------------------
# Ray


def import_ray() -> ModuleType:
    """The ray module, or a one-line CnvaeError saying how to install it."""
    try:
        import ray
    except ImportError:
        raise CnvaeError(RAY_MISSING) from None
    return ray


def ensure_ray(n_workers: int, address: str | None = None) -> ModuleType:
    """Ray, initialised: as it is if already, else at `address` (or $RAY_ADDRESS), else a new local instance.

    A local instance gets num_cpus=n_workers and no dashboard; it lives until this process exits.
    """
    ray = import_ray()
    if not ray.is_initialized():
        address = address or os.environ.get("RAY_ADDRESS") or None
        if address:
            ray.init(address=address)
        else:  # "local": a new instance of our own, never a cluster a stale `ray start` left a file of
            ray.init(address="local", num_cpus=n_workers, include_dashboard=False)
    return ray


class RayWorker:
    """One worker process on Ray: runs the initializer once, then pickled calls, like a pool worker."""

    def __init__(self, driver_sys_path: list[str], init_payload: bytes):
        # A spawned process copies its parent's sys.path; give Ray workers the driver's too
        # (appended, so that a remote node's own packages come first).
        sys.path.extend(p for p in driver_sys_path if p not in sys.path)
        self._init_error: BaseException | None = None
        try:
            initializer, initargs = pickle.loads(init_payload)
            if initializer is not None:
                initializer(*initargs)
        except Exception as exc:  # reported by every call instead of a dead actor's anonymous error
            self._init_error = exc

    def run(self, payload: bytes) -> bytes:
        """pickle(("ok", fn(*args, **kwargs))) or pickle(("error", exception))."""
        if self._init_error is not None:
            return _pickled_outcome("error", self._init_error)
        try:
            fn, args, kwargs = pickle.loads(payload)
            return _pickled_outcome("ok", fn(*args, **kwargs))
        except Exception as exc:
            return _pickled_outcome("error", exc)

    def pid(self) -> int:
        """This worker's process id."""
        return os.getpid()


def _pickled_outcome(status: str, value: Any) -> bytes:
    try:
        return pickle.dumps((status, value))
    except Exception as exc:  # e.g. a result or exception that cannot be pickled
        return pickle.dumps(("error", RuntimeError(f"cannot send back {type(value).__name__} ({exc})")))


class RayExecutor(cf.Executor):
    """A concurrent.futures Executor over `n_workers` Ray actors; each call goes to an idle actor.

    At most one actor per CPU of the Ray cluster (more would wait forever for a CPU). Returns
    plain concurrent.futures Futures: cancel() works until a call is sent to an actor. The
    actors are killed once the executor is shut down and its calls are done.
    """

    def __init__(self, n_workers: int, initializer: Callable[..., Any] | None = None,
                 initargs: Sequence[Any] = (), ray_address: str | None = None):
        self._ray = ensure_ray(n_workers, ray_address)
        n_actors = max(1, min(n_workers, int(self._ray.cluster_resources().get("CPU", 1))))
        actor_class = self._ray.remote(num_cpus=1)(RayWorker)
        init_payload = pickle.dumps((initializer, tuple(initargs)))
        self._actors = [actor_class.remote(list(sys.path), init_payload) for _ in range(n_actors)]
        self._idle = collections.deque(self._actors)
        self._queue: collections.deque[tuple[cf.Future, bytes]] = collections.deque()
        self._in_flight: dict[Any, tuple[Any, cf.Future]] = {}
        self._wakeup = threading.Condition()
        self._closing = False
        self._broken: str | None = None
        self._thread = threading.Thread(target=self._dispatch_loop, name="cnvae-ray-dispatch", daemon=True)
        self._thread.start()

    def submit(self, fn: Callable[..., Any], /, *args: Any, **kwargs: Any) -> cf.Future:
        payload = pickle.dumps((fn, args, kwargs))
        with self._wakeup:
            if self._broken is not None:
                raise WorkerLost(self._broken)
            if self._closing:
                raise RuntimeError("cannot schedule new futures after shutdown")
            future: cf.Future = cf.Future()
            self._queue.append((future, payload))
            self._wakeup.notify()
        return future

    def shutdown(self, wait: bool = True, *, cancel_futures: bool = False) -> None:
        with self._wakeup:
            self._closing = True
            if cancel_futures:
                for future, _ in self._queue:
                    future.cancel()
                self._queue.clear()
            self._wakeup.notify()
        if wait:
            self._thread.join()

    def worker_pids(self) -> list[int]:
        """The process ids of the actors (for tests and diagnostics)."""
        return self._ray.get([actor.pid.remote() for actor in self._actors])

    # The dispatch thread: sends queued calls to idle actors and settles the futures.

    def _dispatch_loop(self) -> None:
        try:
            while self._send_queued():
                if self._in_flight:
                    ready, _ = self._ray.wait(list(self._in_flight), num_returns=1, timeout=0.1)
                    for ref in ready:
                        self._settle(ref)
        except BaseException as exc:  # e.g. Ray was shut down under us: fail every call, never hang
            self._break(f"the Ray executor stopped ({type(exc).__name__}: {exc})")
            for _, future in self._in_flight.values():
                future.set_exception(WorkerLost(self._broken))
            self._in_flight.clear()
        finally:
            self._kill_actors()

    def _kill_actors(self) -> None:
        for actor in self._actors:
            try:
                self._ray.kill(actor)
            except Exception:
                pass  # already gone with its Ray instance

    def _send_queued(self) -> bool:
        """Send queued calls to idle actors; False once shut down with nothing left to do."""
        with self._wakeup:
            if not self._queue and not self._in_flight:
                if self._closing:
                    return False
                self._wakeup.wait(0.1)
            while self._queue and self._idle:
                future, payload = self._queue.popleft()
                if future.set_running_or_notify_cancel():
                    actor = self._idle.popleft()
                    self._in_flight[actor.run.remote(payload)] = (actor, future)
        return True

    def _settle(self, ref: Any) -> None:
        actor, future = self._in_flight.pop(ref)
        exceptions = self._ray.exceptions
        try:
            status, value = pickle.loads(self._ray.get(ref))
        except (exceptions.RayActorError, exceptions.WorkerCrashedError) as exc:
            self._break(f"a Ray worker process died abruptly ({type(exc).__name__})")
            future.set_exception(WorkerLost(self._broken))
            return
        except Exception as exc:  # e.g. the result cannot be unpickled here
            status, value = "error", exc
        with self._wakeup:
            self._idle.append(actor)
        if status == "ok":
            future.set_result(value)
        else:
            future.set_exception(value)

    def _break(self, message: str) -> None:
        """Like a broken pool: calls not yet sent fail; calls running on live actors finish."""
        with self._wakeup:
            self._broken = message
            queued, self._queue = list(self._queue), collections.deque()
        for future, _ in queued:
            if future.set_running_or_notify_cancel():
                future.set_exception(WorkerLost(message))
