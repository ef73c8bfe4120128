"""The CNVAE composite controller: robosuite's loader, construction-time errors, and real positioning."""
from __future__ import annotations

from importlib import resources

import numpy as np
import pytest
import robosuite
from conftest import needs_ycb

import cnvae_suite  # noqa: F401  (registers the tasks and controllers)
from cnvae_suite.data.collection import CollectionConfig, collect
from cnvae_suite.errors import CnvaeError
from cnvae_suite.world_model.config import TrainConfig
from cnvae_suite.world_model.training import train

pytestmark = needs_ycb


def packaged_config(name: str) -> str:
    return str(resources.files("cnvae_suite.controller_configs").joinpath(name))


def load_config(checkpoint, **overrides) -> dict:
    from robosuite.controllers import load_composite_controller_config

    config = load_composite_controller_config(controller=packaged_config("cnvae.json"))
    config["composite_controller_specific_configs"].update(checkpoint=str(checkpoint), **overrides)
    return config


@pytest.fixture(scope="module")
def checkpoint(tmp_path_factory):
    folder = tmp_path_factory.mktemp("cnvae")
    # 12 episodes and 25 epochs: with 8 and 15 (torch 2.13, mujoco 3.9) some episodes stalled far from
    # the goal; with these all end close to it, for a few seconds more.
    data = collect(folder / "data.hdf5", CollectionConfig(objects=("tomato_soup_can", "cracker_box"),
                                                          episodes_per_object=12, seed=0), progress=False)
    return train(TrainConfig(model="cnvae", epochs=25, seed=0, eval_every=0, num_threads=1), data, folder / "model",
                 progress=False)


def test_cnvae_is_registered_and_loads_through_robosuite():
    from robosuite.controllers import load_composite_controller_config
    from robosuite.controllers.composite.composite_controller import (
        REGISTERED_COMPOSITE_CONTROLLERS_DICT,
    )

    for name in ("cnvae.json", "nvae.json"):
        config = load_composite_controller_config(controller=packaged_config(name))
        assert config["type"] == "CNVAE" and "right" in config["body_parts"]
    assert "CNVAE" in REGISTERED_COMPOSITE_CONTROLLERS_DICT and "PLANAR_XY" in REGISTERED_COMPOSITE_CONTROLLERS_DICT


def final_errors(checkpoint, episodes: int = 4, steps: int = 20) -> tuple[list[float], list[float]]:
    """(start, final) pre-grasp errors (m) of CNVAE-controlled episodes through robosuite.make."""
    env = robosuite.make("PreGraspPositioning", robots="UR5e", object="tomato_soup_can",
                         controller_configs=load_config(checkpoint), use_camera_obs=False, seed=5, ignore_done=True)
    assert env.action_dim == 0
    start, final = [], []
    for _ in range(episodes):
        env.reset()
        start.append(env.pregrasp_error_m())
        for _ in range(steps):
            _, _, _, info = env.step(np.zeros(0))
        assert set(info["controller"]) >= {"latent", "goal_latent", "u", "stopped"}
        final.append(info["pregrasp_error_m"])
    env.close()
    return start, final


def test_cnvae_controller_moves_the_error_down(checkpoint):
    start, final = final_errors(checkpoint)
    # Robust to the small numeric differences between CPUs (the in-test model is small and one
    # episode in four may stall): most episodes end far below their start, and none runs away.
    assert np.median(final) < 0.3 * np.median(start), (start, final)
    assert max(f / s for f, s in zip(final, start)) < 1.0, (start, final)


def test_a_flipped_latent_to_action_map_drives_the_gripper_away(checkpoint, tmp_path):
    """The assertion above can fail: with W's sign broken the error grows."""
    import torch

    stored = torch.load(checkpoint, weights_only=True)
    stored["fit"]["latent_to_action"] = (-np.asarray(stored["fit"]["latent_to_action"])).tolist()
    broken = tmp_path / "broken.pt"
    torch.save(stored, broken)
    start, final = final_errors(broken, episodes=2, steps=10)
    assert np.median(final) > np.median(start), (start, final)


@pytest.mark.parametrize("overrides, message", [
    (dict(condition="power_drill"), "power_drill"),
    (dict(kp=-1.0), "kp"),
])
def test_bad_controller_settings_fail_at_construction(checkpoint, overrides, message):
    with pytest.raises(CnvaeError, match=message):
        robosuite.make("PreGraspPositioning", object="tomato_soup_can", controller_configs=load_config(checkpoint, **overrides),
                       use_camera_obs=False)


def test_missing_checkpoint_and_wrong_image_size_fail_at_construction(tmp_path, checkpoint):
    with pytest.raises(CnvaeError, match="does not exist"):
        robosuite.make("PreGraspPositioning", object="tomato_soup_can",
                       controller_configs=load_config(tmp_path / "none.pt"), use_camera_obs=False)
    with pytest.raises(CnvaeError, match="camera_heights"):
        robosuite.make("PreGraspPositioning", object="tomato_soup_can", controller_configs=load_config(checkpoint),
                       camera_heights=48, camera_widths=48)
