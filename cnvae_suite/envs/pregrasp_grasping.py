"""PreGraspGrasping: the positioning task followed by the paper's scripted top-down grasp."""
from __future__ import annotations

from typing import Any

import numpy as np

from cnvae_suite import portable_linalg as pl
from cnvae_suite.envs.planar_xy import GRIPPER_CLOSED, GRIPPER_OPEN
from cnvae_suite.envs.pregrasp_positioning import PreGraspPositioning
from cnvae_suite.envs.task_registry import register_task
from cnvae_suite.errors import CnvaeError


# How far below an object's top each gripper's grip site may close without its knuckles or palm
# touching the top (its collision geoms above the grip site: the 2F-140's inner knuckles from 66 mm,
# the 2F-85's from 40 mm), less a margin.
GRASP_REACH_BELOW_TOP_M = {"Robotiq140Gripper": 0.06, "Robotiq85Gripper": 0.03}


@register_task("PreGraspGrasping", gymnasium_id="cnvae_suite/PreGraspGrasping-v0", trial_hooks="planar")
class PreGraspGrasping(PreGraspPositioning):
    """Position with any method through ``step``, then call :meth:`grasp`.

    The grasp is the paper's: lower the gripper straight down by a predefined distance, close
    the fingers, lift straight up. The descent is set per object from its geometry: the grip
    site goes to ``grasp_depth_fraction`` of the object's height (at least ``min_grasp_height_m``
    above the table, at most ``max_grasp_below_top_m`` below the object's top).

    Success (strict): after the lift and a hold of ``hold_steps`` control steps the object's bottom
    is at least ``lift_success_m`` (50 mm) above the table, both finger pads touch it, and its own
    vertical axis passes within ``grasp_centre_tolerance_m`` (25 mm) of the gripper's approach axis;
    then, after a shake (``shake_m`` sideways and back along both table axes), it is still clear of
    the table and still touched by both pads. Hooking an edge with a finger, pinching a corner
    with the fingertips, or holding the object far off its centre does not count.

    Args (in addition to PreGraspPositioning's):
        lift_height_m: how far the gripper lifts after closing.
        lift_success_m: how high the object's bottom must end above the table.
        grasp_depth_fraction, min_grasp_height_m, max_grasp_below_top_m: the grasp height rule.
        hold_steps: control steps to hold the object in the air before checking.
        shake_m: how far the shake moves the held object (0: no shake).
        grasp_centre_tolerance_m: the largest distance between the object's axis and the approach axis.
    """

    def __init__(
        self,
        *args: Any,
        lift_height_m: float = 0.15,
        lift_success_m: float = 0.05,
        grasp_depth_fraction: float = 0.5,
        min_grasp_height_m: float = 0.02,
        max_grasp_below_top_m: float | None = None,
        hold_steps: int = 5,
        shake_m: float = 0.03,
        grasp_centre_tolerance_m: float = 0.025,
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
        self._max_grasp_below_top_m = max_grasp_below_top_m
        self.hold_steps = int(hold_steps)
        self.shake_m = float(shake_m)
        self.grasp_centre_tolerance_m = float(grasp_centre_tolerance_m)
        self.grasp_attempted = False
        self.grasp_succeeded = False
        super().__init__(*args, **kwargs)

    def _reset_internal(self) -> None:
        super()._reset_internal()
        self.grasp_attempted = False
        self.grasp_succeeded = False

    def _check_success(self) -> bool:
        return self.grasp_attempted and self.grasp_succeeded

    @property
    def max_grasp_below_top_m(self) -> float:
        """How far below the object's top the grip site may go: the gripper's own reach unless set."""
        if self._max_grasp_below_top_m is not None:
            return float(self._max_grasp_below_top_m)
        return GRASP_REACH_BELOW_TOP_M[self.robots[0].gripper_type["right"]]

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
        """Lower, close, lift, hold, shake, hold; returns the outcome (success, its parts, heights in metres)."""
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
        lifted, pads, centre_m = self.object_clear(), self.pads_touch_object(), self.object_centre_offset_m()
        if self.shake_m > 0:
            self._shake(target)
        held = self.object_clear() and self.pads_touch_object()
        centred = centre_m < self.grasp_centre_tolerance_m
        self.grasp_succeeded = bool(lifted and pads and centred and held)
        bottom_z = self.object_pos()[2] - self.object_geometry.bottom_offset_m
        return {
            "grasp_success": self.grasp_succeeded,
            "grasp_lifted": lifted,
            "grasp_pads_contact": pads,
            "grasp_centre_offset_m": centre_m,
            "grasp_centred": bool(centred),
            "grasp_held_after_shake": held,
            "pregrasp_error_m": pregrasp_error_m,
            "grasp_descent_m": self.grasp_descent_m(),
            "object_lift_m": float(bottom_z - self.table_top_z),
        }

    def object_clear(self) -> bool:
        """The object's bottom at least lift_success_m above the table."""
        bottom_z = self.object_pos()[2] - self.object_geometry.bottom_offset_m
        return bool(bottom_z - self.table_top_z >= self.lift_success_m)

    def pads_touch_object(self) -> bool:
        """Both finger pads touch the object (robosuite's grasp check)."""
        return bool(self._check_grasp(gripper=self.robots[0].gripper["right"], object_geoms=self.object_model))

    def object_centre_offset_m(self) -> float:
        """Distance (m) from the object's own vertical axis, at the grasp height, to the gripper's
        approach axis through the grip site (the object's origin is the point the task positions over)."""
        rotation = np.array(self.sim.data.body_xmat[self.object_body_id]).reshape(3, 3)
        centre = self.object_pos() + pl.matmul(rotation, np.array([0.0, 0.0, self.grasp_height_m()]))
        site_rotation = np.array(self.sim.data.site_xmat[self.grip_site_id]).reshape(3, 3)
        approach = site_rotation[:, 2]
        rel = centre - self.grip_site_pos()
        return pl.norm(rel - approach * pl.dot(rel, approach))

    def _shake(self, target: np.ndarray) -> None:
        """Move the held object shake_m sideways and back along both table axes."""
        base = target.copy()
        for dx, dy in ((1, 0), (-1, 0), (0, 1), (0, -1), (0, 0)):
            target[:2] = base[:2] + self.shake_m * np.array([dx, dy], float)
            self.controller.latch(target, self.controller.target_ori_world)
            self.advance(2)
        self.advance(self.hold_steps)

    def _move_target_z(self, target: np.ndarray, z: float, max_step_m: float, settle_steps: int) -> None:
        n_steps = int(np.ceil(abs(z - target[2]) / max_step_m))
        for z_step in np.linspace(target[2], z, n_steps + 1)[1:]:
            target[2] = z_step
            self.controller.latch(target, self.controller.target_ori_world)
            self.advance(1)
        self.advance(settle_steps)
