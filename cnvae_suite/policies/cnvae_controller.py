"""The robosuite composite controllers ``CNVAE`` and ``CNVAE_4DOF``: they render, encode and move the gripper themselves.

Select ``CNVAE`` with ``controllers/cnvae.json`` (or ``nvae.json``): a 2-D latent moves the
PLANAR_XY target in the table plane. Select ``CNVAE_4DOF`` with ``controllers/cnvae_4dof.json`` in
``PreGrasp4DoF``: a 4-D latent (``cnvae-suite fourdof``) moves the POSE_4DOF target in x, y, z and
yaw. Each renders the eye-in-hand camera once per policy step, so the env then expects an EMPTY
action (``np.zeros(0)``) and reports ``info["controller"]`` (latent, goal_latent, u, stopped).
Both run the same core as the benchmark's ``cnvae`` and ``cnvae.4dof`` methods
(policies.latent_p.LatentPController) with the same defaults, so they make the same moves.
"""
from __future__ import annotations

from typing import Any, Callable

import numpy as np
from robosuite.controllers.composite.composite_controller import (
    register_composite_controller,
)

from cnvae_suite.envs.factory import check_same_rendering
from cnvae_suite.envs.planar_xy import PlanarXYController
from cnvae_suite.envs.pose_4dof import Pose4DoFController
from cnvae_suite.envs.task_context import TaskContext
from cnvae_suite.errors import CnvaeError
from cnvae_suite.policies.latent_p import (
    ControllerSettings,
    LatentPController,
    load_checked_world_model,
)


class LatentControlled:
    """What both latent controllers add to their motion controller (PLANAR_XY or POSE_4DOF): a
    checkpoint, a condition from the task, one render and encode per policy step, an empty action."""

    name: str
    motion_action_size: int  # the motion controller's action: what W (action x latent) must map to
    motion_keys: tuple[str, ...]  # the motion controller's own keys in composite_controller_specific_configs

    def __init__(self, sim, robot_model, grippers):
        super().__init__(sim, robot_model, grippers)
        self.settings: ControllerSettings | None = None
        self.core: LatentPController | None = None
        self.last_info: dict[str, Any] = {}
        self._condition_override: str | None = None
        self._render: Callable[[], np.ndarray] | None = None

    def _validate_composite_controller_specific_config(self) -> None:
        super()._validate_composite_controller_specific_config()
        self.settings = ControllerSettings.from_dict(dict(self.composite_controller_specific_config or {}),
                                                     motion_keys=self.motion_keys, controller=self.name)
        self._condition_override = self.settings.condition
        self.world_model = load_checked_world_model(self.settings.checkpoint)
        moved = np.asarray(self.world_model.latent_to_action).shape[0]
        if moved != self.motion_action_size:
            other = "CNVAE (controllers/cnvae.json)" if moved == 2 else "CNVAE_4DOF (controllers/cnvae_4dof.json)"
            raise CnvaeError(f"{self.name} moves {self.motion_action_size} axes but checkpoint "
                             f"{self.settings.checkpoint} maps its latent to {moved}; use {other}")
        self.core = None

    def extra_config_keys(self) -> frozenset[str]:
        """Keys of composite_controller_specific_configs the motion controller leaves to this one."""
        return frozenset(ControllerSettings.__dataclass_fields__)

    @property
    def action_limits(self) -> tuple[np.ndarray, np.ndarray]:
        return np.zeros(0), np.zeros(0)

    def setup_action_split_idx(self) -> None:
        super().setup_action_split_idx()
        self._action_split_indexes[self.arm] = (0, 0)

    def bind_task(self, context: TaskContext) -> None:
        """At every reset: check that the task renders and acts like the checkpoint's training env,
        condition on its object (or the override), and take its eye-in-hand render."""
        check_same_rendering(self.world_model.env_meta, context.env_meta, f"{self.name} checkpoint {self.world_model.path}")
        height, width = self.world_model.image_size
        self._render = lambda: context.render_eye_in_hand(height, width)
        condition = self._condition_override or context.condition
        self.core = LatentPController(self.world_model, condition, self.settings.kp, self.settings.stop_tolerance,
                                      control=self.settings.control, goal=self.settings.goal)

    def step_info(self) -> dict[str, Any]:
        """latent, goal_latent, u and stopped of the last policy step."""
        return dict(self.last_info)

    def set_condition(self, condition: str) -> None:
        """Condition on another known object (e.g. for an unseen object)."""
        self._condition_override = condition
        if self.core is not None:
            self.core.set_condition(condition)

    def set_goal(self, all_action: np.ndarray) -> None:
        if self.holding:
            super().set_goal(np.zeros(self.motion_action_size))
            return
        if self.core is None:
            raise CnvaeError(f"{self.name} controller has no condition; use it inside a PreGrasp task")
        action, self.last_info = self.core.act(self._render())
        super().set_goal(action)


@register_composite_controller
class CNVAEController(LatentControlled, PlanarXYController):
    """Composite controller: renders, encodes, and moves the PLANAR_XY target by u each policy step."""

    name = "CNVAE"
    motion_action_size = 2
    motion_keys = ("max_step_m",)


@register_composite_controller
class CNVAE4DoFController(LatentControlled, Pose4DoFController):
    """Composite controller: renders, encodes, and moves the POSE_4DOF target (x, y, z, yaw) by u each policy step."""

    name = "CNVAE_4DOF"
    motion_action_size = 4
    motion_keys = Pose4DoFController.config_keys
