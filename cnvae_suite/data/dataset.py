"""The random-walk data set: one HDF5 file in robomimic's layout, its writer and its reader.

File layout (format_version 1)::

    /data                                 attrs:
        env_args          JSON string: the environment's constructor arguments
        object_names      JSON list; index = object id = one-hot condition index
        seed              int: the collection seed
        total             int: total number of frames over all demos
        image_key         "eye_in_hand_image"
        format_version    1
        action_convention "actions[t] is applied after obs[t] and leads to obs[t+1];
                           the last action of each demo is zero and unused"
    /data/demo_{i}                        i = 0..N-1, sorted by object then episode; attrs:
        num_samples       T (frames in this demo)
        object_id         int, index into object_names
        object_name       str
        episode_seed      int
      obs/eye_in_hand_image   (T, H, W, 3) uint8   eye-in-hand camera, top row first
      obs/eef_xy              (T, 2) float32       end-effector xy in the world frame, metres
      obs/object_rel_xy       (T, 2) float32       object position relative to the pre-grasp
                                                   point, metres (ground truth for Table I)
      actions                 (T, A) float32       normalised action in [-1, 1]; A = 2 (xy) unless the
                                                   demos hold achieved_displacement; the env sends
                                                   the gripper action * max_step_m from where it is
                                                   (the PLANAR_XY config in env_args)
      dones                   (T,) uint8           1 at the last step
    Optional, in every demo or in none (4-DoF data sets, PreGrasp4DoF with POSE_4DOF):
      obs/achieved_displacement (T, A) float32     the gripper's move since the target view (the demo's
                                                   first frame unless the walk started away from it) in
                                                   the action's own frame and units before scaling
                                                   (POSE_4DOF: x, y in the current heading frame, z in
                                                   metres, yaw in radians); what the latent-to-action
                                                   map is fitted on (world_model/fit.py)
      obs/object_rel_pose       (T, A) float32     the pose error the action must remove (POSE_4DOF:
                                                   object x, y in the heading frame, height error m,
                                                   yaw error rad): ground truth for the correlation

The writer builds the file under a temporary name and renames it, so a reader never sees a
partial file. The reader loads every demo into stacked arrays (all demos must have the same T)
and computes a content fingerprint that checkpoints record.
"""
from __future__ import annotations

import hashlib
import json
import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Sequence

import numpy as np

from cnvae_suite.errors import CnvaeError
from cnvae_suite.io_utils import atomic_path

FORMAT_VERSION = 1
IMAGE_KEY = "eye_in_hand_image"
ACTION_CONVENTION = (
    "actions[t] is applied after obs[t] and leads to obs[t+1]; "
    "the last action of each demo is zero and unused"
)
ACTION_SIZE = 2  # the planar data sets; a data set with achieved_displacement has its own size
OPTIONAL_POSE_FIELDS = ("achieved_displacement", "object_rel_pose")  # (T, A) each, in every demo or none


@dataclass
class Episode:
    """One random walk as the collector produces it (T frames)."""

    images: np.ndarray  # (T, H, W, 3) uint8
    actions: np.ndarray  # (T, 2) in [-1, 1]; actions[T-1] is unused and stored as zero
    eef_xy: np.ndarray  # (T, 2) metres, world frame
    object_rel_xy: np.ndarray  # (T, 2) metres, object relative to the pre-grasp point
    object_id: int
    episode_seed: int
    achieved_displacement: np.ndarray | None = None  # (T, A): see the module docstring (4-DoF data)
    object_rel_pose: np.ndarray | None = None  # (T, A)


@dataclass
class SequenceDataset:
    """All demos of one file, stacked as (N, T, ...) arrays (N episodes of T frames)."""

    path: Path
    images: np.ndarray  # (N, T, H, W, 3) uint8
    actions: np.ndarray  # (N, T, 2) float32
    eef_xy: np.ndarray  # (N, T, 2) float32, metres
    object_rel_xy: np.ndarray  # (N, T, 2) float32, metres
    dones: np.ndarray  # (N, T) uint8
    object_ids: np.ndarray  # (N,) int64
    episode_seeds: np.ndarray  # (N,) int64
    episode_keys: list[str]  # "demo_{i}"
    object_names: list[str]
    attrs: dict[str, Any] = field(default_factory=dict)  # /data attrs, env_args decoded
    fingerprint: str = ""
    achieved_displacement: np.ndarray | None = None  # (N, T, A) float32 or None (planar data sets)
    object_rel_pose: np.ndarray | None = None  # (N, T, A) float32 or None

    @property
    def num_episodes(self) -> int:
        return int(self.images.shape[0])

    @property
    def steps(self) -> int:
        """Frames per episode (T)."""
        return int(self.images.shape[1])

    @property
    def image_size(self) -> tuple[int, int]:
        """(H, W) in pixels."""
        return int(self.images.shape[2]), int(self.images.shape[3])

    @property
    def max_step_m(self) -> float:
        """Metres the gripper is sent per unit action, as the data set's env recorded it."""
        from cnvae_suite.envs.factory import max_step_m_of

        value = max_step_m_of(self.attrs.get("env_args") or {})
        if value is None:
            raise CnvaeError(
                f"data set {self.path} does not record the PLANAR_XY max_step_m in env_args; recollect it with `cnvae-suite collect`"
            )
        return value

    @property
    def action_scale(self) -> np.ndarray:
        """Per action axis, what one unit of action moves (metres; radians for a yaw axis)."""
        from cnvae_suite.envs.pose_4dof import action_scale

        meta = self.attrs.get("env_args") or {}
        scale = action_scale((meta.get("env_kwargs") or {}).get("controller_configs"))
        if scale is None:
            scale = np.full(self.actions.shape[-1], self.max_step_m)
        if len(scale) != self.actions.shape[-1]:
            raise CnvaeError(f"data set {self.path} has {self.actions.shape[-1]}-D actions but its controller config has {len(scale)} axes")
        return scale

    def achieved_steps(self) -> np.ndarray:
        """(N, T, A) float32: each step's achieved gripper move in action units (the last step's is zero).

        Step t is the move from frame t to t+1 in the frame the action of step t was given in: the
        world frame for planar data (`eef_xy`), the heading frame at t for 4-DoF data (x, y of
        `achieved_displacement` turned back from frame t+1's heading, then z and yaw), divided per
        axis by `action_scale`. It is what the commanded `actions` did, lag included.
        """
        scale = self.action_scale.astype(np.float64)
        steps = np.zeros(self.actions.shape, dtype=np.float64)
        if self.achieved_displacement is None:
            steps[:, :-1] = np.diff(self.eef_xy.astype(np.float64), axis=1)
        else:
            moved = self.achieved_displacement.astype(np.float64)
            turn = np.diff(moved[..., 3], axis=1)  # yaw from frame t to t+1
            cos, sin = np.cos(turn), np.sin(turn)
            x_next, y_next = moved[:, 1:, 0], moved[:, 1:, 1]
            steps[:, :-1, 0] = cos * x_next - sin * y_next - moved[:, :-1, 0]
            steps[:, :-1, 1] = sin * x_next + cos * y_next - moved[:, :-1, 1]
            steps[:, :-1, 2:] = np.diff(moved[..., 2:], axis=1)
        return (steps / scale).astype(np.float32)

    def start_states(self) -> np.ndarray:
        """(N, A) float32: where each walk's first frame is from the target view, in action units (the
        latent's: one unit is one full-scale step); zeros for planar data and for walks that start at
        the target view. The x_0 prior's mean in training, and what the goal latents subtract (fit.py)."""
        if self.achieved_displacement is None:
            return np.zeros((self.num_episodes, self.actions.shape[-1]), dtype=np.float32)
        return (self.achieved_displacement[:, 0].astype(np.float64) / self.action_scale).astype(np.float32)

    @property
    def env_meta(self) -> dict[str, Any] | None:
        """{"env_name", "env_kwargs"} of the env the episodes were collected in (envs.factory.make_env)."""
        meta = self.attrs.get("env_args")
        if not isinstance(meta, dict) or "env_name" not in meta or not isinstance(meta.get("env_kwargs"), dict):
            return None
        return {"env_name": meta["env_name"], "env_kwargs": meta["env_kwargs"]}

    def object_id(self, object_name: str) -> int:
        """The data set's index of `object_name`; CnvaeError listing the known names otherwise."""
        if object_name not in self.object_names:
            raise CnvaeError(
                f"object {object_name!r} is not in data set {self.path} "
                f"(its objects: {', '.join(self.object_names)})"
            )
        return self.object_names.index(object_name)

    def episode_indices(self, keys: Sequence[str]) -> np.ndarray:
        """Indices of the demos named `keys`, in the given order."""
        index = {key: i for i, key in enumerate(self.episode_keys)}
        missing = [key for key in keys if key not in index]
        if missing:
            raise CnvaeError(f"data set {self.path} has no demo {missing[0]!r} ({self.num_episodes} demos)")
        return np.array([index[key] for key in keys], dtype=np.int64)


def _validated_episode(episode: Episode, number: int, n_objects: int) -> dict[str, np.ndarray]:
    """The episode's arrays in storage dtypes, or CnvaeError naming what is wrong."""
    where = f"episode {number}"
    images = np.asarray(episode.images)
    if images.dtype != np.uint8 or images.ndim != 4 or images.shape[-1] != 3:
        raise CnvaeError(
            f"{where}: images must be a (T, H, W, 3) uint8 array, got {images.dtype} {images.shape}"
        )
    steps = images.shape[0]
    if steps < 2:
        raise CnvaeError(f"{where}: needs at least 2 frames to form a transition, got {steps}")
    arrays = {"images": images}
    displacement = episode.achieved_displacement
    action_size = ACTION_SIZE if displacement is None else int(np.shape(displacement)[-1])
    sizes = {"actions": action_size, "eef_xy": 2, "object_rel_xy": 2}
    sizes.update({name: action_size for name in OPTIONAL_POSE_FIELDS if getattr(episode, name) is not None})
    if (episode.object_rel_pose is None) != (displacement is None):
        raise CnvaeError(f"{where}: achieved_displacement and object_rel_pose come together (4-DoF data) or not at all")
    for name, size in sizes.items():
        value = np.asarray(getattr(episode, name), dtype=np.float32)
        if value.shape != (steps, size):
            raise CnvaeError(f"{where}: {name} must have shape ({steps}, {size}), got {value.shape}")
        if not np.all(np.isfinite(value)):
            raise CnvaeError(f"{where}: {name} contains NaN or inf")
        arrays[name] = value
    if np.abs(arrays["actions"]).max() > 1.0 + 1e-6:
        raise CnvaeError(
            f"{where}: actions must be normalised to [-1, 1], got max |a| = "
            f"{np.abs(arrays['actions']).max():.3g}"
        )
    if not 0 <= int(episode.object_id) < n_objects:
        raise CnvaeError(f"{where}: object_id {episode.object_id} is not in 0..{n_objects - 1}")
    return arrays


def write_dataset(
    path: str | os.PathLike,
    episodes: Sequence[Episode],
    object_names: list[str],
    env_args: dict,
    seed: int,
) -> None:
    """Write `episodes` to `path` (HDF5, layout in the module docstring), atomically.

    Demos are numbered by object id, then by their order in `episodes`. The last action of each
    demo is stored as zero: it leads to no recorded frame.
    """
    import h5py

    if not object_names or len(set(object_names)) != len(object_names):
        raise CnvaeError(f"object_names must be a non-empty list of distinct names, got {object_names!r}")
    if not episodes:
        raise CnvaeError("write_dataset needs at least one episode, got none")
    validated = [_validated_episode(ep, i, len(object_names)) for i, ep in enumerate(episodes)]
    if len({tuple(sorted(arrays)) for arrays in validated}) != 1 or len({arrays["actions"].shape[1] for arrays in validated}) != 1:
        raise CnvaeError("episodes must all have the same fields and action size (4-DoF and planar episodes do not mix)")
    order = sorted(range(len(episodes)), key=lambda i: (int(episodes[i].object_id), i))
    try:
        env_args_json = json.dumps(env_args, sort_keys=True)
    except TypeError as exc:
        raise CnvaeError(f"env_args must be JSON-serialisable: {exc}") from None
    total = int(sum(arrays["images"].shape[0] for arrays in validated))
    with atomic_path(path) as tmp:
        with h5py.File(tmp, "w") as h5:
            data = h5.create_group("data")
            data.attrs["env_args"] = env_args_json
            data.attrs["object_names"] = json.dumps(list(object_names))
            data.attrs["seed"] = int(seed)
            data.attrs["total"] = total
            data.attrs["image_key"] = IMAGE_KEY
            data.attrs["format_version"] = FORMAT_VERSION
            data.attrs["action_convention"] = ACTION_CONVENTION
            for demo_number, source in enumerate(order):
                episode, arrays = episodes[source], validated[source]
                steps = arrays["images"].shape[0]
                actions = arrays["actions"].copy()
                actions[-1] = 0.0
                dones = np.zeros(steps, dtype=np.uint8)
                dones[-1] = 1
                demo = data.create_group(f"demo_{demo_number}")
                demo.attrs["num_samples"] = steps
                demo.attrs["object_id"] = int(episode.object_id)
                demo.attrs["object_name"] = object_names[int(episode.object_id)]
                demo.attrs["episode_seed"] = int(episode.episode_seed)
                demo.create_dataset(f"obs/{IMAGE_KEY}", data=arrays["images"], chunks=arrays["images"].shape)
                demo.create_dataset("obs/eef_xy", data=arrays["eef_xy"])
                demo.create_dataset("obs/object_rel_xy", data=arrays["object_rel_xy"])
                for name in OPTIONAL_POSE_FIELDS:
                    if name in arrays:
                        demo.create_dataset(f"obs/{name}", data=arrays[name])
                demo.create_dataset("actions", data=actions)
                demo.create_dataset("dones", data=dones)


def fingerprint_arrays(*arrays: np.ndarray, names: Sequence[str] = ()) -> str:
    """sha256 over the arrays' dtypes, shapes and bytes, and `names`: a data set's identity."""
    digest = hashlib.sha256()
    for array in arrays:
        array = np.ascontiguousarray(array)
        digest.update(f"{array.dtype.str}{array.shape}".encode())
        digest.update(memoryview(array).cast("B"))
    digest.update(json.dumps(list(names)).encode())
    return digest.hexdigest()


def _read_array(h5: Any, key: str, dtype: type, shape_tail: tuple | None, path: Path) -> np.ndarray:
    """Dataset `key` as a numpy array, checked for dtype and (unless None) its shape after T."""
    if key not in h5:
        raise CnvaeError(f"data set {path} is missing {key!r}")
    node = h5[key]
    if not hasattr(node, "dtype"):
        raise CnvaeError(f"data set {path}: {key!r} is a group, expected an array")
    if node.dtype != dtype:
        raise CnvaeError(f"data set {path}: {key!r} has dtype {node.dtype}, expected {np.dtype(dtype)}")
    if shape_tail is not None and tuple(node.shape[1:]) != shape_tail:
        raise CnvaeError(
            f"data set {path}: {key!r} has shape {node.shape}, expected (T, {', '.join(map(str, shape_tail))})"
        )
    return node[()]


def load_dataset(path: str | os.PathLike) -> SequenceDataset:
    """Read a data set written by `write_dataset`; CnvaeError naming the file and the problem."""
    import h5py

    path = Path(path)
    if not path.is_file():
        raise CnvaeError(f"data set {path} does not exist")
    try:
        h5 = h5py.File(path, "r")
    except OSError as exc:
        raise CnvaeError(f"data set {path} is not a readable HDF5 file (truncated or another format): {exc}") from None
    try:
        with h5:
            return _load_open(h5, path)
    except CnvaeError:
        raise
    except (OSError, KeyError, ValueError, TypeError) as exc:
        # h5py raises these for damaged chunks or attributes inside an otherwise valid file.
        raise CnvaeError(f"data set {path} is damaged: {exc}") from None


def _load_open(h5: Any, path: Path) -> SequenceDataset:
    if "data" not in h5:
        raise CnvaeError(f"data set {path} has no /data group (not a cnvae-suite data set)")
    data = h5["data"]
    for attr in ("env_args", "object_names", "seed", "total", "image_key", "format_version"):
        if attr not in data.attrs:
            raise CnvaeError(f"data set {path} is missing the /data attribute {attr!r}")
    if int(data.attrs["format_version"]) != FORMAT_VERSION:
        raise CnvaeError(
            f"data set {path} has format_version {data.attrs['format_version']}, this code reads {FORMAT_VERSION}"
        )
    if data.attrs["image_key"] != IMAGE_KEY:
        raise CnvaeError(f"data set {path} has image_key {data.attrs['image_key']!r}, expected {IMAGE_KEY!r}")
    try:
        object_names = json.loads(data.attrs["object_names"])
        env_args = json.loads(data.attrs["env_args"])
    except (json.JSONDecodeError, TypeError) as exc:
        raise CnvaeError(f"data set {path}: object_names/env_args are not valid JSON ({exc})") from None
    keys = [key for key in data.keys() if key.startswith("demo_")]
    try:
        keys.sort(key=lambda key: int(key[len("demo_"):]))
    except ValueError:
        raise CnvaeError(f"data set {path} has a demo group with a non-numeric name") from None
    if not keys:
        raise CnvaeError(f"data set {path} has no demo_* groups")
    per_key: dict[str, list] = {name: [] for name in ("images", "actions", "eef_xy", "object_rel_xy", "dones")}
    object_ids, episode_seeds = [], []
    steps = None
    first_obs = data[keys[0]].get("obs", {})
    pose_fields = [name for name in OPTIONAL_POSE_FIELDS if name in first_obs]
    if pose_fields and "achieved_displacement" not in pose_fields:
        raise CnvaeError(f"data set {path}: /data/{keys[0]} has object_rel_pose without achieved_displacement")
    action_size = int(first_obs["achieved_displacement"].shape[-1]) if pose_fields else ACTION_SIZE
    per_key.update({name: [] for name in pose_fields})
    for key in keys:
        demo = data[key]
        for attr in ("num_samples", "object_id", "episode_seed"):
            if attr not in demo.attrs:
                raise CnvaeError(f"data set {path}: /data/{key} is missing the attribute {attr!r}")
        images = _read_array(demo, f"obs/{IMAGE_KEY}", np.uint8, None, path)
        if images.ndim != 4 or images.shape[-1] != 3:
            raise CnvaeError(f"data set {path}: /data/{key}/obs/{IMAGE_KEY} has shape {images.shape}, expected (T, H, W, 3)")
        n = images.shape[0]
        if int(demo.attrs["num_samples"]) != n:
            raise CnvaeError(f"data set {path}: /data/{key} says num_samples={demo.attrs['num_samples']} but has {n} frames")
        if steps is None:
            steps = n
        elif n != steps or images.shape[1:] != per_key["images"][0].shape[1:]:
            raise CnvaeError(
                f"data set {path}: /data/{key} has shape {images.shape} but earlier demos have "
                f"{per_key['images'][0].shape}; all demos must have the same length and image size"
            )
        arrays = {
            "images": images,
            "actions": _read_array(demo, "actions", np.float32, (action_size,), path),
            "eef_xy": _read_array(demo, "obs/eef_xy", np.float32, (2,), path),
            "object_rel_xy": _read_array(demo, "obs/object_rel_xy", np.float32, (2,), path),
            "dones": _read_array(demo, "dones", np.uint8, (), path),
            **{name: _read_array(demo, f"obs/{name}", np.float32, (action_size,), path) for name in pose_fields},
        }
        for name, value in arrays.items():
            if value.shape[0] != n:
                raise CnvaeError(f"data set {path}: /data/{key} {name} has {value.shape[0]} rows, expected {n}")
            per_key[name].append(value)
        object_id = int(demo.attrs["object_id"])
        if not 0 <= object_id < len(object_names):
            raise CnvaeError(f"data set {path}: /data/{key} has object_id {object_id}, not in 0..{len(object_names) - 1}")
        object_ids.append(object_id)
        episode_seeds.append(int(demo.attrs["episode_seed"]))
    stacked = {name: np.stack(values) for name, values in per_key.items()}
    for name in ("actions", "eef_xy", "object_rel_xy", *pose_fields):
        if not np.all(np.isfinite(stacked[name])):
            raise CnvaeError(f"data set {path}: {name} contains NaN or inf")
    object_ids_array = np.array(object_ids, dtype=np.int64)
    attrs = {name: data.attrs[name] for name in data.attrs}
    attrs = {k: (v.item() if isinstance(v, np.generic) else v) for k, v in attrs.items()}
    attrs["env_args"] = env_args
    attrs["object_names"] = object_names
    fingerprint = fingerprint_arrays(
        stacked["images"], stacked["actions"], stacked["object_rel_xy"], stacked["eef_xy"], object_ids_array,
        *(stacked[name] for name in pose_fields),  # none in a planar data set: its fingerprint is unchanged
        names=object_names,
    )
    return SequenceDataset(
        path=path,
        episode_keys=keys,
        object_ids=object_ids_array,
        episode_seeds=np.array(episode_seeds, dtype=np.int64),
        object_names=list(object_names),
        attrs=attrs,
        fingerprint=fingerprint,
        **stacked,
    )
