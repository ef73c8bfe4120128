"""Process-wide settings for headless runs: EGL rendering and quiet robosuite logs."""
from __future__ import annotations

import logging
import os


def configure_headless_rendering() -> None:
    """Render offscreen with EGL unless the user chose a backend, and silence robosuite's INFO logs."""
    os.environ.setdefault("MUJOCO_GL", "egl")
    os.environ.setdefault("PYOPENGL_PLATFORM", os.environ["MUJOCO_GL"])
    logging.getLogger("robosuite_logs").setLevel(logging.WARNING)
