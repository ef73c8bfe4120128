"""What the baselines' policies share: each call says in ``last_info["stopped"]`` whether to stop."""
from __future__ import annotations

from typing import Any


class StoppingPolicy:
    """``reset()`` clears ``last_info``; ``done(obs)`` is the last call's ``stopped``."""

    def __init__(self) -> None:
        self.last_info: dict[str, Any] = {}

    def reset(self) -> None:
        self.last_info = {}

    def done(self, obs: dict) -> bool:
        return bool(self.last_info.get("stopped", False))
