"""The robosuite composite controller ``CNVAE``: renders, encodes and moves the gripper itself.

Select it with ``controllers/cnvae.json`` (or ``nvae.json``): each policy step it renders the
eye-in-hand camera once, so the env then expects an EMPTY action (``np.zeros(0)``) and reports
``info["controller"]`` (latent, goal_latent, u, stopped).
"""
from __future__ import annotations

from typing import Any, Callable

import numpy as np
from robosuite.controllers.composite.composite_controller import (
    register_composite_controller,
)

from cnvae_suite.envs.factory import check_same_rendering
from cnvae_suite.envs.planar_xy import PlanarXYController
from cnvae_suite.envs.task_context import TaskContext
from cnvae_suite.errors import CnvaeError
from cnvae_suite.policies.latent_p import (
    ControllerSettings,
    LatentPController,
    load_checked_world_model,
)


@register_composite_controller
class CNVAEController(PlanarXYController):
    """Composite controller: renders, encodes, and moves the PLANAR_XY target by u each policy step."""

    name = "CNVAE"

    def __init__(self, sim, robot_model, grippers):
        super().__init__(sim, robot_model, grippers)
        self.settings: ControllerSettings | None = None
        self.core: LatentPController | None = None
        self.last_info: dict[str, Any] = {}
        self._condition_override: str | None = None
        self._render: Callable[[], np.ndarray] | None = None

    def _validate_composite_controller_specific_config(self) -> None:
        super()._validate_composite_controller_specific_config()
        self.settings = ControllerSettings.from_dict(dict(self.composite_controller_specific_config or {}))
        self._condition_override = self.settings.condition
        self.world_model = load_checked_world_model(self.settings.checkpoint)
        self.core = None

    @property
    def action_limits(self) -> tuple[np.ndarray, np.ndarray]:
        return np.zeros(0), np.zeros(0)

    def setup_action_split_idx(self) -> None:
        super().setup_action_split_idx()
        self._action_split_indexes[self.arm] = (0, 0)

    def bind_task(self, context: TaskContext) -> None:
        """At every reset: check that the task renders and acts like the checkpoint's training env,
        condition on its object (or the override), and take its eye-in-hand render."""
        check_same_rendering(self.world_model.env_meta, context.env_meta, f"CNVAE checkpoint {self.world_model.path}")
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
            super().set_goal(np.zeros(2))
            return
        if self.core is None:
            raise CnvaeError("CNVAE controller has no condition; use it inside a PreGrasp task")
        action, self.last_info = self.core.act(self._render())
        super().set_goal(action)
