"""Training-time image randomization for the robust methods: seeded, with its own ranges.

Two recipes, by level (the ``augment`` field of TrainConfig and RegressorConfig):

1. ``light``: the light's intensity and colour (a gain on all channels and one per channel) and
   sensor noise (``regressor.aug``).
2. ``cell``: ``light`` plus what else a real cell varies in colour and shading: the hue of the
   whole image turned (a table or object of another colour) and a smooth blotch field blended
   toward a drawn colour (a textured or stained table, uneven light) (``nvae.robust``,
   ``cnvae.robust``).

The stress suite's factors stay the test (envs/perturbations.py); this module never reads them.
Every range stays below the stress suite's level-3 magnitude of the factor it resembles (light
gain 1.67x against 2.2x, tint 0.15 against 0.35, hue 20 deg against 40, blotches 0.3 against 0.5,
noise 7.7 grey levels against 12), so levels 3-4 are beyond anything training drew.
:data:`SEEN_FACTORS` names, per level, the stress factors the recipe resembles, so a report can
split the factors a model saw in training from those it never saw (camera pose and field of view,
blur, JPEG, object scale, distractors, dynamics).
"""
from __future__ import annotations

import math

import torch

from cnvae_suite.world_model.config import AUGMENT_LEVELS

BRIGHTNESS = (0.6, 1.5)  # gain on every channel (a dimmer or brighter light)
CHANNEL_GAIN = (0.85, 1.15)  # gain per channel (a tinted light)
NOISE_STD = (0.0, 0.03)  # Gaussian pixel noise, in units of the full range
HUE_DEG = 20.0  # the whole image's hue turned by up to this angle, either sign
BLOTCH_STRENGTH = (0.0, 0.3)  # blend toward the blotch colour where the field is 1
BLOTCH_GRID = 5  # the field is a BLOTCH_GRID x BLOTCH_GRID grid of uniform draws, bilinearly upsampled
SEEN_FACTORS: dict[int, tuple[str, ...]] = {
    1: ("light_intensity", "light_colour", "image_noise"),
    2: ("light_intensity", "light_direction", "light_colour", "table_colour", "table_texture", "object_hue",
        "image_noise"),
}


def augment_images(images: torch.Tensor, generator: torch.Generator | None = None, level: int = 1) -> torch.Tensor:
    """(B, ..., 3, H, W) images in [-0.5, 0.5] under recipe `level`, drawn per item of the batch (one cell for
    all frames of a sequence (B, T, 3, H, W)) from `generator` (None: torch's own)."""
    if level not in AUGMENT_LEVELS:
        raise ValueError(f"augment level {level!r} is not one of {', '.join(map(str, AUGMENT_LEVELS))}")
    if level == 0:
        return images
    batch, shared = images.shape[0], (1,) * (images.dim() - 4)

    def uniform(low: float, high: float, *shape: int) -> torch.Tensor:
        return low + (high - low) * torch.rand(batch, *shape, generator=generator, dtype=images.dtype)

    pixels = images + 0.5
    if level >= 2:
        pixels = _turn_hue(pixels, uniform(-HUE_DEG, HUE_DEG), shared)
        pixels = _blotch(pixels, uniform, shared)
    gain = (uniform(*BRIGHTNESS, 1) * uniform(*CHANNEL_GAIN, 3)).reshape(batch, *shared, 3, 1, 1)
    noise = uniform(*NOISE_STD, 1).reshape(batch, *shared, 1, 1, 1) * torch.randn(
        images.shape, generator=generator, dtype=images.dtype)
    return (pixels * gain + noise).clamp(0.0, 1.0) - 0.5


def _turn_hue(pixels: torch.Tensor, angle_deg: torch.Tensor, shared: tuple[int, ...]) -> torch.Tensor:
    """Rotate every pixel's colour about the grey axis by its item's angle (a hue turn that keeps grey grey)."""
    theta = torch.deg2rad(angle_deg)
    cos, sin = torch.cos(theta), torch.sin(theta)
    axis = torch.full((3,), 1.0 / math.sqrt(3.0), dtype=pixels.dtype)
    cross = torch.tensor([[0.0, -1.0, 1.0], [1.0, 0.0, -1.0], [-1.0, 1.0, 0.0]], dtype=pixels.dtype) / math.sqrt(3.0)
    outer = torch.outer(axis, axis)
    rotation = (cos[:, None, None] * torch.eye(3, dtype=pixels.dtype) + sin[:, None, None] * cross
                + (1.0 - cos)[:, None, None] * outer)  # Rodrigues, (B, 3, 3)
    rotation = rotation.reshape(pixels.shape[0], *shared, 3, 3)
    return torch.einsum("...ij,...jhw->...ihw", rotation, pixels)


def _blotch(pixels: torch.Tensor, uniform, shared: tuple[int, ...]) -> torch.Tensor:
    """Blend toward a drawn colour by a smooth field of drawn strength (a blotchy table, uneven light)."""
    batch, height, width = pixels.shape[0], pixels.shape[-2], pixels.shape[-1]
    grid = uniform(0.0, 1.0, 1, BLOTCH_GRID, BLOTCH_GRID)
    field = torch.nn.functional.interpolate(grid, size=(height, width), mode="bilinear", align_corners=True)
    weight = (uniform(*BLOTCH_STRENGTH, 1, 1, 1) * field).reshape(batch, *shared, 1, height, width)
    colour = uniform(0.0, 1.0, 3).reshape(batch, *shared, 3, 1, 1)
    return pixels * (1.0 - weight) + colour * weight
