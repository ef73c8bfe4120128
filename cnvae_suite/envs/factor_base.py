"""What a perturbation factor is, and the image and colour operations factors share.

A :class:`Factor` names one change and its magnitudes at levels 0-4; its ``on_reset`` and ``on_image``
hooks carry the effect (envs/perturbations.py applies them; the development suite lives there, the
held-out test suite in envs/heldout_suite.py). This module imports neither, so both suites and a
user's own factors build on it without a cycle.
"""
from __future__ import annotations

import io
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np

from cnvae_suite import portable_linalg as pl

LEVELS = (0, 1, 2, 3, 4)
POSITIONING, GRASPING = "PreGraspPositioning", "PreGraspGrasping"
EYE_IN_HAND_CAMERA = "robot0_eye_in_hand"
TABLE_MATERIAL = "table_green"
TABLE_TEXTURE = "stress_table_texture"
TABLE_TEXTURE_PX = 256
TABLE_TEXTURE_REPEAT_PER_M = 2.0  # one texture tile per 0.5 m of table: about 2 mm per texel

# The models a factor can ask for (Factor.model): the task's own, one with a second object parked beside
# the table, one whose table material carries a writable texture, and one whose lights cast shadows.
MODELS = ("base", "distractor", "table_texture", "shadows")
USER_MODELS = ("base", "table_texture")  # what a user's factor may ask for (FactorScene.set_table_texture)
SHADOW_MAP_PX = 2048
Scene = Any  # what an on_reset hook gets: an envs.perturbations.FactorScene (not imported here: no cycle)


@dataclass(frozen=True)
class Factor:
    """One perturbation factor: what it changes, and by how much at levels 0..4."""

    name: str
    group: str  # lighting, table, camera, image, object_pose, object_appearance, distractor, dynamics, action
    magnitudes: tuple[float, float, float, float, float]  # at levels 0..4 (level 0: no change)
    unit: str
    description: str
    tasks: tuple[str, ...] = (POSITIONING, GRASPING)
    model: str = "base"  # the model an env needs for it (MODELS): "base", or one built with its edit
    # The effect: what changes at reset (through the scene) and/or in every eye-in-hand image.
    on_reset: Callable[[Scene, float, np.random.Generator], None] | None = None  # after the object is placed
    on_image: Callable[[np.ndarray, float, np.random.Generator], np.ndarray] | None = None  # every eye-in-hand render

    @property
    def edits_model(self) -> bool:
        """Whether an env needs to be built for this factor (its ``model`` is not the base one)."""
        return self.model != "base"


# ---- image and colour operations -----------------------------------------------------------------------
def gaussian_blur(image: np.ndarray, sigma_px: float) -> np.ndarray:
    """Separable Gaussian blur of an (H, W, C) uint8 image, edges reflected."""
    radius = max(1, int(np.ceil(3 * sigma_px)))
    taps = np.exp(-0.5 * (np.arange(-radius, radius + 1) / sigma_px) ** 2)
    taps /= taps.sum()
    out = np.pad(image.astype(np.float32), ((radius, radius), (radius, radius), (0, 0)), mode="reflect")
    out = sum(t * out[i:i + out.shape[0] - 2 * radius] for i, t in enumerate(taps))
    out = sum(t * out[:, i:i + out.shape[1] - 2 * radius] for i, t in enumerate(taps))
    return np.clip(np.rint(out), 0, 255).astype(np.uint8)


def jpeg_roundtrip(image: np.ndarray, quality: int) -> np.ndarray:
    """The image after JPEG encoding at ``quality`` (1-95) and decoding."""
    from PIL import Image

    buffer = io.BytesIO()
    Image.fromarray(image).save(buffer, format="JPEG", quality=int(quality))
    return np.asarray(Image.open(io.BytesIO(buffer.getvalue())).convert("RGB"), dtype=np.uint8)


def rotate_hue(rgb: np.ndarray, angle_deg: float) -> np.ndarray:
    """RGB in [0, 1] (..., 3) with its hue turned by ``angle_deg`` (the W3C hue-rotate matrix), clipped."""
    c, s = np.cos(np.deg2rad(angle_deg)), np.sin(np.deg2rad(angle_deg))
    matrix = np.array([
        [0.213 + c * 0.787 - s * 0.213, 0.715 - c * 0.715 - s * 0.715, 0.072 - c * 0.072 + s * 0.928],
        [0.213 - c * 0.213 + s * 0.143, 0.715 + c * 0.285 + s * 0.140, 0.072 - c * 0.072 - s * 0.283],
        [0.213 - c * 0.213 - s * 0.787, 0.715 - c * 0.715 + s * 0.715, 0.072 + c * 0.928 + s * 0.072],
    ])
    return np.clip(pl.matmul(np.asarray(rgb, dtype=float), matrix.T), 0.0, 1.0)


def smooth_noise(rng: np.random.Generator, size_px: int, cells: int) -> np.ndarray:
    """Tileable smooth noise (size, size) in [0, 1]: a random cells x cells grid, bicubic-smoothstep interpolated."""
    grid = rng.random((cells, cells))
    t = np.arange(size_px) * cells / size_px
    i0, frac = np.floor(t).astype(int), t - np.floor(t)
    w = frac * frac * (3 - 2 * frac)
    i1 = (i0 + 1) % cells
    rows = grid[i0] * (1 - w)[:, None] + grid[i1] * w[:, None]
    noise = rows[:, i0] * (1 - w)[None, :] + rows[:, i1] * w[None, :]
    return (noise - noise.min()) / max(noise.max() - noise.min(), 1e-9)
