"""The method registry: every method the trials run enters through it, ours and users' alike.

A method is a factory ``factory(context: MethodContext) -> policy``; the policy is an
``obs -> action`` callable (2-D action in [-1, 1] for the PLANAR_XY tasks) with ``reset()`` and
``done(obs) -> bool`` (stop the positioning phase). The context carries the trial's object, the
condition to use (the object itself, or an unseen object's ``similar_to``), the method's artifact
(a checkpoint path or None) and the env's ``max_step_m``.

Three ways to name a method (``resolve_method``):
- a registered name: ``oracle``, the latent P controllers of :data:`LATENT_METHODS` (``nvae``,
  ``cnvae``, ``nvae.one_goal``, ``cnvae.one_goal``, ``*.latent_units*``, and the same for the robust
  models ``nvae.robust`` and ``cnvae.robust``), the baselines ``blob``, ``blob.one_goal``,
  ``regressor`` and ``regressor.aug``, ``cnvae.auto`` (the
  condition inferred from the image), the 4-DoF methods of :data:`FOURDOF_METHODS` (``oracle.4dof``,
  ``cnvae.4dof``, ``nvae.4dof`` and their ``.one_goal``, ``cnvae.xy_only``, ``oracle.xy_only``;
  PreGrasp4DoF only), and anything
  :func:`register_method` added;
- an entry point of the group ``cnvae_suite.methods`` in an installed package (name -> factory or
  :class:`Method`);
- ``package.module:attribute``, an importable factory or :class:`Method`.
Worker processes resolve the same reference again, so a method is anything importable by name.
The built-in methods' factories and facts are one table, engine/method_specs.py's BUILTIN_METHOD_SPECS
(its derived lists are re-exported here under their old names).
"""
from __future__ import annotations

import functools
import importlib
import importlib.metadata
import re
from dataclasses import dataclass, replace
from typing import Any, Callable

from cnvae_suite.bench.engine.method_context import MethodContext, Policy
from cnvae_suite.bench.engine.method_specs import (  # noqa: F401  (the built-in methods' table and its views, as always)
    BLOB_METHODS,
    BUILTIN_METHOD_SPECS,
    FOURDOF_METHODS,
    LATENT_METHODS,
    MODEL_TITLES,
    REGRESSOR_METHODS,
    WORLD_MODELS,
    MethodSpec,
    builtin_spec,
    latent_method_title,
    method_model,
    methods_where,
    training_augment,
)
from cnvae_suite.errors import CnvaeError

ENTRY_POINT_GROUP = "cnvae_suite.methods"
_NAME = re.compile(r"^[A-Za-z][A-Za-z0-9_.-]*$")


@dataclass(frozen=True)
class Method:
    """A named policy factory and what it needs from the trial env."""

    name: str
    factory: Callable[[MethodContext], Policy]
    needs_artifact: bool = False  # a checkpoint must be given (--checkpoint)
    uses_camera: bool = True  # render the eye-in-hand image into obs (the oracle does not need it)
    title: str | None = None  # column title in Tables II/III
    ref: str = ""  # how worker processes find it again
    # A registered method this one rolls out exactly as, once its policy's first action reports
    # (last_info["condition"]) the trial's own condition: cnvae.auto, whose pick then is the
    # hand-picked condition, is cnvae from there on. A run that has that method's rows for the same
    # checkpoint takes them instead of rolling out again (bench/engine/trial.py, TrialSettings.reuse_results).
    same_rollout_as: str | None = None
    # Reads what a real eye-in-hand robot does not have (the object's true position: engine/observations.py).
    # An undeclared read stops the trial in one line; a privileged row ranks in its own tier beside the oracle.
    privileged: bool = False

    def __post_init__(self) -> None:
        if not isinstance(self.name, str) or not _NAME.match(self.name):
            raise CnvaeError(f"method name {self.name!r} is not allowed; use letters, digits, '_', '-', '.'")
        if not callable(self.factory):
            raise CnvaeError(f"method {self.name!r}: factory {self.factory!r} is not callable")


_REGISTRY: dict[str, Method] = {}


def register_method(name: str, factory: Callable[[MethodContext], Policy], *, needs_artifact: bool = False,
                    uses_camera: bool = True, title: str | None = None, same_rollout_as: str | None = None,
                    privileged: bool = False) -> Method:
    """Add a method under ``name`` (in this process; worker processes import it again by ``ref``)."""
    method = Method(name, factory, needs_artifact, uses_camera, title, ref=name, same_rollout_as=same_rollout_as,
                    privileged=privileged)
    _REGISTRY[name] = method
    return method


def registered_methods() -> list[str]:
    """Names of the built-in and registered methods, and of the installed entry points."""
    _register_builtins()
    names = list(_REGISTRY)
    names += [ep.name for ep in importlib.metadata.entry_points(group=ENTRY_POINT_GROUP) if ep.name not in _REGISTRY]
    return names


def registered_privileged(name: str) -> bool:
    """Whether the method registered under ``name`` reads privileged observations (False for a name not registered here)."""
    _register_builtins()
    method = _REGISTRY.get(name)
    return bool(method is not None and method.privileged)


def registered_title(name: str) -> str | None:
    """The table title of the method registered under ``name`` (None for a name not registered here):
    the one title every table gives a built-in method."""
    _register_builtins()
    method = _REGISTRY.get(name)
    return None if method is None else method.title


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
    if not name or name == method.name:
        return method
    # A built-in under another name is another column: its registered title would name two columns.
    return replace(method, name=name, title=name if ref in _REGISTRY else method.title)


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
    if callable(thing):  # a plain factory declares itself privileged with an attribute: factory.privileged = True
        return Method(default_name, thing, ref=ref, privileged=bool(getattr(thing, "privileged", False)))
    raise CnvaeError(f"method {ref!r} is {type(thing).__name__}; expected a factory function or a cnvae_suite Method")


def _register_builtins() -> None:
    if "oracle" in _REGISTRY:
        return
    for spec in BUILTIN_METHOD_SPECS:
        register_method(spec.name, spec.factory, needs_artifact=spec.needs_artifact, uses_camera=spec.uses_camera,
                        title=spec.title, same_rollout_as=spec.same_rollout_as, privileged=spec.privileged)
