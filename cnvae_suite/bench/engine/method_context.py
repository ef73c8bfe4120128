"""What a method's factory gets for one trial (:class:`MethodContext`) and what it returns (:class:`Policy`).

Re-exported by engine/methods.py, the registry, where users import them from.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Protocol

import numpy as np


class Policy(Protocol):
    """What a method's factory returns."""
    def reset(self) -> None: ...

    def __call__(self, obs: dict) -> np.ndarray: ...

    def done(self, obs: dict) -> bool: ...


@dataclass(frozen=True)
class MethodContext:
    """What a method's factory gets for one trial."""

    object_name: str
    condition: str
    artifact: str | None  # checkpoint path (or any file the method needs); None if it needs none
    max_step_m: float  # metres the gripper moves per unit action
    action_scale: tuple[float, ...] | None = None  # per action axis (m, m, m, rad) in the 4-DoF task; None: planar
    device: str = "cpu"  # where a method's torch models run ("cpu" or "cuda", as the run's --device resolved)
