"""PreGraspGrasping: the positioning task followed by the paper's scripted top-down grasp."""
from __future__ import annotations

from typing import Any

import numpy as np

from cnvae_suite.envs.planar_xy import GRIPPER_CLOSED, GRIPPER_OPEN
from cnvae_suite.envs.pregrasp_positioning import PreGraspPositioning
from cnvae_suite.errors import CnvaeError


class PreGraspGrasping(PreGraspPositioning):
    """Position with any method through ``step``, then call :meth:`grasp`.

    The grasp is the paper's: lower the gripper straight down by a predefined distance, close
    the fingers, lift straight up. The descent is set per object from its geometry: the grip
    site goes to ``grasp_depth_fraction`` of the object's height (at least ``min_grasp_height_m``
    above the table, at most ``max_grasp_below_top_m`` below the object's top).

    Success: after the lift and a hold of ``hold_steps`` control steps, the object's bottom is at
    least ``lift_success_m`` (50 mm) above the table and the object is still between the fingers
    (planar distance to the grip site below ``success_threshold_m``).

    Args (in addition to PreGraspPositioning's):
        lift_height_m: how far the gripper lifts after closing.
        lift_success_m: how high the object's bottom must end above the table.
        grasp_depth_fraction, min_grasp_height_m, max_grasp_below_top_m: the grasp height rule.
        hold_steps: control steps to hold the object in the air before checking.
    """

    def __init__(
        self,
        *args: Any,
        lift_height_m: float = 0.15,
        lift_success_m: float = 0.05,
        grasp_depth_fraction: float = 0.5,
        min_grasp_height_m: float = 0.02,
        max_grasp_below_top_m: float = 0.06,
        hold_steps: int = 5,
        **kwargs: Any,
    ) -> None:
        if not 0.0 < lift_success_m < lift_height_m <= 0.3:
            raise CnvaeError(
                f"lift_success_m={lift_success_m}, lift_height_m={lift_height_m} are invalid; "
                "need 0 < lift_success_m < lift_height_m <= 0.3 m"
            )
        self.lift_height_m = float(lift_height_m)
        self.lift_success_m = float(lift_success_m)
        self.grasp_depth_fraction = float(grasp_depth_fraction)
        self.min_grasp_height_m = float(min_grasp_height_m)
        self.max_grasp_below_top_m = float(max_grasp_below_top_m)
        self.hold_steps = int(hold_steps)
        self.grasp_attempted = False
        super().__init__(*args, **kwargs)

    def _reset_internal(self) -> None:
        super()._reset_internal()
        self.grasp_attempted = False

    def _check_success(self) -> bool:
        return self.grasp_attempted and self.object_lifted()

    def object_lifted(self) -> bool:
        """Object clear of the table by lift_success_m and still between the fingers."""
        bottom_z = self.object_pos()[2] - self.object_geometry.bottom_offset_m
        clear = bottom_z - self.table_top_z >= self.lift_success_m
        return bool(clear and self.pregrasp_error_m() < self.success_threshold_m)

    def grasp_height_m(self) -> float:
        """Grip-site height above the table at which the fingers close (m)."""
        height = self.object_geometry.height_m
        z = max(self.grasp_depth_fraction * height, height - self.max_grasp_below_top_m)
        return float(max(z, self.min_grasp_height_m))

    def grasp_descent_m(self) -> float:
        """The predefined distance the gripper descends from the working height (m)."""
        return self.working_height_m - self.grasp_height_m()

    def task_info(self) -> dict[str, Any]:
        info = super().task_info()
        info["pregrasp_success"] = bool(self.pregrasp_error_m() < self.success_threshold_m)
        info["success"] = self._check_success()
        return info

    def grasp(self, max_step_m: float = 0.02) -> dict[str, Any]:
        """Lower, close, lift, hold; returns the outcome (success, heights in metres)."""
        controller = self.controller
        self.grasp_attempted = True
        pregrasp_error_m = self.pregrasp_error_m()
        target = np.array(controller.target_pos_world, dtype=float)
        target[:2] = self.grip_site_pos()[:2]  # grasp where the gripper is, not where it was heading
        controller.gripper_command = GRIPPER_OPEN
        grasp_z = self.table_top_z + self.grasp_height_m()
        # Control steps at 10 Hz: 0.4 s to settle at the bottom, 0.8 s for the fingers to close.
        self._move_target_z(target, grasp_z, max_step_m, settle_steps=4)
        controller.gripper_command = GRIPPER_CLOSED
        controller.latch(target, controller.target_ori_world)
        self.advance(8)
        self._move_target_z(target, grasp_z + self.lift_height_m, max_step_m, settle_steps=self.hold_steps)
        bottom_z = self.object_pos()[2] - self.object_geometry.bottom_offset_m
        return {
            "grasp_success": self.object_lifted(),
            "pregrasp_error_m": pregrasp_error_m,
            "grasp_descent_m": self.grasp_descent_m(),
            "object_lift_m": float(bottom_z - self.table_top_z),
        }

    def _move_target_z(self, target: np.ndarray, z: float, max_step_m: float, settle_steps: int) -> None:
        n_steps = int(np.ceil(abs(z - target[2]) / max_step_m))
        for z_step in np.linspace(target[2], z, n_steps + 1)[1:]:
            target[2] = z_step
            self.controller.latch(target, self.controller.target_ori_world)
            self.advance(1)
        self.advance(settle_steps)
