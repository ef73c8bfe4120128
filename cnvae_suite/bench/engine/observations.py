"""What a method sees: the image and proprioception, unless it declares itself privileged.

A real eye-in-hand robot has its camera image and its own joint and gripper state; it does not
know where the object is. The tasks also publish that (``object_rel_xy``, ``pregrasp_error_m``,
the 4-DoF ``object_rel_pose``: robosuite's "object" modality), for the oracle and for analysis.
A method that is not :attr:`Method.privileged` gets an observation without those keys, and reading
one stops its trial with one line naming the key and how to declare the method. A privileged
method's row is ranked in its own tier beside the oracle (report/leaderboard.py).
"""
from __future__ import annotations

from typing import Any, Iterable

from cnvae_suite.errors import CnvaeError

PRIVILEGED_MODALITIES = ("object",)
HOW_TO_DECLARE = ("declare it privileged (set `factory.privileged = True`, or return "
                  "cnvae_suite.bench.engine.methods.Method(..., privileged=True)); its row then ranks beside the oracle")


def privileged_keys(env) -> frozenset[str]:
    """The observation keys of ``env`` that an eye-in-hand robot could not measure (robosuite modality "object")."""
    keys = {name for name, observable in env._observables.items() if observable.modality in PRIVILEGED_MODALITIES}
    return frozenset(keys | {f"{modality}-state" for modality in PRIVILEGED_MODALITIES})


class MethodObservation(dict):
    """An observation without the privileged keys; asking for one raises a one-line CnvaeError."""

    def __init__(self, obs: dict, hidden: Iterable[str], method: str) -> None:
        hidden = frozenset(hidden)
        super().__init__((key, value) for key, value in obs.items() if key not in hidden)
        self.hidden, self.method = hidden, method

    def __missing__(self, key: str) -> Any:
        if key in self.hidden:
            raise CnvaeError(f"method {self.method!r} read the privileged observation {key!r}, which a real eye-in-hand "
                             f"robot does not have; {HOW_TO_DECLARE}")
        raise KeyError(key)

    def get(self, key: str, default: Any = None) -> Any:
        return self[key] if key in self.hidden else super().get(key, default)


class ObservationGuard:
    """A policy seen through :class:`MethodObservation`: ``__call__`` and ``done`` get the method's observation;
    everything else (``reset``, ``last_info``, ...) is the policy's own."""

    def __init__(self, policy, hidden: frozenset[str], method: str) -> None:
        self.policy, self.hidden, self.method = policy, hidden, method

    def __call__(self, obs: dict):
        return self.policy(MethodObservation(obs, self.hidden, self.method))

    def done(self, obs: dict) -> bool:
        return self.policy.done(MethodObservation(obs, self.hidden, self.method))

    def __getattr__(self, name: str) -> Any:
        return getattr(self.policy, name)
