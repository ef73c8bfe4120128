"""Stress-test perturbations of the pre-grasp tasks: one factor at a level 0 (none) to 4 (hardest), seeded.

A perturbation is ``{"factor": name, "level": 0..4, "seed": int}`` (the task's ``perturbation``
keyword). Level 0 is the unperturbed env, exactly. Above it each factor changes one thing, in the
style of the Colosseum benchmark:

- at every reset, after the object is placed: lights, table, camera, object pose, appearance and
  dynamics, and the distractor's place (all restored first, so nothing accumulates over resets);
- at every eye-in-hand render, after the anti-aliasing box filter: image noise, blur, JPEG;
- at every control step: action noise and delay.

Randomness comes from one generator per episode, seeded from the perturbation's seed and the
state of the env's own ``env.rng`` at the end of the reset (read, never drawn from, so start
offsets stay those of the unperturbed env). A trial that reseeds ``env.rng`` from its own seed thus
gets the same perturbation in any process and in any order. The level does not enter the seed:
level 3 draws the same direction, sign or pattern as level 1, with a larger magnitude.

The development suite's table (names, groups, magnitudes, units, descriptions) is package data,
envs/dev_factors.toml; this module adds each factor's effect.

A factor whose ``model`` is not "base" needs an env built for it (:func:`model_key`): "distractor"
adds a second object, "table_texture" gives the table a writable texture, "shadows" a shadow map and
lights that cast. Every other factor can be switched on a live env with :func:`set_perturbation`;
it takes effect at the next reset. :func:`factor_of` finds a name in this development suite, in the
held-out test suite (envs/heldout_suite.py, imported only when a name asks for it) or as a user's
``module:attribute``.

A user's factor: a :class:`Factor` with an ``on_reset(scene, magnitude, rng)`` hook (changes to the
scene through :class:`FactorScene`, undone at the next reset) and/or an ``on_image(image,
magnitude, rng)`` hook, importable as ``package.module:attribute``; that reference is its name in a
perturbation and on the ``stress --factors`` command line (:func:`factor_of`).
"""
from __future__ import annotations

import dataclasses
import hashlib
import importlib.resources
import json
import numbers
import tomllib
import xml.etree.ElementTree as ET
from collections import deque
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from typing import Any

import mujoco
import numpy as np

from cnvae_suite import portable_linalg as pl
from cnvae_suite.envs.factor_base import (  # noqa: F401  (re-exported: the names a factor and a test use)
    EYE_IN_HAND_CAMERA,
    GRASPING,
    LEVELS,
    MODELS,
    POSITIONING,
    SHADOW_MAP_PX,
    TABLE_MATERIAL,
    TABLE_TEXTURE,
    TABLE_TEXTURE_PX,
    TABLE_TEXTURE_REPEAT_PER_M,
    USER_MODELS,
    Factor,
    gaussian_blur,
    jpeg_roundtrip,
    rotate_hue,
    smooth_noise,
)
from cnvae_suite.errors import CnvaeError

DISTRACTOR_NAME = "distractor"
TILT_CLEARANCE_M = 0.0005  # a tilted object floats this far above the table (see _apply_object_tilt)
TILT_DAMPING = (1e5, 1e5, 1e5, 1e4, 1e4, 1e4)  # free-joint damping that holds a tilted object still


DEV_FACTORS_RESOURCE = "dev_factors.toml"  # the development suite's table, package data of cnvae_suite.envs
_FACTOR_KEYS = {"name", "group", "magnitudes", "unit", "description", "model", "tasks"}


def _factor_from_table(table: Mapping[str, Any]) -> Factor:
    """One [[factor]] table of the suite's TOML as a Factor (its effect hooks are added below)."""
    unknown = sorted(set(table) - _FACTOR_KEYS)
    tasks = tuple(str(task) for task in table.get("tasks", (POSITIONING, GRASPING)))
    if unknown or len(table["magnitudes"]) != len(LEVELS) or not set(tasks) <= {POSITIONING, GRASPING}:
        raise CnvaeError(f"{DEV_FACTORS_RESOURCE}: factor {table.get('name')!r} is malformed "
                         f"(unknown keys {unknown}, {len(table['magnitudes'])} magnitudes, tasks {tasks})")
    return Factor(str(table["name"]), str(table["group"]), tuple(float(m) for m in table["magnitudes"]),
                  str(table["unit"]), str(table["description"]), tasks=tasks, model=str(table.get("model", "base")))


def load_dev_factors() -> dict[str, Factor]:
    """The development suite by name, in the file's order: data in a TOML file, effects in this module."""
    text = importlib.resources.files("cnvae_suite.envs").joinpath(DEV_FACTORS_RESOURCE).read_text()
    return {f.name: f for f in map(_factor_from_table, tomllib.loads(text)["factor"])}


FACTORS: dict[str, Factor] = load_dev_factors()
FACTOR_NAMES = tuple(FACTORS)
# The factors whose effect shows in grasping, not in positioning (the gripper never touches the object there).
DYNAMICS_FACTORS = tuple(name for name, f in FACTORS.items() if f.group == "dynamics")
_KEYS = ("factor", "level", "seed")


@dataclass(frozen=True)
class Perturbation:
    """One factor at one level; ``seed`` picks the drawn directions, signs and patterns."""

    factor: str
    level: int
    seed: int = 0

    @property
    def magnitude(self) -> float:
        """The factor's value at this level, in its unit."""
        return factor_of(self.factor).magnitudes[self.level]

    @property
    def active(self) -> bool:
        return self.level > 0

    def to_dict(self) -> dict[str, Any]:
        return dataclasses.asdict(self)


def parse_perturbation(value: Any, env_name: str | None = None) -> Perturbation | None:
    """A validated Perturbation from ``{"factor", "level", "seed"}`` (or None); one-line CnvaeError otherwise."""
    if value is None or isinstance(value, Perturbation):
        spec = value
    else:
        if not isinstance(value, Mapping):
            raise CnvaeError(f"perturbation={value!r} must be a dict {{'factor': name, 'level': 0-4, 'seed': int}} or None")
        unknown = sorted(set(value) - set(_KEYS))
        if unknown or "factor" not in value or "level" not in value:
            raise CnvaeError(f"perturbation={dict(value)!r} needs the keys 'factor' and 'level' (and optionally "
                             f"'seed'), nothing else{f'; unknown: {unknown}' if unknown else ''}")
        factor, level, seed = value["factor"], value["level"], value.get("seed", 0)
        factor_of(factor)  # a one-line CnvaeError for an unknown one
        if not _is_int(level) or level not in LEVELS:
            raise CnvaeError(f"perturbation level {level!r} is not allowed; allowed: 0, 1, 2, 3, 4 (0: none)")
        if not _is_int(seed) or seed < 0:
            raise CnvaeError(f"perturbation seed {seed!r} must be a whole number >= 0")
        spec = Perturbation(str(factor), int(level), int(seed))
    if spec is not None and env_name is not None and spec.active and env_name not in factor_of(spec.factor).tasks:
        raise CnvaeError(f"perturbation factor {spec.factor!r} applies to {', '.join(factor_of(spec.factor).tasks)} "
                         f"only, not {env_name}")
    return spec




def model_key(perturbation: Any) -> str:
    """Which model an env needs for this perturbation (one of MODELS)."""
    spec = parse_perturbation(perturbation)
    if spec is None or not spec.active:
        return "base"
    return factor_of(spec.factor).model


def set_perturbation(env, perturbation: Any) -> None:
    """Switch a live env to another perturbation (or None) from its next reset on.

    The env's model must suit it (:func:`model_key`): a distractor or table texture needs an env
    built with that factor.
    """
    spec = parse_perturbation(perturbation, type(env).__name__)
    perturber: Perturber = env.perturber
    if model_key(spec) != perturber.model_key:
        raise CnvaeError(f"perturbation {None if spec is None else spec.to_dict()} needs an env built for "
                         f"model {model_key(spec)!r}, but this one was built for {perturber.model_key!r}; "
                         "make a new env with perturbation=...")
    perturber.perturbation = spec


class Perturber:
    """Applies one Perturbation to one env; the task calls its hooks (``env.perturber``)."""

    def __init__(self, perturbation: Any = None, env_name: str | None = None) -> None:
        self.perturbation = parse_perturbation(perturbation, env_name)
        self.model_key = model_key(self.perturbation)
        self.distractor = None  # the distractor's SpecObject when the model has one
        self.last_values: dict[str, Any] = {}  # what the last reset applied (for tests and logs)
        self._sim = None
        self._restore: list[Callable[[], None]] = []
        self._modders: dict[str, Any] = {}
        self._rng: np.random.Generator | None = None
        self._delayed: deque | None = None
        self._action: np.ndarray | None = None

    # --- model -----------------------------------------------------------------------------------
    def edit_model(self, env) -> None:
        """Add what the factor needs to the merged task model (``_load_model``, after the task is built)."""
        if self.model_key == "distractor":
            self.distractor = _distractor_model(env)
            env.model.merge_objects([self.distractor])
        elif self.model_key == "table_texture":
            _add_table_texture(env.model)
        elif self.model_key == "shadows":
            _cast_shadows(env.model)

    # --- reset -----------------------------------------------------------------------------------
    def on_reset(self, env) -> None:
        """Undo the last reset's changes, then apply this one's (end of ``_reset_internal``)."""
        if env.sim is not self._sim:  # a new sim (first or hard reset): a pristine model
            self._sim, self._restore, self._modders = env.sim, [], {}
        changed = bool(self._restore)
        for restore in reversed(self._restore):
            restore()
        self._restore, self.last_values = [], {}
        self._rng, self._delayed, self._action = None, None, None
        spec = self.perturbation
        if self.model_key == "distractor":
            _park_distractor(env, self.distractor)
            changed = True
        if spec is not None and spec.active:
            self._rng = episode_rng(spec.seed, env.rng)
            if spec.factor == "action_delay":
                self._delayed = deque([np.zeros(env.action_dim)] * int(spec.magnitude))
            elif factor_of(spec.factor).on_reset is not None:  # built-in and user factors alike
                factor_of(spec.factor).on_reset(FactorScene(self, env), spec.magnitude, self._rng)
                changed = True
        if changed:  # nothing at all happens to an unperturbed env
            env.sim.forward()

    def saved(self, array: np.ndarray, index: Any = slice(None), after: Callable[[], None] | None = None) -> None:
        """Remember ``array[index]`` now and put it back at the next reset (then call ``after``)."""
        value = np.array(array[index], copy=True)

        def restore() -> None:
            array[index] = value
            if after is not None:
                after()

        self._restore.append(restore)

    def modder(self, kind: str, env):
        """robosuite's CameraModder / DynamicsModder for this sim, made before this reset changes anything."""
        if kind not in self._modders:
            from robosuite.utils.mjmod import CameraModder, DynamicsModder

            state = np.random.RandomState(0)  # never drawn from: we set every value ourselves
            if kind == "camera":
                self._modders[kind] = CameraModder(env.sim, random_state=state, camera_names=[EYE_IN_HAND_CAMERA])
            else:
                model = env.object_model
                self._modders[kind] = DynamicsModder(
                    env.sim, random_state=state, body_names=list(model.bodies),
                    geom_names=list(model.contact_geoms), joint_names=list(model.joints))
        return self._modders[kind]

    # --- per render / per step ---------------------------------------------------------------------
    def on_image(self, image: np.ndarray) -> np.ndarray:
        """The eye-in-hand image (H, W, 3) uint8, perturbed if the factor is an image factor."""
        spec = self.perturbation
        if spec is None or not spec.active or self._rng is None:
            return image
        factor = factor_of(spec.factor)
        if factor.on_image is None:
            return image
        return np.asarray(factor.on_image(image, spec.magnitude, self._rng), dtype=np.uint8)

    def on_action(self, action: np.ndarray, policy_step: bool) -> np.ndarray:
        """The action the robot gets: drawn once per control step, reused for its physics substeps."""
        spec = self.perturbation
        if spec is None or not spec.active or spec.factor not in FACTORS or FACTORS[spec.factor].group != "action" \
                or self._rng is None:
            return action
        if policy_step or self._action is None:
            action = np.asarray(action, dtype=float)
            if spec.factor == "action_noise":
                self._action = np.clip(action + self._rng.normal(0.0, spec.magnitude, action.shape), -1.0, 1.0)
            else:
                self._delayed.append(action.copy())
                self._action = self._delayed.popleft()
        return self._action


class FactorScene:
    """What a user factor's ``on_reset`` may change, each change undone at the next reset.

    ``model`` and ``data`` are MuJoCo's; ``env`` the task (read its state: ``object_pos()``,
    ``grip_site_pos()``, ``object_name``). Change a model array only after :meth:`remember` of it.
    """

    def __init__(self, perturber: "Perturber", env) -> None:
        self._perturber, self.env = perturber, env
        self.model, self.data = env.sim.model._model, env.sim.data._data

    def remember(self, array: np.ndarray, index: Any = slice(None)) -> None:
        """Keep ``array[index]`` as it is now, to put it back at the next reset."""
        self._perturber.saved(array, index)

    def material_id(self, name: str) -> int:
        """A material's index (``TABLE_MATERIAL``: the table's); CnvaeError naming an unknown one."""
        index = mujoco.mj_name2id(self.model, mujoco.mjtObj.mjOBJ_MATERIAL, name)
        if index < 0:
            raise CnvaeError(f"material {name!r} is not in this task's model")
        return index

    def set_table_rgb(self, rgb) -> None:
        """The plain table's colour (RGB in [0, 1]) until the next reset."""
        rgb = np.asarray(rgb, dtype=float)
        if rgb.shape != (3,) or not np.all((0.0 <= rgb) & (rgb <= 1.0)):
            raise CnvaeError(f"table colour {rgb.tolist()} must be three numbers in [0, 1]")
        material = self.material_id(TABLE_MATERIAL)
        self.remember(self.model.mat_rgba, material)
        self.model.mat_rgba[material, :3] = rgb
        self._perturber.last_values["table_rgba"] = self.model.mat_rgba[material].tolist()

    def set_table_texture(self, pixels: np.ndarray) -> None:
        """The table's texture ((TABLE_TEXTURE_PX, TABLE_TEXTURE_PX, 3) uint8, one tile per 0.5 m) until the
        next reset; the factor's ``model`` must be "table_texture"."""
        texture = mujoco.mj_name2id(self.model, mujoco.mjtObj.mjOBJ_TEXTURE, TABLE_TEXTURE)
        pixels = np.asarray(pixels)
        if texture < 0:
            raise CnvaeError("this env's table has no texture; a factor that sets one needs model='table_texture'")
        if pixels.shape != (TABLE_TEXTURE_PX, TABLE_TEXTURE_PX, 3) or pixels.dtype != np.uint8:
            raise CnvaeError(f"table texture is {pixels.dtype} {pixels.shape}; expected uint8 "
                             f"({TABLE_TEXTURE_PX}, {TABLE_TEXTURE_PX}, 3)")
        _write_texture(self._perturber, self.env, texture, pixels)

    def recolour(self, geom_names, colour: Callable[[np.ndarray], np.ndarray]) -> None:
        """Pass the colours of these visual geoms (their textures, materials or own rgba; RGB in [0, 1],
        (..., 3)) through ``colour`` until the next reset."""
        recolour_geoms(self._perturber, self.env, geom_names, colour)

    def mean_colour(self, geom_names) -> np.ndarray:
        """The mean RGB in [0, 1] of these visual geoms' colours (texture pixels times material colour)."""
        return mean_geom_colour(self.env, geom_names)

    @property
    def distractor(self):
        """The second object (its SpecObject: ``visual_geoms``, ``joints``) where the factor's model is "distractor"."""
        if self._perturber.distractor is None:
            raise CnvaeError("this env has no distractor; a factor that moves one needs model='distractor'")
        return self._perturber.distractor

    def place_distractor(self, fraction: float, rng: np.random.Generator) -> None:
        """Put the distractor on the far side of the view from the object, ``fraction`` of it in the start image."""
        _apply_distractor(self._perturber, self.env, fraction, rng)


_USER_FACTORS: dict[str, Factor] = {}


def factor_of(name: str) -> Factor:
    """The factor a perturbation names: one of the development suite (:data:`FACTORS`), of the held-out test suite
    (envs/heldout_suite.py), a user's ``package.module:attribute`` (a :class:`Factor` with an ``on_reset`` or
    ``on_image`` hook and five magnitudes) or a table factor of a TOML file, ``factors.toml:name``
    (envs/factor_file.py); a one-line CnvaeError otherwise."""
    if name in FACTORS:
        return FACTORS[name]
    if name in _USER_FACTORS:
        return _USER_FACTORS[name]
    if isinstance(name, str) and ":" not in name:
        from cnvae_suite.envs import heldout_suite  # the test suite, imported only when a name asks for it

        if name in heldout_suite.FACTORS:
            return heldout_suite.FACTORS[name]
        raise CnvaeError(f"perturbation factor {name!r} is unknown; allowed: {', '.join(FACTOR_NAMES)} (development "
                         f"suite), {', '.join(heldout_suite.FACTORS)} (test suite), "
                         "or a factor of your own as package.module:attribute or factors.toml:name")
    if not isinstance(name, str):
        raise CnvaeError(f"perturbation factor {name!r} is unknown; give a factor name")
    import functools
    import importlib

    module_name, _, attribute = name.partition(":")
    if module_name.endswith(".toml"):  # table factors from a file (envs/factor_file.py)
        from cnvae_suite.envs.factor_file import load_factor

        _USER_FACTORS[name] = load_factor(module_name, attribute)
        return _USER_FACTORS[name]
    try:
        factor = functools.reduce(getattr, attribute.split("."), importlib.import_module(module_name))
    except (ImportError, AttributeError) as exc:
        raise CnvaeError(f"factor {name!r} cannot be imported ({exc}); it must be importable (on PYTHONPATH)") from None
    if not isinstance(factor, Factor) or (factor.on_reset is None and factor.on_image is None):
        raise CnvaeError(f"factor {name!r} is {type(factor).__name__}; expected a cnvae_suite.envs.perturbations.Factor "
                         "with an on_reset or on_image hook")
    if len(factor.magnitudes) != len(LEVELS) or factor.model not in USER_MODELS:
        raise CnvaeError(f"factor {name!r} needs {len(LEVELS)} magnitudes (levels 0-4) and a model of "
                         f"{', '.join(USER_MODELS)} (it has {factor.model!r})")
    _USER_FACTORS[name] = factor
    return factor


def episode_rng(seed: int, env_rng: np.random.Generator) -> np.random.Generator:
    """The episode's generator: from ``seed`` and the state of ``env_rng`` (read, not advanced)."""
    state = json.dumps(env_rng.bit_generator.state, sort_keys=True, default=str).encode()
    digest = hashlib.sha256(state).digest()
    words = [int.from_bytes(digest[i:i + 4], "little") for i in range(0, 32, 4)]
    return np.random.default_rng(np.random.SeedSequence([int(seed), *words]))


# ---- reset-time effects: (perturber, env, magnitude, rng) -> None --------------------------------------
def _apply_light_intensity(p: Perturber, env, gain: float, rng) -> None:
    gain = gain if rng.random() < 0.5 else 1.0 / gain
    _scale_lights(p, env, np.full(3, gain))
    p.last_values["light_gain"] = gain


def _apply_light_colour(p: Perturber, env, spread: float, rng) -> None:
    direction = rng.normal(size=3)
    direction -= direction.mean()
    gains = 1.0 + spread * direction / max(np.abs(direction).max(), 1e-9)
    _scale_lights(p, env, gains)
    p.last_values["light_gains_rgb"] = gains.tolist()


def _scale_lights(p: Perturber, env, gains_rgb: np.ndarray) -> None:
    model = env.sim.model._model
    headlight = model.vis.headlight
    for array in (model.light_diffuse, model.light_specular, model.light_ambient,
                  headlight.diffuse, headlight.ambient, headlight.specular):
        p.saved(array)
        array[...] = np.clip(array * gains_rgb, 0.0, None)


def _apply_light_direction(p: Perturber, env, angle_deg: float, rng) -> None:
    model = env.sim.model._model
    azimuth = rng.uniform(0.0, 2 * np.pi)
    p.saved(model.light_dir)
    for light in range(model.nlight):
        direction = np.array(model.light_dir[light], dtype=float)
        first, second = _perpendicular_basis(direction)
        axis = np.cos(azimuth) * first + np.sin(azimuth) * second
        model.light_dir[light] = _rotate(direction, axis, np.deg2rad(angle_deg))
    p.last_values["light_dir"] = model.light_dir.tolist()


def _apply_table_colour(p: Perturber, env, angle_deg: float, rng) -> None:
    model = env.sim.model._model
    material = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_MATERIAL, TABLE_MATERIAL)
    angle = angle_deg if rng.random() < 0.5 else -angle_deg
    p.saved(model.mat_rgba, material)
    model.mat_rgba[material, :3] = rotate_hue(model.mat_rgba[material, :3], angle)
    p.last_values["table_rgba"] = model.mat_rgba[material].tolist()


def _apply_table_texture(p: Perturber, env, contrast: float, rng) -> None:
    from cnvae_suite.envs.scene import TABLE_GREEN_RGBA

    model = env.sim.model._model
    texture = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_TEXTURE, TABLE_TEXTURE)
    weight = contrast * smooth_noise(rng, TABLE_TEXTURE_PX, cells=8)[..., None]
    second = rng.uniform(0.0, 1.0, 3)
    rgb = (1.0 - weight) * np.asarray(TABLE_GREEN_RGBA[:3]) + weight * second
    _write_texture(p, env, texture, np.clip(np.rint(rgb * 255), 0, 255).astype(np.uint8))
    p.last_values["table_second_rgb"] = second.tolist()


def _apply_camera_offset(p: Perturber, env, offset_mm: float, rng) -> None:
    camera = p.modder("camera", env)
    p._restore.append(camera.restore_defaults)
    angle = rng.uniform(0.0, 2 * np.pi)
    pos, quat = camera._defaults[EYE_IN_HAND_CAMERA]["pos"], camera._defaults[EYE_IN_HAND_CAMERA]["quat"]
    in_camera = np.array([np.cos(angle), np.sin(angle), 0.0]) * offset_mm / 1000.0
    camera.set_pos(EYE_IN_HAND_CAMERA, pos + pl.matmul(_quat_to_mat(quat), in_camera))
    p.last_values["camera_pos"] = list(camera.get_pos(EYE_IN_HAND_CAMERA))


def _apply_camera_tilt(p: Perturber, env, angle_deg: float, rng) -> None:
    camera = p.modder("camera", env)
    p._restore.append(camera.restore_defaults)
    azimuth = rng.uniform(0.0, 2 * np.pi)
    delta = np.zeros(4)
    mujoco.mju_axisAngle2Quat(delta, np.array([np.cos(azimuth), np.sin(azimuth), 0.0]), np.deg2rad(angle_deg))
    quat = np.zeros(4)
    mujoco.mju_mulQuat(quat, np.asarray(camera._defaults[EYE_IN_HAND_CAMERA]["quat"], float), delta)
    camera.set_quat(EYE_IN_HAND_CAMERA, quat)
    p.last_values["camera_quat"] = quat.tolist()


def _apply_camera_fovy(p: Perturber, env, delta_deg: float, rng) -> None:
    camera = p.modder("camera", env)
    p._restore.append(camera.restore_defaults)
    fovy = camera._defaults[EYE_IN_HAND_CAMERA]["fovy"] + (delta_deg if rng.random() < 0.5 else -delta_deg)
    camera.set_fovy(EYE_IN_HAND_CAMERA, fovy)
    p.last_values["camera_fovy_deg"] = float(fovy)


def _apply_object_yaw(p: Perturber, env, angle_deg: float, rng) -> None:
    angle = angle_deg if rng.random() < 0.5 else -angle_deg
    _turn_object(env, np.array([0.0, 0.0, 1.0]), angle, lift_m=0.0)
    p.last_values["object_yaw_deg"] = angle


def _apply_object_tilt(p: Perturber, env, angle_deg: float, rng) -> None:
    # An object tilted on the table falls back upright in a fraction of a second, and this model
    # has no gravity compensation to switch on (ngravcomp = 0): it floats just clear of the table
    # and a strong free-joint damping holds it there for the length of a trial.
    azimuth = rng.uniform(0.0, 2 * np.pi)
    axis = np.array([np.cos(azimuth), np.sin(azimuth), 0.0])
    _turn_object(env, axis, angle_deg, lift_m=None)
    # (DynamicsModder.mod_damping leaves free joints alone, so the dofs are written here.)
    model = env.sim.model._model
    first_dof = int(model.jnt_dofadr[mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_JOINT, env.object_joint)])
    dofs = slice(first_dof, first_dof + 6)
    p.saved(model.dof_damping, dofs)
    model.dof_damping[dofs] = TILT_DAMPING
    p.last_values["object_tilt_axis"] = axis.tolist()


def _turn_object(env, axis: np.ndarray, angle_deg: float, lift_m: float | None) -> None:
    """Turn the placed object about ``axis`` (world) through its bottom centre; lift it clear if lift_m is None."""
    qpos = np.array(env.sim.data.get_joint_qpos(env.object_joint), dtype=float)
    turn, quat = np.zeros(4), np.zeros(4)
    mujoco.mju_axisAngle2Quat(turn, axis, np.deg2rad(angle_deg))
    mujoco.mju_mulQuat(quat, turn, qpos[3:7])
    if lift_m is None:  # the lowest corner of the collision geometry just above the table top
        lowest = pl.matmul(_collision_corners(env), _quat_to_mat(quat).T)[:, 2].min()
        lift_m = max(0.0, -lowest) + TILT_CLEARANCE_M
    qpos[2] += lift_m
    qpos[3:7] = quat
    env.sim.data.set_joint_qpos(env.object_joint, qpos)
    env.sim.data.set_joint_qvel(env.object_joint, np.zeros(6))


def _collision_corners(env) -> np.ndarray:
    """Corners (N, 3) of the object's collision geoms' bounding boxes, in the object's body frame (m)."""
    model = env.sim.model._model
    corners = []
    signs = np.array([[sx, sy, sz] for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)], dtype=float)
    for name in env.object_model.contact_geoms:
        geom = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_GEOM, name)
        centre, half = model.geom_aabb[geom, :3], model.geom_aabb[geom, 3:]
        local = centre + signs * half
        corners.append(model.geom_pos[geom] + pl.matmul(local, _quat_to_mat(model.geom_quat[geom]).T))
    return np.concatenate(corners)


def _apply_object_hue(p: Perturber, env, angle_deg: float, rng) -> None:
    angle = angle_deg if rng.random() < 0.5 else -angle_deg
    recolour_geoms(p, env, env.object_model.visual_geoms, lambda rgb: rotate_hue(rgb, angle))
    p.last_values["object_hue_deg"] = angle


def _geom_colours(model, geom_names) -> tuple[list[int], set[int], set[int]]:
    """(geoms with their own rgba, their materials, those materials' RGB textures) of these visual geoms."""
    plain, materials, textures = [], set(), set()
    for name in geom_names:
        geom = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_GEOM, name)
        material = int(model.geom_matid[geom])
        if material < 0:
            plain.append(geom)
            continue
        materials.add(material)
        texture = int(model.mat_texid[material, int(mujoco.mjtTextureRole.mjTEXROLE_RGB)])
        if texture >= 0:
            textures.add(texture)
    return plain, materials, textures


def recolour_geoms(p: Perturber, env, geom_names, colour: Callable[[np.ndarray], np.ndarray]) -> None:
    """Pass the RGB (in [0, 1]) of these geoms' own rgba, materials and textures through ``colour``; undone at reset."""
    model = env.sim.model._model
    plain, materials, textures = _geom_colours(model, geom_names)
    for geom in plain:
        p.saved(model.geom_rgba, geom)
        model.geom_rgba[geom, :3] = np.clip(colour(model.geom_rgba[geom, :3]), 0.0, 1.0)
    for material in materials:
        p.saved(model.mat_rgba, material)
        model.mat_rgba[material, :3] = np.clip(colour(model.mat_rgba[material, :3]), 0.0, 1.0)
    for texture in textures:
        pixels = _texture_view(model, texture)
        rgb = np.clip(colour(pixels[..., :3].astype(np.float32) / 255.0), 0.0, 1.0)
        new = pixels.copy()
        new[..., :3] = np.clip(np.rint(rgb * 255), 0, 255).astype(np.uint8)
        _write_texture(p, env, texture, new)


def mean_geom_colour(env, geom_names) -> np.ndarray:
    """Mean RGB in [0, 1] of these geoms as rendered unlit: texture pixels times material colour, or own rgba."""
    model = env.sim.model._model
    colours = []
    for name in geom_names:
        geom = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_GEOM, name)
        material = int(model.geom_matid[geom])
        if material < 0:
            colours.append(np.asarray(model.geom_rgba[geom, :3], float))
            continue
        rgb = np.asarray(model.mat_rgba[material, :3], float)
        texture = int(model.mat_texid[material, int(mujoco.mjtTextureRole.mjTEXROLE_RGB)])
        if texture >= 0:
            rgb = rgb * _texture_view(model, texture)[..., :3].reshape(-1, 3).mean(axis=0) / 255.0
        colours.append(rgb)
    return np.mean(colours, axis=0) if colours else np.full(3, 0.5)


def _apply_object_scale(p: Perturber, env, gain: float, rng) -> None:
    # Every geom of the object, visual mesh and collision boxes alike, scaled about the body origin
    # (its bottom centre), so it still stands on the table. The visual mesh is re-uploaded to the GPU.
    model = env.sim.model._model
    scale = gain if rng.random() < 0.5 else 1.0 / gain
    meshes: set[int] = set()
    for name in (*env.object_model.visual_geoms, *env.object_model.contact_geoms):
        geom = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_GEOM, name)
        for array in (model.geom_size, model.geom_pos, model.geom_rbound, model.geom_aabb):
            p.saved(array, geom)
            array[geom] = array[geom] * scale
        mesh = int(model.geom_dataid[geom]) if model.geom_type[geom] == mujoco.mjtGeom.mjGEOM_MESH else -1
        if mesh >= 0 and mesh not in meshes:
            meshes.add(mesh)
            rows = slice(model.mesh_vertadr[mesh], model.mesh_vertadr[mesh] + model.mesh_vertnum[mesh])
            p.saved(model.mesh_vert, rows, after=lambda mesh=mesh: _upload_mesh(env, mesh))
            model.mesh_vert[rows] *= scale
            _upload_mesh(env, mesh)
    p.last_values["object_scale"] = scale


def _apply_object_mass(p: Perturber, env, gain: float, rng) -> None:
    dynamics = p.modder("dynamics", env)
    for body in env.object_model.bodies:
        if body in dynamics.dummy_bodies:
            continue
        defaults = dynamics.body_defaults[body]
        p._restore.append(lambda body=body, d=defaults: (dynamics.mod_mass(body, d["mass"]),
                                                          dynamics.mod_inertia(body, d["inertia"])))
        dynamics.mod_mass(body, defaults["mass"] * gain)
        dynamics.mod_inertia(body, defaults["inertia"] * gain)
    p.last_values["object_mass_gain"] = gain


def _apply_object_friction(p: Perturber, env, gain: float, rng) -> None:
    # MuJoCo gives a contact the larger friction of its two geoms; a higher priority makes the
    # object's own (lower) friction govern its contacts with the fingers and the table instead.
    model = env.sim.model._model
    dynamics = p.modder("dynamics", env)
    priority = int(model.geom_priority.max()) + 1
    for name in env.object_model.contact_geoms:
        geom = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_GEOM, name)
        default = dynamics.geom_defaults[name]["friction"]
        p._restore.append(lambda name=name, d=default: dynamics.mod_friction(name, d))
        p.saved(model.geom_priority, geom)
        dynamics.mod_friction(name, default * np.array([gain, gain, 1.0]))
        model.geom_priority[geom] = priority
    p.last_values["object_friction_gain"] = gain


def _apply_distractor(p: Perturber, env, fraction: float, rng) -> None:
    place = distractor_place(env, p.distractor, fraction, rng)
    _set_free_pose(env, p.distractor.joints[0], place[:2], place[2])
    p.last_values["distractor_xy_yaw"] = place.tolist()


_RESET_EFFECTS: dict[str, Callable[[Perturber, Any, float, np.random.Generator], None]] = {
    "light_intensity": _apply_light_intensity, "light_direction": _apply_light_direction,
    "light_colour": _apply_light_colour, "table_colour": _apply_table_colour,
    "table_texture": _apply_table_texture, "camera_offset": _apply_camera_offset,
    "camera_tilt": _apply_camera_tilt, "camera_fovy": _apply_camera_fovy, "object_yaw": _apply_object_yaw,
    "object_tilt": _apply_object_tilt, "object_hue": _apply_object_hue, "object_scale": _apply_object_scale,
    "distractor": _apply_distractor, "object_mass": _apply_object_mass, "object_friction": _apply_object_friction,
}


def _image_noise(image: np.ndarray, std: float, rng: np.random.Generator) -> np.ndarray:
    noisy = image.astype(np.float32) + rng.normal(0.0, std, image.shape).astype(np.float32)
    return np.clip(np.rint(noisy), 0, 255).astype(np.uint8)


_IMAGE_EFFECTS: dict[str, Callable[[np.ndarray, float, np.random.Generator], np.ndarray]] = {
    "image_noise": _image_noise,
    "image_blur": lambda image, sigma, rng: gaussian_blur(image, sigma),
    "image_jpeg": lambda image, quality, rng: jpeg_roundtrip(image, int(quality)),
}


def _scene_effect(effect: Callable[[Perturber, Any, float, np.random.Generator], None]):
    """A built-in reset effect as a factor's on_reset hook (the hook a user factor brings)."""
    return lambda scene, magnitude, rng: effect(scene._perturber, scene.env, magnitude, rng)


# The built-in factors get their effects as the same hooks a user factor brings: one way to apply a factor.
FACTORS.update({name: dataclasses.replace(FACTORS[name], on_reset=_scene_effect(effect)) for name, effect in _RESET_EFFECTS.items()})
FACTORS.update({name: dataclasses.replace(FACTORS[name], on_image=effect) for name, effect in _IMAGE_EFFECTS.items()})


# ---- the distractor ------------------------------------------------------------------------------------
def _distractor_model(env):
    """The distractor: the known object after the env's own in the catalog's order (the first if it is not known)."""
    from cnvae_suite.objects.assets import resolve_ycb_root
    from cnvae_suite.objects.mjcf import build_object_model

    known = list(env.catalog.known)
    start = known.index(env.object_name) + 1 if env.object_name in known else 0
    name = known[start % len(known)]
    spec = env.catalog.get(name)
    needs_ycb = any(str(getattr(spec, f) or "").startswith("ycb:") for f in ("mesh", "texture"))
    return build_object_model(spec, resolve_ycb_root(env.ycb_root) if needs_ycb else None, name=DISTRACTOR_NAME)


def _park_distractor(env, distractor) -> None:
    """Somewhere on the floor far from the table, until this reset places it."""
    _set_free_pose(env, distractor.joints[0], np.array([3.0, 3.0]), 0.0, z=0.0)


def _set_free_pose(env, joint: str, xy: np.ndarray, yaw: float, z: float | None = None) -> None:
    z = env.table_top_z if z is None else z
    qpos = np.array([xy[0], xy[1], z, np.cos(yaw / 2), 0.0, 0.0, np.sin(yaw / 2)])
    env.sim.data.set_joint_qpos(joint, qpos)
    env.sim.data.set_joint_qvel(joint, np.zeros(6))


def distractor_place(env, distractor, fraction: float, rng) -> np.ndarray:
    """(x, y, yaw) of the distractor: on the far side of the view from the object, ``fraction`` of it in view.

    The fraction is that of points spread over its bounding box seen in the start image (the camera at
    home, as at reset); fully in view (1.0) is halfway between the image edge and the object. It never comes closer to the object than the sum of their radii plus 1 cm; where
    the view is too small for that, it stays at that distance and shows less than asked.
    """
    home = np.asarray(env.home_pos_world[:2], float)
    offset = np.asarray(env.start_offset_xy_m, float)
    away = -offset / pl.norm(offset) if pl.norm(offset) > 1e-6 else np.array([1.0, 0.0])
    turn = rng.uniform(-np.deg2rad(30.0), np.deg2rad(30.0))
    direction = pl.matmul(np.array([[np.cos(turn), -np.sin(turn)], [np.sin(turn), np.cos(turn)]]), away)
    yaw = rng.uniform(0.0, 2 * np.pi)
    points = _box_points(distractor.geometry, yaw)
    target = home + offset
    min_gap = env.object_geometry.horizontal_radius_m + distractor.geometry.horizontal_radius_m + 0.01

    def seen(r: float) -> float:
        return _fraction_in_view(env, points + np.r_[home + r * direction, env.table_top_z])

    # Smallest r that keeps the gap (the object lies on the other side, so distance grows with r).
    low = 0.0
    while pl.norm(home + low * direction - target) < min_gap:
        low += 0.005
    high = 0.8
    closest = low
    if seen(low) < fraction:
        r = low
    else:  # the largest r still showing at least `fraction` of it
        for _ in range(30):
            mid = 0.5 * (low + high)
            low, high = (mid, high) if seen(mid) >= fraction else (low, mid)
        # Fully in view: halfway in from the image edge towards the object, not touching the edge.
        r = 0.5 * (closest + low) if fraction >= 1.0 else low
    xy = home + r * direction
    return np.array([xy[0], xy[1], yaw])


def distractor_fraction_in_view(env) -> float:
    """Share of the distractor's bounding box in the eye-in-hand view as the camera is now (0 without one)."""
    distractor = env.perturber.distractor
    if distractor is None:
        return 0.0
    qpos = np.asarray(env.sim.data.get_joint_qpos(distractor.joints[0]), dtype=float)
    yaw = 2.0 * np.arctan2(qpos[6], qpos[3])
    return _fraction_in_view(env, _box_points(distractor.geometry, yaw) + qpos[:3])


def _box_points(geometry, yaw: float, n: int = 7) -> np.ndarray:
    """Points (n*n*2, 3) over the top and bottom faces of an object's bounding box, turned by yaw."""
    lo, hi = np.asarray(geometry.bounds_min_m), np.asarray(geometry.bounds_max_m)
    xs, ys = np.linspace(lo[0], hi[0], n), np.linspace(lo[1], hi[1], n)
    grid = np.array([[x, y, z] for x in xs for y in ys for z in (lo[2], hi[2])])
    c, s = np.cos(yaw), np.sin(yaw)
    return pl.matmul(grid, np.array([[c, s, 0.0], [-s, c, 0.0], [0.0, 0.0, 1.0]]))


def _fraction_in_view(env, points_world: np.ndarray) -> float:
    """Share of the points that project into the eye-in-hand image as the camera is now."""
    model, data = env.sim.model._model, env.sim.data._data
    camera = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_CAMERA, EYE_IN_HAND_CAMERA)
    local = pl.matmul(points_world - data.cam_xpos[camera], data.cam_xmat[camera].reshape(3, 3))
    depth = -local[:, 2]
    height, width = int(env.camera_heights[0]), int(env.camera_widths[0])
    focal = 0.5 * height / np.tan(np.deg2rad(model.cam_fovy[camera]) / 2)
    with np.errstate(divide="ignore", invalid="ignore"):
        u, v = focal * local[:, 0] / depth, focal * local[:, 1] / depth
    inside = (depth > 1e-3) & (np.abs(u) <= width / 2) & (np.abs(v) <= height / 2)
    return float(inside.mean())


# ---- textures and meshes -------------------------------------------------------------------------------
def _add_table_texture(task_model) -> None:
    """A writable RGB texture on the table's material (white material colour: the texture is the colour)."""
    asset = task_model.asset
    asset.append(ET.Element("texture", attrib={
        "name": TABLE_TEXTURE, "type": "2d", "builtin": "flat", "rgb1": "1 1 1",
        "width": str(TABLE_TEXTURE_PX), "height": str(TABLE_TEXTURE_PX)}))
    for material in asset.iter("material"):
        if material.get("name") == TABLE_MATERIAL:
            material.set("texture", TABLE_TEXTURE)
            material.set("rgba", "1 1 1 1")
            material.set("texuniform", "true")
            material.set("texrepeat", f"{TABLE_TEXTURE_REPEAT_PER_M:g} {TABLE_TEXTURE_REPEAT_PER_M:g}")
            return
    raise CnvaeError(f"the task model has no material {TABLE_MATERIAL!r} to texture")


def _cast_shadows(task_model) -> None:
    """A shadow map, and every light casting shadows (the fast-rendering model has neither)."""
    visual = task_model.root.find("visual")
    quality = visual.find("quality") if visual is not None else None
    if quality is None:
        raise CnvaeError("the task model has no <visual><quality> to give a shadow map")
    quality.set("shadowsize", str(SHADOW_MAP_PX))
    lights = list(task_model.root.iter("light"))
    if not lights:
        raise CnvaeError("the task model has no light to cast shadows")
    for light in lights:
        light.set("castshadow", "true")


def _texture_view(model, texture: int) -> np.ndarray:
    height, width, channels = int(model.tex_height[texture]), int(model.tex_width[texture]), int(model.tex_nchannel[texture])
    start = int(model.tex_adr[texture])
    return model.tex_data[start:start + height * width * channels].reshape(height, width, channels)


def _write_texture(p: Perturber, env, texture: int, pixels: np.ndarray) -> None:
    """Write a texture's pixels (H, W, C) uint8, re-upload it, and restore both at the next reset."""
    model = env.sim.model._model
    start = int(model.tex_adr[texture])
    rows = slice(start, start + pixels.size)
    p.saved(model.tex_data, rows, after=lambda: _upload_texture(env, texture))
    model.tex_data[rows] = pixels.reshape(-1)
    _upload_texture(env, texture)


def _upload_texture(env, texture: int) -> None:
    context = getattr(env.sim, "_render_context_offscreen", None)
    if context is not None:  # no renderer (e.g. the oracle's env): nothing on a GPU to update
        context.upload_texture(texture)


def _upload_mesh(env, mesh: int) -> None:
    context = getattr(env.sim, "_render_context_offscreen", None)
    if context is not None:
        context.gl_ctx.make_current()
        mujoco.mjr_uploadMesh(env.sim.model._model, context.con, mesh)


# ---- image and colour operations -----------------------------------------------------------------------
# ---- small geometry ---------------------------------------------------------------------------------------
def _quat_to_mat(quat_wxyz: np.ndarray) -> np.ndarray:
    matrix = np.zeros(9)
    mujoco.mju_quat2Mat(matrix, np.asarray(quat_wxyz, dtype=float))
    return matrix.reshape(3, 3)


def _perpendicular_basis(vector: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    unit = vector / pl.norm(vector)
    helper = np.array([1.0, 0.0, 0.0]) if abs(unit[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
    first = np.cross(unit, helper)
    first /= pl.norm(first)
    return first, np.cross(unit, first)


def _rotate(vector: np.ndarray, axis: np.ndarray, angle_rad: float) -> np.ndarray:
    """Rodrigues' rotation of ``vector`` about the unit ``axis``."""
    return (vector * np.cos(angle_rad) + np.cross(axis, vector) * np.sin(angle_rad)
            + axis * pl.dot(axis, vector) * (1 - np.cos(angle_rad)))


def _is_int(value: Any) -> bool:
    return isinstance(value, numbers.Integral) and not isinstance(value, bool)
