"""Random-walk data collection: per object, episodes that start at the target view and wander.

Each episode starts with the object at the target place in the view (the pre-grasp pose), then
takes bounded random xy actions that keep the object fully in view and within ``walk_radius_m``
of the target, so the data covers the positioning task's start distribution. Every episode is
determined by its own seed (derived from the run seed, the object and the episode index), so an
interrupted run resumes without redoing, duplicating or changing any episode: finished episodes
are kept as atomic per-episode shards beside the output, and the HDF5 file is assembled from
them at the end. A shard's name carries a digest of the walk parameters and the object's spec
(:func:`shard_key`), so a run resumed with other parameters, or with an edited object, never takes
in an episode walked with the old ones.
"""
from __future__ import annotations

import dataclasses
import hashlib
import json
import os
from dataclasses import dataclass
from pathlib import Path
from typing import Callable

import numpy as np
from tqdm import tqdm

from cnvae_suite import portable_linalg as pl
from cnvae_suite.data.dataset import Episode, write_dataset
from cnvae_suite.errors import CnvaeError
from cnvae_suite.faults import kill_point
from cnvae_suite.io_utils import atomic_path
from cnvae_suite.parallel import check_executor, make_executor

LEGACY_VIEW_MARGIN_PX = 1.0  # the 4-D walks' view margin before it was recorded (data sets made before 2026-12-22)


@dataclass(frozen=True)
class CollectionConfig:
    """Sizes and random-walk parameters of one collection run."""

    objects: tuple[str, ...]  # names; their order is the condition (one-hot) order
    episodes_per_object: int = 30  # the paper's real-robot data: 30 episodes x 15 images
    steps_per_episode: int = 15  # images per episode
    seed: int = 0
    image_size: int = 64
    walk_radius_m: float = 0.13  # stay within this of the target: covers the test starts (<= 0.12 m)
    action_persistence: float = 0.5  # AR(1) coefficient of successive actions: smoother, wider walks
    action_scale: float = 0.7  # std of the normalised action noise
    objects_file: tuple[str, ...] = ()
    ycb_root: str | None = None
    dof: int = 2  # 2: PreGraspPositioning, xy (PLANAR_XY); 4: PreGrasp4DoF, x, y, z and yaw (POSE_4DOF)
    walk_height_m: float = 0.06  # dof 4: stay within this of the working height (covers the 4-DoF starts, -0.02..0.06 m)
    walk_yaw_deg: float = 90.0  # dof 4: stay within this yaw of the grasp-aligned one (every yaw, mod 180)
    # dof 4: how far (px) inside the image edge the object's bounding circle must stay; negative lets it spill
    # over, so that the walks of a tall or long object (the cracker box) also cover the heights below the target
    walk_view_margin_px: float = -12.0
    # dof 4: each walk starts at a yaw uniform in [-walk_start_yaw_deg, walk_start_yaw_deg) and a height uniform in
    # [-walk_start_height_m, walk_start_height_m] from the target view, reached by the gripper's own moves before the
    # first frame (0: at the target view, the paper's walks); the moves it measures are the walk's start offset
    walk_start_yaw_deg: float = 0.0
    walk_start_height_m: float = 0.0

    @property
    def starts_away(self) -> bool:
        """Whether the walks start away from the target view (a start spread is set)."""
        return bool(self.walk_start_yaw_deg or self.walk_start_height_m)

    def validate(self) -> None:
        if self.dof not in (2, 4):
            raise CnvaeError(f"dof={self.dof!r} is not supported; allowed: 2 (xy), 4 (x, y, z, yaw)")
        if self.dof == 4 and not (0.0 < self.walk_height_m <= 0.1 and 0.0 < self.walk_yaw_deg <= 90.0):
            raise CnvaeError(f"walk_height_m={self.walk_height_m}, walk_yaw_deg={self.walk_yaw_deg} are out of range; "
                             "allowed: (0, 0.1] m and (0, 90] degrees")
        if self.dof != 4 and self.starts_away:
            raise CnvaeError(f"walk_start_yaw_deg={self.walk_start_yaw_deg}, walk_start_height_m={self.walk_start_height_m}: "
                             "a start away from the target view needs dof=4")
        if self.dof == 4 and not (0.0 <= self.walk_start_yaw_deg < self.walk_yaw_deg
                                  and 0.0 <= self.walk_start_height_m < self.walk_height_m):
            raise CnvaeError(f"walk_start_yaw_deg={self.walk_start_yaw_deg}, walk_start_height_m={self.walk_start_height_m} "
                             f"are out of range; allowed: [0, {self.walk_yaw_deg:g}) degrees and [0, {self.walk_height_m:g}) m "
                             "(inside the walk's own yaw and height bounds)")
        if self.dof == 4 and not -self.image_size / 2 <= self.walk_view_margin_px <= self.image_size / 4:
            raise CnvaeError(f"walk_view_margin_px={self.walk_view_margin_px} is out of range; allowed: "
                             f"{-self.image_size / 2:g} to {self.image_size / 4:g} px for {self.image_size}-px images")
        if not self.objects:
            raise CnvaeError("no objects to collect; pass at least one object name")
        if self.episodes_per_object < 1:
            raise CnvaeError(f"episodes_per_object={self.episodes_per_object} must be >= 1")
        if self.steps_per_episode < 2:
            raise CnvaeError(f"steps_per_episode={self.steps_per_episode} must be >= 2 (one transition)")
        if self.image_size not in (32, 48, 64, 96, 128):
            raise CnvaeError(f"image_size={self.image_size} is not supported; allowed: 32, 48, 64, 96, 128")


def episode_seed(run_seed: int, object_name: str, episode_index: int) -> int:
    """A stable per-episode seed (independent of which other episodes or objects are collected)."""
    digest = hashlib.sha256(f"{run_seed}/{object_name}/{episode_index}".encode()).digest()
    return int.from_bytes(digest[:4], "little")


def collection_env_meta(config: CollectionConfig) -> dict:
    """The env_meta every episode of this collection is recorded in (the task's defaults, this image size)."""
    from cnvae_suite.envs.factory import default_env_meta

    if config.dof == 4:
        return default_env_meta("PreGrasp4DoF", camera_heights=config.image_size, camera_widths=config.image_size)
    return default_env_meta("PreGraspPositioning", camera_heights=config.image_size, camera_widths=config.image_size)


def make_collection_env(object_name: str, config: CollectionConfig):
    """The positioning env that the collector uses for one object, built by the env factory."""
    from cnvae_suite.envs.factory import make_env

    if config.dof == 4:
        return make_env(collection_env_meta(config), object=object_name, objects_file=list(config.objects_file) or None,
                        ycb_root=config.ycb_root, start_offset_xy_m=(0.0, 0.0), start_yaw_deg=0.0, start_height_m=0.0,
                        ignore_done=True)
    return make_env(collection_env_meta(config), object=object_name, objects_file=list(config.objects_file) or None,
                    ycb_root=config.ycb_root, start_offset_xy_m=(0.0, 0.0), ignore_done=True)


def random_walk_episode(env, rng: np.random.Generator, config: CollectionConfig) -> dict[str, np.ndarray]:
    """Run one random walk from the target view; arrays for one Episode (without ids)."""
    from cnvae_suite.envs.pregrasp_positioning import eye_in_hand_image

    if config.dof == 4:
        return random_walk_episode_4dof(env, rng, config)
    steps = config.steps_per_episode
    obs = env.reset(start_offset_xy_m=(0.0, 0.0))
    max_step_m = env.controller.max_step_m
    images, actions, eef_xy, object_rel_xy = [], [], [], []
    previous = np.zeros(2)
    for t in range(steps):
        images.append(eye_in_hand_image(obs))
        eef_xy.append(env.grip_site_pos()[:2])
        object_rel_xy.append(env.object_rel_xy())
        if t == steps - 1:
            actions.append(np.zeros(2))
            break
        action = _next_action(env, rng, previous, env.object_rel_xy(), max_step_m, config)
        actions.append(action)
        previous = action
        obs, _, _, _ = env.step(action)
    return {
        "images": np.stack(images).astype(np.uint8),
        "actions": np.stack(actions).astype(np.float32),
        "eef_xy": np.stack(eef_xy).astype(np.float32),
        "object_rel_xy": np.stack(object_rel_xy).astype(np.float32),
    }


def _next_action(env, rng, previous, object_rel, max_step_m, config, tries: int = 30) -> np.ndarray:
    """An AR(1) random action whose commanded target keeps the object in view and near the target.

    PLANAR_XY sends the gripper ``action * max_step_m`` from where it is, so the object will sit at
    about ``object_rel - action * max_step_m`` (the object moves opposite to the gripper).
    """
    rho = config.action_persistence
    for _ in range(tries):
        noise = rng.normal(0.0, config.action_scale, size=2)
        action = np.clip(rho * previous + np.sqrt(1 - rho**2) * noise, -1.0, 1.0)
        rel_after = object_rel - action * max_step_m
        if pl.norm(rel_after) <= config.walk_radius_m and env.object_in_view(rel_after):
            return action
        previous = -previous  # bounce off the boundary
    # Fall back to heading home: always allowed.
    return np.clip(object_rel / max_step_m * 0.5, -1.0, 1.0)


def random_walk_episode_4dof(env, rng: np.random.Generator, config: CollectionConfig) -> dict[str, np.ndarray]:
    """One random walk in x, y, z and yaw from the target view (PreGrasp4DoF); arrays for one Episode.

    Besides the planar arrays it records ``achieved_displacement`` (the move since the target view
    in the POSE_4DOF action frame: x, y in the current heading frame, z, yaw; what fit.py fits the
    latent-to-action map on) and ``object_rel_pose`` (the pose error, ground truth for |r|). With a
    start spread (`walk_start_yaw_deg`, `walk_start_height_m`) the gripper first turns and rises to
    a random start (:func:`_move_to_start`, no frames kept), so the first frame's displacement is
    the start offset the arm measured.
    """
    from cnvae_suite.envs.pose_4dof import yaw_matrix
    from cnvae_suite.envs.pregrasp_positioning import eye_in_hand_image

    steps = config.steps_per_episode
    obs = env.reset(start_offset_xy_m=(0.0, 0.0), start_yaw_deg=0.0, start_height_m=0.0)
    scale = env.controller.action_scale
    start = env.controlled_pose()
    if config.starts_away:
        obs = _move_to_start(env, rng, config)
    arrays: dict[str, list] = {name: [] for name in ("images", "actions", "eef_xy", "object_rel_xy",
                                                     "achieved_displacement", "object_rel_pose")}
    previous = np.zeros(4)
    for t in range(steps):
        pose = env.controlled_pose()
        arrays["images"].append(eye_in_hand_image(obs))
        arrays["eef_xy"].append(pose[:2])
        arrays["object_rel_xy"].append(env.object_rel_xy())
        error = env.object_rel_pose()
        arrays["object_rel_pose"].append(error)
        yaw = pose[3] - start[3]  # the walk (and its start) stays within +-90 degrees: no wrap
        moved_xy = pl.matmul(yaw_matrix(-pose[3])[:2, :2], pose[:2] - start[:2])
        arrays["achieved_displacement"].append(np.concatenate([moved_xy, [pose[2] - start[2], yaw]]))
        if t == steps - 1:
            arrays["actions"].append(np.zeros(4))
            break
        action = _next_action_4dof(env, rng, previous, error, scale, config)
        arrays["actions"].append(action)
        previous = action
        obs, _, _, _ = env.step(action)
    out = {name: np.stack(values).astype(np.float32) for name, values in arrays.items()}
    out["images"] = np.stack(arrays["images"]).astype(np.uint8)
    return out


def _move_to_start(env, rng: np.random.Generator, config: CollectionConfig, tries: int = 30) -> dict:
    """Turn and raise the gripper from the target view to a random start (yaw, height) drawn from the
    config's start spread, with the object in view there; returns the observation at the start.

    Full-scale z and yaw actions towards it, then one zero action to settle; where the arm ends is
    what the walk records (its own measured move), not the drawn target.
    """
    scale = env.controller.action_scale
    height = 0.0
    for _ in range(tries):
        height = float(rng.uniform(-config.walk_start_height_m, config.walk_start_height_m))
        if env.object_in_view(np.zeros(2), margin_px=config.walk_view_margin_px, height_offset_m=height):
            break
    else:
        height = 0.0
    yaw = float(np.deg2rad(rng.uniform(-config.walk_start_yaw_deg, config.walk_start_yaw_deg)))
    goal = np.array([0.0, 0.0, height, yaw])
    start = env.controlled_pose()
    for _ in range(int(np.ceil(np.max(np.abs(goal[2:]) / scale[2:])))):
        moved = env.controlled_pose() - start
        action = np.zeros(4)
        action[2:] = np.clip((goal[2:] - moved[2:]) / scale[2:], -1.0, 1.0)
        obs, _, _, _ = env.step(action)
    obs, _, _, _ = env.step(np.zeros(4))
    return obs


def _next_action_4dof(env, rng, previous, error, scale, config, tries: int = 30) -> np.ndarray:
    """An AR(1) random 4-D action whose commanded pose keeps the object in view, near the target
    place, within walk_height_m of the working height and walk_yaw_deg of the aligned yaw.

    POSE_4DOF moves the gripper by ``action[:2] * max_step_m`` in its heading frame, then turns it
    by ``action[3] * max_step_yaw``: the object then sits at about Rz(-dyaw) (rel - step) in the new
    heading frame, with the height and yaw errors reduced by the z and yaw steps.
    """
    from cnvae_suite.envs.pose_4dof import yaw_matrix

    rho = config.action_persistence
    for _ in range(tries):
        noise = rng.normal(0.0, config.action_scale, size=4)
        action = np.clip(rho * previous + np.sqrt(1 - rho**2) * noise, -1.0, 1.0)
        step = action * scale
        rel_after = pl.matmul(yaw_matrix(-step[3])[:2, :2], error[:2] - step[:2])
        height_error_after, yaw_error_after = error[2] - step[2], error[3] - step[3]
        if (pl.norm(rel_after) <= config.walk_radius_m and abs(height_error_after) <= config.walk_height_m
                and abs(yaw_error_after) < np.deg2rad(config.walk_yaw_deg)
                and env.object_in_view(rel_after, margin_px=config.walk_view_margin_px,
                                       height_offset_m=-height_error_after)):
            return action
        previous = -previous  # bounce off the boundary
    return np.clip(error / scale * 0.5, -1.0, 1.0)  # heading home: always allowed


def shard_dir_for(out_path: Path) -> Path:
    """Where finished episodes of an unfinished run are kept (beside the output, never in git)."""
    return out_path.with_name(out_path.name + ".parts")


def shard_key(config: CollectionConfig, object_name: str) -> str:
    """A short digest of everything but the episode count that decides an episode of `object_name`:
    the walk parameters, the degrees of freedom, the image size and the object's spec as the
    catalog (with `config.objects_file`) defines it. A run resumed with other walk parameters, or
    after its user edited the object's TOML entry, finds none of the shards it left (and collects its
    own) rather than mixing them in. Where the spec was read from is left out, and so is the content
    of a mesh or texture file it names."""
    from cnvae_suite.objects.specs import load_object_specs

    walk = {key: value for key, value in collection_record(config).items() if key != "episodes_per_object"}
    spec = dataclasses.asdict(load_object_specs(config.objects_file)[object_name])
    spec = {key: value for key, value in spec.items() if key not in ("spec_file", "spec_dir")}
    text = json.dumps({**walk, "dof": config.dof, "image_size": config.image_size, "object": spec}, sort_keys=True)
    return hashlib.sha256(text.encode()).hexdigest()[:12]


def shard_path(shards: Path, object_name: str, index: int, seed: int, key: str) -> Path:
    """The shard file of one episode (`key`: :func:`shard_key` of its collection)."""
    return shards / f"{object_name}__{index:04d}__{seed}__{key}.npz"


def collect_object_shards(object_name: str, shards: Path, config: CollectionConfig,
                          on_episode: Callable[[], object] | None = None) -> dict | None:
    """Collect this object's missing episode shards; the env's arguments, or None if none was missing.

    A top-level function so that worker processes can run it; each episode is fixed by its own
    seed, so which process collects it changes nothing.
    """
    from cnvae_suite.envs.factory import env_meta
    from cnvae_suite.runtime import configure_headless_rendering

    configure_headless_rendering()
    env, meta, key = None, None, shard_key(config, object_name)
    for index in range(config.episodes_per_object):
        seed = episode_seed(config.seed, object_name, index)
        shard = shard_path(shards, object_name, index, seed, key)
        if not shard.exists():
            if env is None:
                env = make_collection_env(object_name, config)
            arrays = random_walk_episode(env, np.random.default_rng(seed), config)
            with atomic_path(shard) as tmp:
                with open(tmp, "wb") as handle:
                    np.savez(handle, **arrays)
            kill_point("collect")
        if on_episode is not None:
            on_episode()
    if env is not None:
        meta = env_meta(env)
        env.close()
    return meta


def collect(out_path: str | os.PathLike, config: CollectionConfig, progress: bool = True, workers: int = 1,
            executor: str = "process", ray_address: str | None = None) -> Path:
    """Collect all episodes (resuming from shards) and write the HDF5 data set atomically.

    workers > 1 collects objects in that many spawned processes (MuJoCo/EGL does not survive
    fork); executor="ray" collects them on Ray workers instead (any workers; the shard folder
    beside the output must then be on storage every Ray node shares). The data set is the same
    for any number of workers and either executor.
    """
    config.validate()
    if not isinstance(workers, int) or workers < 1:
        raise CnvaeError(f"workers={workers!r} must be a whole number >= 1")
    executor = check_executor(executor, ray_address)
    out = Path(out_path)
    shards = shard_dir_for(out)
    shards.mkdir(parents=True, exist_ok=True)
    bar = tqdm(total=len(config.objects) * config.episodes_per_object, desc="collect", unit="episode",
               disable=not progress)
    metas: list[dict | None] = []
    if executor == "process" and (workers == 1 or len(config.objects) == 1):
        for object_name in config.objects:
            metas.append(collect_object_shards(object_name, shards, config, on_episode=lambda: bar.update(1)))
    else:
        import concurrent.futures as cf

        with make_executor(executor, min(workers, len(config.objects)), ray_address=ray_address) as pool:
            futures = [pool.submit(collect_object_shards, name, shards, config) for name in config.objects]
            for future in cf.as_completed(futures):
                metas.append(future.result())
                bar.update(config.episodes_per_object)
    bar.close()
    episodes: list[Episode] = []
    for object_id, object_name in enumerate(config.objects):
        key = shard_key(config, object_name)
        for index in range(config.episodes_per_object):
            seed = episode_seed(config.seed, object_name, index)
            with np.load(shard_path(shards, object_name, index, seed, key)) as data:
                arrays = {name: data[name] for name in data.files}
            episodes.append(Episode(object_id=object_id, episode_seed=seed, **arrays))
    # The same for every object, and for any order in which workers finish: the recorded keywords
    # leave out the object, seeds and paths. Every env that collected must agree with it.
    recorded = collection_env_meta(config)
    for meta in metas:
        if meta is not None and meta != recorded:
            raise CnvaeError(f"a collection env recorded {meta} instead of {recorded}; this is a bug, please report it")
    recorded["type"] = 1  # robomimic's env type for robosuite envs
    recorded["collection"] = collection_record(config)
    write_dataset(out, episodes, list(config.objects), recorded, config.seed)
    remove_shards(shards)
    return out


def collection_record(config: CollectionConfig) -> dict:
    """The walk parameters a data set records (``env_args["collection"]``); a resume compares them."""
    return {
        "episodes_per_object": config.episodes_per_object,
        "steps_per_episode": config.steps_per_episode,
        "walk_radius_m": config.walk_radius_m,
        "action_persistence": config.action_persistence,
        "action_scale": config.action_scale,
        **({"dof": 4, "walk_height_m": config.walk_height_m, "walk_yaw_deg": config.walk_yaw_deg,
            "walk_view_margin_px": config.walk_view_margin_px} if config.dof == 4 else {}),
        # recorded only when set, so that walks from the target view keep their record and shard keys
        **({"walk_start_yaw_deg": config.walk_start_yaw_deg, "walk_start_height_m": config.walk_start_height_m}
           if config.starts_away else {}),
    }


def remove_shards(shards: Path) -> None:
    """Remove the shard folder: its shards and the temporary files a killed write left behind.

    A worker killed mid-write (SIGKILL skips the cleanup) leaves ``.<shard>.npz.<random>.tmp``;
    anything else in the folder is not ours, so the folder is then left in place.
    """
    for leftover in [*shards.glob("*.npz"), *shards.glob(".*.npz.*.tmp")]:
        leftover.unlink(missing_ok=True)
    if not any(shards.iterdir()):
        shards.rmdir()


def existing_collection(out_path: str | os.PathLike, config: CollectionConfig, overwrite: bool = False) -> bool:
    """Whether ``out_path`` already holds this very collection (nothing to do); CnvaeError if it holds
    anything else, unless ``overwrite``: then it is replaced when the new data set is written."""
    from cnvae_suite.data.dataset import load_dataset
    from cnvae_suite.io_utils import refuse_foreign_output

    out = Path(out_path)

    def is_dataset(path: Path) -> bool:
        try:
            load_dataset(path)
            return True
        except CnvaeError:
            return False

    refuse_foreign_output(out, lambda p: p.is_file() and is_dataset(p), overwrite)
    if not out.exists() or overwrite:
        return False
    dataset = load_dataset(out)
    recorded = dict((dataset.attrs.get("env_args") or {}).get("collection", {}))
    if recorded.get("dof") == 4:
        recorded.setdefault("walk_view_margin_px", LEGACY_VIEW_MARGIN_PX)  # recorded only since it could change
    same = (list(dataset.object_names) == list(config.objects) and dataset.attrs.get("seed") == config.seed
            and dataset.image_size[0] == config.image_size and recorded == collection_record(config))
    if not same:
        margin = f", view margin {recorded['walk_view_margin_px']} px" if "walk_view_margin_px" in recorded else ""
        raise CnvaeError(f"{out} holds another collection (objects {list(dataset.object_names)}, seed {dataset.attrs.get('seed')}, "
                         f"{recorded.get('episodes_per_object')} episodes{margin}); pass --overwrite to replace it or choose another --out")
    return True
