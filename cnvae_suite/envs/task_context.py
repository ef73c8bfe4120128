"""The one hook between a PreGrasp task and the composite controller attached to it.

robosuite tasks never name a controller; ours do not either. At every reset the task calls
``controller.bind_task(context)`` on its PLANAR_XY-family composite controller (PLANAR_XY itself
ignores it) and, after every step, reports ``controller.step_info()`` (when not empty) as
``info["controller"]``. A controller that needs the scene (the CNVAE controller renders and
encodes the camera itself) pulls what it needs from the context:

- ``object_name``: the task's object;
- ``condition``: the known object to condition on (the object itself, or an unseen object's
  ``similar_to``);
- ``render_eye_in_hand(height, width)``: the task's eye-in-hand RGB render, top row first, exactly
  as the observations and data sets hold it;
- ``env_meta``: ``{"env_name", "env_kwargs"}`` of the task (envs.factory), to check that it renders
  and acts like the env a model was trained in.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Callable

import numpy as np


@dataclass(frozen=True)
class TaskContext:
    """What a composite controller may read from its task at reset."""

    object_name: str
    condition: str
    render_eye_in_hand: Callable[[int, int], np.ndarray]
    env_meta: dict[str, Any]
