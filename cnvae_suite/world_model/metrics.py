"""Correlation of a learned latent with the true position (Table I's measure, and training's eval)."""
from __future__ import annotations

import itertools

import numpy as np

from cnvae_suite.errors import CnvaeError


def pearson(a: np.ndarray, b: np.ndarray) -> float:
    """Pearson r of two 1-D arrays (0 when either is constant)."""
    a, b = a - a.mean(), b - b.mean()
    denominator = np.sqrt((a * a).sum() * (b * b).sum())
    return float((a * b).sum() / denominator) if denominator > 0 else 0.0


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
