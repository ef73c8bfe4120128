"""The trial worker: one object per worker process that runs trials (engine/trial.py) one spec at a time.

A :class:`TrialWorker` holds the run's settings, the resolved method, the task's hooks and the envs
it has built (least recently used closed beyond MAX_CACHED_ENVS). Configured again for the next
method, it keeps its envs when they would be built the same, so a worker kept from method to
method (engine.runner.TrialPool) builds each env once. Which perturbation a trial runs under comes
from the worker's ``perturbation_for(spec)`` hook (the stress cells', a user's own factor), else
the settings' one for every trial; its ``row_fields(spec)`` hook adds fields to every row (the stress
cell's factor and level). The runner reaches it through a WorkerRecipe::

    run_trials(name, manifest, WorkerRecipe(TrialWorker, (settings_dict(settings),)), store)
"""
from __future__ import annotations

import json
from collections.abc import Mapping
from typing import Any, Callable

import numpy as np
import torch

from cnvae_suite.bench.engine.manifest import TrialSpec
from cnvae_suite.bench.engine.methods import Method, MethodContext, resolve_method
from cnvae_suite.bench.engine.observations import ObservationGuard, privileged_keys
from cnvae_suite.bench.engine.trial import (
    GRASP_TASK_GRIPPERS,
    TaskHooks,
    TrialSettings,
    check_checkpoint_env,
    grasp_if_grasping,
    run_positioning,
    task_gripper_kwargs,
    task_hooks,
)
from cnvae_suite.envs.factory import make_env
from cnvae_suite.envs.perturbations import model_key, set_perturbation
from cnvae_suite.errors import CnvaeError

# Envs kept per worker (each holds about 90 MB): the least recently used one is closed beyond this.
# The paper profile's trials use 25 (10 positioning, 15 grasping); all of them stay, so a worker
# kept from method to method (runner.TrialPool) builds each env once.
MAX_CACHED_ENVS = 32
# spec -> the perturbation {"factor", "level", "seed"} its trial runs under, or None for none; a
# top-level function or a picklable object, so that it can be sent to worker processes
PerturbationHook = Callable[[TrialSpec], "dict | None"]
RowFieldsHook = Callable[[TrialSpec], dict]  # spec -> fields its row adds to the trial's result (picklable too)
NOT_CONFIGURED = "this TrialWorker is not configured; call configure(settings) first"


class TrialWorker:
    """Runs trials for one method at a time, keeping the envs it builds for the next trial and method."""

    def __init__(self, settings: TrialSettings | Mapping | None = None,
                 perturbation_for: PerturbationHook | None = None, row_fields: RowFieldsHook | None = None) -> None:
        self._settings: TrialSettings | None = None
        self._method: Method | None = None
        self._hooks: TaskHooks | None = None
        self._env_key: tuple | None = None
        self._envs: dict[tuple, Any] = {}  # least recently used first
        self.perturbation_for: PerturbationHook | None = perturbation_for
        self.row_fields: RowFieldsHook | None = row_fields
        if settings is not None:
            self.configure(settings, perturbation_for, row_fields)

    def configure(self, settings: TrialSettings | Mapping, perturbation_for: PerturbationHook | None = None,
                  row_fields: RowFieldsHook | None = None) -> None:
        """Take the settings (TrialSettings or its dict, settings_dict) and the hooks, resolve the method and
        check its checkpoint.

        The envs built before are kept when they would be built the same (same env record, object
        files, YCB root and camera use), and closed otherwise.
        """
        parsed = settings if isinstance(settings, TrialSettings) else TrialSettings(**settings)
        torch.set_num_threads(parsed.torch_threads)
        method = resolve_method(parsed.method_ref, parsed.method)
        hooks = task_hooks(parsed.env_meta.get("env_name", "PreGraspPositioning"))
        env_key = (json.dumps(parsed.env_meta, sort_keys=True), parsed.objects_file, parsed.ycb_root, method.uses_camera)
        if env_key != self._env_key:
            self._close_envs()
        self._settings, self._method, self._hooks, self._env_key = parsed, method, hooks, env_key
        self.perturbation_for, self.row_fields = perturbation_for, row_fields
        if method.needs_artifact and parsed.checkpoint is None:
            raise CnvaeError(f"method {method.name!r} needs a checkpoint; pass --checkpoint")
        check_checkpoint_env(parsed.checkpoint, parsed.env_meta)

    @property
    def settings(self) -> TrialSettings:
        """The settings of the method it runs; CnvaeError before configure."""
        if self._settings is None:
            raise CnvaeError(NOT_CONFIGURED)
        return self._settings

    @property
    def method(self) -> Method:
        """The method its trials run; CnvaeError before configure.

        Assign another (e.g. the same method wrapped to time it) to run that instead; it must use the
        camera as the configured one does, since the envs kept were built for that.
        """
        if self._method is None:
            raise CnvaeError(NOT_CONFIGURED)
        return self._method

    @method.setter
    def method(self, method: Method) -> None:
        if method.uses_camera != self.method.uses_camera:
            raise CnvaeError(f"method {method.name!r} has uses_camera={method.uses_camera}; the envs this worker keeps "
                             f"were built for uses_camera={self.method.uses_camera}: configure it with that method instead")
        self._method = method

    def envs(self) -> list[Any]:
        """The envs it keeps, least recently used first."""
        return list(self._envs.values())

    def perturbation(self, spec: TrialSpec) -> dict | None:
        """The perturbation `spec` runs under: perturbation_for's, else the settings' one for every trial."""
        if self.perturbation_for is not None:
            return self.perturbation_for(spec)
        return self.settings.perturbation

    def env(self, task: str, object_name: str, perturbation: dict | None = None):
        """Its env for this task and object, switched to `perturbation` (built if none it keeps suits)."""
        settings = self.settings
        env_name = self._hooks.env_name(task)
        key = (env_name, GRASP_TASK_GRIPPERS.get(task), object_name, model_key(perturbation))
        if key in self._envs:
            self._envs[key] = env = self._envs.pop(key)  # most recently used last
            set_perturbation(env, perturbation)
            return env
        while len(self._envs) >= MAX_CACHED_ENVS:
            self._envs.pop(next(iter(self._envs))).close()
        uses_camera = self._method.uses_camera  # part of the env key: envs kept across methods agree on it
        self._envs[key] = make_env(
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
        return self._envs[key]

    def run(self, spec: TrialSpec) -> dict:
        """Run one trial under its perturbation (TrialWorker.perturbation), with the row_fields hook's fields;
        the dict returned becomes one row of the results file."""
        result = self.run_under(spec, self.perturbation(spec))
        if self.row_fields is not None:
            result.update(self.row_fields(spec))
        return result

    def run_under(self, spec: TrialSpec, perturbation: dict | None) -> dict:
        """Run one trial under `perturbation` (None: none), whatever the worker would choose; the row's result."""
        settings, hooks = self.settings, self._hooks
        env = self.env(spec.task, spec.object_name, perturbation)
        env.rng = np.random.default_rng(spec.seed)
        context = MethodContext(object_name=spec.object_name, condition=spec.condition, artifact=settings.checkpoint,
                                max_step_m=env.controller.max_step_m, device=settings.device, **hooks.context_fields(env))
        method = self._method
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

    def close(self) -> None:
        """Close every env it keeps."""
        self._close_envs()

    def _close_envs(self) -> None:
        envs, self._envs = self._envs, {}
        for env in envs.values():
            env.close()


def _condition_used(policy) -> str | None:
    """The condition a policy reports it runs with (last_info["condition"]), None if it reports none."""
    info = getattr(policy, "last_info", None)
    return info.get("condition") if isinstance(info, dict) else None
