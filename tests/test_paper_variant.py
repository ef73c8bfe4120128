"""The paper-exact variant: Eq. (1)-(4) as written train a latent that tracks position, and Eq. (6)
controls in latent units with only a signed axis permutation; one goal for every object is a protocol."""
from __future__ import annotations

import dataclasses

import numpy as np
import pytest
import torch
from synthetic_data import make_synthetic_dataset, train_tiny_world_model

from cnvae_suite.bench.engine.methods import LATENT_METHODS, registered_methods, resolve_method
from cnvae_suite.bench.report.table1 import correlation_table
from cnvae_suite.cli import main
from cnvae_suite.data.dataset import load_dataset
from cnvae_suite.errors import CnvaeError
from cnvae_suite.policies.latent_p import ControllerSettings, LatentPController, axis_alignment
from cnvae_suite.world_model.checkpoint import load_world_model, read_checkpoint
from cnvae_suite.world_model.config import VARIANTS, TrainConfig
from cnvae_suite.world_model.model import NewtonianTransition


@pytest.fixture(scope="module")
def paper_cnvae(tmp_path_factory):
    """A paper-variant CNVAE on the 2-object synthetic set (slow: the full-resolution decoder).

    10 epochs: its held-out min-axis |r| is near its plateau by then.
    """
    fields = {**VARIANTS["paper"], "variant": "paper"}
    return train_tiny_world_model(tmp_path_factory.mktemp("paper"), model="cnvae", epochs=10, **fields)


def test_paper_variant_cnvae_latent_correlates_with_position_on_held_out_episodes(paper_cnvae):
    model = load_world_model(paper_cnvae)
    assert model.config.variant == "paper" and model.config.transition == "acceleration"
    assert model.config.initial_prior_std == 0 and model.config.decoder_downsample == 1
    assert read_checkpoint(paper_cnvae)["config"]["variant"] == "paper"
    data = load_dataset(paper_cnvae.parent.parent / "data.hdf5")
    row = correlation_table({"paper": model}, data, n_bootstrap=100).iloc[0]
    assert row["split"] == "held-out"
    assert row["abs_corr_x"] > 0.9 and row["abs_corr_y"] > 0.9, (row["abs_corr_x"], row["abs_corr_y"])


def test_paper_variant_latent_units_control_points_at_the_goal(paper_cnvae):
    """From a held-out frame, u = kp P (x_goal - x) has the direction of the true way back to the start."""
    model = load_world_model(paper_cnvae)
    data = load_dataset(paper_cnvae.parent.parent / "data.hdf5")
    index = data.episode_indices(model.heldout_keys)
    cosines = []
    for i in index:
        name = data.object_names[data.object_ids[i]]
        core = LatentPController(model, name, kp=1.0, stop_tolerance=0.0, control="latent_units")
        for t in range(1, data.steps):
            _, info = core.act(data.images[i, t])
            back = (data.eef_xy[i, 0] - data.eef_xy[i, t]) / data.max_step_m  # action that undoes the walk
            if np.linalg.norm(back) > 1.0:
                cosines.append(info["u"] @ back / (np.linalg.norm(info["u"]) * np.linalg.norm(back)))
    assert np.median(cosines) > 0.9, np.median(cosines)


def test_the_acceleration_transition_is_a_b_zero_c_identity():
    transition = NewtonianTransition("acceleration", 2, 2, dt=0.5, hidden=8, std_init=0.1)
    x, v, u = torch.tensor([[1.0, 2.0]]), torch.tensor([[0.5, -1.0]]), torch.tensor([[2.0, 4.0]])
    mean, std = transition(x, v, u)
    torch.testing.assert_close(mean, x + 0.5 * (v + 0.5 * u))  # v' = v + dt u, x' = x + dt v'
    fixed, _ = NewtonianTransition("fixed", 2, 2, dt=0.5, hidden=8, std_init=0.1)(x, v, u)
    torch.testing.assert_close(fixed, x + 0.5 * u)  # "fixed" is B = -1/dt: the action is the step, not an acceleration
    assert not list(transition.parameters())[1:], "A, B, C_u are fixed: only sigma_tr is learned"


def test_the_paper_preset_fixes_its_fields_and_the_default_stays_the_default():
    assert TrainConfig.for_variant("default") == TrainConfig()
    paper = TrainConfig.for_variant("paper", epochs=3)
    paper.validate()
    assert (paper.transition, paper.initial_prior_std, paper.decoder_downsample, paper.epochs) == ("acceleration", 0.0, 1, 3)
    assert (paper.kl_weight, paper.kl_anneal_epochs) == (1.0, 0)
    assert (paper.overshooting, paper.anchor_to_start) == (0, False)  # Eq. (4): one-step terms only
    assert paper.condition_planes is False  # Fig. 2: the condition joins the encoder after its convs
    with pytest.raises(CnvaeError, match="variant 'paper' fixes condition_planes = False, got True"):
        TrainConfig.for_variant("paper", condition_planes=True).validate()
    with pytest.raises(CnvaeError, match="variant 'paper' fixes overshooting = 0, got 14"):
        TrainConfig.for_variant("paper", overshooting=14).validate()
    with pytest.raises(CnvaeError, match="variant 'paper' fixes decoder_downsample = 1, got 4"):
        TrainConfig.for_variant("paper", decoder_downsample=4).validate()
    with pytest.raises(CnvaeError, match="variant must be one of default, paper"):
        TrainConfig.for_variant("exact")


def test_train_cli_variant_paper_is_recorded_in_the_checkpoint(tmp_path, capsys):
    data = tmp_path / "tiny.hdf5"
    make_synthetic_dataset(data, n_objects=2, episodes_per_object=2, steps=4, seed=5)
    out = tmp_path / "run"
    args = ["train", "--data", str(data), "--model-out", str(out), "--variant", "paper", "--epochs", "1",
            "--batch-size", "2", "--num-threads", "1", "--quiet"]
    assert main(args) == 0
    config = load_world_model(out / "checkpoint.pt").config
    assert dataclasses.asdict(config) == dataclasses.asdict(TrainConfig.for_variant("paper", epochs=1, batch_size=2, num_threads=1))
    capsys.readouterr()
    assert main([*args[:-1], "--model-out", str(tmp_path / "other"), "--decoder-downsample", "4", "--quiet"]) == 2
    assert "fixes decoder_downsample" in capsys.readouterr().err


# -- Eq. (6) in latent units and the goal protocols -------------------------------------------------
class FakeWorldModel:
    """The parts of a WorldModel the controller reads: latent = the image's first two pixel values."""

    latent_to_action = np.array([[0.1, -2.5], [1.7, 0.2]])
    goal_latents = {"a": np.array([1.0, 0.0]), "b": np.array([0.0, 3.0])}

    def goal_latent(self, name: str, protocol: str = "per_object") -> np.ndarray:
        return self.goal_latents[name] if protocol == "per_object" else np.mean(list(self.goal_latents.values()), axis=0)

    def encode_mean(self, images: np.ndarray, names) -> np.ndarray:
        return images[:, 0, 0, :2].astype(float)


def test_axis_alignment_keeps_only_which_latent_axis_drives_each_action_axis_and_its_sign():
    np.testing.assert_array_equal(axis_alignment(FakeWorldModel.latent_to_action), [[0, -1], [1, 0]])
    np.testing.assert_array_equal(axis_alignment(np.diag([0.3, -4.0])), np.diag([1.0, -1.0]))
    with pytest.raises(CnvaeError, match="at least as many latent axes"):
        axis_alignment(np.ones((2, 1)))


def test_latent_units_control_is_eq_6_with_a_signed_permutation_and_one_goal_is_shared():
    image = np.zeros((64, 64, 3), np.uint8)
    image[0, 0, :2] = (0, 0)
    core = LatentPController(FakeWorldModel(), "b", kp=0.5, stop_tolerance=0.0, control="latent_units")
    _, info = core.act(image)
    np.testing.assert_allclose(info["u"], 0.5 * np.array([-3.0, 0.0]))  # P (x_goal - x) = (-(3 - 0), 0 - 0)
    ls = LatentPController(FakeWorldModel(), "b", kp=0.5, stop_tolerance=0.0)
    np.testing.assert_allclose(ls.act(image)[1]["u"], 0.5 * FakeWorldModel.latent_to_action @ [0.0, 3.0])
    shared = [LatentPController(FakeWorldModel(), name, 1.0, 0.0, goal="one_goal").goal_latent for name in ("a", "b")]
    np.testing.assert_allclose(shared, [[0.5, 1.5], [0.5, 1.5]])
    with pytest.raises(CnvaeError, match="control='sideways' must be one of ls_map, latent_units"):
        ControllerSettings.from_dict({"checkpoint": "x.pt", "control": "sideways"})
    with pytest.raises(CnvaeError, match="goal='mine' must be one of per_object, one_goal"):
        ControllerSettings.from_dict({"checkpoint": "x.pt", "goal": "mine"})


def test_both_goal_protocols_and_both_controls_are_registered_methods():
    names = registered_methods()
    for name in ("nvae", "cnvae", "nvae.one_goal", "cnvae.one_goal", "cnvae.latent_units", "nvae.latent_units.one_goal"):
        assert name in names and resolve_method(name).needs_artifact
    assert LATENT_METHODS["cnvae.one_goal"] == ("cnvae", "one_goal", "ls_map")
    assert resolve_method("nvae.one_goal").title == "NewtonianVAE, one goal"
