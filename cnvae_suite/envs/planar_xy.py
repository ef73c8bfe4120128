"""The PLANAR_XY composite controller: a 2-D action moves the gripper in the table plane.

robosuite's OSC in delta mode re-anchors its goal to the achieved pose every step, so zero z and
rotation deltas let height and orientation drift over random steps (docs/history.md,
shared/docs/robosuite_notes.md). This controller keeps an absolute world-frame target instead:
z and orientation are latched at reset, and each action only moves the xy target by at most
``max_step_m`` per control step. The OSC part controller underneath runs in absolute mode.

Action (2-D, in [-1, 1]): ``[dx, dy]``; the xy target moves by ``action * max_step_m`` metres.
The gripper is not part of the action: it is held at ``gripper_command`` (open by default), which a
scripted phase such as the grasp sets directly.
"""
from __future__ import annotations

import numpy as np
from robosuite.controllers.composite.composite_controller import (
    CompositeController,
    register_composite_controller,
)
from scipy.spatial.transform import Rotation

from cnvae_suite.errors import CnvaeError

GRIPPER_OPEN = -1.0
GRIPPER_CLOSED = 1.0


def scale_into_action_box(u: np.ndarray) -> np.ndarray:
    """u scaled down (direction kept) until every component lies in [-1, 1]."""
    u = np.asarray(u, dtype=float)
    largest = float(np.max(np.abs(u))) if u.size else 0.0
    return u / largest if largest > 1.0 else u.copy()


@register_composite_controller
class PlanarXYController(CompositeController):
    """Composite controller whose action is an xy displacement of the gripper from where it is."""

    name = "PLANAR_XY"

    def __init__(self, sim, robot_model, grippers):
        super().__init__(sim, robot_model, grippers)
        self.max_step_m = 0.02
        self.target_pos_world: np.ndarray | None = None
        self.target_ori_world: np.ndarray | None = None
        self.gripper_command = GRIPPER_OPEN
        # While holding, a policy step keeps the current targets: scripted phases (the grasp)
        # move the targets themselves, whatever controller runs underneath.
        self.holding = False
        # Whether set_goal refreshes robosuite's part controller state (see measured_pos_world).
        self.refresh_part_state = True

    # --- configuration -------------------------------------------------------------------------
    def _validate_composite_controller_specific_config(self) -> None:
        config = self.composite_controller_specific_config or {}
        max_step_m = float(config.get("max_step_m", self.max_step_m))
        if not 0.0 < max_step_m <= 0.1:
            raise CnvaeError(f"PLANAR_XY max_step_m={max_step_m} is out of range; allowed: (0, 0.1] metres")
        self.max_step_m = max_step_m
        for arm in self.arms:
            arm_controller = self.part_controllers[arm]
            if getattr(arm_controller, "input_type", None) != "absolute" or arm_controller.input_ref_frame != "world":
                raise CnvaeError(
                    f"PLANAR_XY needs its arm part controller in absolute world mode; got input_type="
                    f"{getattr(arm_controller, 'input_type', None)!r}, input_ref_frame="
                    f"{getattr(arm_controller, 'input_ref_frame', None)!r}"
                )

    @property
    def arm(self) -> str:
        """The single arm this controller drives."""
        return self.arms[0]

    @property
    def action_limits(self) -> tuple[np.ndarray, np.ndarray]:
        return -np.ones(2), np.ones(2)

    def setup_action_split_idx(self) -> None:
        super().setup_action_split_idx()
        self._action_split_indexes.clear()
        self._action_split_indexes[self.arm] = (0, 2)

    # --- the task hook (envs.task_context) -------------------------------------------------------
    def bind_task(self, context) -> None:
        """Called by the task at every reset; PLANAR_XY needs nothing from it."""

    def step_info(self) -> dict:
        """What the task reports as ``info["controller"]`` after a step; nothing for PLANAR_XY."""
        return {}

    # --- targets ---------------------------------------------------------------------------------
    def latch(self, pos_world: np.ndarray, ori_world: np.ndarray) -> None:
        """Hold this position (m) and orientation (3x3) as the absolute target."""
        self.target_pos_world = np.array(pos_world, dtype=float)
        self.target_ori_world = np.array(ori_world, dtype=float).reshape(3, 3)
        self._push_goals()

    def reset(self) -> None:
        super().reset()
        self.target_pos_world = None
        self.target_ori_world = None
        self.gripper_command = GRIPPER_OPEN

    def _latch_current_pose(self) -> None:
        controller = self.part_controllers[self.arm]
        controller.update(force=True)
        self.latch(controller.ref_pos, controller.ref_ori_mat)

    def set_goal(self, all_action: np.ndarray) -> None:
        """xy target = measured gripper xy + clipped action * max_step_m; z and orientation stay latched."""
        if self.target_pos_world is None:
            self._latch_current_pose()
        if not self.holding:  # scripted phases keep the targets they set
            step_xy = np.clip(np.asarray(all_action, dtype=float)[:2], -1.0, 1.0) * self.max_step_m
            self.target_pos_world[:2] = self.measured_pos_world()[:2] + step_xy
        self._push_goals()

    def measured_pos_world(self) -> np.ndarray:
        """World position (m) of the arm controller's reference site (the grip site).

        With ``refresh_part_state`` (the default) robosuite's part controller is updated first
        (``update(force=True)``: an mj_forward, Jacobians, mass matrix), which robosuite's own
        run_controller relies on in the substep that follows. envs.fast_osc.RobotControl reads
        MuJoCo directly and turns it off: set_goal runs after mj_step1 (or mj_forward), so the site
        pose is already current and the value is the same.
        """
        controller = self.part_controllers[self.arm]
        if self.refresh_part_state:
            controller.update(force=True)
            return np.array(controller.ref_pos)
        if getattr(self, "_site_sim", None) is not self.sim:
            self._site_id, self._site_sim = self.sim.model.site_name2id(controller.ref_name), self.sim
        return np.array(self.sim.data.site_xpos[self._site_id])

    def _push_goals(self) -> None:
        self.part_controllers[self.arm].set_goal(np.concatenate([self.target_pos_world, self._target_rotvec()]))
        for part_name, gripper in self.grippers.items():
            if part_name in self.part_controllers:
                self.part_controllers[part_name].set_goal(gripper.format_action(np.array([self.gripper_command])))

    def _target_rotvec(self) -> np.ndarray:
        """The latched orientation as a rotation vector (rad), converted once per latched matrix
        (scipy's from_matrix is slow next to a step's other work, and the orientation stays latched
        for an episode)."""
        key = self.target_ori_world.tobytes()
        if getattr(self, "_rotvec_key", None) != key:
            self._rotvec_key, self._rotvec = key, Rotation.from_matrix(self.target_ori_world).as_rotvec()
        return self._rotvec
