"""A simulator-free stand-in for the collector: random walks of coloured shapes over a green table.

Each object is a differently coloured and shaped blob seen from above on a green matte table, with
two grey gripper fingers fixed at the bottom of the frame, as in the eye-in-hand camera. Every walk
starts with the object at the same place in the view (the target view); each action moves the
gripper by `action * max_step_m` in xy, so the object moves the opposite way in the image. Actions
are shrunk where a step would push the object out of view, so the recorded action is always the
displacement that happened. `object_rel_xy` is the exact object position relative to the pre-grasp
point (zero at t = 0). Written with `cnvae_suite.data.dataset.write_dataset`, i.e. in exactly the
collector's format, so other tests can train small checkpoints without MuJoCo.
"""
from __future__ import annotations

import os

import numpy as np

from cnvae_suite.data.dataset import Episode, write_dataset

# name, RGB colour, shape, size (pixels at a 64-pixel image side)
SYNTHETIC_OBJECTS: list[tuple[str, tuple[int, int, int], str, float]] = [
    ("red_disc", (210, 40, 40), "disc", 6.0),
    ("yellow_box", (235, 205, 40), "box", 5.0),
    ("blue_ring", (40, 70, 215), "ring", 7.0),
    ("white_bar", (235, 235, 235), "bar", 6.0),
    ("orange_diamond", (240, 130, 30), "diamond", 7.0),
    ("purple_cross", (140, 50, 170), "cross", 6.5),
    ("cyan_disc", (60, 210, 220), "disc", 4.5),
    ("brown_box", (120, 70, 35), "box", 7.0),
    ("pink_bar", (240, 120, 180), "bar", 8.0),
    ("black_ring", (25, 25, 25), "ring", 5.0),
]
TABLE_GREEN = np.array([70, 140, 70], dtype=np.float32)
FINGER_GREY = np.array([110, 110, 115], dtype=np.float32)


def _signed_distance(shape: str, dy: np.ndarray, dx: np.ndarray, size: float) -> np.ndarray:
    """Signed distance (pixels, negative inside) from pixel offsets to a shape centred at 0."""
    if shape == "disc":
        return np.hypot(dy, dx) - size
    if shape == "box":
        return np.maximum(np.abs(dy), np.abs(dx)) - size
    if shape == "bar":  # a long thin box, like a bottle lying down
        return np.maximum(np.abs(dy) - size * 0.45, np.abs(dx) - size * 1.3)
    if shape == "ring":
        return np.abs(np.hypot(dy, dx) - size * 0.75) - size * 0.3
    if shape == "diamond":
        return (np.abs(dy) + np.abs(dx)) / np.sqrt(2.0) - size * 0.7
    if shape == "cross":
        arm_h = np.maximum(np.abs(dy) - size * 0.3, np.abs(dx) - size)
        arm_v = np.maximum(np.abs(dx) - size * 0.3, np.abs(dy) - size)
        return np.minimum(arm_h, arm_v)
    raise ValueError(f"unknown synthetic shape {shape!r}")


def render_frames(
    centres_px: np.ndarray,
    colour: tuple[int, int, int],
    shape: str,
    size_px: float,
    image_size: int,
    rng: np.random.Generator,
) -> np.ndarray:
    """(T, H, W, 3) uint8 frames with the object centred at `centres_px` (T, 2) = (row, col)."""
    side = image_size
    rows = np.arange(side, dtype=np.float32)[None, :, None]
    cols = np.arange(side, dtype=np.float32)[None, None, :]
    dy = rows - centres_px[:, 0, None, None]
    dx = cols - centres_px[:, 1, None, None]
    # One-pixel soft edge: the object's position is visible below a pixel.
    alpha = np.clip(0.5 - _signed_distance(shape, dy, dx, size_px), 0.0, 1.0)[..., None]
    shade = 1.0 + 0.12 * np.tanh(-dx / max(size_px, 1.0))[..., None]  # lit from the left
    vignette = 1.0 - 0.15 * ((rows / side - 0.5) ** 2 + (cols / side - 0.5) ** 2)[..., None]
    table = TABLE_GREEN * vignette + rng.normal(0.0, 3.0, size=(len(centres_px), side, side, 3))
    frames = table * (1.0 - alpha) + np.asarray(colour, dtype=np.float32) * shade * alpha
    finger_top = int(side * 0.88)
    for left in (int(side * 0.2), int(side * 0.66)):
        frames[:, finger_top:, left:left + int(side * 0.14)] = FINGER_GREY
    return np.clip(np.rint(frames), 0, 255).astype(np.uint8)


def random_walk(
    steps: int,
    rng: np.random.Generator,
    image_size: int,
    max_step_m: float,
    metres_per_pixel: float,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(actions (T, 2), object_rel_xy (T, 2) metres, centres_px (T, 2)) of one walk from the target view."""
    side = image_size
    start_px = np.array([0.4 * side, 0.5 * side])
    low, high = np.array([0.12 * side, 0.12 * side]), np.array([0.8 * side, 0.88 * side])
    rel = np.zeros((steps, 2))
    actions = np.zeros((steps, 2))

    def to_px(rel_xy: np.ndarray) -> np.ndarray:
        # world x -> image column, world y -> up in the image (row decreases)
        return start_px + np.array([-rel_xy[1], rel_xy[0]]) / metres_per_pixel

    for t in range(steps - 1):
        proposal = rel[t] - rng.uniform(-1.0, 1.0, size=2) * max_step_m  # gripper +a, object -a
        row, col = np.clip(to_px(proposal), low, high)
        rel[t + 1] = np.array([(col - start_px[1]), -(row - start_px[0])]) * metres_per_pixel
        actions[t] = (rel[t] - rel[t + 1]) / max_step_m
    centres = np.stack([to_px(r) for r in rel])
    return actions.astype(np.float32), rel.astype(np.float32), centres


def make_synthetic_episodes(
    n_objects: int = 2,
    episodes_per_object: int = 20,
    steps: int = 15,
    seed: int = 0,
    image_size: int = 64,
    max_step_m: float = 0.02,
    metres_per_pixel: float = 0.006,
) -> tuple[list[Episode], list[str]]:
    """Episodes and object names of a synthetic data set (first `n_objects` of SYNTHETIC_OBJECTS)."""
    if not 1 <= n_objects <= len(SYNTHETIC_OBJECTS):
        raise ValueError(f"n_objects must be in 1..{len(SYNTHETIC_OBJECTS)}, got {n_objects}")
    scale = image_size / 64.0
    eef_start = np.array([0.5, 0.0], dtype=np.float32)
    seeds = np.random.SeedSequence(seed).generate_state(n_objects * episodes_per_object)
    episodes, names = [], []
    for object_id, (name, colour, shape, size) in enumerate(SYNTHETIC_OBJECTS[:n_objects]):
        names.append(name)
        for episode in range(episodes_per_object):
            episode_seed = int(seeds[object_id * episodes_per_object + episode])
            rng = np.random.default_rng(episode_seed)
            actions, rel, centres = random_walk(steps, rng, image_size, max_step_m, metres_per_pixel)
            images = render_frames(centres, colour, shape, size * scale, image_size, rng)
            episodes.append(Episode(
                images=images,
                actions=actions,
                eef_xy=eef_start - rel,  # the object is fixed; the gripper moves
                object_rel_xy=rel,
                object_id=object_id,
                episode_seed=episode_seed,
            ))
    return episodes, names


def make_synthetic_dataset(
    path: str | os.PathLike,
    n_objects: int = 2,
    episodes_per_object: int = 20,
    steps: int = 15,
    seed: int = 0,
    image_size: int = 64,
    max_step_m: float = 0.02,
    metres_per_pixel: float = 0.006,
) -> list[str]:
    """Write a synthetic random-walk data set to `path`; return its object names."""
    episodes, names = make_synthetic_episodes(
        n_objects, episodes_per_object, steps, seed, image_size, max_step_m, metres_per_pixel
    )
    env_args = {
        "env_name": "SyntheticShapes",
        "env_kwargs": {"image_size": image_size, "max_step_m": max_step_m, "metres_per_pixel": metres_per_pixel},
    }
    write_dataset(path, episodes, names, env_args, seed)
    return names


_TRAINED: dict = {}


def shared_world_model(base_dir: str | os.PathLike, model: str = "cnvae", **kwargs) -> "os.PathLike":
    """`train_tiny_world_model` once per process and arguments (test modules share the run)."""
    from pathlib import Path

    key = (model, tuple(sorted(kwargs.items())))
    if key not in _TRAINED:
        out_dir = Path(base_dir) / f"shared_{len(_TRAINED)}"
        _TRAINED[key] = train_tiny_world_model(out_dir, model=model, **kwargs)
    return _TRAINED[key]


def train_tiny_world_model(
    out_dir: str | os.PathLike,
    data_path: str | os.PathLike | None = None,
    model: str = "cnvae",
    epochs: int = 50,
    seed: int = 0,
    n_objects: int = 2,
    episodes_per_object: int = 15,
    **config_fields,
) -> "os.PathLike":
    """Train a small checkpoint on a synthetic data set (written to out_dir/data.hdf5 if not given).

    For tests of downstream stages (controller, harness) that need a real checkpoint in seconds.
    With the defaults (tens of seconds) a CNVAE reaches held-out |corr| > 0.99 and decodes each
    condition's object across the latent grid. Returns the checkpoint path; `config_fields` override
    TrainConfig fields (one thread by default: on a shared machine two OpenMP threads can run far
    slower than one).
    """
    from pathlib import Path

    from cnvae_suite.world_model.config import TrainConfig
    from cnvae_suite.world_model.training import train

    out_dir = Path(out_dir)
    if data_path is None:
        data_path = out_dir / "data.hdf5"
        if not data_path.exists():
            make_synthetic_dataset(data_path, n_objects=n_objects, episodes_per_object=episodes_per_object, steps=15, seed=seed)
    config_fields.setdefault("num_threads", 1)
    config_fields.setdefault("batch_size", 4)  # small data: more, smaller updates per epoch
    config_fields.setdefault("holdout_fraction", 0.2)
    config = TrainConfig(model=model, epochs=epochs, seed=seed, **config_fields)
    return train(config, data_path, out_dir / f"{model}_seed{seed}", progress=False)
