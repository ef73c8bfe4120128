"""The do-nothing baseline: the gripper stays where the trial starts it."""
from __future__ import annotations

import numpy as np


class StayPolicy:
    """obs -> a zero action, done at once: the floor any method must beat (a grasp from the start pose)."""

    name = "stay"

    def __init__(self, action_dim: int = 2) -> None:
        self.action_dim = int(action_dim)

    def reset(self) -> None:
        """No internal state."""

    def __call__(self, obs: dict) -> np.ndarray:
        return np.zeros(self.action_dim)

    def done(self, obs: dict) -> bool:
        """Done before it moves."""
        return True
