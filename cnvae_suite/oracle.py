"""The scripted oracle: positions with the true object-relative position (the upper baseline)."""
from __future__ import annotations

import numpy as np


class OraclePolicy:
    """obs -> action moving the gripper by ``gain`` times the true error each step.

    Needs the privileged observable ``object_rel_xy`` (``use_object_obs=True``).
    """

    name = "oracle"

    def __init__(self, max_step_m: float, gain: float = 0.6, stop_tolerance_m: float = 0.0005) -> None:
        self.max_step_m = float(max_step_m)
        self.gain = float(gain)
        self.stop_tolerance_m = float(stop_tolerance_m)

    def reset(self) -> None:
        """No internal state."""

    def __call__(self, obs: dict) -> np.ndarray:
        error_xy = np.asarray(obs["object_rel_xy"], dtype=float)
        return np.clip(self.gain * error_xy / self.max_step_m, -1.0, 1.0)

    def done(self, obs: dict) -> bool:
        """Stop once the true error is below the stopping tolerance."""
        return float(np.linalg.norm(obs["object_rel_xy"])) < self.stop_tolerance_m
