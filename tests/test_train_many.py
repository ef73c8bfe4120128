"""Early stopping on a plateau and several trainings at once: same models, fewer epochs."""
from __future__ import annotations

import dataclasses

import pytest
import torch
from synthetic_data import make_synthetic_dataset

from cnvae_suite.errors import CnvaeError
from cnvae_suite.world_model.checkpoint import load_world_model, read_checkpoint
from cnvae_suite.world_model.config import TrainConfig
from cnvae_suite.world_model.train_many import TrainJob, train_many
from cnvae_suite.world_model.training import early_stop_reason, train


@pytest.fixture(scope="module")
def tiny_data(tmp_path_factory):
    path = tmp_path_factory.mktemp("tiny") / "tiny.hdf5"
    make_synthetic_dataset(path, n_objects=2, episodes_per_object=3, steps=5, seed=3)
    return path


def _config(**changes) -> TrainConfig:
    return dataclasses.replace(TrainConfig(epochs=3, batch_size=2, num_threads=1, holdout_fraction=0.34), **changes)


def _history(corrs, losses):
    return [{"epoch": i + 1, "loss": loss, "heldout_min_abs_corr": corr} for i, (corr, loss) in enumerate(zip(corrs, losses))]


def test_plateau_rule_stops_only_when_neither_correlation_nor_loss_improves():
    config = TrainConfig(early_stop_patience=2, early_stop_min_epochs=3, early_stop_corr_delta=0.01, early_stop_loss_delta=0.01)
    flat = _history([0.5, 0.9, 0.9, 0.9], [100.0, 90.0, 89.9, 89.8])
    assert early_stop_reason(flat[:3], config) is None  # the window still holds the jump to 0.9
    assert "plateau" in early_stop_reason(flat, config)
    rising_corr = _history([0.5, 0.9, 0.9, 0.95], [100.0, 90.0, 89.9, 89.8])
    falling_loss = _history([0.5, 0.9, 0.9, 0.9], [100.0, 90.0, 89.9, 80.0])
    assert early_stop_reason(rising_corr, config) is None
    assert early_stop_reason(falling_loss, config) is None
    assert early_stop_reason(flat, dataclasses.replace(config, early_stop_patience=0)) is None
    assert early_stop_reason(flat, dataclasses.replace(config, early_stop_min_epochs=5)) is None


def test_early_stop_is_recorded_and_a_rerun_keeps_the_stopped_model(tiny_data, tmp_path):
    # min delta 1: nothing the tiny run does counts as improvement, so it stops at min_epochs.
    config = _config(epochs=20, early_stop_patience=1, early_stop_min_epochs=3, early_stop_corr_delta=1.0, early_stop_loss_delta=1.0)
    path = train(config, tiny_data, tmp_path / "run", progress=False)
    stored = read_checkpoint(path)
    assert stored["epoch"] == 3 and len(stored["history"]) == 3
    assert stored["early_stop"]["epoch"] == 3 and "plateau" in stored["early_stop"]["reason"]
    model = load_world_model(path)
    assert model.finished and model.fitted and model.epoch < model.config.epochs
    again = train(config, tiny_data, tmp_path / "run", resume=True, progress=False, overrides={"epochs"})
    assert read_checkpoint(again)["model_state"].keys() == stored["model_state"].keys()
    assert len(read_checkpoint(again)["history"]) == 3


def test_early_stopping_needs_held_out_episodes():
    with pytest.raises(CnvaeError, match="holdout_fraction"):
        TrainConfig(early_stop_patience=2, holdout_fraction=0.0).validate()


def test_two_workers_train_the_same_models_as_one(tiny_data, tmp_path):
    jobs = [TrainJob(_config(model=m, seed=s), str(tiny_data), str(tmp_path / "serial" / f"{m}{s}")) for m, s in
            (("cnvae", 0), ("nvae", 1))]
    serial = train_many(jobs, workers=1, progress=False)
    parallel_jobs = [dataclasses.replace(job, out_dir=job.out_dir.replace("serial", "parallel")) for job in jobs]
    parallel = train_many(parallel_jobs, workers=2, progress=False)
    for job, pjob in zip(jobs, parallel_jobs):
        a, b = read_checkpoint(serial[job.out_dir]), read_checkpoint(parallel[pjob.out_dir])
        assert a["config"]["num_threads"] == b["config"]["num_threads"] == 1
        for name, value in a["model_state"].items():
            assert torch.equal(value, b["model_state"][name]), name
        assert a["fit"]["goal_latents"] == b["fit"]["goal_latents"]


def test_a_resumed_run_takes_the_new_stopping_rule(tiny_data, tmp_path):
    train(_config(epochs=3), tiny_data, tmp_path / "run", progress=False)
    stopper = _config(epochs=20, early_stop_patience=1, early_stop_min_epochs=4, early_stop_corr_delta=1.0, early_stop_loss_delta=1.0)
    path = train(stopper, tiny_data, tmp_path / "run", resume=True, progress=False,
                 overrides={"epochs", "early_stop_patience", "early_stop_min_epochs", "early_stop_corr_delta", "early_stop_loss_delta"})
    stored = read_checkpoint(path)
    assert stored["epoch"] == 4 and stored["early_stop"]["epoch"] == 4
    assert stored["config"]["early_stop_patience"] == 1
    with pytest.raises(CnvaeError, match="batch_size"):
        train(dataclasses.replace(stopper, batch_size=3), tiny_data, tmp_path / "run", resume=True, progress=False,
              overrides={"batch_size"})


def test_a_run_asking_for_another_epoch_count_than_its_finished_checkpoint_is_refused_in_one_line(tiny_data, tmp_path):
    from cnvae_suite.bench.experiments.options import RunOptions
    from cnvae_suite.bench.experiments.stages import train_models

    options = RunOptions(workers=1, progress=False)
    folder = str(tmp_path / "model")
    first = train_models({"m": TrainJob(_config(epochs=2), str(tiny_data), folder)}, options)["m"]
    trained = read_checkpoint(first)
    assert train_models({"m": TrainJob(_config(epochs=2), str(tiny_data), folder)}, options) == {"m": first}
    for epochs in (3, 1):  # neither extended nor taken for a shorter run: the checkpoint stays as it was
        with pytest.raises(CnvaeError, match=f"trained for 2 epochs, not the {epochs} this run asks for"):
            train_models({"m": TrainJob(_config(epochs=epochs), str(tiny_data), folder)}, options)
    assert read_checkpoint(first)["history"] == trained["history"] and load_world_model(first).epoch == 2
