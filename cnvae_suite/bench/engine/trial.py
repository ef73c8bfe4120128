"""One trial in the simulator, for any registered method and any task (2-D positioning and grasping, 4-DoF).

Worker processes call :func:`init_worker` once (it keeps envs in a module cache and resolves the
method) and then :func:`run_trial` per TrialSpec. What differs between the tasks is a
:class:`TaskHooks` chosen by the manifest's env_name: which env a trial builds, how it starts, and
the result fields it adds. A trial is determined by its spec alone, so
results do not depend on how many workers run them. Every trial env is built by the env factory
from the manifest's ``env_meta``, and a method's checkpoint must come from an env that renders the
same (envs.factory.check_same_rendering).
"""
from __future__ import annotations

import json
from dataclasses import asdict, dataclass, field
from typing import Any, Callable

import numpy as np
import torch

from cnvae_suite.bench.engine.manifest import TrialSpec
from cnvae_suite.bench.engine.methods import MethodContext, resolve_method
from cnvae_suite.bench.engine.observations import ObservationGuard, privileged_keys
from cnvae_suite.envs.factory import check_same_rendering, make_env
from cnvae_suite.envs.perturbations import model_key, set_perturbation
from cnvae_suite.envs.pregrasp_positioning import gripper_swap_kwargs
from cnvae_suite.errors import CnvaeError
from cnvae_suite.world_model.checkpoint import CHECKPOINT_FORMAT, read_checkpoint
from cnvae_suite.world_model.regressor import REGRESSOR_FORMAT

# The grasping tasks and the gripper each grasps with (None: the gripper the manifest's env records).
# A swapped gripper keeps the camera where it was (envs.pregrasp_positioning.gripper_swap_kwargs),
# so every method positions exactly as with the recorded one.
GRASP_TASK_GRIPPERS: dict[str, str | None] = {"grasping": None, "grasping_2f85": "Robotiq85Gripper"}
DEFAULT_MAX_STEPS = 40  # control steps before a positioning trial gives up (the learned ones stop in about 10)


@dataclass(frozen=True)
class TrialSettings:
    """What every trial of one method in one run shares."""

    method: str  # the name rows are stored under
    method_ref: str  # how to find the method (a registered name, entry point or module:factory)
    env_meta: dict = field(default_factory=dict)  # the manifest's {"env_name", "env_kwargs"}
    checkpoint: str | None = None  # the method's artifact
    max_steps: int = DEFAULT_MAX_STEPS
    objects_file: tuple[str, ...] = ()
    ycb_root: str | None = None
    torch_threads: int = 1
    device: str = "cpu"  # where the method's torch models run (resolved: "cpu" or "cuda"; world_model/compute.py)
    perturbation: dict | None = None  # {"factor", "level", "seed"} for every trial (envs.perturbations); None: none
    # trial_id -> result of the method's same_rollout_as on the same checkpoint and settings
    # (harness.row_result): taken where the first action's condition is the trial's; None: roll out every trial
    reuse_results: dict | None = None


class TaskHooks:
    """The 2-D tasks (PreGraspPositioning, PreGraspGrasping): start at the spec's xy offset."""

    def env_name(self, task: str) -> str:
        """The env a trial of `task` builds."""
        return "PreGraspGrasping" if task in GRASP_TASK_GRIPPERS else "PreGraspPositioning"

    def sample_start_offset(self, env, rng: np.random.Generator) -> tuple[float, float]:
        """A manifest's start offset for this env's object (it must be fully in view)."""
        return tuple(env.sample_start_offset(rng))

    def context_fields(self, env) -> dict[str, Any]:
        """MethodContext fields beyond object, condition, artifact and step size."""
        return {}

    def reset(self, env, spec: TrialSpec) -> tuple[dict, dict[str, Any]]:
        """Reset to the spec's start: (first obs, result fields that describe the start)."""
        return env.reset(start_offset_xy_m=spec.start_offset_xy_m), {}

    def result_fields(self, env) -> dict[str, Any]:
        """Result fields read where the policy stopped, beyond the planar error and success."""
        return {}


class PoseTaskHooks(TaskHooks):
    """PreGrasp4DoF: the start yaw and height come from the spec's seed; success is the whole pose's."""

    def env_name(self, task: str) -> str:
        return "PreGrasp4DoF"  # the same env positions and grasps

    def sample_start_offset(self, env, rng: np.random.Generator) -> tuple[float, float]:
        env.start_height_offset_m = env.start_height_range_m[0]  # in view from the lowest start: from every start
        return tuple(env.sample_start_offset(rng))

    def context_fields(self, env) -> dict[str, Any]:
        return {"action_scale": tuple(float(v) for v in env.controller.action_scale)}

    def reset(self, env, spec: TrialSpec) -> tuple[dict, dict[str, Any]]:
        yaw_deg, height_m = start_yaw_height(env, spec.seed)
        obs = env.reset(start_offset_xy_m=spec.start_offset_xy_m, start_yaw_deg=yaw_deg, start_height_m=height_m)
        return obs, {"start_yaw_deg": round(yaw_deg, 4), "start_height_m": round(height_m, 6)}

    def result_fields(self, env) -> dict[str, Any]:
        return {"yaw_error_deg": float(np.rad2deg(env.yaw_error_rad())), "height_error_m": env.height_error_m(),
                "yaw_scored": env.yaw_scored, "positioning_success": env.pose_success(),
                "planar_success": bool(env.pregrasp_error_m() < env.success_threshold_m)}


TASK_HOOKS: dict[str, TaskHooks] = {"PreGraspPositioning": TaskHooks(), "PreGraspGrasping": TaskHooks(),
                                    "PreGrasp4DoF": PoseTaskHooks()}


def task_hooks(env_name: str) -> TaskHooks:
    """The hooks of the task a manifest records; CnvaeError for a task no trial knows."""
    if env_name not in TASK_HOOKS:
        raise CnvaeError(f"env_name {env_name!r} has no trial hooks; allowed: {', '.join(TASK_HOOKS)}")
    return TASK_HOOKS[env_name]


def start_yaw_height(env, seed: int) -> tuple[float, float]:
    """A 4-DoF trial's start yaw offset (degrees) and height offset (m), from its seed alone."""
    return env.sample_start_yaw_height(np.random.default_rng([int(seed), 4]))


def manifest_sampler(env) -> Callable[[np.random.Generator], tuple[float, float]]:
    """The start-offset sampler a manifest draws from for this env's object."""
    hooks = task_hooks(type(env).__name__)
    return lambda rng: hooks.sample_start_offset(env, rng)


_CACHE: dict[str, Any] = {}
# Envs kept per worker (each holds about 90 MB): the least recently used one is closed beyond this.
# The paper profile's trials use 25 (10 positioning, 15 grasping); all of them stay, so a worker
# kept from method to method (harness.TrialPool) builds each env once.
MAX_CACHED_ENVS = 32
_UNSET: Any = object()


def init_worker(settings: dict) -> None:
    """Remember the settings, resolve the method and check its checkpoint once per process.

    Envs built for earlier settings are kept when they would be built the same (same env record,
    object files, YCB root and camera use): a worker kept from one method to the next
    (engine.runner.TrialPool) builds each env once.
    """
    parsed = TrialSettings(**settings)
    torch.set_num_threads(parsed.torch_threads)
    method = resolve_method(parsed.method_ref, parsed.method)
    hooks = task_hooks(parsed.env_meta.get("env_name", "PreGraspPositioning"))
    env_key = (json.dumps(parsed.env_meta, sort_keys=True), parsed.objects_file, parsed.ycb_root, method.uses_camera)
    envs = _CACHE.get("envs", {})
    if _CACHE.get("env_key") != env_key:
        for env in envs.values():
            env.close()
        envs = {}
    _CACHE.clear()
    _CACHE.update(settings=parsed, method=method, hooks=hooks, envs=envs, env_key=env_key)
    if method.needs_artifact and parsed.checkpoint is None:
        raise CnvaeError(f"method {method.name!r} needs a checkpoint; pass --checkpoint")
    check_checkpoint_env(parsed.checkpoint, parsed.env_meta)


def check_checkpoint_env(checkpoint: str | None, env_meta: dict) -> None:
    """CnvaeError if a cnvae-suite checkpoint (a world model or a regressor) was trained on data from an
    env that renders differently."""
    if checkpoint is None or not str(checkpoint).endswith(".pt"):
        return
    try:
        stored = read_checkpoint(checkpoint, formats=(CHECKPOINT_FORMAT, REGRESSOR_FORMAT))
    except CnvaeError:
        return  # not one of ours (a user's own artifact), or damaged: the method's loader says which
    check_same_rendering(stored.get("env_meta"), env_meta, f"checkpoint {checkpoint}")


def _env(task: str, object_name: str, perturbation: dict | None = None):
    """The worker's env for this task and object, switched to ``perturbation`` (built if none suits)."""
    settings: TrialSettings = _CACHE["settings"]
    envs: dict = _CACHE["envs"]
    env_name = _CACHE["hooks"].env_name(task)
    key = (env_name, GRASP_TASK_GRIPPERS.get(task), object_name, model_key(perturbation))
    if key in envs:
        envs[key] = env = envs.pop(key)  # most recently used last
        set_perturbation(env, perturbation)
        return env
    while len(envs) >= MAX_CACHED_ENVS:
        envs.pop(next(iter(envs))).close()
    uses_camera = _CACHE["method"].uses_camera  # part of env_key: envs kept across methods agree on it
    envs[key] = make_env(
        settings.env_meta,
        env_name=env_name,
        object=object_name,
        objects_file=list(settings.objects_file) or None,
        ycb_root=settings.ycb_root,
        use_camera_obs=uses_camera,
        has_offscreen_renderer=uses_camera,
        ignore_done=True,
        perturbation=perturbation,
        **task_gripper_kwargs(settings.env_meta, task),
    )
    return envs[key]


def task_gripper_kwargs(env_meta: dict, task: str) -> dict:
    """Keywords that put `task`'s own gripper (GRASP_TASK_GRIPPERS) on the env `env_meta` records, camera
    kept where it was; none for a task with the recorded gripper."""
    gripper = GRASP_TASK_GRIPPERS.get(task)
    return gripper_swap_kwargs(env_meta["env_kwargs"], gripper) if gripper else {}


def run_positioning(env, policy, max_steps: int, obs: dict, action: np.ndarray) -> tuple[dict, list[float]]:
    """From the first obs and the policy's first action, run the policy until it stops or max_steps;
    returns result + error trace."""
    errors_m = [env.pregrasp_error_m()]
    steps = 0
    for steps in range(1, max_steps + 1):
        obs, _, _, _ = env.step(action if steps == 1 else policy(obs))
        errors_m.append(env.pregrasp_error_m())
        if policy.done(obs):
            break
    error_m = env.pregrasp_error_m()
    return {
        "final_error_m": error_m,
        "positioning_success": bool(error_m < env.success_threshold_m),
        "steps": steps,
        "start_error_m": errors_m[0],
    }, errors_m


def run_trial(spec: TrialSpec, perturbation: dict | None = _UNSET) -> dict:
    """Run one trial; the returned dict becomes one row of the results file.

    ``perturbation`` replaces the settings' one for this trial (the stress runs pass one per trial).
    """
    settings: TrialSettings = _CACHE["settings"]
    hooks: TaskHooks = _CACHE["hooks"]
    env = _env(spec.task, spec.object_name, settings.perturbation if perturbation is _UNSET else perturbation)
    env.rng = np.random.default_rng(spec.seed)
    context = MethodContext(object_name=spec.object_name, condition=spec.condition, artifact=settings.checkpoint,
                            max_step_m=env.controller.max_step_m, device=settings.device, **hooks.context_fields(env))
    method = _CACHE["method"]
    policy = method.factory(context)
    if not method.privileged:  # the image and proprioception only (engine/observations.py)
        policy = ObservationGuard(policy, privileged_keys(env), method.name)
    obs, start = hooks.reset(env, spec)
    policy.reset()
    action = policy(obs)
    reused = (settings.reuse_results or {}).get(spec.trial_id)
    if reused is not None and _condition_used(policy) == spec.condition:
        return dict(reused)  # the same rollout as the method it equals from here on (Method.same_rollout_as)
    result, errors_m = run_positioning(env, policy, settings.max_steps, obs, action)
    result.update(start)
    result.update(hooks.result_fields(env))
    result["error_trace_m"] = [round(e, 6) for e in errors_m]
    used = _condition_used(policy)
    if used is not None:
        result["condition_used"] = used  # the one it ran with: the pick under "auto"
    return grasp_if_grasping(env, spec.task, result)


def _condition_used(policy) -> str | None:
    """The condition a policy reports it runs with (last_info["condition"]), None if it reports none."""
    info = getattr(policy, "last_info", None)
    return info.get("condition") if isinstance(info, dict) else None


def grasp_if_grasping(env, task: str, result: dict) -> dict:
    """Finish a positioned trial: a grasping one grasps (its outcome joins `result`); `success` is
    the grasp's, or the positioning's."""
    if task in GRASP_TASK_GRIPPERS:
        grasp = env.grasp()
        result.update({k: v for k, v in grasp.items() if k != "pregrasp_error_m"})
        result["success"] = bool(grasp["grasp_success"])
    else:
        result["success"] = result["positioning_success"]
    return result


def settings_dict(settings: TrialSettings) -> dict:
    """Picklable form for worker initialisation."""
    return asdict(settings)
