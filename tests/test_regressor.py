"""The `regressor` baseline: a CNN trained supervised to read object_rel_xy off an image, with and
without the seeded light augmentation."""
from __future__ import annotations

import numpy as np
import pytest
import torch
from synthetic_data import make_synthetic_dataset

from cnvae_suite.bench.engine.methods import MethodContext, resolve_method
from cnvae_suite.data.dataset import load_dataset
from cnvae_suite.errors import CnvaeError
from cnvae_suite.world_model.augment import BRIGHTNESS, augment_images
from cnvae_suite.world_model.regressor import RegressorConfig, load_regressor, train_regressor


@pytest.fixture(scope="module")
def data(tmp_path_factory):
    path = tmp_path_factory.mktemp("regressor") / "data.hdf5"
    make_synthetic_dataset(path, n_objects=2, episodes_per_object=12)
    return load_dataset(path)


def test_training_is_seeded_and_reads_the_position_off_held_out_frames(data, tmp_path):
    config = RegressorConfig(epochs=8, seed=3)
    first = load_regressor(train_regressor(config, data, tmp_path / "a.pt", progress=False))
    again = load_regressor(train_regressor(config, data, tmp_path / "b.pt", progress=False))
    for name, weight in first.network.state_dict().items():
        assert torch.equal(weight, again.network.state_dict()[name]), name
    # the synthetic object moves up to about 20 cm in view; the fit must do far better than a guess of zero
    assert first.record["heldout_error_mm_mean"] < 25.0
    other = load_regressor(train_regressor(RegressorConfig(epochs=8, seed=4), data, tmp_path / "c.pt", progress=False))
    assert not torch.equal(other.network.head.weight, first.network.head.weight)


def test_augmentation_is_seeded_and_stays_in_its_own_ranges():
    images = torch.zeros(64, 3, 8, 8)  # mid grey
    out = augment_images(images, torch.Generator().manual_seed(0))
    assert torch.equal(out, augment_images(images, torch.Generator().manual_seed(0)))
    assert not torch.equal(out, augment_images(images, torch.Generator().manual_seed(1)))
    gains = (out + 0.5).mean(dim=(1, 2, 3)) / 0.5  # the mean gain of each image (noise averages out)
    assert gains.min() > BRIGHTNESS[0] * 0.85 - 0.05 and gains.max() < BRIGHTNESS[1] * 1.15 + 0.05
    assert out.min() >= -0.5 and out.max() <= 0.5


def test_the_registered_methods_load_the_checkpoint_and_refuse_a_foreign_file(data, tmp_path):
    path = train_regressor(RegressorConfig(epochs=1, augment=True), data, tmp_path / "r.pt", progress=False)
    for ref in ("regressor", "regressor.aug"):
        method = resolve_method(ref)
        assert method.needs_artifact and method.uses_camera
        policy = method.factory(MethodContext(object_name="red_disc", condition="red_disc", artifact=str(path),
                                              max_step_m=0.02))
        action = policy({"robot0_eye_in_hand_image": np.zeros((64, 64, 3), np.uint8)})
        assert action.shape == (2,) and np.all(np.abs(action) <= 1.0)
    (tmp_path / "foreign.pt").write_bytes(b"not a checkpoint")
    with pytest.raises(CnvaeError, match="foreign.pt"):
        load_regressor(tmp_path / "foreign.pt")


def test_a_regressor_trained_in_the_shared_pool_is_the_one_trained_alone_and_is_not_trained_twice(data, tmp_path, capsys):
    """stages.train_models puts the regressors in the world models' worker pool: same weights as in-process,
    and a second call finds them trained on this data set and skips them."""
    from cnvae_suite.bench.experiments.options import RunOptions
    from cnvae_suite.bench.experiments.stages import regressor_jobs, train_models

    jobs = regressor_jobs(data.path, tmp_path / "models", seed=3, epochs=2)
    assert set(jobs) == {"regressor", "regressor.aug"}
    pooled = train_models(jobs, RunOptions(workers=2, progress=False))
    for method, job in jobs.items():
        alone = load_regressor(train_regressor(job.config, data, tmp_path / f"{method}_alone.pt", progress=False))
        for name, weight in load_regressor(pooled[method]).network.state_dict().items():
            assert torch.equal(weight, alone.network.state_dict()[name]), (method, name)
    capsys.readouterr()
    assert train_models(jobs, RunOptions(workers=2, progress=False)) == pooled
    assert capsys.readouterr().out.count("is trained: skipped") == 2
