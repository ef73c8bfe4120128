"""Gymnasium interface to the PreGrasp tasks: Dict observations with the raw uint8 camera image.

robosuite's GymWrapper flattens the image and proprio into one float vector; this env keeps
each observation key as its own array instead, so pixel learners get the image as uint8
(height, width, 3), top row first, and proprio / privileged keys as float32 vectors.

Importing this module registers with gymnasium the id each task registered with (``@register_task``,
envs/task_registry.py): ``cnvae_suite/PreGraspPositioning-v0``, ``cnvae_suite/PreGraspGrasping-v0`` and
``cnvae_suite/PreGrasp4DoF-v0``::

    import gymnasium, cnvae_suite
    env = gymnasium.make("cnvae_suite/PreGraspPositioning-v0", object="mustard_bottle")

In a subprocess that has not imported cnvae_suite (e.g. AsyncVectorEnv with ``context="spawn"``),
prefix the id with the module: ``"cnvae_suite:cnvae_suite/PreGraspPositioning-v0"``.
"""
from __future__ import annotations

from typing import Any, ClassVar

import gymnasium
import numpy as np
from gymnasium import spaces
from robosuite import macros

from cnvae_suite.envs.factory import TASK_CLASSES
from cnvae_suite.envs.pregrasp_positioning import DEFAULT_HORIZON, EYE_IN_HAND_CAMERA, PreGraspPositioning
from cnvae_suite.envs.task_registry import registered_tasks
from cnvae_suite.errors import CnvaeError

GYMNASIUM_IDS: dict[str, str] = {name: spec.gymnasium_id for name, spec in registered_tasks().items()}
ENTRY_POINT = "cnvae_suite.envs.gymnasium_env:PreGraspGymEnv"
RESET_OPTIONS = ("start_offset_xy_m",)


class PreGraspGymEnv(gymnasium.Env):
    """A PreGrasp task as a ``gymnasium.Env`` with a ``spaces.Dict`` observation space.

    Observations: every key of the task's observation; camera RGB keys (``*_image``) as uint8
    Box(0, 255, (H, W, 3)), top row first whatever robosuite's image convention; every other key
    as a float32 Box (scalars as shape (1,)), in the task's units (m, rad, m/s; see robosuite).
    Actions: the task's action_spec, Box(-1, 1, (2,)) for the PLANAR_XY planar displacement
    command of the 2-D tasks, (4,) for PreGrasp4DoF's POSE_4DOF (x, y, z, yaw). Reward: 1.0 while the task succeeds,
    else 0.0; with ``reward_shaping=True`` the dense ``1 - tanh(d)`` of the task (PreGraspPositioning.reward).
    The registered ids stop an episode after ``max_episode_steps`` = the task's default horizon (60 steps).
    ``terminated`` is task success (never with ``reward_shaping=True``: the dense reward keeps
    rewarding precision inside the 70 mm success radius, so the episode runs to its end),
    ``truncated`` is the task's horizon reached (``horizon`` control steps; never with
    ``ignore_done=True``). ``info`` carries ``pregrasp_error_m`` (m)
    and ``success``, plus the task's other per-step info.

    Args:
        env_name: a task of envs.factory.TASK_CLASSES ("PreGraspPositioning", "PreGraspGrasping", "PreGrasp4DoF").
        render_mode: None or "rgb_array" (``render()`` returns the eye-in-hand image).
        **task_kwargs: passed to the task (object=..., horizon=..., seed=..., ...). A ``seed``
            here also seeds the first ``reset()`` that is given no seed.
    """

    metadata: ClassVar[dict[str, Any]] = {"render_modes": ["rgb_array"], "render_fps": 10}

    def __init__(self, env_name: str = "PreGraspPositioning", render_mode: str | None = None, **task_kwargs: Any) -> None:
        if env_name not in TASK_CLASSES:
            raise CnvaeError(f"env_name={env_name!r} is unknown; allowed: {', '.join(map(repr, TASK_CLASSES))}")
        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            raise CnvaeError(f"render_mode={render_mode!r} is not supported; allowed: None, 'rgb_array'")
        self.env_name = env_name
        self.render_mode = render_mode
        self._initial_seed: int | None = task_kwargs.get("seed")
        self._closed = False
        self.task: PreGraspPositioning = TASK_CLASSES[env_name](**task_kwargs)
        self.metadata = {**self.metadata, "render_fps": round(self.task.control_freq)}
        low, high = self.task.action_spec
        self.action_space = spaces.Box(low.astype(np.float32), high.astype(np.float32), dtype=np.float32)
        self.observation_space = observation_space_of(self._observation(self.task._get_observations(force_update=True)))

    # --- gymnasium API -------------------------------------------------------------------------
    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None) -> tuple[dict[str, np.ndarray], dict[str, Any]]:
        """Reset; ``seed`` re-seeds the start positions, ``options["start_offset_xy_m"]`` (m) fixes the start."""
        start_offset = _start_offset_option(options)
        self._make_gl_current()
        if seed is None and self._initial_seed is not None:
            seed = self._initial_seed
        self._initial_seed = None
        super().reset(seed=seed)
        reseed_task(self.task, self.np_random)
        obs = self.task.reset(start_offset_xy_m=start_offset)
        info = self.task.task_info()
        info["start_offset_xy_m"] = self.task.start_offset_xy_m.copy()
        return self._observation(obs), info

    def step(self, action: np.ndarray) -> tuple[dict[str, np.ndarray], float, bool, bool, dict[str, Any]]:
        """One control step (1 / control_freq s); returns (obs, reward, terminated, truncated, info)."""
        action = np.asarray(action, dtype=np.float64)
        if action.shape != self.action_space.shape:
            raise CnvaeError(f"action has shape {action.shape}; allowed: {self.action_space.shape}")
        if self.task.done:
            raise CnvaeError(f"step() after the episode was truncated (horizon={self.task.horizon}); call reset() first")
        self._make_gl_current()
        obs, reward, done, info = self.task.step(action)
        info = dict(info)
        terminated = bool(info["success"]) and not self.task.reward_shaping
        return self._observation(obs), float(reward), terminated, bool(done), info

    def render(self) -> np.ndarray | None:
        """The current eye-in-hand RGB image (H, W, 3) uint8, top row first; None without a render mode."""
        if self.render_mode is None:
            return None
        self._make_gl_current()
        return self.task.render_eye_in_hand(*eye_in_hand_size(self.task))

    def close(self) -> None:
        """Free the simulator and renderer; calling it again does nothing."""
        if not self._closed:
            self._closed = True
            self.task.close()

    def _make_gl_current(self) -> None:
        """Make this task's offscreen GL context current before it renders.

        robosuite renders into whichever context is current, which is the one created (or freed)
        last: with two envs in one process, the older one would render garbage.
        """
        context = getattr(self.task.sim, "_render_context_offscreen", None) if self.task.sim is not None else None
        if context is not None:
            context.gl_ctx.make_current()

    # --- conversion ----------------------------------------------------------------------------
    def _observation(self, obs: dict[str, Any]) -> dict[str, np.ndarray]:
        """robosuite observation -> fresh arrays: camera keys top row first, images uint8, the rest float32."""
        return {key: self._convert(key, value) for key, value in obs.items()}

    def _convert(self, key: str, value: Any) -> np.ndarray:
        if self._is_camera_key(key):
            array = np.asarray(value)
            if macros.IMAGE_CONVENTION == "opengl":
                array = array[::-1]
            return np.array(array, dtype=np.uint8 if key.endswith("_image") else np.float32)
        return np.array(value, dtype=np.float32, ndmin=1)

    def _is_camera_key(self, key: str) -> bool:
        return any(key.startswith(f"{camera}_") for camera in self.task.camera_names) and (
            key.endswith(("_image", "_depth")) or "_segmentation_" in key
        )


def observation_space_of(obs: dict[str, np.ndarray]) -> spaces.Dict:
    """The Dict space of a converted observation: uint8 images in [0, 255], unbounded float32 otherwise."""
    boxes = {}
    for key, value in obs.items():
        if value.dtype == np.uint8:
            boxes[key] = spaces.Box(0, 255, value.shape, dtype=np.uint8)
        else:
            boxes[key] = spaces.Box(-np.inf, np.inf, value.shape, dtype=np.float32)
    return spaces.Dict(boxes)


def eye_in_hand_size(task: PreGraspPositioning) -> tuple[int, int]:
    """(height, width) in px of the eye-in-hand camera (of the first camera if it is not observed)."""
    names = list(task.camera_names)
    index = names.index(EYE_IN_HAND_CAMERA) if EYE_IN_HAND_CAMERA in names else 0
    return int(task.camera_heights[index]), int(task.camera_widths[index])


def reseed_task(task: PreGraspPositioning, rng: np.random.Generator) -> None:
    """Make ``rng`` the task's random source: ``task.rng`` and any placement sampler's ``rng``.

    robosuite draws from ``env.rng`` (start offsets, robot init noise) and each sampler's own
    ``rng``, all fixed at construction; replacing them is what re-seeds a live env.
    """
    task.rng = rng
    stack = [getattr(task, "placement_initializer", None)]
    while stack:
        sampler = stack.pop()
        if sampler is None:
            continue
        if hasattr(sampler, "rng"):
            sampler.rng = rng
        stack.extend(getattr(sampler, "samplers", {}).values())


def _start_offset_option(options: dict[str, Any] | None) -> np.ndarray | None:
    """The validated ``start_offset_xy_m`` reset option (m), or None."""
    if not options:
        return None
    unknown = sorted(set(options) - set(RESET_OPTIONS))
    if unknown:
        raise CnvaeError(f"reset option {unknown[0]!r} is unknown; allowed: {', '.join(map(repr, RESET_OPTIONS))}")
    value = options.get("start_offset_xy_m")
    if value is None:
        return None
    offset = np.asarray(value, dtype=float)
    if offset.shape != (2,) or not np.all(np.isfinite(offset)):
        raise CnvaeError(f"start_offset_xy_m={value!r} is invalid; allowed: two finite numbers (x, y) in m")
    return offset


def register_gymnasium_ids() -> None:
    """Register the gymnasium ids of the PreGrasp tasks; registering again is a no-op."""
    for env_name, env_id in GYMNASIUM_IDS.items():
        if env_id not in gymnasium.registry:
            gymnasium.register(id=env_id, entry_point=ENTRY_POINT, kwargs={"env_name": env_name},
                               max_episode_steps=DEFAULT_HORIZON)


def make_env_fns(env_id: str, num_envs: int, **kwargs: Any) -> list:
    """Picklable constructors for ``gymnasium.vector.AsyncVectorEnv``; env i gets ``seed + i`` when seed is given."""
    from functools import partial

    if env_id not in GYMNASIUM_IDS.values():
        raise CnvaeError(f"env_id={env_id!r} is unknown; allowed: {', '.join(map(repr, GYMNASIUM_IDS.values()))}")
    if num_envs < 1:
        raise CnvaeError(f"num_envs={num_envs!r} is invalid; allowed: an integer >= 1")
    seed = kwargs.pop("seed", None)
    return [partial(gymnasium.make, f"cnvae_suite:{env_id}", **kwargs, **({} if seed is None else {"seed": seed + i}))
            for i in range(num_envs)]


register_gymnasium_ids()

__all__ = ["GYMNASIUM_IDS", "PreGraspGymEnv", "make_env_fns", "register_gymnasium_ids", "reseed_task"]
