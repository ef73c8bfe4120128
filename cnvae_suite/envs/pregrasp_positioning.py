"""PreGraspPositioning: move the gripper in the table plane until it is above the object."""
from __future__ import annotations

import json
from contextlib import contextmanager
from importlib import resources
from pathlib import Path
from typing import Any, Callable, Iterator, Sequence

import mujoco
import numpy as np
import robosuite.macros as macros
from robosuite.environments.manipulation.manipulation_env import ManipulationEnv
from robosuite.models.tasks import ManipulationTask
from robosuite.utils.mjcf_utils import IMAGE_CONVENTION_MAPPING
from robosuite.utils.observables import Observable, sensor

from cnvae_suite import portable_linalg as pl
from cnvae_suite.envs.fast_osc import RobotControl, robot_unsupported_reason
from cnvae_suite.envs.kinematics import solve_site_pose, straight_down_rotation
from cnvae_suite.envs.planar_xy import PlanarXYController
from cnvae_suite.envs.task_context import TaskContext
from cnvae_suite.envs.task_registry import register_task
from cnvae_suite.envs.scene import (
    HIDDEN_FROM_EYE_IN_HAND_GROUP,
    GreenTableArena,
    configure_fast_rendering,
    hide_from_eye_in_hand,
    use_low_poly_gripper_visuals,
)
from cnvae_suite.errors import CnvaeError

EYE_IN_HAND_CAMERA = "robot0_eye_in_hand"

# Eye-in-hand camera position in the UR5e hand frame (m): 6 cm beside the flange axis, 10 cm down it.
CAMERA_POS_IN_HAND_M = (0.06, 0.0, 0.10)

# The shaped reward's length scale (reward_shaping=True): 1 - tanh(error / this) is 0.80 at 10 mm,
# 0.12 at the 70 mm success threshold and about 0.01 at 150 mm, so it still pulls from every start.
SHAPING_DISTANCE_M = 0.05
# Control steps an episode lasts (robosuite's horizon; the gymnasium ids' max_episode_steps).
DEFAULT_HORIZON = 60

# Home-pose IK solutions, keyed by everything that determines them (a hard reset reuses them).
_HOME_QPOS_CACHE: dict[tuple, np.ndarray] = {}


def default_controller_config() -> dict:
    """The packaged PLANAR_XY controller config (controllers/planar_xy.json), loaded by robosuite."""
    from robosuite.controllers import load_composite_controller_config

    path = resources.files("cnvae_suite.controller_configs").joinpath("planar_xy.json")
    return load_composite_controller_config(controller=str(path))


@register_task("PreGraspPositioning", gymnasium_id="cnvae_suite/PreGraspPositioning-v0", trial_hooks="planar")
class PreGraspPositioning(ManipulationEnv):
    """A UR5e with a Robotiq 2F-140 and a downward eye-in-hand camera above one object on a green table.

    The gripper starts at a fixed home pose (straight down, ``working_height_m`` above the table);
    the object starts at a random place around the point below the gripper's pre-grasp point (the
    grip site). Each action moves the gripper in xy at fixed height and orientation (PLANAR_XY
    controller). Success: the planar error between pre-grasp point and object is below
    ``success_threshold_m`` (70 mm, half the 2F-140's 140 mm opening, as in the paper).

    Args:
        robots: robot name; only "UR5e" is supported (the camera mount is the UR5e's).
        object: name of the object (a known or unseen entry of the object specs).
        objects_file: extra object spec files (TOML) that add or override objects.
        ycb_root: folder of the YCB_sim assets (else ``CNVAE_YCB_ROOT``, else the user cache).
        gripper_types: "Robotiq140Gripper" (default, the paper's 2F-140) or "Robotiq85Gripper".
        controller_configs: a composite controller config; default ``controllers/planar_xy.json``.
        working_height_m: height of the grip site above the table top during positioning.
        camera_fovy_deg: vertical field of view of the eye-in-hand camera.
        start_radius_m: (min, max) distance of the object's start from the target place; the
            default (0.07, 0.12) keeps it in view and beyond the 70 mm threshold.
        success_threshold_m: planar error below which positioning succeeds.
        start_offset_xy_m: fixed start offset for every reset instead of a random one.
        model_timestep_s: physics time step; 5 ms costs less physics than robosuite's 2 ms.
        control_freq: 10 Hz: with the stiff, damped OSC of controllers/*.json the arm settles within
            a few steps and the camera stays close to straight down while moving.
        camera_supersample: the eye-in-hand RGB image is rendered this many times larger per side
            and box-filtered down (anti-aliasing): at 64 px one pixel spans about 9 mm of table, and
            without it the image, and so the latent, moves in pixel steps. A larger factor gives
            a CNVAE trained on data rendered the same way a smaller final error, at a costlier
            render (docs/history.md).
        use_object_obs: add the privileged observables ``object_rel_xy`` / ``pregrasp_error_m``.
        reward_shaping: False (default): the sparse reward, 1 on success else 0. True: the dense
            reward ``1 - tanh(d)``, in (0, 1], 1 at the pre-grasp pose and falling with the
            distance ``d`` of :meth:`shaped_distance` (planar error / 50 mm here), as robosuite's
            ``reward_shaping`` gives a dense reward on its own tasks.
        seed: seeds the start positions (``env.rng``).
        perturbation: a stress-test perturbation ``{"factor": name, "level": 0-4, "seed": int}``
            (envs.perturbations: lighting, table, camera, image, object pose and appearance,
            distractor, dynamics, action); None or level 0: none. Not a recorded keyword.
        The remaining arguments are robosuite's (camera_names, camera_heights, horizon, ...).
    """

    def __init__(
        self,
        robots: str | Sequence[str] = "UR5e",
        object: str = "mustard_bottle",
        objects_file: str | Path | Sequence[str | Path] | None = None,
        ycb_root: str | Path | None = None,
        gripper_types: str = "Robotiq140Gripper",
        controller_configs: dict | None = None,
        working_height_m: float = 0.30,
        camera_fovy_deg: float = 70.0,
        start_radius_m: tuple[float, float] = (0.07, 0.12),
        success_threshold_m: float = 0.07,
        start_offset_xy_m: tuple[float, float] | None = None,
        model_timestep_s: float = 0.005,
        camera_supersample: int = 4,
        table_full_size: tuple[float, float, float] = (0.8, 0.8, 0.05),
        use_camera_obs: bool = True,
        use_object_obs: bool = True,
        has_renderer: bool = False,
        has_offscreen_renderer: bool = True,
        render_camera: str | None = "frontview",
        render_collision_mesh: bool = False,
        render_visual_mesh: bool = True,
        render_gpu_device_id: int = -1,
        control_freq: float = 10,
        lite_physics: bool = True,
        horizon: int = DEFAULT_HORIZON,
        ignore_done: bool = False,
        hard_reset: bool = False,
        camera_names: str | Sequence[str] = EYE_IN_HAND_CAMERA,
        camera_heights: int | Sequence[int] = 64,
        camera_widths: int | Sequence[int] = 64,
        camera_depths: bool = False,
        camera_segmentations=None,
        renderer: str = "mjviewer",
        renderer_config: dict | None = None,
        seed: int | None = None,
        initialization_noise=None,
        perturbation: dict | None = None,
        reward_shaping: bool = False,
    ) -> None:
        from cnvae_suite.envs.perturbations import Perturber
        from cnvae_suite.objects.specs import load_object_specs

        self.perturber = Perturber(perturbation, type(self).__name__)  # validates; _load_model needs it

        robot_names = [robots] if isinstance(robots, str) else list(robots)
        if robot_names != ["UR5e"]:
            raise CnvaeError(f"robots={robots!r} is not supported; allowed: 'UR5e'")
        if gripper_types not in GRIPPER_TYPES:
            raise CnvaeError(f"gripper_types={gripper_types!r} is not supported; allowed: {', '.join(GRIPPER_TYPES)}")
        low, high = (float(v) for v in start_radius_m)
        if not 0.0 <= low < high <= 0.2:
            raise CnvaeError(f"start_radius_m={tuple(start_radius_m)} is invalid; need 0 <= min < max <= 0.2 m")
        if not 0.12 <= working_height_m <= 0.45:
            raise CnvaeError(f"working_height_m={working_height_m} is out of range; allowed: 0.12 to 0.45 m")
        if not 0.0 < success_threshold_m <= 0.2:
            raise CnvaeError(f"success_threshold_m={success_threshold_m} is out of range; allowed: (0, 0.2] m")
        extra = () if objects_file is None else ([objects_file] if isinstance(objects_file, (str, Path)) else objects_file)
        self.catalog = load_object_specs(extra)
        self.object_spec = self.catalog.get(object)
        self.object_name = self.object_spec.name
        self.ycb_root = ycb_root
        self.working_height_m = float(working_height_m)
        self.camera_fovy_deg = float(camera_fovy_deg)
        self.start_radius_m = (low, high)
        self.success_threshold_m = float(success_threshold_m)
        self.fixed_start_offset_xy_m = None if start_offset_xy_m is None else np.asarray(start_offset_xy_m, float)
        self.model_timestep_s = float(model_timestep_s)
        if camera_supersample not in (1, 2, 3, 4):
            raise CnvaeError(f"camera_supersample={camera_supersample!r} is not supported; allowed: 1, 2, 3, 4")
        self.camera_supersample = int(camera_supersample)
        self.table_full_size = table_full_size
        self.table_offset = np.array((0.0, 0.0, 0.8))
        self.use_object_obs = use_object_obs
        self.reward_scale = 1.0  # rewards lie in [0, 1] (GymWrapper reads this)
        self.reward_shaping = bool(reward_shaping)
        self._pending_start_offset: np.ndarray | None = None
        self.start_offset_xy_m = np.zeros(2)
        self.home_pos_world = np.zeros(3)
        self.home_rot_world = np.eye(3)
        if controller_configs is None:
            controller_configs = default_controller_config()
        # The keywords that fix what the camera sees and what an action does (envs.factory.env_meta).
        self.recorded_kwargs = {
            "robots": robot_names, "gripper_types": gripper_types, "controller_configs": controller_configs,
            "working_height_m": self.working_height_m, "camera_fovy_deg": self.camera_fovy_deg,
            "camera_names": camera_names, "camera_heights": camera_heights, "camera_widths": camera_widths,
            "camera_supersample": self.camera_supersample, "control_freq": control_freq,
            "model_timestep_s": self.model_timestep_s, "table_full_size": table_full_size,
            "start_radius_m": self.start_radius_m, "success_threshold_m": self.success_threshold_m,
        }
        super().__init__(
            robots=robot_names,
            env_configuration="default",
            controller_configs=controller_configs,
            base_types="default",
            gripper_types=gripper_types,
            initialization_noise=initialization_noise,
            use_camera_obs=use_camera_obs,
            has_renderer=has_renderer,
            has_offscreen_renderer=has_offscreen_renderer,
            render_camera=render_camera,
            render_collision_mesh=render_collision_mesh,
            render_visual_mesh=render_visual_mesh,
            render_gpu_device_id=render_gpu_device_id,
            control_freq=control_freq,
            lite_physics=lite_physics,
            horizon=horizon,
            ignore_done=ignore_done,
            hard_reset=hard_reset,
            camera_names=camera_names,
            camera_heights=camera_heights,
            camera_widths=camera_widths,
            camera_depths=camera_depths,
            camera_segmentations=camera_segmentations,
            renderer=renderer,
            renderer_config=renderer_config,
            seed=seed,
        )

    # --- reward and success ------------------------------------------------------------------------
    def reward(self, action=None) -> float:
        """Sparse: 1 when the task succeeds, else 0. With ``reward_shaping``: ``1 - tanh(shaped_distance())``."""
        if self.reward_shaping:
            return float(1.0 - np.tanh(self.shaped_distance()))
        return float(self._check_success())

    def shaped_distance(self) -> float:
        """The shaped reward's distance (dimensionless): the planar pre-grasp error in units of SHAPING_DISTANCE_M."""
        return self.pregrasp_error_m() / SHAPING_DISTANCE_M

    def _check_success(self) -> bool:
        return bool(self.pregrasp_error_m() < self.success_threshold_m)

    # --- model ---------------------------------------------------------------------------------------
    def _load_model(self) -> None:
        from cnvae_suite.objects.assets import resolve_ycb_root
        from cnvae_suite.objects.mjcf import build_object_model

        super()._load_model()
        robot = self.robots[0]
        robot.robot_model.set_base_xpos(robot.robot_model.base_xpos_offset["table"](self.table_full_size[0]))
        arena = GreenTableArena(table_full_size=self.table_full_size, table_offset=tuple(self.table_offset))
        arena.set_origin([0, 0, 0])
        self._set_camera_fovy(robot.robot_model)
        use_low_poly_gripper_visuals(robot.gripper["right"])
        hide_from_eye_in_hand(robot.robot_model, robot.gripper["right"])
        needs_ycb = any(str(getattr(self.object_spec, f) or "").startswith("ycb:") for f in ("mesh", "texture"))
        ycb_root = resolve_ycb_root(self.ycb_root) if needs_ycb else None
        self.object_model = build_object_model(self.object_spec, ycb_root, name="object")
        self.object_geometry = self.object_model.geometry
        self.model = ManipulationTask(
            mujoco_arena=arena,
            mujoco_robots=[robot.robot_model],
            mujoco_objects=[self.object_model],
        )
        configure_fast_rendering(self.model)
        self.perturber.edit_model(self)  # a distractor, a table texture or shadows, for those factors only
        option = self.model.root.find("option")
        option.set("timestep", f"{self.model_timestep_s:g}")

    def _set_camera_fovy(self, robot_model) -> None:
        for camera in robot_model.worldbody.iter("camera"):
            if camera.get("name") == EYE_IN_HAND_CAMERA:
                camera.set("fovy", f"{self.camera_fovy_deg:g}")
                # Beside the gripper and below its base (the hand frame's +z points down the
                # approach axis), so the base does not fill the bottom of the view.
                camera.set("pos", " ".join(f"{v:g}" for v in CAMERA_POS_IN_HAND_M))
                return
        raise CnvaeError(f"robot model has no camera {EYE_IN_HAND_CAMERA!r}")

    def _create_camera_sensors(self, cam_name, cam_w, cam_h, cam_d, cam_segs, modality="image"):
        sensors, names = super()._create_camera_sensors(cam_name, cam_w, cam_h, cam_d, cam_segs, modality)
        if cam_name != EYE_IN_HAND_CAMERA:
            return sensors, names
        if cam_d or cam_segs:  # depth / segmentation: robosuite's sensors, without supersampling
            return [self._render_without_hidden_group(s) for s in sensors], names
        bottom_row_first = IMAGE_CONVENTION_MAPPING[macros.IMAGE_CONVENTION] == 1  # "opengl", robosuite's default

        @sensor(modality=modality)
        def eye_in_hand_rgb(obs_cache):
            image = self.render_eye_in_hand(cam_h, cam_w)
            return image[::-1] if bottom_row_first else image

        eye_in_hand_rgb.__name__ = names[0]
        return [eye_in_hand_rgb], names[:1]

    def render_eye_in_hand(self, height: int, width: int) -> np.ndarray:
        """The eye-in-hand RGB image (height, width, 3) uint8, top row first, anti-aliased by
        rendering ``camera_supersample`` times larger and averaging each block of pixels."""
        factor = self.camera_supersample
        with self._hidden_group_off():
            raw = self.sim.render(camera_name=EYE_IN_HAND_CAMERA, width=width * factor, height=height * factor)
        image = box_filter_down(raw, factor)[::-1]  # MuJoCo reads pixels bottom row first
        return np.ascontiguousarray(self.perturber.on_image(image))

    @contextmanager
    def _hidden_group_off(self, decor: bool = True) -> Iterator[None]:
        """Skip the geoms the downward camera never sees (arm, mount, gripper) for one render, and
        with ``decor`` also sites and tendons (see _unseen_decor_off)."""
        context = getattr(self.sim, "_render_context_offscreen", None)
        if context is None:
            raise CnvaeError("the eye-in-hand image needs an offscreen renderer: make the env with has_offscreen_renderer=True")
        # robosuite renders into whichever GL context is current: the one made or freed last. With
        # two envs alive in one process (a trial worker's cache, a vector env) the older would draw
        # garbage, so make ours current for every render.
        context.gl_ctx.make_current()
        previous = int(context.vopt.geomgroup[HIDDEN_FROM_EYE_IN_HAND_GROUP])
        context.vopt.geomgroup[HIDDEN_FROM_EYE_IN_HAND_GROUP] = 0
        try:
            if decor:
                with _unseen_decor_off(context.vopt):
                    yield
            else:
                yield
        finally:
            context.vopt.geomgroup[HIDDEN_FROM_EYE_IN_HAND_GROUP] = previous

    def _render_without_hidden_group(self, camera_sensor):
        """Wrap a camera sensor (depth, segmentation) so it renders without the hidden group."""

        def wrapped(obs_cache):
            with self._hidden_group_off(decor=False):  # depth and segmentation as robosuite draws them
                return camera_sensor(obs_cache)

        wrapped.__name__ = camera_sensor.__name__
        wrapped.__modality__ = camera_sensor.__modality__
        return wrapped

    def _initialize_sim(self, xml_string=None) -> None:
        super()._initialize_sim(xml_string)
        # robosuite sets the time step from its macro; ours is a task parameter.
        self.sim.model.opt.timestep = self.model_timestep_s
        self.model_timestep = self.model_timestep_s
        self._fit_offscreen_buffer()

    def _setup_references(self) -> None:
        super()._setup_references()
        self.object_body_id = self.sim.model.body_name2id(self.object_model.root_body)
        self.object_joint = self.object_model.joints[0]
        robot = self.robots[0]
        self.grip_site_id = robot.eef_site_id["right"]
        self.arm_qpos_indexes = np.array(robot._ref_joint_pos_indexes)
        self.arm_dof_indexes = np.array(robot._ref_joint_vel_indexes)
        self.table_top_z = float(self.table_offset[2])
        # The eye-in-hand camera as built (in its body's frame), before any stress factor moves it: what a
        # calibrated camera model assumes (object_rel_xy_seen). Read once per sim: this runs at every reset,
        # before the perturber puts back the last reset's camera.
        if getattr(self, "_built_camera_sim", None) is self.sim:
            return
        self._built_camera_sim = self.sim
        model = self.sim.model._model
        camera = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_CAMERA, EYE_IN_HAND_CAMERA)
        built_rot = np.zeros(9)
        mujoco.mju_quat2Mat(built_rot, np.array(model.cam_quat[camera]))
        self._built_camera = (np.array(model.cam_pos[camera]), built_rot.reshape(3, 3), float(model.cam_fovy[camera]))

    # --- observables -----------------------------------------------------------------------------
    def _setup_observables(self) -> dict:
        observables = super()._setup_observables()
        if self.use_object_obs:
            reads = {"object_rel_xy": self.object_rel_xy, "pregrasp_error_m": lambda: np.array([self.pregrasp_error_m()]),
                     "object_rel_xy_seen": self.object_rel_xy_seen}
            observables.update({name: self._object_observable(name, read) for name, read in reads.items()})
        return observables

    def _object_observable(self, name: str, read: Callable[[], np.ndarray]) -> Observable:
        """An "object"-modality observable ``name`` that returns ``read()`` at the control rate (subclasses add theirs)."""

        @sensor(modality="object")
        def object_sensor(obs_cache):
            return read()

        object_sensor.__name__ = name
        return Observable(name=name, sensor=object_sensor, sampling_rate=self.control_freq)

    def _fit_offscreen_buffer(self) -> None:
        """Size the offscreen buffer (640x480 in the model) to the largest camera observation, the
        eye-in-hand one at its supersampled size (256x256 by default), before robosuite makes the
        render context from it (in _reset_internal, after each _initialize_sim).

        Same pixels in less CPU time per eye-in-hand render (docs/history.md). A larger render (a
        front-view video) grows the buffer again (robosuite does that).
        """
        if not self.use_camera_obs or getattr(self.sim, "_render_context_offscreen", None) is not None:
            return
        factors = [self.camera_supersample if name == EYE_IN_HAND_CAMERA else 1 for name in self.camera_names]
        visual = self.sim.model._model.vis.global_
        visual.offwidth = max(1, max(w * f for w, f in zip(self.camera_widths, factors)))
        visual.offheight = max(1, max(h * f for h, f in zip(self.camera_heights, factors)))

    def _update_observables(self, force: bool = False) -> None:
        # robosuite samples observables at the first physics substep of each control step, so an
        # image would show the state before the action took effect and cost a render per step
        # anyway. We sample once, at the end of the control step (see _post_action).
        if force:
            super()._update_observables(force=True)

    def _post_action(self, action):
        mujoco.mj_kinematics(self.sim.model._model, self.sim.data._data)
        self._sample_observables()
        reward, done, info = super()._post_action(action)
        info.update(self.task_info())
        return reward, done, info

    def _sample_observables(self) -> None:
        """Sample every observable once, at the end of the control step (the image: one render)."""
        super()._update_observables(force=True)

    # --- state queries ------------------------------------------------------------------------------
    def grip_site_pos(self) -> np.ndarray:
        """World position (m) of the gripper's pre-grasp point (the grip site)."""
        return np.array(self.sim.data.site_xpos[self.grip_site_id])

    def object_pos(self) -> np.ndarray:
        """World position (m) of the object's origin (bottom centre)."""
        return np.array(self.sim.data.body_xpos[self.object_body_id])

    def object_rel_xy(self) -> np.ndarray:
        """Object xy relative to the pre-grasp point (m); zero at the target place in the view."""
        return self.object_pos()[:2] - self.grip_site_pos()[:2]

    def object_rel_xy_seen(self) -> np.ndarray:
        """``object_rel_xy`` as a perfectly calibrated camera model reads it off the current image (m).

        The object's true centre is projected through the eye-in-hand camera as it is now (a stress
        factor may have moved, tilted or zoomed it), then back-projected through the camera as it
        was built (its pose on the hand and field of view before any perturbation) onto the plane of
        the object's centre. Without a camera perturbation it is ``object_rel_xy``; under one it is
        off by what the image cannot show (a tilt by about the camera's height times its tangent). Servoing it to zero is what
        a perfect goal-image method does (the ``pixel_oracle`` method, the pixel ceiling).
        """
        data, model = self.sim.data, self.sim.model
        camera = model.camera_name2id(EYE_IN_HAND_CAMERA)
        height = float(self.object_geometry.height_m)
        rotation = np.array(data.body_xmat[self.object_body_id]).reshape(3, 3)
        centre = self.object_pos() + pl.matmul(rotation, np.array([0.0, 0.0, 0.5 * height - self.object_geometry.bottom_offset_m]))
        local = pl.matmul(centre - np.array(data.cam_xpos[camera]), np.array(data.cam_xmat[camera]).reshape(3, 3))
        built_pos, built_rot, built_fovy_deg = self._built_camera
        zoom = np.tan(np.deg2rad(built_fovy_deg) / 2) / np.tan(np.deg2rad(float(model.cam_fovy[camera])) / 2)
        ray_local = np.array([local[0] / -local[2] / zoom, local[1] / -local[2] / zoom, -1.0])
        body = int(model.cam_bodyid[camera])
        body_rot = np.array(data.xmat[body]).reshape(3, 3)
        camera_pos = np.array(data.xpos[body]) + pl.matmul(body_rot, built_pos)
        ray = pl.matmul(pl.matmul(body_rot, built_rot), ray_local)
        plane_z = self.table_top_z + 0.5 * height
        seen = camera_pos + ray * (plane_z - camera_pos[2]) / ray[2]
        return seen[:2] - self.grip_site_pos()[:2]

    def pregrasp_error_m(self) -> float:
        """True planar distance (m) between the pre-grasp point and the object."""
        return pl.norm(self.object_rel_xy())

    def task_info(self) -> dict[str, Any]:
        """What ``info`` reports each step."""
        return {
            "pregrasp_error_m": self.pregrasp_error_m(),
            "object_rel_xy": self.object_rel_xy(),
            "eef_xy": self.grip_site_pos()[:2],
            "object_name": self.object_name,
            "success": self._check_success(),
            **({"controller": controller_info} if (controller_info := self.controller.step_info()) else {}),
        }

    @property
    def controller(self) -> PlanarXYController:
        """The robot's composite controller."""
        return self.robots[0].composite_controller

    # --- reset ------------------------------------------------------------------------------------------
    def reset(self, start_offset_xy_m: Sequence[float] | None = None):
        """Reset; the object starts at ``start_offset_xy_m`` from the target place (else sampled)."""
        self._pending_start_offset = None if start_offset_xy_m is None else np.asarray(start_offset_xy_m, float)
        return super().reset()

    def sample_start_offset(self, rng: np.random.Generator, max_tries: int = 1000) -> np.ndarray:
        """A start offset (m): uniform over the annulus start_radius_m, kept only if fully in view."""
        low, high = self.start_radius_m
        for _ in range(max_tries):
            radius = np.sqrt(rng.uniform(low**2, high**2))
            angle = rng.uniform(0.0, 2.0 * np.pi)
            offset = np.array([radius * np.cos(angle), radius * np.sin(angle)])
            if self.object_in_view(offset):
                return offset
        raise CnvaeError(
            f"object {self.object_name!r} never fits fully in view at start_radius_m={self.start_radius_m}; "
            "use a smaller start radius or a wider camera_fovy_deg"
        )

    def object_in_view(self, offset_xy_m: Sequence[float], margin_px: float = 1.0) -> bool:
        """Whether the object's bounding box at this offset from the home pose projects fully into the image.

        The camera is rigid on the hand, so a gripper displacement d shows the same image as an
        object displacement -d: this also tells whether a random-walk step keeps the object in view.
        """
        radius = float(self.object_geometry.horizontal_radius_m)  # whatever the yaw
        corners = np.array([[sx * radius, sy * radius, z] for sx in (-1, 1) for sy in (-1, 1)
                            for z in (0.0, self.object_geometry.height_m)])
        corners[:, :2] += self.home_pos_world[:2] + np.asarray(offset_xy_m, float)
        corners[:, 2] += self.table_top_z
        cam_pos, cam_rot = self._home_camera_pose
        local = pl.matmul(corners - cam_pos, cam_rot)  # camera frame: looks along -z
        depth = -local[:, 2]
        if np.any(depth <= 1e-3):
            return False
        height, width = int(self.camera_heights[0]), int(self.camera_widths[0])
        focal_px = 0.5 * height / np.tan(np.deg2rad(self.camera_fovy_deg) / 2)
        u = focal_px * local[:, 0] / depth
        v = focal_px * local[:, 1] / depth
        return bool(np.all(np.abs(u) <= width / 2 - margin_px) and np.all(np.abs(v) <= height / 2 - margin_px))

    def _reset_internal(self) -> None:
        super()._reset_internal()
        self._go_home()
        if self._pending_start_offset is not None:
            offset = self._pending_start_offset
        elif self.fixed_start_offset_xy_m is not None:
            offset = self.fixed_start_offset_xy_m
        else:
            offset = self.sample_start_offset(self.rng)
        self.start_offset_xy_m = np.asarray(offset, float).copy()
        self.place_object(self.home_pos_world[:2] + self.start_offset_xy_m)
        self.perturber.on_reset(self)

    def _pre_action(self, action, policy_step=False):
        self._control_robot(self.perturber.on_action(action, policy_step), policy_step)

    def _go_home(self) -> None:
        """Put the arm at the home pose and latch it as the controller's target."""
        model, data = self.sim.model._model, self.sim.data._data
        key = (self.working_height_m, self.robots[0].gripper_type["right"], tuple(self.table_offset))
        if key not in _HOME_QPOS_CACHE:
            mujoco.mj_kinematics(model, data)
            rotation = straight_down_rotation(data.site_xmat[self.grip_site_id])
            target = np.array([self.table_offset[0], self.table_offset[1], self.table_top_z + self.working_height_m])
            _HOME_QPOS_CACHE[key] = solve_site_pose(
                model, data, self.grip_site_id, self.arm_qpos_indexes, self.arm_dof_indexes, target, rotation
            )
        data.qpos[self.arm_qpos_indexes] = _HOME_QPOS_CACHE[key]
        data.qvel[self.arm_dof_indexes] = 0.0
        self.robots[0].init_qpos = _HOME_QPOS_CACHE[key]
        mujoco.mj_forward(model, data)
        self.home_pos_world = np.array(data.site_xpos[self.grip_site_id])
        self.home_rot_world = np.array(data.site_xmat[self.grip_site_id]).reshape(3, 3)
        camera_id = self.sim.model.camera_name2id(EYE_IN_HAND_CAMERA)
        self._home_camera_pose = (np.array(data.cam_xpos[camera_id]), np.array(data.cam_xmat[camera_id]).reshape(3, 3))
        self.controller.reset()
        self.controller.latch(self.home_pos_world, self.home_rot_world)
        self.controller.bind_task(self.task_context())

    def task_context(self) -> TaskContext:
        """What a composite controller attached to this task may use (see envs.task_context)."""
        return TaskContext(object_name=self.object_name, condition=self.object_spec.similar_to or self.object_name,
                           render_eye_in_hand=self.render_eye_in_hand, env_meta=self.env_meta())

    def env_meta(self) -> dict[str, Any]:
        """``{"env_name", "env_kwargs"}``: what envs.factory.make_env needs to rebuild this env."""
        return {"env_name": type(self).__name__, "env_kwargs": normalised_env_kwargs(self.recorded_kwargs)}

    def place_object(self, xy_world: np.ndarray) -> None:
        """Stand the object upright on the table at ``xy_world`` (m), at rest."""
        # Touching the table, not above it: a 1 mm drop after reset made the first frame (the goal
        # view of every random walk) differ from all later ones.
        z = self.table_top_z + self.object_geometry.bottom_offset_m
        quat_wxyz = self._object_quat()
        self.sim.data.set_joint_qpos(self.object_joint, np.concatenate([xy_world, [z], quat_wxyz]))
        self.sim.data.set_joint_qvel(self.object_joint, np.zeros(6))
        self.sim.forward()

    def _object_quat(self) -> np.ndarray:
        """Yaw the object so its x axis (its grasp axis, see ObjectGeometry) lies along the fingers' closing direction."""
        closing = self._finger_closing_axis_xy()
        yaw = np.arctan2(closing[1], closing[0])
        return np.array([np.cos(yaw / 2), 0.0, 0.0, np.sin(yaw / 2)])

    def _finger_closing_axis_xy(self) -> np.ndarray:
        gripper = self.robots[0].gripper["right"]
        left = self.sim.data.get_geom_xpos(gripper.important_geoms["left_fingerpad"][0])
        right = self.sim.data.get_geom_xpos(gripper.important_geoms["right_fingerpad"][0])
        axis = np.asarray(left[:2] - right[:2], dtype=float)
        return axis / max(pl.norm(axis), 1e-9)

    # --- physics without an env step ----------------------------------------------------------------
    def advance(self, n_control_steps: int) -> None:
        """Run the controller towards its current targets for n control steps (no horizon, no obs)."""
        zero = np.zeros(self.action_dim)
        self.controller.holding = True
        try:
            self._advance(zero, n_control_steps)
        finally:
            self.controller.holding = False

    def _advance(self, zero: np.ndarray, n_control_steps: int) -> None:
        for _ in range(int(n_control_steps)):
            policy_step = True
            for _ in range(int(round(self.control_timestep / self.model_timestep))):
                self.sim.step1() if self.lite_physics else self.sim.forward()
                self._control_robot(zero, policy_step=policy_step)
                self.sim.step2() if self.lite_physics else self.sim.step()
                policy_step = False
            self.cur_time += self.control_timestep
        self.sim.forward()

    # --- per-substep robot control -------------------------------------------------------------------
    # robosuite's Robot.control at each of the 20 substeps of a step is most of a step's cost
    # (cProfile, shared/docs/findings.md); envs.fast_osc.RobotControl computes the same torques
    # to round-off with MuJoCo's mju_* routines, at a fraction of the cost. Against the code before
    # it (docs/history.md): the same grip site to round-off, identical images, the same grasp
    # outcome. False: robosuite's path (bit-identical to the code before).
    fast_control = True

    def _control_robot(self, action, policy_step: bool = False) -> None:
        """Robot control for one physics substep (after mj_step1): robosuite's, or its fast equivalent."""
        control = self._robot_control(policy_step)
        if control is None:
            super()._pre_action(action, policy_step)
            return
        if policy_step:
            if len(action) != self.action_dim:
                raise CnvaeError(f"action has {len(action)} values; this env takes {self.action_dim}")
            self.controller.set_goal(action)
            control.take_goals()
        control.apply()

    def _robot_control(self, policy_step: bool) -> RobotControl | None:
        """The fast control of the current robot and sim (rebuilt when a reset made new ones), or
        None where robosuite's path runs (fast_control off, or a controller it does not cover)."""
        control = getattr(self, "_fast_robot_control", None)
        if not policy_step:
            return control
        if not self.fast_control:
            control = None
            if hasattr(self.controller, "refresh_part_state"):
                self.controller.refresh_part_state = True  # robosuite's run_controller reads it
        else:
            model, data, robot = self.sim.model._model, self.sim.data._data, self.robots[0]
            if control is None or not control.drives(model, data, robot):
                control = RobotControl(model, data, robot) if robot_unsupported_reason(robot) is None else None
        self._fast_robot_control = control
        return control


def box_filter_down(raw: np.ndarray, factor: int) -> np.ndarray:
    """The (H, W, C) uint8 image `raw` (H, W multiples of `factor`) shrunk `factor` times per side,
    each pixel the mean of its factor x factor block rounded half up, in exact integers.

    Rows are summed first over contiguous slices, then columns within each summed row: faster than
    factor^2 strided block adds, with the same integers.
    """
    if factor == 1:
        return raw
    height, width, channels = raw.shape[0] // factor, raw.shape[1] // factor, raw.shape[2]
    by_row = raw.reshape(height, factor, width * factor * channels)
    rows = by_row[:, 0].astype(np.uint16)
    for k in range(1, factor):
        rows += by_row[:, k]
    by_col = rows.reshape(height, width, factor, channels)
    blocks = by_col[:, :, 0].copy()
    for k in range(1, factor):
        blocks += by_col[:, :, k]
    blocks += factor * factor // 2
    blocks //= factor * factor
    return blocks.astype(np.uint8)

@contextmanager
def _unseen_decor_off(vopt: mujoco.MjvOption) -> Iterator[None]:
    """Draw no sites and no tendons for one render.

    Neither shows in the eye-in-hand RGB image (robosuite's visualize() leaves the sites with no
    positive alpha; the tendons are the 2F-140's, whose geoms the render hides), yet mjv/mjr still
    process them. Leaving them out gives identical pixels for less CPU time per render
    (docs/history.md). A site made visible for debugging (env.visualize) no longer shows in this view.
    """
    sitegroup, tendon = vopt.sitegroup.copy(), int(vopt.flags[mujoco.mjtVisFlag.mjVIS_TENDON])
    vopt.sitegroup[:] = 0
    vopt.flags[mujoco.mjtVisFlag.mjVIS_TENDON] = 0
    try:
        yield
    finally:
        vopt.sitegroup[:] = sitegroup
        vopt.flags[mujoco.mjtVisFlag.mjVIS_TENDON] = tendon


# Height of the eye-in-hand camera above each gripper's grip site with the hand straight down
# (measured at the home pose). The gripper's own geoms are hidden from that camera, so a swap of
# grippers that keeps the camera's height keeps every image: see :func:`gripper_swap_kwargs`.
CAMERA_ABOVE_GRIP_SITE_M = {"Robotiq140Gripper": 0.1075, "Robotiq85Gripper": 0.045}
GRIPPER_TYPES = tuple(CAMERA_ABOVE_GRIP_SITE_M)


def gripper_swap_kwargs(env_kwargs: dict[str, Any], gripper_types: str) -> dict[str, Any]:
    """Keywords that put ``gripper_types`` on the env ``env_kwargs`` records with the camera where it was.

    The grip site's working height changes by the difference in the grippers' camera-to-grip-site
    distances, so the camera sees the same images (tests/test_grasp_rule.py) and a model trained
    with one gripper positions the other.
    """
    if gripper_types not in CAMERA_ABOVE_GRIP_SITE_M:
        raise CnvaeError(f"gripper_types={gripper_types!r} is not supported; allowed: {', '.join(GRIPPER_TYPES)}")
    recorded = env_kwargs.get("gripper_types", "Robotiq140Gripper")
    height = float(env_kwargs.get("working_height_m", 0.30))
    shift = CAMERA_ABOVE_GRIP_SITE_M[recorded] - CAMERA_ABOVE_GRIP_SITE_M[gripper_types]
    return {"gripper_types": gripper_types, "working_height_m": round(height + shift, 6)}


def normalised_env_kwargs(kwargs: dict[str, Any]) -> dict[str, Any]:
    """Recorded keywords in one canonical, JSON-ready form: tuples as lists, per-camera values as lists."""
    out = json.loads(json.dumps(dict(kwargs), default=lambda v: v.tolist() if hasattr(v, "tolist") else str(v)))
    for key in ("camera_names", "camera_heights", "camera_widths", "robots"):
        if key in out and not isinstance(out[key], list):
            out[key] = [out[key]]
    return out


def camera_image(obs: dict, camera: str = EYE_IN_HAND_CAMERA) -> np.ndarray:
    """A camera image of an observation, top row first, whatever robosuite's image convention."""
    import robosuite.macros as macros

    image = obs[f"{camera}_image"]
    return image[::-1].copy() if macros.IMAGE_CONVENTION == "opengl" else image


def eye_in_hand_image(obs: dict) -> np.ndarray:
    """The eye-in-hand image of an observation, top row first."""
    return camera_image(obs, EYE_IN_HAND_CAMERA)
