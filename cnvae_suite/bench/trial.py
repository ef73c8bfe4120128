"""One positioning or grasping trial in the simulator, for any registered method.

Worker processes call :func:`init_worker` once (it keeps envs in a module cache and resolves the
method) and then :func:`run_trial` per TrialSpec. A trial is determined by its spec alone, so
results do not depend on how many workers run them. Every trial env is built by the env factory
from the manifest's ``env_meta``, and a method's checkpoint must come from an env that renders the
same (envs.factory.check_same_rendering).
"""
from __future__ import annotations

import json
from dataclasses import asdict, dataclass, field
from typing import Any

import numpy as np

from cnvae_suite.bench.harness import TrialSpec
from cnvae_suite.bench.methods import MethodContext, resolve_method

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
    perturbation: dict | None = None  # {"factor", "level", "seed"} for every trial (envs.perturbations); None: none
    # trial_id -> result of the method's same_rollout_as on the same checkpoint and settings
    # (harness.row_result): taken where the first action's condition is the trial's; None: roll out every trial
    reuse_results: dict | None = None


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
    (harness.TrialPool) builds each env once.
    """
    import torch

    from cnvae_suite.runtime import configure_headless_rendering

    configure_headless_rendering()
    import cnvae_suite  # noqa: F401  (registers the tasks in this process)

    parsed = TrialSettings(**settings)
    torch.set_num_threads(parsed.torch_threads)
    method = resolve_method(parsed.method_ref, parsed.method)
    env_key = (json.dumps(parsed.env_meta, sort_keys=True), parsed.objects_file, parsed.ycb_root, method.uses_camera)
    envs = _CACHE.get("envs", {})
    if _CACHE.get("env_key") != env_key:
        for env in envs.values():
            env.close()
        envs = {}
    _CACHE.clear()
    _CACHE.update(settings=parsed, method=method, envs=envs, env_key=env_key)
    if method.needs_artifact and parsed.checkpoint is None:
        from cnvae_suite.errors import CnvaeError

        raise CnvaeError(f"method {method.name!r} needs a checkpoint; pass --checkpoint")
    check_checkpoint_env(parsed.checkpoint, parsed.env_meta)


def check_checkpoint_env(checkpoint: str | None, env_meta: dict) -> None:
    """CnvaeError if a cnvae-suite checkpoint was trained on data from an env that renders differently."""
    if checkpoint is None or not str(checkpoint).endswith(".pt"):
        return
    from cnvae_suite.envs.factory import check_same_rendering
    from cnvae_suite.world_model.checkpoint import read_checkpoint

    stored = read_checkpoint(checkpoint)
    if stored.get("format") == "cnvae-suite-checkpoint":
        check_same_rendering(stored.get("env_meta"), env_meta, f"checkpoint {checkpoint}")


def _env(task: str, object_name: str, perturbation: dict | None = None):
    """The worker's env for this task and object, switched to ``perturbation`` (built if none suits)."""
    from cnvae_suite.envs.factory import make_env
    from cnvae_suite.envs.perturbations import model_key, set_perturbation

    settings: TrialSettings = _CACHE["settings"]
    envs: dict = _CACHE["envs"]
    key = (task, object_name, model_key(perturbation))
    if key in envs:
        envs[key] = env = envs.pop(key)  # most recently used last
        set_perturbation(env, perturbation)
        return env
    while len(envs) >= MAX_CACHED_ENVS:
        envs.pop(next(iter(envs))).close()
    uses_camera = _CACHE["method"].uses_camera  # part of env_key: envs kept across methods agree on it
    envs[key] = make_env(
        settings.env_meta,
        env_name="PreGraspGrasping" if task == "grasping" else "PreGraspPositioning",
        object=object_name,
        objects_file=list(settings.objects_file) or None,
        ycb_root=settings.ycb_root,
        use_camera_obs=uses_camera,
        has_offscreen_renderer=uses_camera,
        ignore_done=True,
        perturbation=perturbation,
    )
    return envs[key]


def start_positioning(env, policy, start_offset_xy_m) -> tuple[dict, np.ndarray]:
    """Reset to the start offset and take the policy's first action: (first obs, that action)."""
    obs = env.reset(start_offset_xy_m=start_offset_xy_m)
    policy.reset()
    return obs, policy(obs)


def run_positioning(env, policy, max_steps: int, obs: dict, action: np.ndarray) -> tuple[dict, list[float]]:
    """From start_positioning's (obs, action), run the policy until it stops or max_steps; returns result + error trace."""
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
    env = _env(spec.task, spec.object_name, settings.perturbation if perturbation is _UNSET else perturbation)
    env.rng = np.random.default_rng(spec.seed)
    context = MethodContext(object_name=spec.object_name, condition=spec.condition,
                            artifact=settings.checkpoint, max_step_m=env.controller.max_step_m)
    policy = _CACHE["method"].factory(context)
    obs, action = start_positioning(env, policy, spec.start_offset_xy_m)
    reused = (settings.reuse_results or {}).get(spec.trial_id)
    if reused is not None and _condition_used(policy) == spec.condition:
        return dict(reused)  # the same rollout as the method it equals from here on (Method.same_rollout_as)
    result, errors_m = run_positioning(env, policy, settings.max_steps, obs, action)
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
    if task == "grasping":
        grasp = env.grasp()
        result.update({k: v for k, v in grasp.items() if k != "pregrasp_error_m"})
        result["success"] = bool(grasp["grasp_success"])
    else:
        result["success"] = result["positioning_success"]
    return result


def settings_dict(settings: TrialSettings) -> dict:
    """Picklable form for worker initialisation."""
    return asdict(settings)
