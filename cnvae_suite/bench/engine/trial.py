"""One trial in the simulator, for any registered method and any task (2-D positioning and grasping, 4-DoF).

The parts of a trial: its settings, the task's hooks, the positioning loop and the grasp. A worker
process runs trials with a TrialWorker (engine/worker.py), which keeps the settings, the method
and the envs. What differs between the tasks is a :class:`TaskHooks` chosen by the manifest's
env_name: which env a trial builds, how it starts, and the result fields it adds. A trial is
determined by its spec alone, so results do not depend on how many workers run them. Every trial env is built by the env factory
from the manifest's ``env_meta``, and a method's checkpoint must come from an env that renders the
same (envs.factory.check_same_rendering).
"""
from __future__ import annotations

from dataclasses import asdict, dataclass, field
from typing import Any, Callable

import numpy as np

from cnvae_suite.bench.engine.manifest import TrialSpec
from cnvae_suite.envs.factory import check_same_rendering
from cnvae_suite.envs.pregrasp_positioning import gripper_swap_kwargs
from cnvae_suite.envs.task_registry import registered_tasks, task_spec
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
    # (engine.store.row_result): taken where the first action's condition is the trial's; None: roll out every trial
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


# The hooks of each kind a task registers with (@register_task(..., trial_hooks=kind), envs/task_registry.py).
HOOKS_BY_KIND: dict[str, TaskHooks] = {"planar": TaskHooks(), "pose_4dof": PoseTaskHooks()}
TASK_HOOKS: dict[str, TaskHooks] = {name: HOOKS_BY_KIND[spec.trial_hooks] for name, spec in registered_tasks().items()}


def task_hooks(env_name: str) -> TaskHooks:
    """The hooks of the kind the task a manifest records registered with; CnvaeError for a task not registered."""
    return HOOKS_BY_KIND[task_spec(env_name).trial_hooks]


def start_yaw_height(env, seed: int) -> tuple[float, float]:
    """A 4-DoF trial's start yaw offset (degrees) and height offset (m), from its seed alone."""
    return env.sample_start_yaw_height(np.random.default_rng([int(seed), 4]))


def manifest_sampler(env) -> Callable[[np.random.Generator], tuple[float, float]]:
    """The start-offset sampler a manifest draws from for this env's object."""
    hooks = task_hooks(type(env).__name__)
    return lambda rng: hooks.sample_start_offset(env, rng)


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
