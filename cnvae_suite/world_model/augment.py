"""Training-time image randomization for the robust baselines: seeded, with its own ranges.

What a real cell varies and a photometric change can stand in for: the light's intensity and
colour (a gain on all channels and one per channel) and sensor noise. The stress suite's factors
stay the test (envs/perturbations.py); this module never reads them. :data:`SEEN_FACTORS` names the
stress factors these transforms resemble, so a report can split the factors a model saw in
training from those it never saw (distractors, camera pose and field of view, table texture,
object hue and scale, blur, JPEG, dynamics).
"""
from __future__ import annotations

import torch

BRIGHTNESS = (0.6, 1.5)  # gain on every channel (a dimmer or brighter light)
CHANNEL_GAIN = (0.85, 1.15)  # gain per channel (a tinted light)
NOISE_STD = (0.0, 0.03)  # Gaussian pixel noise, in units of the full range
SEEN_FACTORS = ("light_intensity", "light_colour", "image_noise")


def augment_images(images: torch.Tensor, generator: torch.Generator | None = None) -> torch.Tensor:
    """(B, ..., 3, H, W) images in [-0.5, 0.5] under a random light gain, tint and noise level per item of the
    batch (one light for all frames of a sequence (B, T, 3, H, W)); drawn from `generator` (None: torch's own)."""
    batch, shared = images.shape[0], (1,) * (images.dim() - 4)

    def uniform(low: float, high: float, channels: int) -> torch.Tensor:
        draw = torch.rand(batch, channels, generator=generator, dtype=images.dtype)
        return (low + (high - low) * draw).reshape(batch, *shared, channels, 1, 1)

    gain = uniform(*BRIGHTNESS, 1) * uniform(*CHANNEL_GAIN, 3)
    noise = uniform(*NOISE_STD, 1) * torch.randn(images.shape, generator=generator, dtype=images.dtype)
    return ((images + 0.5) * gain + noise).clamp(0.0, 1.0) - 0.5
