"""Toy trial functions for the harness tests: pure Python, importable by spawned workers.

Spawned workers inherit the parent's sys.path, and tests/test_trials.py puts this folder on it,
so `import trial_fns` works in every worker without a conftest or a tests package.
"""
from __future__ import annotations

import os
import time

import numpy as np

from cnvae_suite.bench.engine.manifest import TrialSpec

# Per-process settings, set by `configure` (the worker_init of these tests).
_FAIL_AT: str | None = None
_DIE_AT: str | None = None
_DELAY_S = 0.0


def configure(fail_at: str | None = None, die_at: str | None = None, delay_s: float = 0.0) -> None:
    """worker_init: make the trial `fail_at` raise, the trial `die_at` kill its process, each trial sleep."""
    global _FAIL_AT, _DIE_AT, _DELAY_S
    _FAIL_AT, _DIE_AT, _DELAY_S = fail_at, die_at, delay_s


def toy_trial(spec: TrialSpec) -> dict:
    """A trial determined by its spec alone: error grows with the start offset, plus seeded noise."""
    if spec.trial_id == _DIE_AT:
        os._exit(3)  # a kill: no cleanup, no exception
    if spec.trial_id == _FAIL_AT:
        raise ValueError("toy simulator exploded")
    if _DELAY_S:
        time.sleep(_DELAY_S)
    rng = np.random.default_rng(spec.seed)
    x_m, y_m = spec.start_offset_xy_m
    final_error_m = 0.5 * float(np.hypot(x_m, y_m)) + 0.01 * float(rng.random())
    return {
        "success": final_error_m < 0.07,
        "final_error_m": final_error_m,
        "steps": int(rng.integers(10, 100)),
        "numpy_scalar": np.float32(0.25),  # numpy scalars must survive the store
    }


UNSTABLE_XML = '<mujoco><worldbody><body><joint/><geom size="1"/></body></worldbody></mujoco>'


def unstable_trial(spec: TrialSpec) -> dict:
    """toy_trial, whose trial number i (the id's last part) first makes i % 3 unstable MuJoCo steps:
    each a huge force on a fresh model, so MuJoCo warns "Nan, Inf or huge value in QACC" once."""
    import mujoco

    for _ in range(int(spec.trial_id.rsplit("/", 1)[-1]) % 3):
        model = mujoco.MjModel.from_xml_string(UNSTABLE_XML)
        data = mujoco.MjData(model)
        data.qfrc_applied[0] = 1e300
        mujoco.mj_step(model, data)
    return toy_trial(spec)


def announce_pid(folder: str) -> None:
    """worker_init: write this worker's pid as an empty file named by it into `folder`."""
    open(os.path.join(folder, str(os.getpid())), "w").close()


def slow_trial(spec: TrialSpec) -> dict:
    """A trial that takes a minute: long enough to kill its run while it is going."""
    time.sleep(60)
    return {"success": True}


def not_a_dict_trial(spec: TrialSpec) -> list:
    """A buggy trial function: returns the wrong type."""
    return [spec.trial_id]


def failing_init() -> None:
    """A worker_init whose set-up fails, like a missing checkpoint."""
    raise FileNotFoundError("checkpoint runs/cnvae.pt not found")


def uniform_offset(rng: np.random.Generator) -> tuple[float, float]:
    """Start offsets uniform in a 0.2 m square around the target."""
    x_m, y_m = rng.uniform(-0.1, 0.1, size=2)
    return float(x_m), float(y_m)
