"""Process-wide settings for headless runs: EGL rendering and a quiet robosuite log."""
from __future__ import annotations

import logging
import os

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
