"""Latent P control: image -> latent -> u = Kp W (x_goal - x), the paper's Eq. (5)-(6).

Three ways in, one core (:class:`LatentPController`):
- the robosuite composite controllers ``CNVAE`` and ``CNVAE_4DOF`` (policies/cnvae_controller.py,
  selected with ``controllers/cnvae.json`` and ``controllers/cnvae_4dof.json``), which render and act themselves;
- :class:`CNVAEPolicy`, a plain ``obs -> action`` policy for the default PLANAR_XY controller;
- the core itself, ``LatentPController.act(image)``, for users with their own loop.

W (action x latent) is the least-squares map from latent displacement to gripper displacement (in
action units) stored in the checkpoint: the ELBO fixes neither the latent axes' order nor their
signs, so no hand-set flips. PLANAR_XY sends the gripper ``action * max_step_m`` from where it is,
so with kp = 1 each step aims at the estimated goal (at most one max_step_m away, direction kept).

Two controls (``ControllerSettings.control``):
- ``"ls_map"`` (default): u = Kp W (x_goal - x), W the full least-squares map above (order, signs,
  scale and mixing of the latent axes);
- ``"latent_units"``: the paper's Eq. (6), u = Kp P (x_goal - x) in latent units, where P is only
  the signed permutation nearest to W (see :func:`axis_alignment`).
Two goal protocols (``ControllerSettings.goal``, world_model.checkpoint.GOAL_PROTOCOLS):
``"per_object"`` (the condition's own start-frame goal) and ``"one_goal"`` (one goal for all objects).
Condition ``"auto"``: the CNVAE picks the condition from the trial's first image
(policies/auto_condition.py; :meth:`LatentPController.reset` starts a trial).
"""
from __future__ import annotations

import itertools
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from cnvae_suite import portable_linalg as pl
from cnvae_suite.envs.planar_xy import scale_into_action_box
from cnvae_suite.errors import CnvaeError
from cnvae_suite.policies.auto_condition import AUTO_CONDITION, infer_condition, require_conditional
from cnvae_suite.world_model.checkpoint import GOAL_PROTOCOLS

CONTROLS = ("ls_map", "latent_units")


def axis_alignment(latent_to_action: np.ndarray) -> np.ndarray:
    """P (action x latent): the signed permutation nearest to W, for Eq. (6) in latent units.

    The paper's u = Kp (x_goal - x) presumes latent axis i moves action axis i with a positive sign;
    the ELBO fixes neither (the first author flipped an axis by hand). P keeps only what a person
    could set by looking: which latent axis drives each action axis, the one with the largest |W_ij|
    over all one-to-one assignments, and the sign of that W_ij. It carries no scale and no mixing,
    so Kp acts in latent units as in the paper; W itself is fitted from the training data (fit.py).
    """
    w = np.asarray(latent_to_action, dtype=float)
    n_action, n_latent = w.shape
    if n_latent < n_action:
        raise CnvaeError(f"latent_units control needs at least as many latent axes ({n_latent}) as action axes ({n_action})")
    best = max(itertools.permutations(range(n_latent), n_action),
               key=lambda axes: sum(abs(w[i, j]) for i, j in enumerate(axes)))
    alignment = np.zeros_like(w)
    for i, j in enumerate(best):
        alignment[i, j] = 1.0 if w[i, j] >= 0 else -1.0
    return alignment


@dataclass
class ControllerSettings:
    """The CNVAE controller's parameters (the JSON's composite_controller_specific_configs)."""

    checkpoint: str
    kp: float = 1.0  # proportional gain on W (x_goal - x); 1 aims at the estimated goal each step
    stop_tolerance: float = 0.025  # stop when |u| (action units; x max_step_m = metres) falls below this
    condition: str | None = None  # None: the task's object (an unseen object's similar_to) | "auto": from the first image
    control: str = "ls_map"  # ls_map: u = kp W dx | latent_units: Eq. (6), u = kp P dx (axis_alignment)
    goal: str = "per_object"  # per_object: the condition's own goal | one_goal: one goal for every object

    @classmethod
    def from_dict(cls, raw: dict[str, Any], motion_keys: tuple[str, ...] = ("max_step_m",),
                  controller: str = "CNVAE") -> "ControllerSettings":
        """The settings in ``raw``; ``motion_keys`` belong to the motion controller underneath (PLANAR_XY's
        max_step_m, POSE_4DOF's step sizes) and are left to it. CnvaeError on anything else unknown."""
        allowed = set(cls.__dataclass_fields__)
        unknown = sorted(set(raw) - allowed - set(motion_keys))
        if unknown:
            raise CnvaeError(f"{controller} config has unknown keys {unknown}; allowed: {sorted(allowed | set(motion_keys))}")
        if "checkpoint" not in raw:
            raise CnvaeError(f"{controller} config needs 'checkpoint' (path to a trained model) in composite_controller_specific_configs")
        settings = cls(**{k: v for k, v in raw.items() if k in allowed})
        if not settings.kp > 0:
            raise CnvaeError(f"{controller} kp={settings.kp} must be > 0")
        if not settings.stop_tolerance >= 0:
            raise CnvaeError(f"{controller} stop_tolerance={settings.stop_tolerance} must be >= 0")
        _check_choice("control", settings.control, CONTROLS)
        _check_choice("goal", settings.goal, GOAL_PROTOCOLS)
        return settings


def _check_choice(what: str, value: str, allowed: tuple[str, ...]) -> None:
    if value not in allowed:
        raise CnvaeError(f"CNVAE {what}={value!r} must be one of {', '.join(allowed)}")


class LatentPController:
    """Proportional control in the learned latent space for one condition (a known object, or "auto")."""

    def __init__(self, world_model, condition: str, kp: float, stop_tolerance: float, *,
                 control: str = "ls_map", goal: str = "per_object") -> None:
        _check_choice("control", control, CONTROLS)
        _check_choice("goal", goal, GOAL_PROTOCOLS)
        self.world_model = world_model
        self.kp = float(kp)
        self.stop_tolerance = float(stop_tolerance)
        self.control, self.goal = control, goal
        w = np.asarray(world_model.latent_to_action)
        self.gain_matrix = w if control == "ls_map" else axis_alignment(w)  # action x latent, times kp
        self.condition = condition
        self.set_condition(condition)

    def set_condition(self, condition: str) -> None:
        """Use this known object's condition (and its goal latent under the goal protocol), or "auto"."""
        self.auto = condition == AUTO_CONDITION
        self.condition_scores: dict[str, float] | None = None
        if self.auto:
            require_conditional(self.world_model)
            self.condition, self.goal_latent = None, None
            return
        self.goal_latent = np.asarray(self.world_model.goal_latent(condition, self.goal), dtype=float)
        self.condition = condition

    def reset(self) -> None:
        """Start a trial: with condition "auto", pick the condition again from the next image.

        Picked once per trial, not every step: the object does not change during a trial, and
        re-picking while the view changes can flip between similar objects and so move the goal
        latent under the controller (cnvae_suite/bench/report/auto_condition_report.py measures the flip rate).
        """
        if self.auto:
            self.condition, self.goal_latent, self.condition_scores = None, None, None

    def _pick_condition(self, image_uint8: np.ndarray) -> None:
        name, self.condition_scores = infer_condition(self.world_model, image_uint8)
        self.goal_latent = np.asarray(self.world_model.goal_latent(name, self.goal), dtype=float)
        self.condition = name

    def act(self, image_uint8: np.ndarray) -> tuple[np.ndarray, dict[str, Any]]:
        """One control step: the action (in [-1, 1] on each of W's action axes) and what it was computed from."""
        if self.auto and self.condition is None:
            self._pick_condition(image_uint8)
        latent = self.world_model.encode_mean(image_uint8[None], [self.condition])[0]
        u = self.kp * pl.matmul(self.gain_matrix, self.goal_latent - latent)
        stopped = bool(pl.norm(u) < self.stop_tolerance)
        action = np.zeros_like(u) if stopped else scale_into_action_box(u)
        info = {"latent": latent, "goal_latent": self.goal_latent.copy(), "u": u, "stopped": stopped, "condition": self.condition}
        if self.auto:
            info["condition_scores"] = dict(self.condition_scores)  # nats per known condition, lowest picked
        return action, info


def load_checked_world_model(checkpoint: str | Path, device: str = "cpu"):
    """Load the checkpoint the settings name (its model on `device`), or fail with one line saying how to get one."""
    from cnvae_suite.world_model.checkpoint import load_world_model

    path = Path(checkpoint).expanduser()
    if not path.is_file():
        raise CnvaeError(
            f"CNVAE checkpoint {str(path)!r} does not exist; train one with `cnvae-suite train` "
            "or run `cnvae-suite benchmark`"
        )
    return load_world_model(path, device=device)


class CNVAEPolicy:
    """``obs -> action`` for a PreGrasp env with the PLANAR_XY controller."""

    def __init__(self, core: LatentPController, name: str = "cnvae") -> None:
        self.core = core
        self.name = name
        self.last_info: dict[str, Any] = {}

    def reset(self) -> None:
        self.last_info = {}
        self.core.reset()

    def __call__(self, obs: dict) -> np.ndarray:
        from cnvae_suite.envs.pregrasp_positioning import eye_in_hand_image

        action, self.last_info = self.core.act(eye_in_hand_image(obs))
        return action

    def done(self, obs: dict) -> bool:
        return bool(self.last_info.get("stopped", False))


class PaddedActionPolicy:
    """A policy of a smaller action space run in a larger one: its action fills ``axes``, the rest
    are zero (held). E.g. a 2-D PLANAR_XY policy in the 4-D POSE_4DOF task: xy-only positioning,
    with height and yaw held (POSE_4DOF keeps a zero axis latched)."""

    def __init__(self, policy, action_size: int, axes=(0, 1)) -> None:
        self.policy, self.action_size, self.axes = policy, int(action_size), tuple(axes)
        self.name = getattr(policy, "name", type(policy).__name__)

    def reset(self) -> None:
        self.policy.reset()

    def __call__(self, obs: dict) -> np.ndarray:
        action = np.zeros(self.action_size)
        action[list(self.axes)] = self.policy(obs)
        return action

    def done(self, obs: dict) -> bool:
        return self.policy.done(obs)

    @property
    def last_info(self) -> dict:
        return getattr(self.policy, "last_info", {})
