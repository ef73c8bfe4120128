"""The one way to build a PreGrasp env: from recorded ``env_meta = {env_name, env_kwargs}``.

Data sets, checkpoints and trial manifests record the env they were made with as robomimic does:
``{"env_name": ..., "env_kwargs": {...}}`` where ``env_kwargs`` are the constructor's own keywords.
:func:`make_env` rebuilds that env anywhere; :func:`env_meta` reads the record off a live env; and
:func:`check_same_rendering` refuses to run a model in an env that renders or acts differently from
the one its training data came from.
"""
from __future__ import annotations

import copy
import inspect
from typing import Any, Mapping, Sequence

from cnvae_suite.envs.pregrasp_4dof import PreGrasp4DoF
from cnvae_suite.envs.pregrasp_grasping import PreGraspGrasping  # noqa: F401  (imported: registers the task)
from cnvae_suite.envs.pregrasp_positioning import PreGraspPositioning
from cnvae_suite.envs.task_registry import registered_tasks, task_spec
from cnvae_suite.errors import CnvaeError

# The task list, derived from the tasks' one registration each (@register_task on the class,
# envs/task_registry.py): the factory builds these, gymnasium registers their ids (envs/gymnasium_env.py)
# and the trial engine picks their hooks by the registered kind (bench/engine/trial.py).
TASK_CLASSES: dict[str, type[PreGraspPositioning]] = {name: spec.env_class for name, spec in registered_tasks().items()}
ENV_NAMES = tuple(TASK_CLASSES)
# Constructor keywords that fix what the camera sees and what an action does: recorded with every
# data set, checkpoint and manifest. Object, seeds, paths and observation switches are per use.
RECORDED_KWARGS = (
    "robots",
    "gripper_types",
    "controller_configs",
    "working_height_m",
    "camera_fovy_deg",
    "camera_names",
    "camera_heights",
    "camera_widths",
    "camera_supersample",
    "control_freq",
    "model_timestep_s",
    "table_full_size",
    "start_radius_m",
    "success_threshold_m",
)


def _env_class(env_name: str) -> type[PreGraspPositioning]:
    return task_spec(env_name).env_class  # CnvaeError naming the registered tasks for another name


def default_env_meta(env_name: str = "PreGraspPositioning", **env_kwargs: Any) -> dict[str, Any]:
    """The env_meta of ``env_name`` built with its defaults, updated by ``env_kwargs`` (recorded keys only)."""
    from cnvae_suite.envs.pregrasp_positioning import default_controller_config, normalised_env_kwargs

    if env_name == "PreGrasp4DoF":
        return _default_4dof_env_meta(**env_kwargs)
    unknown = sorted(set(env_kwargs) - set(RECORDED_KWARGS))
    if unknown:
        raise CnvaeError(f"env_kwargs {unknown} are not recorded keywords; allowed: {', '.join(RECORDED_KWARGS)}")
    _env_class(env_name)
    defaults = {name: p.default for name, p in inspect.signature(PreGraspPositioning.__init__).parameters.items()}
    kwargs = {name: defaults[name] for name in RECORDED_KWARGS}
    kwargs["controller_configs"] = default_controller_config()
    kwargs.update(env_kwargs)
    return {"env_name": env_name, "env_kwargs": normalised_env_kwargs(kwargs)}


def _default_4dof_env_meta(**env_kwargs: Any) -> dict[str, Any]:
    """PreGrasp4DoF's defaults: the grasping task's, the POSE_4DOF controller, and its yaw and height ranges."""
    from cnvae_suite.envs.pregrasp_4dof import RECORDED_4DOF_KWARGS, default_4dof_controller_config
    from cnvae_suite.envs.pregrasp_positioning import normalised_env_kwargs

    own = {name: env_kwargs.pop(name) for name in list(env_kwargs) if name in RECORDED_4DOF_KWARGS}
    meta = default_env_meta("PreGraspGrasping", **{"controller_configs": default_4dof_controller_config(), **env_kwargs})
    defaults = {name: p.default for name, p in inspect.signature(PreGrasp4DoF.__init__).parameters.items()}
    meta["env_kwargs"].update(normalised_env_kwargs({**{name: defaults[name] for name in RECORDED_4DOF_KWARGS}, **own}))
    return {"env_name": "PreGrasp4DoF", "env_kwargs": meta["env_kwargs"]}


def env_meta(env) -> dict[str, Any]:
    """The env_meta of a live PreGrasp env (what :func:`make_env` needs to rebuild it)."""
    return env.env_meta()


def make_env(meta: Mapping[str, Any], env_name: str | None = None, **overrides: Any):
    """Build the env ``meta`` records, with ``overrides`` (object, seed, use_camera_obs, ...) on top.

    ``env_name`` replaces the recorded task (a positioning record builds the grasping task).
    """
    if not isinstance(meta, Mapping) or "env_name" not in meta or not isinstance(meta.get("env_kwargs"), Mapping):
        raise CnvaeError(f"env_meta must be {{'env_name': ..., 'env_kwargs': {{...}}}}, got {str(meta)[:120]}")
    env_class = _env_class(env_name or meta["env_name"])
    kwargs = copy.deepcopy(dict(meta["env_kwargs"]))
    kwargs.update(overrides)
    return env_class(**kwargs)


def check_same_rendering(trained: Mapping[str, Any] | None, trial: Mapping[str, Any], what: str) -> None:
    """CnvaeError naming the first recorded keyword in which ``trial`` differs from ``trained``.

    ``trained`` is the env_meta of a model's training data (None: an old checkpoint without one).
    The task (positioning or grasping) may differ; everything that shapes images and actions may not.
    """
    from cnvae_suite.envs.pregrasp_positioning import normalised_env_kwargs

    if trained is None:
        return
    a, b = normalised_env_kwargs(trained["env_kwargs"]), normalised_env_kwargs(trial["env_kwargs"])
    for key in RECORDED_KWARGS:
        if key in ("start_radius_m", "success_threshold_m"):
            continue  # the trial's start distribution and threshold are the benchmark's choice
        if key == "controller_configs":
            # The composite on top may differ (PLANAR_XY in the data, CNVAE in a trial); the arm's
            # gains and the step size may not.
            # The step sizes the model's data moved by: max_step_m, and POSE_4DOF's z and yaw steps when its
            # data had them (a planar model may run xy-only in the 4-DoF task, whose z and yaw it never moves).
            steps = ("max_step_m", *(k for k in POSE_STEP_KEYS if k in _specific(a.get(key))))
            a_value, b_value = _arm_and_step(a.get(key), steps), _arm_and_step(b.get(key), steps)
        else:
            a_value, b_value = a.get(key), b.get(key)
        if a_value != b_value:
            raise CnvaeError(
                f"{what}: the trial env's {key} is {str(b_value)[:80]} but the model was trained on data with "
                f"{str(a_value)[:80]}; build the trial env from the checkpoint's env_meta"
            )


POSE_STEP_KEYS = ("max_step_z_m", "max_step_yaw_deg")  # POSE_4DOF's step sizes beside max_step_m


def _specific(controller_configs: Mapping[str, Any] | None) -> Mapping[str, Any]:
    return (controller_configs or {}).get("composite_controller_specific_configs") or {}


def _arm_and_step(controller_configs: Mapping[str, Any] | None, steps: Sequence[str]) -> tuple:
    """What of a composite controller config shapes the motion: the part controllers and the step sizes `steps`."""
    return (controller_configs or {}).get("body_parts"), *(_specific(controller_configs).get(key) for key in steps)


def max_step_m_of(meta: Mapping[str, Any]) -> float | None:
    """Metres the gripper is sent per unit action in the env ``meta`` records (None if not recorded).

    Read from the PLANAR_XY config (``controller_configs.composite_controller_specific_configs``);
    older records kept it as ``env_kwargs.max_step_m``.
    """
    kwargs = meta.get("env_kwargs", {}) if isinstance(meta, Mapping) else {}
    if "max_step_m" in kwargs:
        return float(kwargs["max_step_m"])
    specific = (kwargs.get("controller_configs") or {}).get("composite_controller_specific_configs") or {}
    return float(specific["max_step_m"]) if "max_step_m" in specific else None
