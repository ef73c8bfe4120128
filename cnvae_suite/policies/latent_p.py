"""Latent P control: image -> latent -> u = Kp W (x_goal - x), the paper's Eq. (5)-(6).

Three ways in, one core (:class:`LatentPController`):
- the robosuite composite controller ``CNVAE`` (policies/cnvae_controller.py, selected with
  ``controllers/cnvae.json``), which renders and acts itself;
- :class:`CNVAEPolicy`, a plain ``obs -> action`` policy for the default PLANAR_XY controller;
- the core itself, ``LatentPController.act(image)``, for users with their own loop.

W (action x latent) is the least-squares map from latent displacement to gripper displacement (in
action units) stored in the checkpoint: the ELBO fixes neither the latent axes' order nor their
signs, so no hand-set flips. PLANAR_XY sends the gripper ``action * max_step_m`` from where it is,
so with kp = 1 each step aims at the estimated goal (at most one max_step_m away, direction kept).
"""
from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from cnvae_suite.envs.planar_xy import scale_into_action_box
from cnvae_suite.errors import CnvaeError


@dataclass
class ControllerSettings:
    """The CNVAE controller's parameters (the JSON's composite_controller_specific_configs)."""

    checkpoint: str
    kp: float = 1.0  # proportional gain on W (x_goal - x); 1 aims at the estimated goal each step
    stop_tolerance: float = 0.025  # stop when |u| (action units; x max_step_m = metres) falls below this
    condition: str | None = None  # None: the task's object (an unseen object's similar_to)

    @classmethod
    def from_dict(cls, raw: dict[str, Any]) -> "ControllerSettings":
        allowed = set(cls.__dataclass_fields__)
        unknown = sorted(set(raw) - allowed - {"max_step_m"})
        if unknown:
            raise CnvaeError(f"CNVAE config has unknown keys {unknown}; allowed: {sorted(allowed | {'max_step_m'})}")
        if "checkpoint" not in raw:
            raise CnvaeError("CNVAE config needs 'checkpoint' (path to a trained model) in composite_controller_specific_configs")
        settings = cls(**{k: v for k, v in raw.items() if k in allowed})
        if not settings.kp > 0:
            raise CnvaeError(f"CNVAE kp={settings.kp} must be > 0")
        if not settings.stop_tolerance >= 0:
            raise CnvaeError(f"CNVAE stop_tolerance={settings.stop_tolerance} must be >= 0")
        return settings


class LatentPController:
    """Proportional control in the learned latent space for one condition."""

    def __init__(self, world_model, condition: str, kp: float, stop_tolerance: float) -> None:
        self.world_model = world_model
        self.kp = float(kp)
        self.stop_tolerance = float(stop_tolerance)
        self.condition = condition
        self.set_condition(condition)

    def set_condition(self, condition: str) -> None:
        """Use this known object's condition (and its goal latent)."""
        self.goal_latent = np.asarray(self.world_model.goal_latent(condition), dtype=float)
        self.condition = condition

    def act(self, image_uint8: np.ndarray) -> tuple[np.ndarray, dict[str, Any]]:
        """One control step: action in [-1, 1]^2 and what it was computed from."""
        latent = self.world_model.encode_mean(image_uint8[None], [self.condition])[0]
        u = self.kp * (np.asarray(self.world_model.latent_to_action) @ (self.goal_latent - latent))
        stopped = bool(np.linalg.norm(u) < self.stop_tolerance)
        action = np.zeros_like(u) if stopped else scale_into_action_box(u)
        return action, {"latent": latent, "goal_latent": self.goal_latent.copy(), "u": u, "stopped": stopped}


def load_checked_world_model(checkpoint: str | Path):
    """Load the checkpoint the settings name, or fail with one line saying how to get one."""
    from cnvae_suite.world_model.checkpoint import load_world_model

    path = Path(checkpoint).expanduser()
    if not path.is_file():
        raise CnvaeError(
            f"CNVAE checkpoint {str(path)!r} does not exist; train one with `cnvae-suite train` "
            "or run `cnvae-suite benchmark`"
        )
    return load_world_model(path)


class CNVAEPolicy:
    """``obs -> action`` for a PreGrasp env with the PLANAR_XY controller."""

    def __init__(self, core: LatentPController, name: str = "cnvae") -> None:
        self.core = core
        self.name = name
        self.last_info: dict[str, Any] = {}

    def reset(self) -> None:
        self.last_info = {}

    def __call__(self, obs: dict) -> np.ndarray:
        from cnvae_suite.envs.pregrasp_positioning import eye_in_hand_image

        action, self.last_info = self.core.act(eye_in_hand_image(obs))
        return action

    def done(self, obs: dict) -> bool:
        return bool(self.last_info.get("stopped", False))


