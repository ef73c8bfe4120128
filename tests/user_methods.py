"""Methods defined outside the package, as a user would write them: a noisy oracle (declared privileged,
since it reads the object's true position) and the same policy undeclared."""
from __future__ import annotations

import numpy as np

from cnvae_suite.bench.engine.methods import MethodContext


class NoisyOracle:
    """Moves by the true error plus Gaussian noise of ``noise_m`` (a seeded stand-in for a learned method)."""

    def __init__(self, max_step_m: float, noise_m: float = 0.004, seed: int = 0) -> None:
        self.max_step_m = max_step_m
        self.noise_m = noise_m
        self.rng = np.random.default_rng(seed)
        self.steps = 0

    def reset(self) -> None:
        self.steps = 0

    def __call__(self, obs: dict) -> np.ndarray:
        self.steps += 1
        target = np.asarray(obs["object_rel_xy"], float) + self.rng.normal(0.0, self.noise_m, 2)
        return np.clip(target / self.max_step_m, -1.0, 1.0)

    def done(self, obs: dict) -> bool:
        return self.steps >= 12


def noisy_oracle(context: MethodContext) -> NoisyOracle:
    """The factory: one policy per trial, seeded by the trial's object so that reruns agree."""
    return NoisyOracle(context.max_step_m, seed=sum(map(ord, context.object_name)))


noisy_oracle.privileged = True  # it reads object_rel_xy: its row ranks beside the oracle


def peeking_oracle(context: MethodContext) -> NoisyOracle:
    """The noisy oracle without the declaration: its first read of object_rel_xy stops the trial."""
    return noisy_oracle(context)

