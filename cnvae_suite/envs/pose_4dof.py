"""The POSE_4DOF composite controller: a 4-D action moves the gripper in x, y, z and yaw.

PLANAR_XY's rule on four axes. Action (4-D, in [-1, 1]): ``[dx, dy, dz, dyaw]``; each policy step
the target becomes the measured grip-site pose plus ``action * (max_step_m, max_step_m,
max_step_z_m, max_step_yaw)``; roll and pitch stay latched (straight down, the orientation latched
at reset). The xy step is taken in the gripper's own heading frame (the reset frame turned by the
measured yaw), so an action means the same image motion at every yaw: the camera turns with the
hand, and a latent P controller with one linear latent-to-action map W stays valid over the whole
yaw range (in the world frame the map would turn with the yaw, and at 90 degrees swap its axes).
At the reset yaw the frame is the world frame, so a 2-D PLANAR_XY action padded with zeros moves
the gripper exactly as PLANAR_XY does.

Measured (tests/test_4dof.py, cnvae-suite fourdof): see docs/fourdof.md.
"""
from __future__ import annotations

from typing import Any, Mapping

import numpy as np
from robosuite.controllers.composite.composite_controller import register_composite_controller

from cnvae_suite import portable_linalg as pl
from cnvae_suite.envs.planar_xy import PlanarXYController
from cnvae_suite.errors import CnvaeError

ACTION_SIZE = 4


def yaw_matrix(yaw_rad: float) -> np.ndarray:
    """Rotation (3x3) by ``yaw_rad`` about the world z axis."""
    c, s = np.cos(yaw_rad), np.sin(yaw_rad)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def yaw_between(rotation: np.ndarray, base: np.ndarray) -> float:
    """The yaw (rad, in (-pi, pi]) about world z that turns ``base`` into ``rotation`` (both 3x3, straight down)."""
    relative = pl.matmul(np.asarray(rotation, dtype=float).reshape(3, 3), np.asarray(base, dtype=float).reshape(3, 3).T)
    return float(np.arctan2(relative[1, 0], relative[0, 0]))


def action_scale(controller_configs: Mapping[str, Any] | None) -> np.ndarray | None:
    """Per action axis, what one unit of action moves (m, m, m, rad) under a POSE_4DOF config; None otherwise."""
    config = controller_configs or {}
    if config.get("type") != Pose4DoFController.name:
        return None
    specific = config.get("composite_controller_specific_configs") or {}
    xy = float(specific.get("max_step_m", Pose4DoFController.default_max_step_m))
    z = float(specific.get("max_step_z_m", Pose4DoFController.default_max_step_z_m))
    yaw = np.deg2rad(float(specific.get("max_step_yaw_deg", Pose4DoFController.default_max_step_yaw_deg)))
    return np.array([xy, xy, z, yaw])


@register_composite_controller
class Pose4DoFController(PlanarXYController):
    """Composite controller whose action is an x, y, z and yaw displacement of the gripper from where it is."""

    name = "POSE_4DOF"
    default_max_step_m = 0.02
    default_max_step_z_m = 0.01
    default_max_step_yaw_deg = 15.0
    config_keys = ("max_step_m", "max_step_z_m", "max_step_yaw_deg")  # its composite_controller_specific_configs

    def __init__(self, sim, robot_model, grippers):
        super().__init__(sim, robot_model, grippers)
        self.max_step_z_m = self.default_max_step_z_m
        self.max_step_yaw_rad = float(np.deg2rad(self.default_max_step_yaw_deg))
        # The straight-down orientation of the first latch after a reset: yaw is measured from it.
        self.base_ori_world: np.ndarray | None = None

    def _validate_composite_controller_specific_config(self) -> None:
        super()._validate_composite_controller_specific_config()
        config = self.composite_controller_specific_config or {}
        allowed = set(self.config_keys) | self.extra_config_keys()
        unknown = sorted(set(config) - allowed)
        if unknown:
            raise CnvaeError(f"{self.name} config has unknown keys {unknown}; allowed: {', '.join(sorted(allowed))}")
        max_step_z_m = float(config.get("max_step_z_m", self.default_max_step_z_m))
        if not 0.0 < max_step_z_m <= 0.05:
            raise CnvaeError(f"POSE_4DOF max_step_z_m={max_step_z_m} is out of range; allowed: (0, 0.05] metres")
        max_step_yaw_deg = float(config.get("max_step_yaw_deg", self.default_max_step_yaw_deg))
        if not 0.0 < max_step_yaw_deg <= 45.0:
            raise CnvaeError(f"POSE_4DOF max_step_yaw_deg={max_step_yaw_deg} is out of range; allowed: (0, 45] degrees")
        self.max_step_z_m = max_step_z_m
        self.max_step_yaw_rad = float(np.deg2rad(max_step_yaw_deg))

    def extra_config_keys(self) -> frozenset[str]:
        """Keys of composite_controller_specific_configs a subclass reads (the CNVAE_4DOF controller's)."""
        return frozenset()

    @property
    def action_scale(self) -> np.ndarray:
        """What one unit of each action axis moves: (m, m, m, rad)."""
        return np.array([self.max_step_m, self.max_step_m, self.max_step_z_m, self.max_step_yaw_rad])

    @property
    def action_limits(self) -> tuple[np.ndarray, np.ndarray]:
        return -np.ones(ACTION_SIZE), np.ones(ACTION_SIZE)

    def setup_action_split_idx(self) -> None:
        super().setup_action_split_idx()
        self._action_split_indexes[self.arm] = (0, ACTION_SIZE)

    def reset(self) -> None:
        super().reset()
        self.base_ori_world = None

    def latch(self, pos_world: np.ndarray, ori_world: np.ndarray) -> None:
        if self.base_ori_world is None:
            self.base_ori_world = np.array(ori_world, dtype=float).reshape(3, 3)
        super().latch(pos_world, ori_world)

    def measured_ori_world(self) -> np.ndarray:
        """World orientation (3x3) of the grip site (call after measured_pos_world, which refreshes the state)."""
        controller = self.part_controllers[self.arm]
        if self.refresh_part_state:
            return np.array(controller.ref_ori_mat).reshape(3, 3)
        return np.array(self.sim.data.site_xmat[self._site_id]).reshape(3, 3)

    def set_goal(self, all_action: np.ndarray) -> None:
        """Target = measured pose + clipped action * step sizes (xy in the heading frame); roll and pitch latched;
        z and yaw stay latched where their action is zero."""
        if self.target_pos_world is None:
            self._latch_current_pose()
        if not self.holding:
            action = np.clip(np.asarray(all_action, dtype=float)[:ACTION_SIZE], -1.0, 1.0)
            position = self.measured_pos_world()
            yaw = yaw_between(self.measured_ori_world(), self.base_ori_world)
            heading = yaw_matrix(yaw)[:2, :2]
            self.target_pos_world[:2] = position[:2] + pl.matmul(heading, action[:2] * self.max_step_m)
            # An axis whose action is exactly zero keeps its latched target, as PLANAR_XY keeps z
            # and orientation: re-anchoring z to the measured height at every step lets it sag over
            # random xy steps, latched it stays put (docs/history.md), so a 2-D policy padded with
            # zeros holds height and yaw as under PLANAR_XY.
            if action[2] != 0.0:
                self.target_pos_world[2] = position[2] + action[2] * self.max_step_z_m
            if action[3] != 0.0:
                self.target_ori_world = pl.matmul(yaw_matrix(yaw + action[3] * self.max_step_yaw_rad), self.base_ori_world)
        self._push_goals()
