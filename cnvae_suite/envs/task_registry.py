"""One registration per task: ``@register_task(...)`` on the task class, where the class is defined.

The shape is ManiSkill's ``@register_env``: the decorator records the task's name, its gymnasium id and
the kind of trial hooks the benchmark runs it with, and everything that lists tasks reads this registry:
the env factory (``envs.factory.TASK_CLASSES``, ``ENV_NAMES``), the gymnasium ids
(``envs.gymnasium_env.GYMNASIUM_IDS``) and the trial engine, which picks its per-task hooks by the
registered kind (``bench/engine/trial.py``, ``HOOKS_BY_KIND``). The suite's own tasks are registered once
``envs.factory`` is imported (it imports every task module).

robosuite registers the same classes on its own, by class name (its env metaclass), so the registered
name must be the class's name: ``robosuite.make(name)`` and ``envs.factory.make_env`` build the same task.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Callable, TypeVar

from cnvae_suite.errors import CnvaeError

# The trial hooks a task runs with (bench/engine/trial.py): "planar", a start at the spec's xy offset
# (PLANAR_XY actions); "pose_4dof", a start yaw and height from the spec's seed, scored on the whole pose.
HOOK_KINDS = ("planar", "pose_4dof")
TaskClass = TypeVar("TaskClass", bound=type)


@dataclass(frozen=True)
class TaskSpec:
    """A registered task."""

    name: str  # the env_name every env_meta records; the class's own name
    env_class: type
    gymnasium_id: str  # e.g. "cnvae_suite/PreGraspPositioning-v0"
    trial_hooks: str  # one of HOOK_KINDS


_TASKS: dict[str, TaskSpec] = {}


def register_task(name: str, *, gymnasium_id: str | None = None,
                  trial_hooks: str = "planar") -> Callable[[TaskClass], TaskClass]:
    """Class decorator: register the task class as ``name`` (its class name), with its gymnasium id
    (default ``cnvae_suite/<name>-v0``) and the kind of trial hooks it runs with (:data:`HOOK_KINDS`)."""
    if trial_hooks not in HOOK_KINDS:
        raise CnvaeError(f"task {name!r}: trial_hooks={trial_hooks!r} is unknown; allowed: {', '.join(HOOK_KINDS)}")
    gymnasium_id = gymnasium_id or f"cnvae_suite/{name}-v0"

    def register(cls: TaskClass) -> TaskClass:
        if cls.__name__ != name:
            raise CnvaeError(f"task {name!r} is class {cls.__name__}; robosuite registers a task by its class name, "
                             "so register it under that name")
        taken = [spec.name for spec in _TASKS.values() if spec.gymnasium_id == gymnasium_id and spec.name != name]
        if taken:
            raise CnvaeError(f"task {name!r}: gymnasium id {gymnasium_id!r} is task {taken[0]!r}'s")
        _TASKS[name] = TaskSpec(name, cls, gymnasium_id, trial_hooks)
        return cls

    return register


def registered_tasks() -> dict[str, TaskSpec]:
    """Every registered task, name -> spec, in the order they registered."""
    return dict(_TASKS)


def task_spec(name: str) -> TaskSpec:
    """The registration of task ``name``; CnvaeError naming the registered tasks for another name."""
    if name not in _TASKS:
        raise CnvaeError(f"env_name {name!r} is not a cnvae-suite task; allowed: {', '.join(_TASKS)}")
    return _TASKS[name]
