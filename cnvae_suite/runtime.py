"""Process-wide settings: one numeric thread, EGL rendering and a quiet robosuite log."""
from __future__ import annotations

import contextlib
import logging
import os
import sys
from typing import Iterator, Mapping

import threadpoolctl

# Every process that computes a number (the command, spawned workers, Ray actors) runs its
# numeric libraries on this many threads. numpy's OpenBLAS gives other low digits with 1 thread
# than with 2 or more (an oracle trial's final error differs in its last digits), which then move
# rendered pixels, data sets and models; a fixed count makes a row the same on every executor,
# worker count and core count. Torch's intra-op threads follow OpenMP's; training sets its own
# (TrainConfig.num_threads, recorded in the checkpoint).
NUMERIC_THREADS = 1
THREAD_ENV_VARS = ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS", "BLIS_NUM_THREADS",
                   "VECLIB_MAXIMUM_THREADS", "NUMEXPR_NUM_THREADS")

# robosuite's log lines that say nothing about a cnvae-suite run: its import-time notices (no
# private macro file, optional robosuite_models and mink not installed) and one INFO line per
# controller config loaded (one per env built). Every other robosuite warning still shows.
ROBOSUITE_NOISE = (
    "No private macro file found",
    "It is recommended to use a private macro file",
    "To setup, run: python",
    "Could not import robosuite_models",
    "Could not load the mink-based whole-body IK",
    "Loading controller configuration from",
)


class RobosuiteNoiseFilter(logging.Filter):
    """Drops the records of ROBOSUITE_NOISE from the ``robosuite_logs`` logger."""

    def filter(self, record: logging.LogRecord) -> bool:
        message = str(record.msg)
        return not any(message.startswith(prefix) for prefix in ROBOSUITE_NOISE)


def configure_headless_rendering() -> None:
    """Render offscreen with EGL unless the user chose a backend, and filter robosuite's noise.

    Must run before robosuite is first imported (cnvae_suite/__init__.py calls it first), since the
    notices are logged at import time. The filter sits on the logger, so robosuite resetting the
    logger's level keeps it.
    """
    os.environ.setdefault("MUJOCO_GL", "egl")
    os.environ.setdefault("PYOPENGL_PLATFORM", os.environ["MUJOCO_GL"])
    logger = logging.getLogger("robosuite_logs")
    if not any(isinstance(f, RobosuiteNoiseFilter) for f in logger.filters):
        logger.addFilter(RobosuiteNoiseFilter())


def load_triton_before_rendering() -> None:
    """Import triton, where torch's CUDA build brought it, before anything renders.

    Why: rendering with EGL on Mesa's llvmpipe loads Mesa's libLLVM; triton's libtriton carries its
    own copy of LLVM, and when it loads later its static initialisers bind to Mesa's already loaded
    LLVM symbols and corrupt the heap. torch imports triton lazily (an optimizer's first step
    imports torch._dynamo, which imports triton), so with torch's CUDA build the smoke benchmark
    died with a segmentation fault in its first LBFGS after a render. Loaded first, triton keeps
    its own symbols. Nothing is imported where triton is not installed (torch's CPU build).
    """
    import importlib.util

    if "triton" in sys.modules or importlib.util.find_spec("triton") is None:
        return
    try:
        import triton  # noqa: F401
    except Exception:  # a triton that does not import: torch meets the same error where it needs it
        pass


def route_mujoco_warnings() -> None:
    """MuJoCo's warnings (e.g. "Nan, Inf or huge value in QACC", an unstable step in a scripted grasp) to stderr as
    one ``[mujoco]`` line each, instead of stdout and a MUJOCO_LOG.TXT in the working directory; inside a trial
    (mujoco_warnings_of) the line names the trial and the warning is counted."""
    import mujoco

    mujoco.set_mju_user_warning(_on_mujoco_warning)


# MuJoCo's warnings during a trial: the runner counts them around each trial in the process that runs it
# (bench/engine/runner.py), puts the count in that trial's row (MUJOCO_WARNINGS_FIELD, only where there is
# one, so a clean trial's row stays as it was), prints one summary line at the end of the run and records
# the trials here, where every sidecar of the command reads them (provenance.run_metadata).
MUJOCO_WARNINGS_FIELD = "mujoco_warnings"
_TRIAL_WARNINGS: "tuple[str, list[str]] | None" = None  # (trial id, its messages) of the trial running here
_WARNED_TRIALS: dict[str, dict[str, int]] = {}  # method -> trial id -> warnings, of this command's trial runs


def _on_mujoco_warning(message: str) -> None:
    text = message.strip()
    if _TRIAL_WARNINGS is None:
        print(f"[mujoco] {text}", file=sys.stderr)
        return
    _TRIAL_WARNINGS[1].append(text)  # counted: the run's one summary line names the trials


@contextlib.contextmanager
def mujoco_warnings_of(trial_id: str) -> Iterator[list[str]]:
    """Collect the MuJoCo warnings this process raises during the block (one trial): yields their messages,
    a list filled as they come."""
    global _TRIAL_WARNINGS
    outer, messages = _TRIAL_WARNINGS, []
    _TRIAL_WARNINGS = (str(trial_id), messages)
    try:
        yield messages
    finally:
        _TRIAL_WARNINGS = outer


def record_mujoco_warnings(method: str, counts: Mapping[str, int]) -> None:
    """Note `method`'s trials with MuJoCo warnings (trial id -> count) for this command's sidecars."""
    if counts:
        _WARNED_TRIALS.setdefault(method, {}).update({str(k): int(v) for k, v in counts.items()})


def mujoco_warning_record() -> dict[str, dict[str, int]]:
    """The trials of this command's runs with MuJoCo warnings, method -> trial id -> count (sorted); {} for none."""
    return {method: dict(sorted(trials.items())) for method, trials in sorted(_WARNED_TRIALS.items()) if trials}


def clear_mujoco_warning_record() -> None:
    """Forget the trials recorded so far (cli.main does, once per command)."""
    _WARNED_TRIALS.clear()


def pin_numeric_threads() -> None:
    """Run BLAS and OpenMP on NUMERIC_THREADS threads in this process and every process it starts.

    The environment variables reach libraries loaded later and child processes (spawned workers
    inherit them; a user's exported OMP_NUM_THREADS is overridden on purpose, since the numbers
    must not depend on it); threadpoolctl resets the pools of libraries already loaded (numpy
    imported before cnvae_suite, torch). cnvae_suite/__init__.py calls it before anything else.
    """
    for name in THREAD_ENV_VARS:
        os.environ[name] = str(NUMERIC_THREADS)
    threadpoolctl.threadpool_limits(limits=NUMERIC_THREADS)  # torch's OpenMP pool included


def torch_cpu_capability() -> str | None:
    """The instruction set torch's kernels run on in this process (None before torch is imported).

    A sidecar records it: torch takes AVX-512 kernels (and AVX512-BF16 / AMX for the bf16 training)
    where the CPU has them and AVX2 ones where not, with other low digits, so the same seeded
    training ends in other weights on such machines. Capping torch at AVX2 would make them agree
    but makes the default bf16 training many times slower (no bf16 instructions; docs/history.md),
    so it is not capped; tables say which kernels made them.
    """
    torch = sys.modules.get("torch")
    return None if torch is None else str(torch.backends.cpu.get_cpu_capability())


def numpy_blas() -> dict[str, str | None]:
    """numpy's BLAS library, its version and the kernel it picked for this processor (its core type).

    A sidecar records it: OpenBLAS picks its kernels per processor (``OPENBLAS_CORETYPE`` forces
    one), and they give other low digits. The project's own small products avoid BLAS
    (cnvae_suite.portable_linalg), so the data and rows should not depend on this; the record lets
    a reader check that when two machines disagree.
    """
    import numpy  # noqa: F401  (threadpoolctl lists only libraries already loaded)

    for pool in threadpoolctl.threadpool_info():
        if pool.get("user_api") == "blas" and "numpy" in str(pool.get("filepath", "")):
            return {"library": pool.get("internal_api"), "version": pool.get("version"),
                    "core_type": pool.get("architecture")}
    return {"library": None, "version": None, "core_type": None}
