"""Rows cannot move: every method list and table derived from the one table of methods (engine/methods.py's
BUILTIN_METHOD_SPECS) and every task list derived from the task registrations (envs/task_registry.py) equals
the literal it replaced, names and order alike."""
from __future__ import annotations

import functools

import pytest

import cnvae_suite  # noqa: F401  (registers the tasks)
from cnvae_suite.bench.engine import methods
from cnvae_suite.bench.engine.trial import HOOKS_BY_KIND, TASK_HOOKS, PoseTaskHooks, TaskHooks, task_hooks
from cnvae_suite.bench.experiments import benchmark, fourdof, stress
from cnvae_suite.envs import task_registry
from cnvae_suite.envs.factory import ENV_NAMES, TASK_CLASSES
from cnvae_suite.envs.gymnasium_env import GYMNASIUM_IDS
from cnvae_suite.envs.pregrasp_4dof import PreGrasp4DoF
from cnvae_suite.envs.pregrasp_grasping import PreGraspGrasping
from cnvae_suite.envs.pregrasp_positioning import PreGraspPositioning
from cnvae_suite.errors import CnvaeError

# -- the literals these lists were before they were derived (commit 1e6fee5) --------------------------------
BUILTIN_METHODS = ("oracle", "stay", "blob", "blob.one_goal", "regressor", "regressor.aug", "nvae", "cnvae", "nvae.one_goal",
                   "cnvae.one_goal", "cnvae.auto", "nvae.robust", "cnvae.robust", "nvae.robust.one_goal",
                   "cnvae.robust.one_goal")
TABLE_METHODS = ("nvae", "cnvae", "nvae.one_goal", "cnvae.one_goal", "cnvae.auto", "nvae.robust", "cnvae.robust",
                 "nvae.robust.one_goal", "cnvae.robust.one_goal", "blob", "blob.one_goal", "regressor", "regressor.aug",
                 "stay", "oracle")
FIRST_SEED_ONLY_METHODS = ("cnvae.auto",)
STRESS_DEFAULT_METHODS = ("oracle", "pixel_oracle", "blob", "regressor", "regressor.aug", "nvae", "cnvae", "nvae.robust",
                          "cnvae.robust")
FOURDOF_RUN_METHODS = ("cnvae.4dof", "cnvae.4dof.one_goal", "nvae.4dof", "nvae.4dof.one_goal", "cnvae.xy_only",
                       "oracle.4dof", "oracle.xy_only")
FOURDOF_METHOD_MODEL = {"cnvae.4dof": "cnvae_4dof", "cnvae.4dof.one_goal": "cnvae_4dof", "nvae.4dof": "nvae_4dof",
                        "nvae.4dof.one_goal": "nvae_4dof", "cnvae.xy_only": "cnvae_xy"}
BLOB_METHODS = {"blob": "per_object", "blob.one_goal": "one_goal"}
REGRESSOR_METHODS = {"regressor": 0, "regressor.aug": 1}
WORLD_MODELS = {"nvae": ("nvae", 0), "cnvae": ("cnvae", 0), "nvae.robust": ("nvae", 2), "cnvae.robust": ("cnvae", 2)}
MODEL_TITLES = {"nvae": "NewtonianVAE", "cnvae": "Conditional NewtonianVAE (Proposed)",
                "nvae.robust": "NewtonianVAE, cell randomization",
                "cnvae.robust": "Conditional NewtonianVAE, cell randomization"}
LATENT_METHODS = {
    "nvae": ("nvae", "per_object", "ls_map"), "cnvae": ("cnvae", "per_object", "ls_map"),
    "nvae.robust": ("nvae.robust", "per_object", "ls_map"), "cnvae.robust": ("cnvae.robust", "per_object", "ls_map"),
    "nvae.one_goal": ("nvae", "one_goal", "ls_map"), "cnvae.one_goal": ("cnvae", "one_goal", "ls_map"),
    "nvae.robust.one_goal": ("nvae.robust", "one_goal", "ls_map"),
    "cnvae.robust.one_goal": ("cnvae.robust", "one_goal", "ls_map"),
    "nvae.latent_units": ("nvae", "per_object", "latent_units"), "cnvae.latent_units": ("cnvae", "per_object", "latent_units"),
    "nvae.robust.latent_units": ("nvae.robust", "per_object", "latent_units"),
    "cnvae.robust.latent_units": ("cnvae.robust", "per_object", "latent_units"),
    "nvae.latent_units.one_goal": ("nvae", "one_goal", "latent_units"),
    "cnvae.latent_units.one_goal": ("cnvae", "one_goal", "latent_units"),
    "nvae.robust.latent_units.one_goal": ("nvae.robust", "one_goal", "latent_units"),
    "cnvae.robust.latent_units.one_goal": ("cnvae.robust", "one_goal", "latent_units"),
}
# registry order -> (needs_artifact, uses_camera, title, same_rollout_as, privileged, method_model, training_augment,
#                    factory function, its keywords)
REGISTERED = {
    "oracle": (False, False, "Oracle (true state)", None, True, None, 0, "oracle_factory", {}),
    "stay": (False, False, "Do nothing (stays at the start)", None, False, None, 0, "stay_factory", {}),
    "pixel_oracle": (False, False, "Pixel ceiling (true object centre in the image)", None, True, None, 0,
                     "pixel_oracle_factory", {}),
    **{name: (True, True, title, None, False, model, augment, "latent_p_factory", {"goal": goal, "control": control})
       for name, (title, model, augment, goal, control) in {
           "nvae": ("NewtonianVAE", "nvae", 0, "per_object", "ls_map"),
           "cnvae": ("Conditional NewtonianVAE (Proposed)", "cnvae", 0, "per_object", "ls_map"),
           "nvae.robust": ("NewtonianVAE, cell randomization", "nvae.robust", 2, "per_object", "ls_map"),
           "cnvae.robust": ("Conditional NewtonianVAE, cell randomization", "cnvae.robust", 2, "per_object", "ls_map"),
           "nvae.one_goal": ("NewtonianVAE, one goal", "nvae", 0, "one_goal", "ls_map"),
           "cnvae.one_goal": ("Conditional NewtonianVAE (Proposed), one goal", "cnvae", 0, "one_goal", "ls_map"),
           "nvae.robust.one_goal": ("NewtonianVAE, cell randomization, one goal", "nvae.robust", 2, "one_goal", "ls_map"),
           "cnvae.robust.one_goal": ("Conditional NewtonianVAE, cell randomization, one goal", "cnvae.robust", 2,
                                     "one_goal", "ls_map"),
           "nvae.latent_units": ("NewtonianVAE, Eq. 6 latent units", "nvae", 0, "per_object", "latent_units"),
           "cnvae.latent_units": ("Conditional NewtonianVAE (Proposed), Eq. 6 latent units", "cnvae", 0, "per_object",
                                  "latent_units"),
           "nvae.robust.latent_units": ("NewtonianVAE, cell randomization, Eq. 6 latent units", "nvae.robust", 2,
                                        "per_object", "latent_units"),
           "cnvae.robust.latent_units": ("Conditional NewtonianVAE, cell randomization, Eq. 6 latent units",
                                         "cnvae.robust", 2, "per_object", "latent_units"),
           "nvae.latent_units.one_goal": ("NewtonianVAE, Eq. 6 latent units, one goal", "nvae", 0, "one_goal",
                                          "latent_units"),
           "cnvae.latent_units.one_goal": ("Conditional NewtonianVAE (Proposed), Eq. 6 latent units, one goal", "cnvae", 0,
                                           "one_goal", "latent_units"),
           "nvae.robust.latent_units.one_goal": ("NewtonianVAE, cell randomization, Eq. 6 latent units, one goal",
                                                 "nvae.robust", 2, "one_goal", "latent_units"),
           "cnvae.robust.latent_units.one_goal": ("Conditional NewtonianVAE, cell randomization, Eq. 6 latent units, "
                                                  "one goal", "cnvae.robust", 2, "one_goal", "latent_units"),
       }.items()},
    "cnvae.auto": (True, True, "Conditional NewtonianVAE (Proposed), automatic condition", "cnvae", False, "cnvae", 0,
                   "auto_condition_factory", {}),
    "blob": (True, True, "Blob servoing (no learning)", None, False, None, 0, "blob_factory", {"goal": "per_object"}),
    "blob.one_goal": (True, True, "Blob servoing (no learning), one goal", None, False, None, 0, "blob_factory",
                      {"goal": "one_goal"}),
    "regressor": (True, True, "CNN regressor (supervised)", None, False, None, 0, "regressor_factory", {}),
    "regressor.aug": (True, True, "CNN regressor (supervised), light augmentation", None, False, None, 1,
                      "regressor_factory", {}),
    "oracle.4dof": (False, False, "Oracle 4-DoF (true state)", None, True, None, 0, "oracle_4dof_factory", {}),
    "cnvae.4dof": (True, True, "Conditional NewtonianVAE 4-DoF", None, False, None, 0, "latent_p_factory", {}),
    "cnvae.4dof.one_goal": (True, True, "Conditional NewtonianVAE 4-DoF, one goal", None, False, None, 0,
                            "latent_p_factory", {"goal": "one_goal"}),
    "nvae.4dof": (True, True, "NewtonianVAE 4-DoF", None, False, None, 0, "latent_p_factory", {}),
    "nvae.4dof.one_goal": (True, True, "NewtonianVAE 4-DoF, one goal", None, False, None, 0, "latent_p_factory",
                           {"goal": "one_goal"}),
    "cnvae.xy_only": (True, True, "Conditional NewtonianVAE, xy only", None, False, None, 0, "latent_p_xy_only_factory", {}),
    "oracle.xy_only": (False, False, "Oracle, xy only (true state)", None, True, None, 0, "oracle_4dof_factory",
                       {"axes": (0, 1)}),
}
FOURDOF_METHODS = {  # engine.methods.FOURDOF_METHODS: name -> (factory function, its keywords, needs a checkpoint, title)
    name: (function, keywords, needs_artifact, title)
    for name, (needs_artifact, _, title, _, _, _, _, function, keywords) in REGISTERED.items()
    if name in FOURDOF_RUN_METHODS
}
TASKS = {"PreGraspPositioning": (PreGraspPositioning, "cnvae_suite/PreGraspPositioning-v0", TaskHooks),
         "PreGraspGrasping": (PreGraspGrasping, "cnvae_suite/PreGraspGrasping-v0", TaskHooks),
         "PreGrasp4DoF": (PreGrasp4DoF, "cnvae_suite/PreGrasp4DoF-v0", PoseTaskHooks)}


def _factory(factory) -> tuple[str, dict]:
    if isinstance(factory, functools.partial):
        return factory.func.__name__, dict(factory.keywords)
    return factory.__name__, {}


def test_the_benchmark_and_table_orders_are_unchanged():
    assert benchmark.BUILTIN_METHODS == BUILTIN_METHODS
    assert benchmark.TABLE_METHODS == TABLE_METHODS
    assert benchmark.FIRST_SEED_ONLY_METHODS == FIRST_SEED_ONLY_METHODS


def test_the_stress_and_4dof_method_lists_are_unchanged():
    assert stress.DEFAULT_METHODS == STRESS_DEFAULT_METHODS
    assert fourdof.METHODS == FOURDOF_RUN_METHODS
    assert fourdof.METHOD_MODEL == FOURDOF_METHOD_MODEL
    assert list(fourdof.METHOD_MODEL) == list(FOURDOF_METHOD_MODEL)


def test_the_engine_tables_are_unchanged():
    for derived, literal in ((methods.BLOB_METHODS, BLOB_METHODS), (methods.REGRESSOR_METHODS, REGRESSOR_METHODS),
                             (methods.WORLD_MODELS, WORLD_MODELS), (methods.MODEL_TITLES, MODEL_TITLES),
                             (methods.LATENT_METHODS, LATENT_METHODS)):
        assert derived == literal and list(derived) == list(literal)
    fourdof_methods = {name: (*_factory(factory), needs_artifact, title)
                       for name, (factory, needs_artifact, title) in methods.FOURDOF_METHODS.items()}
    assert fourdof_methods == FOURDOF_METHODS and list(fourdof_methods) == list(FOURDOF_METHODS)
    assert {name: methods.latent_method_title(name) for name in LATENT_METHODS} == {
        name: REGISTERED[name][2] for name in LATENT_METHODS}


def test_every_builtin_registers_as_before():
    assert methods.registered_methods()[:len(REGISTERED)] == list(REGISTERED)
    for name, expected in REGISTERED.items():
        method = methods.resolve_method(name)
        got = (method.needs_artifact, method.uses_camera, method.title, method.same_rollout_as, method.privileged,
               methods.method_model(name), methods.training_augment(name), *_factory(method.factory))
        assert got == expected, name
        assert methods.registered_title(name) == expected[2] and methods.registered_privileged(name) == expected[4]
    assert methods.method_model("no_such_method") is None and methods.training_augment("no_such_method") == 0


def test_the_task_lists_are_unchanged():
    assert TASK_CLASSES == {name: cls for name, (cls, _, _) in TASKS.items()} and list(TASK_CLASSES) == list(TASKS)
    assert ENV_NAMES == tuple(TASKS)
    assert GYMNASIUM_IDS == {name: gym_id for name, (_, gym_id, _) in TASKS.items()}
    assert list(GYMNASIUM_IDS) == list(TASKS)
    assert list(TASK_HOOKS) == list(TASKS)
    for name, (_, _, hooks) in TASKS.items():
        assert type(TASK_HOOKS[name]) is hooks and type(task_hooks(name)) is hooks


def test_each_list_is_placed_by_the_specs():
    specs = {spec.name: spec for spec in methods.BUILTIN_METHOD_SPECS}
    assert list(specs) == list(REGISTERED)
    assert {name for name, spec in specs.items() if spec.fourdof is not None and spec.model} == set(FOURDOF_METHOD_MODEL)
    assert all(specs[name].model in fourdof.MODEL_DATA for name in FOURDOF_METHOD_MODEL)
    assert methods.methods_where(artifact="blob") == tuple(BLOB_METHODS)
    assert methods.builtin_spec("cnvae.auto").same_rollout_as == "cnvae"
    with pytest.raises(CnvaeError, match="not a built-in method"):
        methods.builtin_spec("no_such_method")
    with pytest.raises(CnvaeError, match="at most one of"):
        methods.methods_where(benchmark=True, table=True)
    with pytest.raises(CnvaeError, match="give spec fields"):
        methods.methods_where(colour="red")


def test_a_task_registers_once_and_every_list_reads_it(monkeypatch):
    assert set(HOOKS_BY_KIND) == set(task_registry.HOOK_KINDS)
    assert {name: spec.trial_hooks for name, spec in task_registry.registered_tasks().items()} == {
        "PreGraspPositioning": "planar", "PreGraspGrasping": "planar", "PreGrasp4DoF": "pose_4dof"}
    monkeypatch.setattr(task_registry, "_TASKS", dict(task_registry._TASKS))  # leave the suite's registry as it was

    @task_registry.register_task("MyPoseTask", trial_hooks="pose_4dof")
    class MyPoseTask(PreGrasp4DoF):
        pass

    assert task_registry.task_spec("MyPoseTask").gymnasium_id == "cnvae_suite/MyPoseTask-v0"
    assert type(task_hooks("MyPoseTask")) is PoseTaskHooks
    with pytest.raises(CnvaeError, match="class name"):
        task_registry.register_task("OtherName")(type("NotOther", (), {}))
    with pytest.raises(CnvaeError, match="trial_hooks='spin' is unknown"):
        task_registry.register_task("Spin", trial_hooks="spin")
    with pytest.raises(CnvaeError, match="is task 'PreGraspGrasping'"):
        task_registry.register_task("Clash", gymnasium_id="cnvae_suite/PreGraspGrasping-v0")(type("Clash", (), {}))
    with pytest.raises(CnvaeError, match="not a cnvae-suite task; allowed: PreGraspPositioning"):
        task_hooks("NoSuchTask")
