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

from cnvae_suite.envs.planar_xy import PlanarXYController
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

    def set_task_object(self, object_name: str, similar_to: str | None, image_size: tuple[int, int],
                        render: Callable[[], np.ndarray]) -> None:
        """Called by the task: condition on its object (or the override), check the camera size, and
        take the task's eye-in-hand render (top row first, the same images the data set holds)."""
        if tuple(image_size) != tuple(self.world_model.image_size):
            raise CnvaeError(
                f"camera image size {tuple(image_size)} does not match the checkpoint's "
                f"{tuple(self.world_model.image_size)}; set camera_heights/camera_widths to match"
            )
        condition = self._condition_override or similar_to or object_name
        self._render = render
        self.core = LatentPController(self.world_model, condition, self.settings.kp, self.settings.stop_tolerance)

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
