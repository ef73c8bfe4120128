"""Training: the CNVAE learns a latent that tracks position, runs resume exactly, bad inputs fail clearly."""
from __future__ import annotations

import dataclasses

import numpy as np
import pytest
import torch
from synthetic_data import make_synthetic_dataset

from cnvae_suite.bench.report.table1 import correlation_table
from cnvae_suite.cli import main
from cnvae_suite.data.dataset import load_dataset
from cnvae_suite.errors import CnvaeError
from cnvae_suite.world_model.checkpoint import load_world_model, read_checkpoint
from cnvae_suite.world_model.config import TrainConfig
from cnvae_suite.world_model.model import NewtonianVAE
from cnvae_suite.world_model.training import split_episodes, train


@pytest.fixture(scope="module")
def tiny_data(tmp_path_factory):
    path = tmp_path_factory.mktemp("tiny") / "tiny.hdf5"
    make_synthetic_dataset(path, n_objects=2, episodes_per_object=3, steps=5, seed=3)
    return path


def _tiny_config(**changes) -> TrainConfig:
    return dataclasses.replace(TrainConfig(epochs=2, batch_size=2, num_threads=1, holdout_fraction=0.34), **changes)


def test_cnvae_latent_correlates_with_position_on_held_out_episodes(cnvae_path):
    model = load_world_model(cnvae_path)
    data = load_dataset(cnvae_path.parent.parent / "data.hdf5")
    table = correlation_table({"cnvae": model}, data, n_bootstrap=200)
    row = table.iloc[0]
    assert row["split"] == "held-out" and row["episodes"] == 6
    assert row["abs_corr_x"] > 0.9 and row["abs_corr_y"] > 0.9, table.to_string()
    assert sorted([row["latent_axis_x"], row["latent_axis_y"]]) == [0, 1]


def test_latent_to_action_map_predicts_the_gripper_displacements(cnvae_path):
    """u ~ W dx is fitted from data (no hand-set flips) and explains held-out gripper displacements."""
    model = load_world_model(cnvae_path)
    data = load_dataset(cnvae_path.parent.parent / "data.hdf5")
    index = data.episode_indices(model.heldout_keys)
    names = [data.object_names[data.object_ids[i]] for i in index for _ in range(data.steps)]
    latents = model.encode_mean(data.images[index].reshape(-1, 64, 64, 3), names).reshape(len(index), data.steps, 2)
    predicted = (latents[:, 1:] - latents[:, :1]) @ model.latent_to_action.T
    displacement = (data.eef_xy[index, 1:] - data.eef_xy[index, :1]) / data.max_step_m
    r2 = 1 - ((predicted - displacement) ** 2).sum() / ((displacement - displacement.mean((0, 1))) ** 2).sum()
    assert model.latent_to_action.shape == (2, 2)
    assert r2 > 0.9, f"R^2 of held-out gripper displacements from latent displacements: {r2:.3f}"


def test_goal_latent_is_the_encoding_of_the_target_view(cnvae_path):
    model = load_world_model(cnvae_path)
    data = load_dataset(cnvae_path.parent.parent / "data.hdf5")
    for name in model.object_names:
        own = [i for i in data.episode_indices(model.heldout_keys) if data.object_names[data.object_ids[i]] == name]
        starts = model.encode_mean(data.images[own, 0], name)
        spread = np.ptp(model.latent_range, axis=1)
        # held-out walks start at the same view: their first frames encode next to the goal
        assert np.all(np.abs(starts - model.goal_latent(name)) < 0.1 * spread)
        assert model.goal_latent(name).shape == (2,)


def test_a_walk_that_starts_away_from_the_target_view_gives_its_goal_less_its_start_offset():
    from cnvae_suite.world_model.fit import target_view_latents

    latents = np.zeros((3, 4, 2), dtype=np.float32)
    latents[:, 0] = [[1.0, 2.0], [3.0, -1.0], [5.0, 5.0]]  # first frames, read at each walk's start
    starts = np.array([[1.0, 2.0], [2.0, -2.0], [0.0, 0.0]], dtype=np.float32)  # where each walk started
    goals = target_view_latents(latents, starts, {"a": np.array([True, True, False]), "b": np.array([False, False, True])})
    assert goals == {"a": [0.5, 0.5], "b": [5.0, 5.0]}
    # offsets of another size (a 4-D walk under a 2-D latent) are not subtracted
    assert target_view_latents(latents, np.ones((3, 4)), {"b": np.array([False, False, True])}) == {"b": [5.0, 5.0]}


def test_world_model_api_shapes(cnvae_path):
    model = load_world_model(cnvae_path)
    assert model.condition_size == 2 and model.image_size == (64, 64)
    assert model.object_names == ["red_disc", "yellow_box"]
    images = np.zeros((3, 64, 64, 3), np.uint8)
    assert model.encode_mean(images, ["red_disc", "yellow_box", "red_disc"]).shape == (3, 2)
    decoded = model.decode(np.zeros((4, 2), np.float32), "yellow_box")
    assert decoded.dtype == np.uint8 and decoded.shape == (4, 64, 64, 3)
    config = read_checkpoint(cnvae_path)["config"]
    assert config == dataclasses.asdict(model.config)


def test_unknown_object_lists_the_known_ones(cnvae_path):
    model = load_world_model(cnvae_path)
    with pytest.raises(CnvaeError, match="known: red_disc, yellow_box"):
        model.goal_latent("power_drill")
    with pytest.raises(CnvaeError, match="power_drill"):
        model.encode_mean(np.zeros((1, 64, 64, 3), np.uint8), ["power_drill"])
    with pytest.raises(CnvaeError, match="needs an object name"):
        model.encode_mean(np.zeros((1, 64, 64, 3), np.uint8), None)
    with pytest.raises(CnvaeError, match=r"\(B, 64, 64, 3\) uint8"):
        model.encode_mean(np.zeros((1, 32, 32, 3), np.uint8), "red_disc")


def test_nvae_trains_without_condition_and_has_goals_per_object(nvae_path):
    model = load_world_model(nvae_path)
    assert model.condition_size == 0 and not model.is_conditional
    assert set(model.goal_latents) == {"red_disc", "yellow_box"}
    images = np.zeros((2, 64, 64, 3), np.uint8)
    np.testing.assert_array_equal(model.encode_mean(images, None), model.encode_mean(images, "red_disc"))
    assert model.decode(np.zeros((1, 2)), None).shape == (1, 64, 64, 3)
    assert all(np.isfinite(row["loss"]) for row in model.history)


def test_resume_continues_exactly(tiny_data, tmp_path):
    whole = train(_tiny_config(epochs=3), tiny_data, tmp_path / "whole", progress=False)
    train(_tiny_config(epochs=1), tiny_data, tmp_path / "split", progress=False)
    resumed = train(_tiny_config(epochs=3), tiny_data, tmp_path / "split", resume=True, progress=False, overrides={"epochs"})
    a, b = read_checkpoint(whole), read_checkpoint(resumed)
    assert [row["loss"] for row in a["history"]] == [row["loss"] for row in b["history"]]
    for name, value in a["model_state"].items():
        assert torch.equal(value, b["model_state"][name]), name
    assert a["fit"]["goal_latents"] == b["fit"]["goal_latents"]
    log = (tmp_path / "split" / "log.csv").read_text().splitlines()
    assert len(log) == 4 and log[0].startswith("epoch,loss")


def test_augmented_training_is_seeded_resumes_exactly_and_redraws_clean_frames(tiny_data, tmp_path, monkeypatch):
    whole = train(_tiny_config(epochs=3, augment=1), tiny_data, tmp_path / "whole", progress=False)
    train(_tiny_config(epochs=1, augment=1), tiny_data, tmp_path / "split", progress=False)
    resumed = train(_tiny_config(epochs=3, augment=1), tiny_data, tmp_path / "split", resume=True, progress=False,
                    overrides={"epochs"})
    a, b = read_checkpoint(whole), read_checkpoint(resumed)
    for name, value in a["model_state"].items():
        assert torch.equal(value, b["model_state"][name]), name
    plain = read_checkpoint(train(_tiny_config(epochs=3), tiny_data, tmp_path / "plain", progress=False))
    assert a["history"][-1]["loss"] != plain["history"][-1]["loss"] and a["config"]["augment"] == 1
    assert TrainConfig.for_variant("paper").augment == 0
    seen = {}
    original = NewtonianVAE.elbo_terms

    def spy(self, images, actions, condition, targets=None, starts=None):
        seen["input"], seen["target"] = images, targets
        return original(self, images, actions, condition, targets, starts)

    monkeypatch.setattr(NewtonianVAE, "elbo_terms", spy)
    train(_tiny_config(epochs=1, augment=1), tiny_data, tmp_path / "spied", progress=False)
    assert seen["target"] is not None and not torch.equal(seen["input"], seen["target"])  # augmented in, clean out


def test_checkpoint_is_written_every_epoch_with_everything_to_resume(tiny_data, tmp_path, monkeypatch):
    seen = []
    original = torch.save

    def spy(obj, f, *args, **kwargs):
        seen.append((obj["epoch"], obj["fit"] is None))
        return original(obj, f, *args, **kwargs)

    monkeypatch.setattr(torch, "save", spy)
    path = train(_tiny_config(epochs=2), tiny_data, tmp_path / "run", progress=False)
    assert seen == [(1, True), (2, True), (2, False)]
    checkpoint = read_checkpoint(path)
    assert set(checkpoint["rng"]) == {"torch", "numpy_global", "python", "shuffle"}
    assert checkpoint["dataset"]["fingerprint"] == load_dataset(tiny_data).fingerprint
    assert checkpoint["heldout_keys"] and set(checkpoint["heldout_keys"]).isdisjoint(checkpoint["train_keys"])
    assert (tmp_path / "run" / "config.json").exists()


def test_nan_loss_stops_with_a_clear_error_and_keeps_the_last_good_checkpoint(tiny_data, tmp_path, monkeypatch):
    calls = {"n": 0}
    original = NewtonianVAE.elbo_terms

    def poisoned(self, images, actions, condition, targets=None, starts=None):
        calls["n"] += 1
        terms = original(self, images, actions, condition, targets, starts)
        if calls["n"] > 2:  # epoch 1 has 2 batches; then the loss turns NaN
            terms.kl = terms.kl * float("nan")
        return terms

    monkeypatch.setattr(NewtonianVAE, "elbo_terms", poisoned)
    with pytest.raises(CnvaeError, match=r"loss became nan at epoch 2 .* \(epoch 1\) is kept"):
        train(_tiny_config(epochs=3), tiny_data, tmp_path / "run", progress=False)
    kept = read_checkpoint(tmp_path / "run" / "checkpoint.pt")
    assert kept["epoch"] == 1 and all(np.isfinite(row["loss"]) for row in kept["history"])


def test_held_out_split_is_per_object_and_independent_of_the_seed(tiny_data):
    data = load_dataset(tiny_data)
    train_keys, heldout = split_episodes(data, data.object_names, 0.34)
    assert heldout == ["demo_2", "demo_5"]  # the last episode of each object
    assert train_keys == ["demo_0", "demo_1", "demo_3", "demo_4"]


def test_objects_subset_trains_a_smaller_condition(tmp_path):
    path = tmp_path / "three.hdf5"
    make_synthetic_dataset(path, n_objects=3, episodes_per_object=2, steps=4, seed=1)
    checkpoint = train(_tiny_config(epochs=1, objects=["blue_ring", "red_disc"]), path, tmp_path / "run", progress=False)
    model = load_world_model(checkpoint)
    assert model.object_names == ["red_disc", "blue_ring"] and model.condition_size == 2
    with pytest.raises(CnvaeError, match="not in data set .* red_disc, yellow_box, blue_ring"):
        train(_tiny_config(objects=["lock"]), path, tmp_path / "bad", progress=False)


def test_truncated_checkpoint_is_a_one_line_error(cnvae_path, tmp_path):
    cut = tmp_path / "cut.pt"
    data = cnvae_path.read_bytes()
    cut.write_bytes(data[: len(data) // 3])
    with pytest.raises(CnvaeError, match="truncated") as info:
        load_world_model(cut)
    assert "\n" not in str(info.value) and "weights_only" not in str(info.value)
    with pytest.raises(CnvaeError, match="does not exist"):
        load_world_model(tmp_path / "missing.pt")
    other = tmp_path / "other.pt"
    torch.save({"weights": torch.zeros(2)}, other)
    with pytest.raises(CnvaeError, match="not a cnvae-suite checkpoint"):
        load_world_model(other)


class _Foreign:
    """An object torch's safe loader refuses to rebuild."""


def test_a_foreign_or_damaged_checkpoint_gets_one_line_and_no_advice_to_turn_off_the_safe_loader(cnvae_path, tmp_path):
    foreign = tmp_path / "foreign.pt"
    torch.save({"model": _Foreign()}, foreign)
    garbage = tmp_path / "garbage.pt"
    garbage.write_bytes(b"not a checkpoint at all\n")
    flipped = tmp_path / "flipped.pt"
    data = bytearray(cnvae_path.read_bytes())
    data[len(data) // 2] ^= 0xFF  # one byte inside the weights: the archive is whole, an entry is not
    flipped.write_bytes(bytes(data))
    for path, said in ((foreign, "Python objects beyond tensors"), (garbage, "not a torch checkpoint"),
                       (flipped, "damaged")):
        with pytest.raises(CnvaeError, match=said) as info:
            load_world_model(path)
        message = str(info.value)
        assert str(path) in message and "\n" not in message and "weights_only" not in message, message


def test_wrong_condition_size_in_a_checkpoint_is_a_one_line_error(cnvae_path, tmp_path):
    checkpoint = read_checkpoint(cnvae_path)
    checkpoint["condition_size"] = 3
    bad = tmp_path / "bad.pt"
    torch.save(checkpoint, bad)
    with pytest.raises(CnvaeError, match="condition size 3") as info:
        load_world_model(bad)
    assert "\n" not in str(info.value)


def test_data_set_with_other_objects_is_refused(cnvae_path, tmp_path):
    other = tmp_path / "other.hdf5"
    make_synthetic_dataset(other, n_objects=1, episodes_per_object=2, steps=4, seed=9)
    with pytest.raises(CnvaeError, match="other objects .* lacks yellow_box"):
        load_world_model(cnvae_path).check_dataset(load_dataset(other))


def test_resume_refuses_other_data_and_changed_settings(tiny_data, tmp_path):
    train(_tiny_config(epochs=1), tiny_data, tmp_path / "run", progress=False)
    with pytest.raises(CnvaeError, match="already exists; pass --resume"):
        train(_tiny_config(epochs=1), tiny_data, tmp_path / "run", progress=False)
    with pytest.raises(CnvaeError, match="lr is 0.001 there"):
        train(_tiny_config(lr=0.01), tiny_data, tmp_path / "run", resume=True, progress=False, overrides={"lr"})
    other = tmp_path / "other.hdf5"
    make_synthetic_dataset(other, n_objects=2, episodes_per_object=3, steps=5, seed=4)
    with pytest.raises(CnvaeError, match="trained on other data"):
        train(_tiny_config(epochs=2), other, tmp_path / "run", resume=True, progress=False)


@pytest.mark.parametrize(
    "changes, message",
    [
        (dict(model="vae"), "model must be one of cnvae, nvae"),
        (dict(transition="spring"), "transition must be one of fixed, damped, learned"),
        (dict(lr=0.0), "lr must be positive"),
        (dict(holdout_fraction=1.0), r"holdout_fraction must be in \[0, 1\)"),
        (dict(batch_size=0), "batch_size must be at least 1"),
        (dict(precision="fp8"), "precision must be one of"),
        (dict(transition_input="planned"), "transition_input must be one of commanded, achieved, got 'planned'"),
        (dict(overshooting=-2), "overshooting must be >= 0, got -2"),
        (dict(anchor_to_start=True, initial_prior_std=0.0), "anchor_to_start rolls the transition from the x_0 prior"),
    ],
)
def test_bad_config_values_are_named(tiny_data, tmp_path, changes, message):
    with pytest.raises(CnvaeError, match=message):
        train(_tiny_config(**changes), tiny_data, tmp_path / "run", progress=False)


def test_train_cli_trains_and_reports_errors_on_one_line(tiny_data, tmp_path, capsys):
    out = tmp_path / "cli"
    code = main(["train", "--data", str(tiny_data), "--model", "nvae", "--train-seed", "3", "--model-out", str(out),
                 "--epochs", "1", "--batch-size", "2", "--num-threads", "1", "--quiet"])
    assert code == 0
    assert (out / "checkpoint.pt").exists() and (out / "log.csv").exists()
    assert load_world_model(out / "checkpoint.pt").config.seed == 3
    capsys.readouterr()
    code = main(["train", "--data", str(tmp_path / "missing.hdf5"), "--model-out", str(out), "--quiet"])
    err = capsys.readouterr().err
    assert code == 2 and err.count("\n") == 1 and "missing.hdf5" in err


def test_one_goal_is_the_mean_of_the_per_object_goals_and_is_stored(cnvae_path):
    """The one_goal protocol's x_goal: every training object's start-frame goal, weighted equally."""
    model = load_world_model(cnvae_path)
    stored = read_checkpoint(cnvae_path)["fit"]["one_goal_latent"]
    np.testing.assert_allclose(stored, np.mean([model.goal_latent(n) for n in model.object_names], axis=0), rtol=1e-6)
    for name in model.object_names:
        np.testing.assert_allclose(model.goal_latent(name, "one_goal"), stored, rtol=1e-6)
    with pytest.raises(CnvaeError, match="goal protocol must be one of per_object, one_goal"):
        model.goal_latent("red_disc", "nearest")
