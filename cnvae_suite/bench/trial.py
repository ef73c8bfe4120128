"""One positioning or grasping trial in the simulator, for any method (nvae, cnvae, oracle).

Worker processes call :func:`init_worker` once (it keeps envs and models in a module cache) and
then :func:`run_trial` per TrialSpec. A trial is determined by its spec alone, so results do not
depend on how many workers run them.
"""
from __future__ import annotations

from dataclasses import asdict, dataclass
from typing import Any

import numpy as np

from cnvae_suite.bench.harness import TrialSpec
from cnvae_suite.policies.latent_p import ControllerSettings


@dataclass(frozen=True)
class TrialSettings:
    """What every trial of one benchmark run shares."""

    method: str  # "nvae" | "cnvae" | "oracle"
    checkpoint: str | None  # world model for nvae / cnvae
    max_steps: int = 60  # control steps before the positioning phase gives up
    kp: float = ControllerSettings.kp
    stop_tolerance: float = ControllerSettings.stop_tolerance  # |u| (action units) at which the learned controller stops
    image_size: int = 64
    objects_file: tuple[str, ...] = ()
    ycb_root: str | None = None
    torch_threads: int = 1


_CACHE: dict[str, Any] = {}


def init_worker(settings: dict) -> None:
    """Build nothing yet; remember the settings and load the world model once per process."""
    import torch

    from cnvae_suite.runtime import configure_headless_rendering

    configure_headless_rendering()
    import cnvae_suite  # noqa: F401  (registers the tasks in this process)

    parsed = TrialSettings(**settings)
    torch.set_num_threads(parsed.torch_threads)
    _CACHE.clear()
    _CACHE["settings"] = parsed
    _CACHE["envs"] = {}
    if parsed.method != "oracle":
        from cnvae_suite.world_model.checkpoint import load_world_model

        _CACHE["world_model"] = load_world_model(parsed.checkpoint)


def _env(task: str, object_name: str):
    from cnvae_suite.envs import PreGraspGrasping, PreGraspPositioning

    settings: TrialSettings = _CACHE["settings"]
    key = (task, object_name)
    if key not in _CACHE["envs"]:
        env_class = PreGraspGrasping if task == "grasping" else PreGraspPositioning
        _CACHE["envs"][key] = env_class(
            object=object_name,
            objects_file=list(settings.objects_file) or None,
            ycb_root=settings.ycb_root,
            use_camera_obs=settings.method != "oracle",
            has_offscreen_renderer=settings.method != "oracle",
            camera_heights=settings.image_size,
            camera_widths=settings.image_size,
            ignore_done=True,
        )
    return _CACHE["envs"][key]


def make_policy(settings: TrialSettings, condition: str, max_step_m: float, world_model=None):
    """The method's obs -> action policy (with ``done(obs)``)."""
    from cnvae_suite.policies.latent_p import CNVAEPolicy, LatentPController
    from cnvae_suite.policies.oracle import OraclePolicy

    if settings.method == "oracle":
        return OraclePolicy(max_step_m)
    core = LatentPController(world_model, condition, settings.kp, settings.stop_tolerance)
    return CNVAEPolicy(core, name=settings.method)


def run_positioning(env, policy, max_steps: int, start_offset_xy_m) -> tuple[dict, list[float]]:
    """Reset to the start offset and run the policy until it stops or max_steps; returns result + error trace."""
    obs = env.reset(start_offset_xy_m=start_offset_xy_m)
    policy.reset()
    errors_m = [env.pregrasp_error_m()]
    steps = 0
    for steps in range(1, max_steps + 1):
        obs, _, _, _ = env.step(policy(obs))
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


def run_trial(spec: TrialSpec) -> dict:
    """Run one trial; the returned dict becomes one row of the results file."""
    settings: TrialSettings = _CACHE["settings"]
    env = _env(spec.task, spec.object_name)
    env.rng = np.random.default_rng(spec.seed)
    policy = make_policy(settings, spec.condition, env.controller.max_step_m, _CACHE.get("world_model"))
    result, errors_m = run_positioning(env, policy, settings.max_steps, spec.start_offset_xy_m)
    result["error_trace_m"] = [round(e, 6) for e in errors_m]
    if spec.task == "grasping":
        grasp = env.grasp()
        result.update({k: v for k, v in grasp.items() if k != "pregrasp_error_m"})
        result["success"] = bool(grasp["grasp_success"])
    else:
        result["success"] = result["positioning_success"]
    return result


def settings_dict(settings: TrialSettings) -> dict:
    """Picklable form for worker initialisation."""
    return asdict(settings)
