"""The scripted oracle: positions with the true object-relative position (the upper baseline)."""
from __future__ import annotations

import numpy as np

from cnvae_suite import portable_linalg as pl
from cnvae_suite.envs.planar_xy import scale_into_action_box


class OraclePolicy:
    """obs -> action sending the gripper ``gain`` times the true error each step.

    Needs the privileged observable ``object_rel_xy`` (``use_object_obs=True``). PLANAR_XY sends
    the gripper the action's displacement from where it is, so gain 1 aims straight at the object
    (at most ``max_step_m`` per step, direction kept).
    """

    name = "oracle"

    def __init__(self, max_step_m: float, gain: float = 1.0, stop_tolerance_m: float = 0.0005,
                 key: str = "object_rel_xy") -> None:
        self.max_step_m = float(max_step_m)
        self.gain = float(gain)
        self.stop_tolerance_m = float(stop_tolerance_m)
        self.key = key  # "object_rel_xy_seen": the pixel ceiling, the true centre as the image shows it

    def reset(self) -> None:
        """No internal state."""

    def __call__(self, obs: dict) -> np.ndarray:
        error_xy = np.asarray(obs[self.key], dtype=float)
        return scale_into_action_box(self.gain * error_xy / self.max_step_m)

    def done(self, obs: dict) -> bool:
        """Stop once the error it reads is below the stopping tolerance."""
        return pl.norm(obs[self.key]) < self.stop_tolerance_m


class Oracle4DoFPolicy:
    """obs -> 4-D POSE_4DOF action sending the gripper ``gain`` times the true pose error each step.

    Needs the privileged observable ``object_rel_pose`` of PreGrasp4DoF (x, y in the heading frame,
    height error, yaw error mod 180 degrees). ``axes`` limits it to some action axes, the others
    held: ``(0, 1)`` is xy-only positioning in the 4-DoF task. ``action_scale``: what one action
    unit moves per axis (m, m, m, rad), the controller's.
    """

    name = "oracle.4dof"

    def __init__(self, action_scale, gain: float = 1.0, axes=(0, 1, 2, 3),
                 stop_tolerance=(0.0005, 0.0005, 0.0005, 0.0035)) -> None:
        self.action_scale = np.asarray(action_scale, dtype=float)
        self.gain = float(gain)
        self.mask = np.isin(np.arange(4), axes).astype(float)
        self.stop_tolerance = np.asarray(stop_tolerance, dtype=float)

    def reset(self) -> None:
        """No internal state."""

    def __call__(self, obs: dict) -> np.ndarray:
        error = np.asarray(obs["object_rel_pose"], dtype=float)
        return scale_into_action_box(self.mask * self.gain * error / self.action_scale)

    def done(self, obs: dict) -> bool:
        """Stop once the true error on every driven axis is below its tolerance (0.5 mm, 0.2 degrees)."""
        error = np.abs(np.asarray(obs["object_rel_pose"], dtype=float)) * self.mask
        return bool(np.all(error < self.stop_tolerance))
