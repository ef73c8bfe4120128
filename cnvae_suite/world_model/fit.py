"""What the controller needs, fitted after training from the training episodes.

- `goal_latents[object]`: the mean encoding of the t = 0 frames of that object's training episodes
  (all walks start from the target view; a walk that starts away from it, at a measured offset of
  the gripper, has that offset in latent units subtracted: `SequenceDataset.start_states`); for
  the NewtonianVAE encoded without a condition (the "per_object" goal protocol);
- `one_goal_latent`: the mean of those per-object goals, each object weighted equally (the
  "one_goal" protocol: one goal for every object, known or unseen; bench/engine/methods.py);
- `latent_to_action` W (action x latent): the action that moves the gripper by a latent
  displacement, u ~ W dx, by least squares over every frame of the training episodes
  (dx = x_t - x_0 of encoder means, u = (eef_t - eef_0) / max_step_m, the achieved gripper
  displacement in action units), so no axis flip is ever set by hand. Achieved displacements, not
  the commanded actions: the arm lags its target, and the controller needs where the gripper must
  go. Displacements from the episode's first frame, not single steps: they span the whole start
  range, so the fit is not dominated by per-step encoder noise. A 4-DoF data set carries the
  achieved displacement itself (`achieved_displacement`: x, y in the gripper's heading frame, z,
  yaw), divided per axis by the POSE_4DOF step sizes (`SequenceDataset.action_scale`);
- traversal helpers: the latent range of the training encodings, the static background, and
  colour prototypes per object taken from the model's reconstructions of its training frames.
"""
from __future__ import annotations

from typing import TYPE_CHECKING, Sequence

import numpy as np

from cnvae_suite import portable_linalg as pl
from cnvae_suite.data.dataset import SequenceDataset
from cnvae_suite.world_model.conditions import one_hot_conditions

if TYPE_CHECKING:
    import torch

    from cnvae_suite.world_model.model import NewtonianVAE

# Decoded pixels further than this (RGB Euclidean, 0-255) from the static background count as
# object; the same value as bench.report.fig3.classify_objects' default pixel_threshold.
RECONSTRUCTION_PIXEL_THRESHOLD = 30.0


def encode_episodes(model: "NewtonianVAE", images: np.ndarray, conditions: "torch.Tensor", batch_size: int = 512) -> np.ndarray:
    """Encoder means (N, T, latent) of episodes' images (N, T, H, W, 3) with one condition per episode."""
    import torch

    from cnvae_suite.world_model.model import preprocess_images

    n, steps = images.shape[:2]
    flat = images.reshape(n * steps, *images.shape[2:])
    frame_conditions = conditions.repeat_interleave(steps, dim=0)
    was_training = model.training
    model.eval()
    means = []
    with torch.no_grad():
        for start in range(0, len(flat), batch_size):
            batch = preprocess_images(torch.from_numpy(flat[start:start + batch_size]), dequantise=False)
            means.append(model.encode(batch, frame_conditions[start:start + batch_size])[0].float().cpu())
    model.train(was_training)
    return torch.cat(means).numpy().reshape(n, steps, -1)


def fit_latent_to_action(latents: np.ndarray, eef_xy: np.ndarray, max_step_m: "float | np.ndarray") -> tuple[np.ndarray, float]:
    """W (action x latent) minimising ||u - W dx||^2 with dx = x_t - x_0, u = (eef_t - eef_0) / max_step_m
    over all episodes (N, T, ...) and t >= 1, and the R^2 of that fit (max_step_m: one number, or one per action axis)."""
    dx = (latents[:, 1:] - latents[:, :1]).reshape(-1, latents.shape[-1]).astype(np.float64)
    u = ((eef_xy[:, 1:] - eef_xy[:, :1]) / max_step_m).reshape(-1, eef_xy.shape[-1]).astype(np.float64)
    w_transposed = pl.lstsq(dx, u)
    residual = u - pl.matmul(dx, w_transposed)
    r2 = 1.0 - float((residual ** 2).sum() / max(((u - u.mean(0)) ** 2).sum(), 1e-12))
    return w_transposed.T.astype(np.float32), r2


def target_view_latents(latents: np.ndarray, starts: np.ndarray, episodes_of: dict[str, np.ndarray]) -> dict[str, list[float]]:
    """Per object, the mean latent of the target view: each episode's first-frame encoding (latents
    (N, T, L)) less its start offset from the target view (starts (N, A), latent units; zero for
    walks that start there, and not used when A != L); `episodes_of` maps each object to its
    episodes (a boolean mask over N)."""
    first = latents[:, 0] - starts if starts.shape[-1] == latents.shape[-1] else latents[:, 0]
    return {name: first[own].mean(0).tolist() for name, own in episodes_of.items()}


def colour_prototypes(pixels: np.ndarray, count: int = 4, iterations: int = 10) -> np.ndarray:
    """`count` representative RGB colours (count, 3) of pixels (n, 3): k-means, deterministic."""
    if len(pixels) == 0:
        return np.full((1, 3), np.nan, dtype=np.float32)
    pixels = pixels[:: max(1, len(pixels) // 20000)].astype(np.float32)
    order = np.argsort(pixels.sum(1))  # seed with brightness quantiles: no RNG, same every run
    centres = pixels[order[np.linspace(0, len(pixels) - 1, count).astype(int)]].copy()
    for _ in range(iterations):
        nearest = np.linalg.norm(pixels[:, None] - centres[None], axis=-1).argmin(1)
        for k in range(count):
            if np.any(nearest == k):
                centres[k] = pixels[nearest == k].mean(0)
    return centres


def static_background(images: np.ndarray) -> np.ndarray:
    """(H, W, 3) uint8 per-pixel median over frames of images (..., H, W, 3).

    The object moves, so the median is the table plus anything fixed to the camera (gripper
    fingers); what differs from it is the object.
    """
    frames = images.reshape(-1, *images.shape[-3:])
    return np.median(frames[:: max(1, len(frames) // 1500)], axis=0).astype(np.uint8)


def reference_colours(
    model: "NewtonianVAE", latents: np.ndarray, object_ids: np.ndarray, object_names: Sequence[str],
    dataset_names: Sequence[str], condition_size: int, background: np.ndarray, per_object: int = 200,
) -> tuple[dict[str, list], dict[str, float]]:
    """(colour prototypes (4, 3) per object, median object area in pixels) from the model's own
    reconstructions of that object's training frames.

    Fig. 3 classifies decoded images; calibrating on decoded (blurred, green-blended) objects
    rather than raw frames matches the conditioned object in more grid cells than raw-frame
    colours do (docs/history.md). Several prototypes keep multi-coloured objects
    (a red can with a white label) apart from similar ones.
    """
    import torch

    from cnvae_suite.world_model.model import images_to_uint8

    colours, areas = {}, {}
    for name in object_names:
        own = latents[object_ids == dataset_names.index(name)].reshape(-1, latents.shape[-1])
        own = own[:: max(1, len(own) // per_object)]
        condition = one_hot_conditions(np.full(len(own), dataset_names.index(name)), dataset_names, object_names, condition_size)
        with torch.no_grad():
            decoded = images_to_uint8(model.decode(torch.from_numpy(own.astype(np.float32)), condition)).cpu().numpy()
        decoded = decoded.astype(np.float32)
        mask = np.linalg.norm(decoded - background.astype(np.float32), axis=-1) > RECONSTRUCTION_PIXEL_THRESHOLD
        colours[name] = colour_prototypes(decoded[mask]).tolist()
        areas[name] = float(np.median(mask.sum((1, 2))))
    return colours, areas


def fit_world_model(model: "NewtonianVAE", dataset: SequenceDataset, object_names: list[str], train_keys: list[str], condition_size: int) -> dict:
    """Goal latents, latent-to-action map and traversal helpers from the training episodes."""
    import torch

    index = dataset.episode_indices(train_keys)
    conditions = one_hot_conditions(dataset.object_ids[index], dataset.object_names, object_names, condition_size)
    latents = encode_episodes(model, dataset.images[index], conditions)
    goal_latents = target_view_latents(latents, dataset.start_states()[index],
                                       {name: dataset.object_ids[index] == dataset.object_id(name) for name in object_names})
    one_goal = np.mean([goal_latents[name] for name in object_names], axis=0)
    if dataset.achieved_displacement is not None:  # 4-DoF data: the move in the action's frame, per-axis units
        w, r2 = fit_latent_to_action(latents, dataset.achieved_displacement[index], dataset.action_scale)
    else:
        w, r2 = fit_latent_to_action(latents, dataset.eef_xy[index], dataset.max_step_m)
    flat = latents.reshape(-1, latents.shape[-1])
    latent_range = np.stack([np.percentile(flat, 1, axis=0), np.percentile(flat, 99, axis=0)], axis=1)
    background = static_background(dataset.images[index])
    was_training = model.training
    model.eval()
    colours, areas = reference_colours(model, latents, dataset.object_ids[index], object_names, dataset.object_names, condition_size, background)
    model.train(was_training)
    return {
        "goal_latents": goal_latents,
        "one_goal_latent": one_goal.tolist(),
        "latent_to_action": w.tolist(),
        "latent_range": latent_range.tolist(),
        "background": torch.from_numpy(background),
        "reference_colours": colours,
        "object_areas": areas,
        "stats": {"latent_to_action_r2": r2, "train_transitions": int(latents.shape[0] * (latents.shape[1] - 1))},
    }


