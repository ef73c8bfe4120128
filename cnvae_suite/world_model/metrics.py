"""Correlation of a learned latent with the true position (Table I's measure, and training's eval)."""
from __future__ import annotations

import itertools
from collections.abc import Sequence
from typing import Any

import numpy as np

from cnvae_suite.errors import CnvaeError


def pearson(a: np.ndarray, b: np.ndarray) -> float:
    """Pearson r of two 1-D arrays (0 when either is constant)."""
    a, b = a - a.mean(), b - b.mean()
    denominator = np.sqrt((a * a).sum() * (b * b).sum())
    return float((a * b).sum() / denominator) if denominator > 0 else 0.0


CENTRAL_YAW_DEG = 45.0  # yaw_misses' central frames: no wrap at +-90 degrees, no near-square box's quarter turn


def yaw_misses(predicted_deg: np.ndarray, truth_deg: np.ndarray, groups: Sequence[str]) -> dict[str, Any]:
    """How a yaw reading of a half-turn-symmetric target misses (degrees, one entry of `groups` per frame):
    |r| on the frames within CENTRAL_YAW_DEG of the target, and the rms error mod 180 degrees (an error
    of 178 degrees is one of 2), pooled and per group."""
    groups = np.asarray(groups)
    if not (len(predicted_deg) == len(truth_deg) == len(groups)) or not len(groups):
        raise CnvaeError(f"yaw_misses needs as many predictions, truths and groups, at least one: "
                         f"got {len(predicted_deg)}, {len(truth_deg)}, {len(groups)}")
    error = (np.asarray(predicted_deg, np.float64) - truth_deg + 90.0) % 180.0 - 90.0
    central = np.abs(truth_deg) < CENTRAL_YAW_DEG
    return {"abs_r_within_45_deg": round(abs(pearson(predicted_deg[central], truth_deg[central])), 4) if central.any() else None,
            "rms_error_deg_mod_180": round(float(np.sqrt(np.mean(error ** 2))), 2),
            "rms_error_deg_mod_180_per_object": {str(name): round(float(np.sqrt(np.mean(error[groups == name] ** 2))), 2)
                                                 for name in sorted(set(groups.tolist()))}}


def matched_correlation(latents: np.ndarray, truth: np.ndarray) -> tuple[tuple[int, ...], np.ndarray]:
    """(latent axis per true axis, signed r per true axis) under the assignment maximising sum |r|.

    latents (n, L), truth (n, D) with L >= D.
    """
    n_latent, n_true = latents.shape[1], truth.shape[1]
    if n_latent < n_true:
        raise CnvaeError(f"a {n_latent}-D latent cannot be matched to {n_true} true axes")
    r = np.array([[pearson(latents[:, i], truth[:, j]) for j in range(n_true)] for i in range(n_latent)])
    best = max(itertools.permutations(range(n_latent), n_true), key=lambda axes: sum(abs(r[a, j]) for j, a in enumerate(axes)))
    return tuple(best), np.array([r[a, j] for j, a in enumerate(best)])


def bootstrap_correlation(
    latents: np.ndarray, truth: np.ndarray, n_bootstrap: int, rng: np.random.Generator
) -> np.ndarray:
    """Pearson r of paired series (n_episodes, T) for `n_bootstrap` resamples of whole episodes.

    Uses per-episode sums, so each resample costs a matrix product instead of a pass over frames.
    """
    n_episodes = latents.shape[0]
    sums = np.stack([
        np.full(n_episodes, latents.shape[1], dtype=np.float64),
        latents.sum(1), truth.sum(1), (latents * latents).sum(1), (truth * truth).sum(1), (latents * truth).sum(1),
    ], axis=1)
    counts = np.stack([np.bincount(rng.integers(0, n_episodes, n_episodes), minlength=n_episodes) for _ in range(n_bootstrap)])
    n, sa, sb, saa, sbb, sab = (counts @ sums).T
    covariance = sab - sa * sb / n
    variance = (saa - sa * sa / n) * (sbb - sb * sb / n)
    with np.errstate(invalid="ignore", divide="ignore"):
        r = np.where(variance > 0, covariance / np.sqrt(np.maximum(variance, 1e-300)), 0.0)
    return r
