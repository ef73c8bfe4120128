"""The built-in methods: their factories and the one table of their facts (:data:`BUILTIN_METHOD_SPECS`).

One :class:`MethodSpec` per built-in method holds its name, title, factory, the model whose checkpoint it
runs, goal protocol, artifact kind, training augmentation, camera use, privilege, same rollout, and where it
is listed: the benchmark's run order, the columns of Tables II/III, the stress suites' default methods, the
4-DoF benchmark. Every method list of the suite is derived from this table (:func:`methods_where`);
engine/methods.py registers each spec as a :class:`~cnvae_suite.bench.engine.methods.Method`.
"""
from __future__ import annotations

import functools
from dataclasses import dataclass, replace
from typing import Any, Callable

from cnvae_suite.bench.engine.method_context import MethodContext, Policy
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


# -- the one table of built-in methods ------------------------------------------------------------
# The world models a benchmark trains: name -> (architecture, augmentation level, table title). The robust
# ones see every training sequence under the "cell" recipe (light, hue, blotches, noise).
_MODELS: dict[str, tuple[str, int, str]] = {
    "nvae": ("nvae", 0, "NewtonianVAE"), "cnvae": ("cnvae", 0, "Conditional NewtonianVAE (Proposed)"),
    "nvae.robust": ("nvae", 2, "NewtonianVAE, cell randomization"),
    "cnvae.robust": ("cnvae", 2, "Conditional NewtonianVAE, cell randomization")}
WORLD_MODELS: dict[str, tuple[str, int]] = {name: (arch, augment) for name, (arch, augment, _) in _MODELS.items()}
MODEL_TITLES: dict[str, str] = {name: title for name, (_, _, title) in _MODELS.items()}
ARTIFACTS = ("world_model", "regressor", "blob")  # what a method's checkpoint is (MethodSpec.artifact)
LISTS = ("benchmark", "table", "stress", "fourdof")  # the method lists a MethodSpec places itself in, by position


@dataclass(frozen=True)
class MethodSpec:
    """Every fact about one built-in method; every method list and table of the suite is derived from these."""

    name: str
    title: str  # its one title, in every table
    factory: Callable[[MethodContext], Policy]
    model: str | None = None  # the model whose checkpoint it runs: a WORLD_MODELS key (4-DoF: fourdof.MODEL_DATA's)
    goal: str | None = None  # goal protocol: "per_object" (the condition's own goal) or "one_goal" (one for all)
    control: str | None = None  # a hand-conditioned latent method's control: "ls_map" or "latent_units"
    artifact: str | None = None  # what its checkpoint is (one of ARTIFACTS); None: it needs none
    augment: int = 0  # the augmentation level its artifact trained with (world_model/augment.py)
    uses_camera: bool = True
    privileged: bool = False  # Method.privileged
    same_rollout_as: str | None = None  # Method.same_rollout_as
    # Its position in each list (None: not in it): the benchmark's run order, the column of Tables II/III,
    # the default methods of every stress suite, the 4-DoF benchmark's run and table order.
    benchmark: int | None = None
    table: int | None = None
    stress: int | None = None
    fourdof: int | None = None
    first_seed_only: bool = False  # the benchmark runs it for its first training seed only

    @property
    def needs_artifact(self) -> bool:
        return self.artifact is not None


def _latent_title(model: str, goal: str, control: str) -> str:
    extras = [text for text, on in (("Eq. 6 latent units", control == "latent_units"), ("one goal", goal == "one_goal")) if on]
    return ", ".join([MODEL_TITLES[model], *extras])


def _latent(model: str, goal: str = "per_object", control: str = "ls_map", **lists: int) -> MethodSpec:
    """A latent P controller with `model`'s checkpoint: named `model`, plus ".latent_units" for the paper's Eq. (6)
    in latent units, plus ".one_goal" for one goal for every object."""
    name = f"{model}{'.latent_units' if control == 'latent_units' else ''}{'.one_goal' if goal == 'one_goal' else ''}"
    return MethodSpec(name, _latent_title(model, goal, control),
                      functools.partial(latent_p_factory, goal=goal, control=control), model=model, goal=goal,
                      control=control, artifact="world_model", augment=WORLD_MODELS[model][1], **lists)


_ONE, _UNITS = "one_goal", "latent_units"
BUILTIN_METHOD_SPECS: tuple[MethodSpec, ...] = (  # registered in this order
    MethodSpec("oracle", "Oracle (true state)", oracle_factory, uses_camera=False, privileged=True,
               benchmark=0, table=14, stress=0),
    MethodSpec("stay", "Do nothing (stays at the start)", stay_factory, uses_camera=False, benchmark=1, table=13),
    MethodSpec("pixel_oracle", "Pixel ceiling (true object centre in the image)", pixel_oracle_factory,
               uses_camera=False, privileged=True, stress=1),
    _latent("nvae", benchmark=6, table=0, stress=5),
    _latent("cnvae", benchmark=7, table=1, stress=6),
    _latent("nvae.robust", benchmark=11, table=5, stress=7),
    _latent("cnvae.robust", benchmark=12, table=6, stress=8),
    _latent("nvae", _ONE, benchmark=8, table=2),
    _latent("cnvae", _ONE, benchmark=9, table=3),
    _latent("nvae.robust", _ONE, benchmark=13, table=7),
    _latent("cnvae.robust", _ONE, benchmark=14, table=8),
    *(_latent(model, goal, _UNITS) for goal in ("per_object", _ONE) for model in _MODELS),
    MethodSpec("cnvae.auto", f"{MODEL_TITLES['cnvae']}, automatic condition", auto_condition_factory, model="cnvae",
               goal="per_object", artifact="world_model", same_rollout_as="cnvae", benchmark=10, table=4,
               first_seed_only=True),
    MethodSpec("blob", "Blob servoing (no learning)", functools.partial(blob_factory, goal="per_object"),
               goal="per_object", artifact="blob", benchmark=2, table=9, stress=2),
    MethodSpec("blob.one_goal", "Blob servoing (no learning), one goal", functools.partial(blob_factory, goal=_ONE),
               goal=_ONE, artifact="blob", benchmark=3, table=10),
    MethodSpec("regressor", "CNN regressor (supervised)", regressor_factory, artifact="regressor",
               benchmark=4, table=11, stress=3),
    MethodSpec("regressor.aug", "CNN regressor (supervised), light augmentation", regressor_factory,
               artifact="regressor", augment=1, benchmark=5, table=12, stress=4),
    # the 4-DoF benchmark's (bench/fourdof.py; PreGrasp4DoF only)
    MethodSpec("oracle.4dof", "Oracle 4-DoF (true state)", oracle_4dof_factory, uses_camera=False, privileged=True,
               fourdof=5),
    MethodSpec("cnvae.4dof", "Conditional NewtonianVAE 4-DoF", latent_p_factory, model="cnvae_4dof", goal="per_object",
               artifact="world_model", fourdof=0),
    MethodSpec("cnvae.4dof.one_goal", "Conditional NewtonianVAE 4-DoF, one goal",
               functools.partial(latent_p_factory, goal=_ONE), model="cnvae_4dof", goal=_ONE, artifact="world_model",
               fourdof=1),
    MethodSpec("nvae.4dof", "NewtonianVAE 4-DoF", latent_p_factory, model="nvae_4dof", goal="per_object",
               artifact="world_model", fourdof=2),
    MethodSpec("nvae.4dof.one_goal", "NewtonianVAE 4-DoF, one goal", functools.partial(latent_p_factory, goal=_ONE),
               model="nvae_4dof", goal=_ONE, artifact="world_model", fourdof=3),
    MethodSpec("cnvae.xy_only", "Conditional NewtonianVAE, xy only", latent_p_xy_only_factory, model="cnvae_xy",
               goal="per_object", artifact="world_model", fourdof=4),
    MethodSpec("oracle.xy_only", "Oracle, xy only (true state)", functools.partial(oracle_4dof_factory, axes=(0, 1)),
               uses_camera=False, privileged=True, fourdof=6),
)
_SPECS: dict[str, MethodSpec] = {spec.name: spec for spec in BUILTIN_METHOD_SPECS}


def _check_specs() -> None:
    """One spec per name, a known artifact kind, and each list's positions 0, 1, ... with none twice."""
    if len(_SPECS) != len(BUILTIN_METHOD_SPECS):
        raise CnvaeError("two built-in methods share a name")
    if any(spec.artifact not in (None, *ARTIFACTS) for spec in BUILTIN_METHOD_SPECS):
        raise CnvaeError(f"a built-in method's artifact is not one of {', '.join(ARTIFACTS)}")
    for where in LISTS:
        positions = sorted(getattr(spec, where) for spec in BUILTIN_METHOD_SPECS if getattr(spec, where) is not None)
        if positions != list(range(len(positions))):
            raise CnvaeError(f"the built-in methods' {where} positions are {positions}, not 0..{len(positions) - 1}")


_check_specs()


def builtin_spec(name: str) -> MethodSpec:
    """The spec of built-in method `name`; CnvaeError for another name."""
    if name not in _SPECS:
        raise CnvaeError(f"{name!r} is not a built-in method; built-in: {', '.join(_SPECS)}")
    return _SPECS[name]


def methods_where(**facts: Any) -> tuple[str, ...]:
    """Names of the built-in methods whose spec fields equal `facts`, in the table's order; a list of
    :data:`LISTS` given as True keeps the methods placed in it, in its order (``methods_where(table=True)``)."""
    unknown = sorted(set(facts) - set(MethodSpec.__dataclass_fields__))
    ordered = [key for key in LISTS if facts.get(key) is True]
    if unknown or len(ordered) > 1:
        raise CnvaeError(f"methods_where({', '.join(facts)}): give spec fields and at most one of {', '.join(LISTS)}")
    specs = [spec for spec in BUILTIN_METHOD_SPECS
             if all(getattr(spec, key) is not None if key in ordered else getattr(spec, key) == value
                    for key, value in facts.items())]
    if ordered:
        specs.sort(key=lambda spec: getattr(spec, ordered[0]))
    return tuple(spec.name for spec in specs)


# Derived views of the table, by the names the suite has always read them under.
# The 4-DoF benchmark's: name -> (factory, needs a checkpoint, title).
FOURDOF_METHODS: dict[str, tuple[Callable[[MethodContext], Policy], bool, str]] = {
    spec.name: (spec.factory, spec.needs_artifact, spec.title) for spec in BUILTIN_METHOD_SPECS if spec.fourdof is not None}
BLOB_METHODS = {name: _SPECS[name].goal for name in methods_where(artifact="blob")}  # name -> goal protocol
REGRESSOR_METHODS = {name: _SPECS[name].augment for name in methods_where(artifact="regressor")}  # name -> its augment
# The hand-conditioned latent methods: name -> (model whose checkpoint it runs, goal protocol, control).
LATENT_METHODS: dict[str, tuple[str, str, str]] = {
    spec.name: (spec.model, spec.goal, spec.control) for spec in BUILTIN_METHOD_SPECS if spec.control is not None}


def latent_method_title(name: str) -> str:
    """Column title of a built-in latent method, e.g. "NewtonianVAE, one goal"."""
    return _latent_title(*LATENT_METHODS[name])


def method_model(name: str) -> str | None:
    """The world model (a key of :data:`WORLD_MODELS`) whose checkpoint built-in method `name` runs; None if
    it runs none of those."""
    spec = _SPECS.get(name)
    return spec.model if spec is not None and spec.model in WORLD_MODELS else None


def training_augment(name: str) -> int:
    """The augmentation level (world_model/augment.py) the artifact of built-in method `name` trained with
    (0: none, or a method that trains nothing)."""
    spec = _SPECS.get(name)
    return spec.augment if spec is not None else 0
