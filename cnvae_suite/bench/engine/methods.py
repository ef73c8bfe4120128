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
from cnvae_suite.policies.latent_p import (
    CNVAEPolicy,
    ControllerSettings,
    LatentPController,
    PaddedActionPolicy,
    load_checked_world_model,
)
from cnvae_suite.policies.blob import BlobModel, BlobPolicy
from cnvae_suite.policies.oracle import Oracle4DoFPolicy, OraclePolicy
from cnvae_suite.policies.regressor import RegressorPolicy
from cnvae_suite.policies.stay import StayPolicy
from cnvae_suite.world_model.regressor import Regressor, load_regressor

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
    action_scale: tuple[float, ...] | None = None  # per action axis (m, m, m, rad) in the 4-DoF task; None: planar
    device: str = "cpu"  # where a method's torch models run ("cpu" or "cuda", as the run's --device resolved)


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
    # checkpoint takes them instead of rolling out again (bench/trial.py, TrialSettings.reuse_results).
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


# -- built-in methods -------------------------------------------------------------------------------
def oracle_factory(context: MethodContext) -> Policy:
    """The scripted upper baseline: moves by the true object position (privileged)."""
    return OraclePolicy(context.max_step_m)


def pixel_oracle_factory(context: MethodContext) -> Policy:
    """The pixel ceiling: the oracle on what a perfect goal-image method sees, the object's true centre in the
    current (perturbed) image read through the camera as built (``object_rel_xy_seen``). Where it fails, no
    image method can succeed: the factor is one of calibration."""
    return OraclePolicy(context.max_step_m, key="object_rel_xy_seen")


def stay_factory(context: MethodContext) -> Policy:
    """The do-nothing baseline: a zero action, done at once (the grasp starts where the trial starts)."""
    return StayPolicy(len(context.action_scale) if context.action_scale else 2)


@functools.lru_cache(maxsize=8)
def _world_model(path: str, device: str = "cpu"):
    return load_checked_world_model(path, device)


def latent_p_factory(context: MethodContext, goal: str = "per_object", control: str = "ls_map") -> Policy:
    """Latent P control (Eq. 5-6) with the checkpoint's world model, conditioned as the trial says.

    goal: "per_object" (x_goal of the condition: the object itself, an unseen object's similar_to)
    or "one_goal" (one x_goal for every object); control: "ls_map" (u = Kp W dx) or "latent_units"
    (Eq. 6 with only a signed axis permutation); see policies/latent_p.py.
    """
    if context.artifact is None:
        raise CnvaeError("a latent-space method needs a checkpoint; pass --checkpoint")
    world_model = _world_model(str(context.artifact), context.device)
    core = LatentPController(world_model, context.condition, ControllerSettings.kp, ControllerSettings.stop_tolerance,
                             control=control, goal=goal)
    return CNVAEPolicy(core)


@functools.lru_cache(maxsize=8)
def _blob_model(path: str) -> BlobModel:
    return BlobModel.load(path)


def blob_factory(context: MethodContext, goal: str = "per_object") -> Policy:
    """Classical visual servoing of the object's colour blob (policies/blob.py), fitted on the data set;
    goal as for the latent methods: the condition's own goal pixel or one goal for every object."""
    if context.artifact is None:
        raise CnvaeError("blob needs its fitted model (blob.json, built by the benchmark); pass --checkpoint")
    model = _blob_model(str(context.artifact))
    return BlobPolicy(model, model.goal_of(context.condition, goal), context.max_step_m)


@functools.lru_cache(maxsize=8)
def _regressor(path: str, device: str = "cpu") -> Regressor:
    return load_regressor(path, device)


def regressor_factory(context: MethodContext) -> Policy:
    """P control on the object position a supervised CNN reads off the image (world_model/regressor.py)."""
    if context.artifact is None:
        raise CnvaeError("regressor needs its trained checkpoint (built by the benchmark); pass --checkpoint")
    return RegressorPolicy(_regressor(str(context.artifact), context.device), context.max_step_m)


def auto_condition_factory(context: MethodContext) -> Policy:
    """CNVAE latent P control with the condition inferred from each trial's first image, ignoring
    the trial's hand-picked condition (policies/auto_condition.py)."""
    return latent_p_factory(replace(context, condition="auto"))


def oracle_4dof_factory(context: MethodContext, axes: tuple[int, ...] = (0, 1, 2, 3)) -> Policy:
    """The scripted upper baseline of PreGrasp4DoF: moves by the true pose error (privileged) on `axes`."""
    if context.action_scale is None or len(context.action_scale) != 4:
        raise CnvaeError("a 4-DoF method runs in PreGrasp4DoF (POSE_4DOF); this trial has no 4-D action scale")
    return Oracle4DoFPolicy(context.action_scale, axes=axes)


def latent_p_xy_only_factory(context: MethodContext) -> Policy:
    """A planar (2-D) checkpoint's latent P control in PreGrasp4DoF: xy only, height and yaw held."""
    if context.action_scale is None or len(context.action_scale) != 4:
        raise CnvaeError("an xy-only 4-DoF method runs in PreGrasp4DoF (POSE_4DOF); this trial has no 4-D action scale")
    return PaddedActionPolicy(latent_p_factory(context), 4, axes=(0, 1))


# Methods of the 4-DoF benchmark (bench/fourdof.py): name -> (factory, needs a checkpoint, title).
FOURDOF_METHODS: dict[str, tuple[Callable[[MethodContext], Policy], bool, str]] = {
    "oracle.4dof": (oracle_4dof_factory, False, "Oracle 4-DoF (true state)"),
    "cnvae.4dof": (latent_p_factory, True, "Conditional NewtonianVAE 4-DoF"),
    "cnvae.4dof.one_goal": (functools.partial(latent_p_factory, goal="one_goal"), True,
                            "Conditional NewtonianVAE 4-DoF, one goal"),
    "nvae.4dof": (latent_p_factory, True, "NewtonianVAE 4-DoF"),
    "nvae.4dof.one_goal": (functools.partial(latent_p_factory, goal="one_goal"), True, "NewtonianVAE 4-DoF, one goal"),
    "cnvae.xy_only": (latent_p_xy_only_factory, True, "Conditional NewtonianVAE, xy only"),
    "oracle.xy_only": (functools.partial(oracle_4dof_factory, axes=(0, 1)), False, "Oracle, xy only (true state)"),
}


BLOB_METHODS = {"blob": "per_object", "blob.one_goal": "one_goal"}  # name -> goal protocol
REGRESSOR_METHODS = {"regressor": 0, "regressor.aug": 1}  # name -> augmentation level (world_model/augment.py)
# The world models a benchmark trains: name -> (architecture, augmentation level). The robust ones
# see every training sequence under the "cell" recipe (light, hue, blotches, noise).
WORLD_MODELS: dict[str, tuple[str, int]] = {"nvae": ("nvae", 0), "cnvae": ("cnvae", 0),
                                            "nvae.robust": ("nvae", 2), "cnvae.robust": ("cnvae", 2)}
MODEL_TITLES = {"nvae": "NewtonianVAE", "cnvae": "Conditional NewtonianVAE (Proposed)",
                "nvae.robust": "NewtonianVAE, cell randomization",
                "cnvae.robust": "Conditional NewtonianVAE, cell randomization"}
# Built-in latent methods: name -> (model whose checkpoint it runs, goal protocol, control).
# The plain names are today's methods; ".one_goal" uses one goal for every object; ".latent_units"
# controls by the paper's Eq. (6) in latent units.
LATENT_METHODS: dict[str, tuple[str, str, str]] = {
    f"{model}{'.latent_units' if control == 'latent_units' else ''}{'.one_goal' if goal == 'one_goal' else ''}": (model, goal, control)
    for control in ("ls_map", "latent_units") for goal in ("per_object", "one_goal") for model in MODEL_TITLES
}


def latent_method_title(name: str) -> str:
    """Column title of a built-in latent method, e.g. "NewtonianVAE, one goal"."""
    model, goal, control = LATENT_METHODS[name]
    extras = [text for text, on in (("Eq. 6 latent units", control == "latent_units"), ("one goal", goal == "one_goal")) if on]
    return ", ".join([MODEL_TITLES[model], *extras])


def method_model(name: str) -> str | None:
    """The world model (a key of :data:`WORLD_MODELS`) whose checkpoint built-in method `name` runs; None if
    it runs none."""
    if name == "cnvae.auto":
        return "cnvae"
    return LATENT_METHODS[name][0] if name in LATENT_METHODS else None


def training_augment(name: str) -> int:
    """The augmentation level (world_model/augment.py) the artifact of built-in method `name` trained with
    (0: none, or a method that trains nothing)."""
    if name in REGRESSOR_METHODS:
        return REGRESSOR_METHODS[name]
    model = method_model(name)
    return WORLD_MODELS[model][1] if model else 0


def _register_builtins() -> None:
    if "oracle" in _REGISTRY:
        return
    register_method("oracle", oracle_factory, uses_camera=False, title="Oracle (true state)", privileged=True)
    register_method("stay", stay_factory, uses_camera=False, title="Do nothing (stays at the start)")
    register_method("pixel_oracle", pixel_oracle_factory, uses_camera=False, privileged=True,
                    title="Pixel ceiling (true object centre in the image)")
    for name, (_, goal, control) in LATENT_METHODS.items():
        register_method(name, functools.partial(latent_p_factory, goal=goal, control=control), needs_artifact=True,
                        title=latent_method_title(name))
    register_method("cnvae.auto", auto_condition_factory, needs_artifact=True,
                    title=f"{MODEL_TITLES['cnvae']}, automatic condition", same_rollout_as="cnvae")
    for name, goal in BLOB_METHODS.items():
        register_method(name, functools.partial(blob_factory, goal=goal), needs_artifact=True,
                        title="Blob servoing (no learning)" + (", one goal" if goal == "one_goal" else ""))
    for name, augment in REGRESSOR_METHODS.items():
        register_method(name, regressor_factory, needs_artifact=True,
                        title="CNN regressor (supervised)" + (", light augmentation" if augment else ""))
    for name, (factory, needs_artifact, title) in FOURDOF_METHODS.items():
        register_method(name, factory, needs_artifact=needs_artifact, uses_camera=needs_artifact, title=title,
                        privileged=not needs_artifact)  # the 4-DoF oracles
