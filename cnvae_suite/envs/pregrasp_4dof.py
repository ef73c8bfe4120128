"""PreGrasp4DoF: reach the pre-grasp pose in x, y, z and yaw, then grasp across the object's narrow side."""
from __future__ import annotations

from importlib import resources
from typing import Any, Sequence

import mujoco
import numpy as np

from cnvae_suite import portable_linalg as pl
from cnvae_suite.envs.kinematics import solve_site_pose
from cnvae_suite.envs.pose_4dof import Pose4DoFController, yaw_between, yaw_matrix
from cnvae_suite.envs.pregrasp_grasping import PreGraspGrasping
from cnvae_suite.envs.pregrasp_positioning import SHAPING_DISTANCE_M, normalised_env_kwargs
from cnvae_suite.envs.task_registry import register_task
from cnvae_suite.errors import CnvaeError

ENV_NAME = "PreGrasp4DoF"
SHAPING_YAW_DEG = 30.0  # the shaped reward counts 30 degrees of yaw error like 50 mm of position error
# Recorded beside PreGraspPositioning's keywords (envs.factory.RECORDED_KWARGS): what fixes the
# start distribution and success of this task.
RECORDED_4DOF_KWARGS = ("yaw_range_deg", "start_height_range_m", "success_yaw_deg", "success_height_m")


def default_4dof_controller_config() -> dict:
    """The packaged POSE_4DOF controller config (controllers/pose_4dof.json), loaded by robosuite."""
    from robosuite.controllers import load_composite_controller_config

    path = resources.files("cnvae_suite.controller_configs").joinpath("pose_4dof.json")
    return load_composite_controller_config(controller=str(path))


def wrap_half_turn(angle_rad: float | np.ndarray) -> float | np.ndarray:
    """An angle wrapped into [-pi/2, pi/2): the 2F-140 is symmetric under a half turn about its axis."""
    return (np.asarray(angle_rad) + np.pi / 2) % np.pi - np.pi / 2


@register_task(ENV_NAME, gymnasium_id=f"cnvae_suite/{ENV_NAME}-v0", trial_hooks="pose_4dof")
class PreGrasp4DoF(PreGraspGrasping):
    """PreGraspGrasping in four dimensions: the object stands at a random yaw and the gripper starts
    at a random height; the policy must bring the gripper over the object at the working height,
    turned so that the fingers close across the object's narrow side (its x axis), then may grasp.

    The target is defined mod 180 degrees of yaw (the gripper is symmetric under a half turn), and
    the start yaw offset is drawn in [-yaw_range_deg, yaw_range_deg): with the default 90 every
    object yaw occurs, and the nearest target yaw is never more than 90 degrees away. Errors are
    reported in the gripper's heading frame (the POSE_4DOF action frame): ``object_rel_pose`` =
    (object x, object y relative to the pre-grasp point in that frame (m), height error (m, > 0: go
    up), yaw error (rad, in [-pi/2, pi/2), > 0: turn counter-clockwise)). A gripper move of
    ``object_rel_pose`` reaches the pre-grasp pose.

    The grasp (``grasp()``) lowers by the per-object predefined distance from where the gripper
    is, as the paper's does, so a height error carries into the grasp.

    Success (``info["pregrasp_success"]``): planar error below ``success_threshold_m``, |yaw error|
    below ``success_yaw_deg`` and |height error| below ``success_height_m``; after ``grasp()``,
    ``info["success"]`` is the grasp's. An object whose spec says ``yaw_symmetric`` (the cans) has
    no grasp yaw: any yaw grasps it and none shows from above, so its yaw is not scored
    (``info["yaw_scored"]`` is false; the yaw error is still reported).

    Args (in addition to PreGraspGrasping's):
        yaw_range_deg: the object's start yaw offset from the grasp-aligned yaw is uniform in
            [-yaw_range_deg, yaw_range_deg).
        start_height_range_m: (low, high) start height offset from ``working_height_m``, uniform.
            Default (-0.02, 0.06): mostly from above, as a gripper approaches; lower, the 21 cm
            cracker box fits fully in view in hardly any of the start annulus (docs/history.md).
        success_yaw_deg, success_height_m: the pose success thresholds. 15 degrees: the cracker
            box (66 x 160 mm footprint) spans 66 cos(a) + 160 sin(a) <= 140 mm only below 22 degrees.
        start_yaw_deg, start_height_m: fixed start values for every reset instead of random ones.
        controller_configs: default ``controllers/pose_4dof.json`` (POSE_4DOF).
    """

    def __init__(
        self,
        *args: Any,
        yaw_range_deg: float = 90.0,
        start_height_range_m: tuple[float, float] = (-0.02, 0.06),
        success_yaw_deg: float = 15.0,
        success_height_m: float = 0.02,
        start_yaw_deg: float | None = None,
        start_height_m: float | None = None,
        controller_configs: dict | None = None,
        **kwargs: Any,
    ) -> None:
        if not 0.0 <= float(yaw_range_deg) <= 90.0:
            raise CnvaeError(f"yaw_range_deg={yaw_range_deg} is out of range; allowed: 0 to 90 degrees (the target is mod 180)")
        low, high = (float(v) for v in start_height_range_m)
        if not -0.1 <= low <= high <= 0.1:
            raise CnvaeError(f"start_height_range_m={tuple(start_height_range_m)} is invalid; need -0.1 <= low <= high <= 0.1 m")
        if not 0.0 < float(success_yaw_deg) <= 90.0 or not 0.0 < float(success_height_m) <= 0.1:
            raise CnvaeError(f"success_yaw_deg={success_yaw_deg}, success_height_m={success_height_m} are out of range; "
                             "allowed: (0, 90] degrees and (0, 0.1] m")
        self.yaw_range_deg = float(yaw_range_deg)
        self.start_height_range_m = (low, high)
        self.success_yaw_deg = float(success_yaw_deg)
        self.success_height_m = float(success_height_m)
        self.fixed_start_yaw_deg = None if start_yaw_deg is None else float(start_yaw_deg)
        self.fixed_start_height_m = None if start_height_m is None else float(start_height_m)
        self._pending_yaw_deg: float | None = None
        self._pending_height_m: float | None = None
        self.start_yaw_offset_rad = 0.0
        self.start_height_offset_m = 0.0
        self.aligned_yaw_world_rad = 0.0
        if controller_configs is None:
            controller_configs = default_4dof_controller_config()
        super().__init__(*args, controller_configs=controller_configs, **kwargs)
        if not isinstance(self.controller, Pose4DoFController):
            raise CnvaeError(f"{ENV_NAME} needs a POSE_4DOF controller config (controllers/pose_4dof.json), got "
                             f"{type(self.controller).__name__}")

    # --- the record ---------------------------------------------------------------------------------
    def env_meta(self) -> dict[str, Any]:
        meta = super().env_meta()
        meta["env_kwargs"].update(normalised_env_kwargs({name: getattr(self, name) for name in RECORDED_4DOF_KWARGS}))
        return meta

    # --- success ----------------------------------------------------------------------------------------
    @property
    def yaw_scored(self) -> bool:
        """Whether the object's yaw counts: not for a ``yaw_symmetric`` one (a can), which any yaw grasps."""
        return not self.object_spec.yaw_symmetric

    def pose_success(self) -> bool:
        """Planar, yaw (where :attr:`yaw_scored`) and height errors all below their thresholds."""
        return bool(self.pregrasp_error_m() < self.success_threshold_m
                    and (not self.yaw_scored or abs(np.rad2deg(self.yaw_error_rad())) < self.success_yaw_deg)
                    and abs(self.height_error_m()) < self.success_height_m)

    def shaped_distance(self) -> float:
        """The shaped reward's distance: the xy and height error together in units of SHAPING_DISTANCE_M, plus
        the yaw error in units of SHAPING_YAW_DEG where :attr:`yaw_scored`."""
        position = float(np.hypot(self.pregrasp_error_m(), self.height_error_m())) / SHAPING_DISTANCE_M
        return position + (abs(np.rad2deg(self.yaw_error_rad())) / SHAPING_YAW_DEG if self.yaw_scored else 0.0)

    # --- state queries --------------------------------------------------------------------------------
    def grip_yaw_rad(self) -> float:
        """Yaw of the gripper from its reset (home) orientation, rad, in (-pi, pi]."""
        return yaw_between(self.sim.data.site_xmat[self.grip_site_id], self.home_rot_world)

    def object_yaw_world_rad(self) -> float:
        w, x, y, z = self.sim.data.body_xquat[self.object_body_id]
        return float(np.arctan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z)))

    def yaw_error_rad(self) -> float:
        """The turn (rad, in [-pi/2, pi/2)) that makes the fingers close along the object's narrow side."""
        return float(wrap_half_turn(self.object_yaw_world_rad() - self.aligned_yaw_world_rad - self.grip_yaw_rad()))

    def height_error_m(self) -> float:
        """Working height minus the grip site's height above the table (m; > 0: the gripper must go up)."""
        return float(self.working_height_m - (self.grip_site_pos()[2] - self.table_top_z))

    def object_rel_pose(self) -> np.ndarray:
        """(x, y in the gripper's heading frame (m), height error (m), yaw error (rad)): the move that reaches the pre-grasp pose."""
        rel_hand = pl.matmul(yaw_matrix(-self.grip_yaw_rad())[:2, :2], self.object_rel_xy())
        return np.array([rel_hand[0], rel_hand[1], self.height_error_m(), self.yaw_error_rad()])

    def controlled_pose(self) -> np.ndarray:
        """What the POSE_4DOF action moves: grip-site x, y, z (world, m) and yaw from home (rad)."""
        return np.concatenate([self.grip_site_pos(), [self.grip_yaw_rad()]])

    def task_info(self) -> dict[str, Any]:
        info = super().task_info()
        info["object_rel_pose"] = self.object_rel_pose()
        info["yaw_error_deg"] = float(np.rad2deg(self.yaw_error_rad()))
        info["yaw_scored"] = self.yaw_scored
        info["height_error_m"] = self.height_error_m()
        info["pregrasp_success"] = self.pose_success()
        return info

    def _setup_observables(self) -> dict:
        observables = super()._setup_observables()
        if self.use_object_obs:
            observables["object_rel_pose"] = self._object_observable("object_rel_pose", self.object_rel_pose)
        return observables

    # --- reset --------------------------------------------------------------------------------------------
    def reset(self, start_offset_xy_m: Sequence[float] | None = None, start_yaw_deg: float | None = None,
              start_height_m: float | None = None):
        """Reset; the object starts at ``start_offset_xy_m`` from the target place, turned by
        ``start_yaw_deg`` from the grasp-aligned yaw, and the gripper ``start_height_m`` above the
        working height (each sampled when not given)."""
        self._pending_yaw_deg = None if start_yaw_deg is None else float(start_yaw_deg)
        self._pending_height_m = None if start_height_m is None else float(start_height_m)
        return super().reset(start_offset_xy_m)

    def sample_start_yaw_height(self, rng: np.random.Generator) -> tuple[float, float]:
        """(yaw offset in degrees, height offset in metres) of a random start."""
        yaw_deg = float(rng.uniform(-self.yaw_range_deg, self.yaw_range_deg))
        return yaw_deg, float(rng.uniform(*self.start_height_range_m))

    def _reset_internal(self) -> None:
        yaw_deg, height_m = self._pending_yaw_deg, self._pending_height_m
        if yaw_deg is None or height_m is None:
            sampled = self.sample_start_yaw_height(self.rng)
            yaw_deg = yaw_deg if yaw_deg is not None else self.fixed_start_yaw_deg if self.fixed_start_yaw_deg is not None else sampled[0]
            height_m = height_m if height_m is not None else self.fixed_start_height_m if self.fixed_start_height_m is not None else sampled[1]
        self.start_yaw_offset_rad = float(np.deg2rad(yaw_deg))
        self.start_height_offset_m = float(height_m)
        super()._reset_internal()  # home pose, start offset (in view at the start height), object turned
        self._go_to_start_height()

    def object_in_view(self, offset_xy_m: Sequence[float], margin_px: float = 1.0, height_offset_m: float | None = None) -> bool:
        """Whether the object at this offset (the gripper's heading frame) projects fully into the
        image with the gripper ``height_offset_m`` above the working height (default: the start's)."""
        dz = self.start_height_offset_m if height_offset_m is None else float(height_offset_m)
        table_top_z = self.table_top_z
        try:  # the camera dz higher sees what it would see with the table dz lower
            self.table_top_z = table_top_z - dz
            return super().object_in_view(offset_xy_m, margin_px)
        finally:
            self.table_top_z = table_top_z

    def _object_quat(self) -> np.ndarray:
        closing = self._finger_closing_axis_xy()
        self.aligned_yaw_world_rad = float(np.arctan2(closing[1], closing[0]))
        yaw = self.aligned_yaw_world_rad + self.start_yaw_offset_rad
        return np.array([np.cos(yaw / 2), 0.0, 0.0, np.sin(yaw / 2)])

    def _go_to_start_height(self) -> None:
        """Put the arm straight down at the start height above the home point and latch it there."""
        if self.start_height_offset_m == 0.0:
            return
        model, data = self.sim.model._model, self.sim.data._data
        target = self.home_pos_world + np.array([0.0, 0.0, self.start_height_offset_m])
        qpos = solve_site_pose(model, data, self.grip_site_id, self.arm_qpos_indexes, self.arm_dof_indexes,
                               target, self.home_rot_world)
        data.qpos[self.arm_qpos_indexes] = qpos
        data.qvel[self.arm_dof_indexes] = 0.0
        mujoco.mj_forward(model, data)
        self.controller.latch(np.array(data.site_xpos[self.grip_site_id]), self.home_rot_world)

    # --- grasp ------------------------------------------------------------------------------------------
    def grasp_height_m(self) -> float:
        """Grip-site height above the table where the fingers close: the predefined descent from where the gripper is."""
        return float(self.grip_site_pos()[2] - self.table_top_z - self.grasp_descent_m())

    def grasp_descent_m(self) -> float:
        return self.working_height_m - PreGraspGrasping.grasp_height_m(self)
