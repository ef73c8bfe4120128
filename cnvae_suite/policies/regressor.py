"""The supervised baseline's policy: P control on the position a regressor reads off the image (`regressor`)."""
from __future__ import annotations

import numpy as np

from cnvae_suite import portable_linalg as pl
from cnvae_suite.envs.planar_xy import scale_into_action_box
from cnvae_suite.envs.pregrasp_positioning import eye_in_hand_image
from cnvae_suite.policies.stopping import StoppingPolicy
from cnvae_suite.world_model.regressor import Regressor

STOP_M = 0.0005  # stop once the predicted error is below this (the oracle's tolerance)


class RegressorPolicy(StoppingPolicy):
    """``obs -> action``: u = gain * predicted object_rel_xy / max_step_m, as the oracle does with the true one."""

    name = "regressor"

    def __init__(self, regressor: Regressor, max_step_m: float, gain: float = 1.0, stop_m: float = STOP_M) -> None:
        self.regressor = regressor
        self.max_step_m = float(max_step_m)
        self.gain = float(gain)
        self.stop_m = float(stop_m)
        super().__init__()

    def __call__(self, obs: dict) -> np.ndarray:
        predicted = self.regressor.predict(eye_in_hand_image(obs)[None])[0]
        self.last_info = {"stopped": bool(pl.norm(predicted) < self.stop_m), "predicted_rel_xy": predicted.tolist()}
        return scale_into_action_box(self.gain * predicted / self.max_step_m)
