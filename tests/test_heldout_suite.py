"""The held-out test suite: apart from training, outside the augmentations' ranges, and each factor doing what it says."""
from __future__ import annotations

import ast
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from conftest import needs_ycb

from cnvae_suite.envs import heldout_suite as hs
from cnvae_suite.envs.factory import default_env_meta, make_env
from cnvae_suite.envs.perturbations import FACTOR_NAMES, LEVELS, factor_of, model_key, set_perturbation
from cnvae_suite.envs.pregrasp_positioning import eye_in_hand_image
from cnvae_suite.errors import CnvaeError
from cnvae_suite.world_model import augment

PACKAGE = Path(hs.__file__).resolve().parents[1]
TRAINING_PACKAGES = ("world_model", "data")  # every training recipe, its data and its augmentations
HELDOUT_MODULE = "cnvae_suite.envs.heldout_suite"


def test_the_suite_has_at_least_twelve_factors_apart_from_the_development_suite():
    assert len(hs.FACTOR_NAMES) >= 12
    assert not set(hs.FACTOR_NAMES) & set(FACTOR_NAMES)
    for name in hs.FACTOR_NAMES:
        factor = factor_of(name)
        assert len(factor.magnitudes) == len(LEVELS) and factor.magnitudes[0] == 0.0
        assert list(factor.magnitudes) == sorted(factor.magnitudes), name  # levels grow in strength
        low, high = hs.S_RANGE[name]
        assert all(low <= m <= high for m in factor.magnitudes[1:]), name


def test_no_training_recipe_imports_the_test_suite():
    for path in [p for package in TRAINING_PACKAGES for p in (PACKAGE / package).rglob("*.py")]:
        tree = ast.parse(path.read_text())
        names = {alias.name for node in ast.walk(tree) if isinstance(node, ast.Import) for alias in node.names}
        names |= {f"{node.module}.{alias.name}" if node.module else alias.name for node in ast.walk(tree)
                  if isinstance(node, ast.ImportFrom) for alias in node.names}
        assert not any("heldout_suite" in name for name in names), f"{path} imports the test suite"


def test_training_and_augmenting_never_load_the_test_suite():
    # A fresh interpreter: train a world model's step and a regressor's augmentations, then look at sys.modules.
    code = (
        "import sys, torch\n"
        "from cnvae_suite.world_model import training, regressor, augment\n"
        "from cnvae_suite.data import collection, dataset\n"
        "images = torch.zeros(2, 3, 3, 64, 64)\n"
        "for level in (1, 2): augment.augment_images(images, torch.Generator().manual_seed(0), level)\n"
        f"print({HELDOUT_MODULE!r} in sys.modules)\n")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=300, check=True)
    assert out.stdout.strip().splitlines()[-1] == "False"


def test_shared_parameters_lie_outside_the_augmentations_ranges():
    assert set(hs.SHARED_PARAMETERS) == {"BLOTCH_STRENGTH", "HUE_DEG"}
    contrasts = hs.SHARED_PARAMETERS["BLOTCH_STRENGTH"]
    assert contrasts and min(contrasts) > max(augment.BLOTCH_STRENGTH)
    gains = (augment.BRIGHTNESS[0] * augment.CHANNEL_GAIN[0], augment.BRIGHTNESS[1] * augment.CHANNEL_GAIN[1])
    palette = hs.SHARED_PARAMETERS["HUE_DEG"]
    assert len(palette) >= 10 and all(hs.outside_augmentation(c, augment.HUE_DEG, gains) for c in palette)
    # the check can fail: the table's own green, brightened within the recipe's gains, is inside
    assert not hs.outside_augmentation(hs.GREEN, augment.HUE_DEG, gains)
    assert not hs.outside_augmentation(hs.GREEN * 1.1, augment.HUE_DEG, gains)


def test_an_unknown_factor_names_both_suites():
    with pytest.raises(CnvaeError, match="test suite") as error:
        factor_of("table_gray")
    assert "table_grey" in str(error.value) and "table_colour" in str(error.value)


def test_stress_suite_option_picks_the_suites_factors():
    from cnvae_suite.bench.experiments.stress import suite_factors

    assert suite_factors("test") == hs.FACTOR_NAMES and suite_factors("dev") == FACTOR_NAMES
    with pytest.raises(CnvaeError, match="allowed: dev, test"):
        suite_factors("holdout")


def _start(env, perturbation, seed: int = 11) -> dict:
    set_perturbation(env, perturbation)
    env.rng = np.random.default_rng(seed)
    obs = env.reset(start_offset_xy_m=(0.06, -0.03))
    return {"image": eye_in_hand_image(obs).astype(int), "qpos": np.array(env.sim.data.qpos)}


@needs_ycb
def test_every_factor_changes_the_image_alone_and_repeats_per_seed():
    envs = {}

    def env_for(spec):
        key = model_key(spec)
        if key not in envs:
            envs[key] = make_env(default_env_meta(), object="mustard_bottle", ignore_done=True, seed=3, perturbation=spec)
        return envs[key]

    try:
        clean = _start(env_for(None), None)
        for name in hs.FACTOR_NAMES:
            spec = {"factor": name, "level": 2, "seed": 4}
            env = env_for(spec)
            first, again = _start(env, spec), _start(env, spec)
            np.testing.assert_array_equal(first["image"], again["image"])  # seeded
            assert np.abs(first["image"] - clean["image"]).mean() > 0.2, name  # it shows
            if name != "twin_colour_distractor":  # the distractor is a second body; the rest keep the world as it is
                np.testing.assert_allclose(first["qpos"], clean["qpos"], atol=1e-9, err_msg=name)
            if name not in ("glossy_table", "camouflage", "vignetting", "chromatic_aberration", "jpeg_resize"):  # no draws
                others = [_start(env, {**spec, "seed": seed})["image"] for seed in (5, 8, 9)]
                assert any(np.abs(o - first["image"]).max() > 0 for o in others), f"{name}: the seed draws nothing"
        # level 0 of a test factor is the clean env, exactly
        np.testing.assert_array_equal(_start(env_for(None), {"factor": "camouflage", "level": 0})["image"], clean["image"])
    finally:
        for env in envs.values():
            env.close()
