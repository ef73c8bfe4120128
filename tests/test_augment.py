"""Training-time randomization (world_model/augment.py): seeded, in its own ranges, apart from the stress suite."""
from __future__ import annotations

import subprocess
import sys

import pytest
import torch

from cnvae_suite.envs.perturbations import FACTORS
from cnvae_suite.errors import CnvaeError
from cnvae_suite.world_model import augment
from cnvae_suite.world_model.augment import SEEN_FACTORS, augment_images
from cnvae_suite.world_model.config import TrainConfig


def test_the_cell_recipe_is_seeded_and_changes_colour_and_shading():
    images = torch.rand(6, 4, 3, 16, 16) - 0.5  # six sequences of four frames
    out = augment_images(images, torch.Generator().manual_seed(0), level=2)
    assert torch.equal(out, augment_images(images, torch.Generator().manual_seed(0), level=2))
    assert not torch.equal(out, augment_images(images, torch.Generator().manual_seed(1), level=2))
    assert not torch.equal(out, augment_images(images, torch.Generator().manual_seed(0), level=1))
    assert out.shape == images.shape and out.min() >= -0.5 and out.max() <= 0.5
    assert torch.equal(augment_images(images, level=0), images)


def test_the_hue_turn_keeps_grey_grey_and_turns_a_colour():
    grey = torch.full((2, 3, 4, 4), 0.4)
    assert torch.allclose(augment._turn_hue(grey, torch.tensor([20.0, -20.0]), ()), grey, atol=1e-6)
    red = torch.zeros(1, 3, 4, 4)
    red[:, 0] = 1.0
    turned = augment._turn_hue(red, torch.tensor([20.0]), ())
    assert turned[0, 1].mean() > 0.05 and turned.sum(dim=1).allclose(red.sum(dim=1), atol=1e-5)  # brightness kept


def test_training_never_draws_a_level_three_or_four_stress_value():
    """Every range the robust recipe draws from stays below the level-3 magnitude of the stress factor it resembles."""
    drawn = {
        "light_intensity": max(1.0 / augment.BRIGHTNESS[0], augment.BRIGHTNESS[1]),
        "light_colour": max(1.0 - augment.CHANNEL_GAIN[0], augment.CHANNEL_GAIN[1] - 1.0),
        "table_colour": augment.HUE_DEG, "object_hue": augment.HUE_DEG,
        "table_texture": augment.BLOTCH_STRENGTH[1],
        "image_noise": 255.0 * augment.NOISE_STD[1],
    }
    for factor, value in drawn.items():
        assert factor in SEEN_FACTORS[2], factor
        assert value < FACTORS[factor].magnitudes[3], (factor, value, FACTORS[factor].magnitudes)
    # what the recipe cannot resemble stays held out
    held_out = {"camera_offset", "camera_tilt", "camera_fovy", "image_blur", "image_jpeg", "object_scale", "distractor"}
    assert not held_out & set(SEEN_FACTORS[2]) and set(SEEN_FACTORS[1]) <= set(SEEN_FACTORS[2]) <= set(FACTORS)


def test_the_augmentation_module_never_imports_the_stress_suite():
    code = ("import sys; import cnvae_suite.world_model.augment, cnvae_suite.world_model.training; "
            "print('cnvae_suite.envs.perturbations' in sys.modules)")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "False"


@pytest.mark.parametrize("level", [3, -1, True])
def test_a_bad_augmentation_level_is_named(level):
    with pytest.raises(CnvaeError, match=r"augment must be one of 0 \(off\), 1 \(light\), 2 \(cell\)"):
        TrainConfig(augment=level).validate()
