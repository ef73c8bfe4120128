"""The method registry: every method the trials run enters through it, ours and users' alike.

A method is a factory ``factory(context: MethodContext) -> policy``; the policy is an
``obs -> action`` callable (2-D action in [-1, 1] for the PLANAR_XY tasks) with ``reset()`` and
``done(obs) -> bool`` (stop the positioning phase). The context carries the trial's object, the
condition to use (the object itself, or an unseen object's ``similar_to``), the method's artifact
(a checkpoint path or None) and the env's ``max_step_m``.

Three ways to name a method (``resolve_method``):
- a registered name: ``oracle``, ``nvae``, ``cnvae``, and anything :func:`register_method` added;
- an entry point of the group ``cnvae_suite.methods`` in an installed package (name -> factory or
  :class:`Method`);
- ``package.module:attribute``, an importable factory or :class:`Method`.
Worker processes resolve the same reference again, so a method is anything importable by name.
"""
from __future__ import annotations

import functools
import importlib
import importlib.metadata
import re
from dataclasses import dataclass, replace
from typing import Any, Callable, Protocol

import numpy as np

from cnvae_suite.errors import CnvaeError

ENTRY_POINT_GROUP = "cnvae_suite.methods"
_NAME = re.compile(r"^[A-Za-z][A-Za-z0-9_.-]*$")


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


@dataclass(frozen=True)
class Method:
    """A named policy factory and what it needs from the trial env."""

    name: str
    factory: Callable[[MethodContext], Policy]
    needs_artifact: bool = False  # a checkpoint must be given (--checkpoint)
    uses_camera: bool = True  # render the eye-in-hand image into obs (the oracle does not need it)
    title: str | None = None  # column title in Tables II/III
    ref: str = ""  # how worker processes find it again

    def __post_init__(self) -> None:
        if not isinstance(self.name, str) or not _NAME.match(self.name):
            raise CnvaeError(f"method name {self.name!r} is not allowed; use letters, digits, '_', '-', '.'")
        if not callable(self.factory):
            raise CnvaeError(f"method {self.name!r}: factory {self.factory!r} is not callable")


_REGISTRY: dict[str, Method] = {}


def register_method(name: str, factory: Callable[[MethodContext], Policy], *, needs_artifact: bool = False,
                    uses_camera: bool = True, title: str | None = None) -> Method:
    """Add a method under ``name`` (in this process; worker processes import it again by ``ref``)."""
    method = Method(name, factory, needs_artifact, uses_camera, title, ref=name)
    _REGISTRY[name] = method
    return method


def registered_methods() -> list[str]:
    """Names of the built-in and registered methods, and of the installed entry points."""
    _register_builtins()
    names = list(_REGISTRY)
    names += [ep.name for ep in importlib.metadata.entry_points(group=ENTRY_POINT_GROUP) if ep.name not in _REGISTRY]
    return names


def resolve_method(ref: str, name: str | None = None) -> Method:
    """The method a reference names (see the module docstring); ``name`` renames it."""
    _register_builtins()
    if not isinstance(ref, str) or not ref:
        raise CnvaeError(f"method {ref!r} is not a method reference; give a name ({', '.join(registered_methods())}) or package.module:factory")
    if ref in _REGISTRY:
        method = _REGISTRY[ref]
    elif ":" in ref:
        method = _as_method(_import_attribute(ref), ref, default_name=ref.rsplit(":", 1)[1])
    else:
        points = [ep for ep in importlib.metadata.entry_points(group=ENTRY_POINT_GROUP) if ep.name == ref]
        if not points:
            raise CnvaeError(f"method {ref!r} is unknown; known: {', '.join(registered_methods())}, "
                             "or give package.module:factory")
        method = _as_method(points[0].load(), ref, default_name=ref)
    return replace(method, name=name) if name else method


def _import_attribute(ref: str) -> Any:
    module_name, _, attribute = ref.partition(":")
    try:
        module = importlib.import_module(module_name)
    except ImportError as exc:
        raise CnvaeError(f"method {ref!r}: cannot import module {module_name!r} ({exc})") from None
    try:
        return functools.reduce(getattr, attribute.split("."), module)
    except AttributeError:
        raise CnvaeError(f"method {ref!r}: module {module_name!r} has no attribute {attribute!r}") from None


def _as_method(thing: Any, ref: str, default_name: str) -> Method:
    if isinstance(thing, Method):
        return replace(thing, ref=ref)
    if callable(thing):
        return Method(default_name, thing, ref=ref)
    raise CnvaeError(f"method {ref!r} is {type(thing).__name__}; expected a factory function or a cnvae_suite Method")


# -- built-in methods -------------------------------------------------------------------------------
def oracle_factory(context: MethodContext) -> Policy:
    """The scripted upper baseline: moves by the true object position (privileged)."""
    from cnvae_suite.policies.oracle import OraclePolicy

    return OraclePolicy(context.max_step_m)


@functools.lru_cache(maxsize=8)
def _world_model(path: str):
    from cnvae_suite.policies.latent_p import load_checked_world_model

    return load_checked_world_model(path)


def latent_p_factory(context: MethodContext) -> Policy:
    """Latent P control (Eq. 5-6) with the checkpoint's world model, conditioned as the trial says."""
    from cnvae_suite.policies.latent_p import CNVAEPolicy, ControllerSettings, LatentPController

    if context.artifact is None:
        raise CnvaeError("a latent-space method needs a checkpoint; pass --checkpoint")
    world_model = _world_model(str(context.artifact))
    core = LatentPController(world_model, context.condition, ControllerSettings.kp, ControllerSettings.stop_tolerance)
    return CNVAEPolicy(core)


def _register_builtins() -> None:
    if "oracle" in _REGISTRY:
        return
    register_method("oracle", oracle_factory, uses_camera=False, title="Oracle (true state)")
    register_method("nvae", latent_p_factory, needs_artifact=True, title="NewtonianVAE")
    register_method("cnvae", latent_p_factory, needs_artifact=True, title="Conditional NewtonianVAE (Proposed)")
