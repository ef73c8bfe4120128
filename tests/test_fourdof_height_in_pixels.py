"""research/fourdof_height_in_pixels.py: an object's apparent size in the frames against its height error."""
from __future__ import annotations

import importlib.util
from pathlib import Path

import pytest
from test_4dof import POSE_4DOF_ENV_ARGS, synthetic_4dof_episodes

from cnvae_suite.data.dataset import load_dataset, write_dataset
from cnvae_suite.errors import CnvaeError

ROOT = Path(__file__).resolve().parents[1]
_spec = importlib.util.spec_from_file_location("fourdof_height_in_pixels", ROOT / "research" / "fourdof_height_in_pixels.py")
height = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(height)


@pytest.fixture()
def walks(tmp_path):
    episodes, names = synthetic_4dof_episodes(n_episodes=3, steps=15, seed=1)
    write_dataset(tmp_path / "walks.hdf5", episodes, names, POSE_4DOF_ENV_ARGS, 1)
    return load_dataset(tmp_path / "walks.hdf5")


def test_a_lower_camera_sees_the_object_larger_and_the_size_follows_the_height(walks):
    record = height.height_in_pixels(walks, threshold=40.0)
    assert set(record) == {"red_bar", "blue_bar"}
    for row in record.values():
        # the synthetic bar is drawn 0.30 / (0.30 - height error) times its size: larger when the error is positive
        assert row["abs_r"] > 0.95 and row["px_per_10mm"] > 0 and row["frames"] > 20, row


def test_a_threshold_that_leaves_no_object_pixels_is_refused(walks):
    with pytest.raises(CnvaeError, match="red_bar: no pixel is further than --threshold 441"):
        height.height_in_pixels(walks, threshold=441.0)
