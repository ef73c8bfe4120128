"""Pre-grasp in x, y, z and yaw (PreGrasp4DoF, POSE_4DOF): the action, the oracle, collection, the 4-D latent, the CLI."""
from __future__ import annotations

import json

import numpy as np
import pandas as pd
import pytest
from conftest import needs_ycb

import cnvae_suite # noqa: F401 (registers the tasks and controllers)
from cnvae_suite.data.dataset import Episode, fingerprint_arrays, load_dataset, write_dataset
from cnvae_suite.envs.pose_4dof import yaw_matrix
from cnvae_suite.errors import CnvaeError
from cnvae_suite.policies.oracle import Oracle4DoFPolicy

YAWS_DEG = (-89.0, -60.0, -30.0, 0.0, 30.0, 60.0, 89.0)


@pytest.fixture(scope="module")
def env():
    from cnvae_suite.envs.factory import make_env
    from cnvae_suite.envs.factory import default_env_meta

    environment = make_env(default_env_meta("PreGrasp4DoF"), object="cracker_box", use_camera_obs=False,
                                has_offscreen_renderer=False, ignore_done=True, seed=0)
    yield environment
    environment.close()


def run_oracle(env, policy, yaw_deg, height_m, offset=(0.08, -0.05), max_steps=30):
    obs = env.reset(start_offset_xy_m=offset, start_yaw_deg=yaw_deg, start_height_m=height_m)
    for _ in range(max_steps):
        obs, _, _, info = env.step(policy(obs))
        if policy.done(obs):
            break
    return info


# -- the task and the controller --------------------------------------------------------------------
@needs_ycb
def test_the_4dof_task_registers_and_rebuilds_from_its_record(env):
    from robosuite.environments.base import REGISTERED_ENVS

    from cnvae_suite.envs.factory import make_env

    assert "PreGrasp4DoF" in REGISTERED_ENVS
    assert env.action_dim == 4 and env.controller.name == "POSE_4DOF"
    meta = env.env_meta()
    assert meta["env_name"] == "PreGrasp4DoF" and meta["env_kwargs"]["yaw_range_deg"] == 90.0
    assert meta["env_kwargs"]["controller_configs"]["type"] == "POSE_4DOF"
    with pytest.raises(CnvaeError, match="PreGrasp4DoF"):  # the factory lists it among its tasks
        make_env({"env_name": "PreGrasp5DoF", "env_kwargs": {}})
    with pytest.raises(CnvaeError, match="yaw_range_deg"):
        make_env(meta, yaw_range_deg=120.0)


@needs_ycb
def test_each_action_axis_moves_the_gripper_by_its_step_from_the_measured_pose(env):
    env.reset(start_offset_xy_m=(0.0, 0.0), start_yaw_deg=0.0, start_height_m=0.0)
    scale = env.controller.action_scale
    z0 = env.grip_site_pos()[2]
    env.step(np.array([0.0, 0.0, 1.0, 0.0]))
    env.step(np.zeros(4))
    assert env.grip_site_pos()[2] - z0 == pytest.approx(scale[2], abs=0.002)
    env.step(np.array([0.0, 0.0, 0.0, 1.0]))
    env.step(np.zeros(4))
    assert env.grip_yaw_rad() == pytest.approx(scale[3], abs=np.deg2rad(1.0))
    # xy moves in the gripper's heading frame: +x at 15 degrees of yaw goes along (cos 15, sin 15).
    before, yaw = env.grip_site_pos()[:2], env.grip_yaw_rad()
    env.step(np.array([1.0, 0.0, 0.0, 0.0]))
    env.step(np.zeros(4))
    moved = env.grip_site_pos()[:2] - before
    assert np.linalg.norm(moved) == pytest.approx(scale[0], abs=0.005)  # the arm lags its target, as under PLANAR_XY
    assert np.arctan2(moved[1], moved[0]) == pytest.approx(yaw, abs=np.deg2rad(3.0))


@needs_ycb
def test_zero_height_and_yaw_actions_hold_height_and_yaw_while_moving_in_xy(env):
    env.reset(start_offset_xy_m=(0.0, 0.0), start_yaw_deg=0.0, start_height_m=0.03)
    rng = np.random.default_rng(0)
    heights, yaws = [], []
    for _ in range(40):
        env.step(np.r_[rng.uniform(-1, 1, 2), 0.0, 0.0])
        heights.append(env.height_error_m())
        yaws.append(env.grip_yaw_rad())
    offsets = np.array(heights) + 0.03  # it stays 3 cm above the working height: transients, no drift
    assert np.max(np.abs(offsets)) < 0.004 and abs(offsets[-10:].mean()) < 0.0015
    assert np.max(np.abs(np.rad2deg(yaws))) < 0.2


@needs_ycb
def test_the_yaw_target_is_defined_mod_180_degrees(env):
    env.reset(start_offset_xy_m=(0.1, 0.0), start_yaw_deg=100.0, start_height_m=0.0)
    assert np.rad2deg(env.yaw_error_rad()) == pytest.approx(-80.0, abs=0.5)
    env.reset(start_offset_xy_m=(0.1, 0.0), start_yaw_deg=-45.0, start_height_m=0.0)
    assert np.rad2deg(env.object_rel_pose()[3]) == pytest.approx(-45.0, abs=0.5)


@needs_ycb
def test_a_cans_yaw_is_not_scored_and_a_boxs_is(env):
    from cnvae_suite.envs.factory import default_env_meta, make_env

    can = make_env(default_env_meta("PreGrasp4DoF"), object="tomato_soup_can", use_camera_obs=False,
                   has_offscreen_renderer=False, ignore_done=True, seed=0)
    try:
        for task, scored in ((env, True), (can, False)):
            task.reset(start_offset_xy_m=(0.0, 0.0), start_yaw_deg=60.0, start_height_m=0.0)
            info = task.task_info()
            assert task.yaw_scored is scored and info["yaw_scored"] is scored
            assert abs(info["yaw_error_deg"]) == pytest.approx(60.0, abs=1.0)  # reported either way
            assert task.pose_success() is not scored  # on the spot in xy and height, 60 degrees off
    finally:
        can.close()


# -- the oracle ---------------------------------------------------------------------------------------
@needs_ycb
@pytest.mark.parametrize("height_m", (-0.02, 0.06))
def test_the_4dof_oracle_reaches_every_yaw_in_range_and_grasps(env, height_m):
    oracle = Oracle4DoFPolicy(env.controller.action_scale)
    for yaw_deg in YAWS_DEG:
        info = run_oracle(env, oracle, yaw_deg, height_m)
        assert info["pregrasp_success"], (yaw_deg, height_m, info)
        assert info["pregrasp_error_m"] < 0.002 and abs(info["yaw_error_deg"]) < 1.0 and abs(info["height_error_m"]) < 0.002
        grasp = env.grasp()
        assert grasp["grasp_success"], (yaw_deg, height_m, grasp)


@needs_ycb
def test_xy_only_positioning_cannot_grasp_the_cracker_box_across_its_long_side(env):
    xy_only = Oracle4DoFPolicy(env.controller.action_scale, axes=(0, 1))
    outcomes = {}
    for yaw_deg in (0.0, 75.0):
        info = run_oracle(env, xy_only, yaw_deg, 0.0)
        assert info["pregrasp_error_m"] < 0.002  # positioned in xy just as well
        outcomes[yaw_deg] = env.grasp()["grasp_success"]
    assert outcomes == {0.0: True, 75.0: False}  # 160 mm across the fingers: more than the 140 mm opening


# -- data -----------------------------------------------------------------------------------------------
@needs_ycb
def test_4dof_collection_records_4d_actions_and_the_achieved_move(tmp_path):
    from cnvae_suite.data.collection import CollectionConfig, collect
    from cnvae_suite.world_model.fit import fit_latent_to_action

    config = CollectionConfig(objects=("cracker_box",), episodes_per_object=2, steps_per_episode=6, seed=3, dof=4)
    dataset = load_dataset(collect(tmp_path / "data.hdf5", config, progress=False))
    assert dataset.actions.shape == (2, 6, 4) and dataset.achieved_displacement.shape == (2, 6, 4)
    assert dataset.object_rel_pose.shape == (2, 6, 4) and dataset.env_meta["env_name"] == "PreGrasp4DoF"
    np.testing.assert_allclose(dataset.action_scale, [0.02, 0.02, 0.01, np.deg2rad(15.0)])
    assert np.all(dataset.achieved_displacement[:, 0] == 0) and np.all(np.abs(dataset.object_rel_pose[:, 0]) < 1e-3)
    # Every walk starts at the target pose, so the achieved move is the pose error with its sign turned.
    np.testing.assert_allclose(dataset.achieved_displacement, -dataset.object_rel_pose, atol=2e-3)
    steps = np.diff(dataset.achieved_displacement, axis=1)[:, :, 2:] / dataset.action_scale[2:]
    assert np.corrcoef(steps.ravel(), dataset.actions[:, :-1, 2:].ravel())[0, 1] > 0.9  # z and yaw follow their actions
    # The latent-to-action fit in per-axis units: a perfect latent (the pose error) gives W = -diag(1 / scale).
    w, r2 = fit_latent_to_action(dataset.object_rel_pose, dataset.achieved_displacement, dataset.action_scale)
    assert r2 > 0.999
    np.testing.assert_allclose(w, -np.diag(1.0 / dataset.action_scale), rtol=0.05, atol=0.5)
    # Each step's achieved move, fed to the fixed transition with the heading turn, carries the pose
    # error from frame to frame exactly: the latent it ties the encoder to is the physical pose.
    assert_the_achieved_steps_carry_the_pose_error(dataset, atol=1e-4)


@needs_ycb
def test_4dof_walks_with_a_start_spread_start_where_the_arm_measured_and_keep_the_kinematics(tmp_path):
    from cnvae_suite.data.collection import CollectionConfig, collect, collection_record, shard_key

    config = CollectionConfig(objects=("cracker_box",), episodes_per_object=3, steps_per_episode=5, seed=3, dof=4,
                              walk_start_yaw_deg=60.0, walk_start_height_m=0.03)
    dataset = load_dataset(collect(tmp_path / "data.hdf5", config, progress=False))
    start = dataset.achieved_displacement[:, 0]
    # each walk starts turned and raised from the target view, within the spread (the arm's own measured move)
    assert np.all(np.abs(start[:, 3]) < np.deg2rad(60.0) + 0.02) and np.abs(start[:, 3]).max() > np.deg2rad(5.0)
    assert np.all(np.abs(start[:, 2]) < 0.03 + 0.003) and np.abs(start[:, 2]).max() > 0.002
    # the displacement is still from the target view: it is the pose error with its sign turned, frame 0 included
    np.testing.assert_allclose(dataset.achieved_displacement, -dataset.object_rel_pose, atol=2e-3)
    np.testing.assert_allclose(dataset.start_states(), start / dataset.action_scale, rtol=1e-5)
    assert_the_achieved_steps_carry_the_pose_error(dataset, atol=1e-4)
    # a walk from the target view keeps the record and shard key it had before the spread existed
    plain = CollectionConfig(objects=("cracker_box",), dof=4)
    assert "walk_start_yaw_deg" not in collection_record(plain)
    assert collection_record(config)["walk_start_yaw_deg"] == 60.0
    assert shard_key(config, "cracker_box") != shard_key(plain, "cracker_box")
    # a latent without one axis per action axis cannot place those starts: refused in one line, nothing written
    from cnvae_suite.world_model.config import TrainConfig
    from cnvae_suite.world_model.training import train

    with pytest.raises(CnvaeError, match="start away from the target view .* a latent of size 6 cannot take them"):
        train(TrainConfig(model="cnvae", epochs=1, latent_size=6, transition="learned"), tmp_path / "data.hdf5",
              tmp_path / "model", progress=False)
    assert not (tmp_path / "model").exists()


@pytest.mark.parametrize("fields, bad", [({"walk_start_yaw_deg": 90.0}, "walk_start_yaw_deg=90.0"),
                                         ({"walk_start_height_m": -0.01}, "walk_start_height_m=-0.01"),
                                         ({"walk_start_yaw_deg": 30.0, "dof": 2}, "needs dof=4")])
def test_a_start_spread_out_of_range_fails_in_one_line(fields, bad):
    from cnvae_suite.data.collection import CollectionConfig

    with pytest.raises(CnvaeError, match=bad) as error:
        CollectionConfig(objects=("cracker_box",), **{"dof": 4, **fields}).validate()
    assert "\n" not in str(error.value)


def assert_the_achieved_steps_carry_the_pose_error(dataset, atol: float) -> None:
    """x = -pose error / action scale follows x_{t+1} = turn(x_t + u_t) with u = achieved_steps (the fixed form)."""
    import torch

    from cnvae_suite.world_model.model import NewtonianTransition

    transition = NewtonianTransition("fixed", 4, 4, dt=1.0, hidden=8, std_init=0.1, heading_turn_rad=float(dataset.action_scale[3]))
    x = torch.from_numpy(-dataset.object_rel_pose / dataset.action_scale).float()
    u = torch.from_numpy(dataset.achieved_steps())
    with torch.no_grad():
        predicted, _ = transition(x[:, :-1], torch.zeros_like(x[:, :-1]), u[:, :-1])
        commanded, _ = transition(x[:, :-1], torch.zeros_like(x[:, :-1]), torch.from_numpy(dataset.actions[:, :-1]))
    np.testing.assert_allclose(predicted.numpy(), x[:, 1:].numpy(), atol=atol)
    assert np.abs(commanded.numpy() - x[:, 1:].numpy()).max() > 10 * atol, "the commanded actions are not the moves"


class _ViewProbe:
    """An env stand-in whose object is in view only where the walk's view margin is at most `needs_px`."""

    def __init__(self, needs_px: float) -> None:
        self.needs_px, self.margins = needs_px, []

    def object_in_view(self, offset_xy_m, margin_px=1.0, height_offset_m=None) -> bool:
        self.margins.append(margin_px)
        return margin_px <= self.needs_px


def test_the_4dof_walks_view_margin_decides_which_steps_are_allowed():
    from cnvae_suite.data.collection import CollectionConfig, _next_action_4dof

    scale = np.array([0.02, 0.02, 0.01, np.deg2rad(15.0)])
    error = np.zeros(4)
    for margin, allowed in ((1.0, False), (-16.0, True)):
        config = CollectionConfig(objects=("cracker_box",), dof=4, walk_view_margin_px=margin)
        probe = _ViewProbe(needs_px=-8.0)  # a view the 1 px rule before refuses and a spill of 16 px allows
        action = _next_action_4dof(probe, np.random.default_rng(0), np.zeros(4), error, scale, config)
        assert set(probe.margins) == {margin}
        if allowed:
            assert len(probe.margins) == 1 and np.any(action != 0)  # the first random step is taken
        else:
            assert len(probe.margins) == 30 and np.all(action == 0)  # every try refused: heading home (here)


@pytest.mark.parametrize("margin", [-40.0, 20.0])
def test_a_view_margin_out_of_range_fails_in_one_line(margin):
    from cnvae_suite.data.collection import CollectionConfig

    with pytest.raises(CnvaeError, match=f"walk_view_margin_px={margin}.*allowed: -32 to 16 px"):
        CollectionConfig(objects=("cracker_box",), dof=4, walk_view_margin_px=margin).validate()


@needs_ycb
def test_a_4dof_data_set_of_another_view_margin_is_not_taken_for_this_collection(tmp_path):
    from cnvae_suite.data.collection import LEGACY_VIEW_MARGIN_PX, CollectionConfig, collect, existing_collection

    config = CollectionConfig(objects=("cracker_box",), episodes_per_object=1, steps_per_episode=3, seed=1, dof=4)
    path = collect(tmp_path / "data.hdf5", config, progress=False)
    assert load_dataset(path).attrs["env_args"]["collection"]["walk_view_margin_px"] == config.walk_view_margin_px
    assert existing_collection(path, config)
    with pytest.raises(CnvaeError, match=f"view margin {config.walk_view_margin_px} px"):
        existing_collection(path, CollectionConfig(**{**config.__dict__, "walk_view_margin_px": LEGACY_VIEW_MARGIN_PX}))


def test_a_planar_data_set_keeps_its_fields_and_fingerprint(tmp_path):
    from synthetic_data import make_synthetic_dataset

    make_synthetic_dataset(tmp_path / "planar.hdf5", n_objects=1, episodes_per_object=2, steps=4)
    dataset = load_dataset(tmp_path / "planar.hdf5")
    assert dataset.achieved_displacement is None and dataset.object_rel_pose is None
    np.testing.assert_allclose(dataset.action_scale, [0.02, 0.02])
    assert dataset.fingerprint == fingerprint_arrays(dataset.images, dataset.actions, dataset.object_rel_xy, dataset.eef_xy,
                                                     dataset.object_ids, names=dataset.object_names)


def test_planar_and_4dof_episodes_do_not_mix(tmp_path):
    image = np.zeros((3, 8, 8, 3), np.uint8)
    planar = Episode(image, np.zeros((3, 2)), np.zeros((3, 2)), np.zeros((3, 2)), 0, 1)
    four = Episode(image, np.zeros((3, 4)), np.zeros((3, 2)), np.zeros((3, 2)), 0, 2, np.zeros((3, 4)), np.zeros((3, 4)))
    with pytest.raises(CnvaeError, match="do not mix"):
        write_dataset(tmp_path / "mixed.hdf5", [planar, four], ["a"], {}, 0)
    with pytest.raises(CnvaeError, match="come together"):
        write_dataset(tmp_path / "half.hdf5", [Episode(image, np.zeros((3, 4)), np.zeros((3, 2)), np.zeros((3, 2)), 0, 2,
                                                       np.zeros((3, 4)))], ["a"], {}, 0)


# -- the 4-D latent on synthetic data -----------------------------------------------------------------
POSE_4DOF_ENV_ARGS = {"env_name": "Synthetic4DoF", "env_kwargs": {"controller_configs": {
    "type": "POSE_4DOF", "composite_controller_specific_configs": {"max_step_m": 0.02, "max_step_z_m": 0.01, "max_step_yaw_deg": 15.0}}}}
SCALE = np.array([0.02, 0.02, 0.01, np.deg2rad(15.0)])
BOUNDS = np.array([0.05, 0.05, 0.05, np.deg2rad(70.0)])  # |x|, |y| (heading frame), |height error|, |yaw error|


def _render(error: np.ndarray, colour, cap_colour, side: int = 48) -> np.ndarray:
    """A bar with a coloured cap at one end seen from above: position in the view, scale with height, turn with yaw."""
    depth_ratio = 0.30 / (0.30 - error[2])  # a lower camera (height error > 0) sees the object larger
    metres_per_pixel = 0.006 * 64 / side
    centre = np.array([0.4 * side, 0.5 * side]) + np.array([-error[1], error[0]]) * depth_ratio / metres_per_pixel
    rows, cols = np.mgrid[0:side, 0:side].astype(np.float32)
    dy, dx = rows - centre[0], cols - centre[1]
    c, s = np.cos(error[3]), np.sin(error[3])
    along, across = c * dx - s * dy, s * dx + c * dy  # the object's own axes, turned by the yaw error
    length, width = 12.0 * depth_ratio * side / 64, 4.0 * depth_ratio * side / 64
    body = np.clip(0.5 - np.maximum(np.abs(along) - length, np.abs(across) - width), 0, 1)[..., None]
    cap = np.clip(0.5 - (np.hypot(along - length, across) - 1.6 * width), 0, 1)[..., None]
    image = np.array([70.0, 140.0, 70.0]) * (1 - np.maximum(body, cap)) + np.asarray(colour, float) * body * (1 - cap) \
        + np.asarray(cap_colour, float) * cap
    return np.clip(np.rint(image), 0, 255).astype(np.uint8)


def synthetic_4dof_episodes(n_episodes: int, steps: int, seed: int) -> tuple[list[Episode], list[str]]:
    """Random walks in x, y, z and yaw from the target view, recorded as the 4-DoF collector records them."""
    objects = [("red_bar", (210, 40, 40), (240, 230, 60)), ("blue_bar", (40, 70, 215), (240, 240, 240))]
    episodes = []
    for object_id, (_, colour, cap_colour) in enumerate(objects):
        for index in range(n_episodes):
            rng = np.random.default_rng([seed, object_id, index])
            error, errors, actions = np.zeros(4), [], []
            for t in range(steps):
                errors.append(error.copy())
                action = np.zeros(4)
                if t < steps - 1:
                    for _ in range(20):
                        action = rng.uniform(-1, 1, 4)
                        step = action * SCALE
                        proposal = np.r_[yaw_matrix(-step[3])[:2, :2] @ (error[:2] - step[:2]), error[2:] - step[2:]]
                        if np.all(np.abs(proposal) <= BOUNDS):
                            break
                    else:
                        action = np.clip(error / SCALE * 0.5, -1, 1)
                        step = action * SCALE
                        proposal = np.r_[yaw_matrix(-step[3])[:2, :2] @ (error[:2] - step[:2]), error[2:] - step[2:]]
                    error = proposal
                actions.append(action)
            errors = np.array(errors)
            images = np.stack([_render(e, colour, cap_colour) for e in errors])
            episodes.append(Episode(images=images, actions=np.array(actions), eef_xy=-errors[:, :2], object_rel_xy=errors[:, :2],
                                    object_id=object_id, episode_seed=index, achieved_displacement=-errors, object_rel_pose=errors))
    return episodes, [name for name, _, _ in objects]


def heldout_latents_and_pose(world_model, dataset) -> tuple[np.ndarray, np.ndarray]:
    """Encoder means of every held-out frame under its object's condition, and the pose errors there (N, 4) each."""
    index = dataset.episode_indices(world_model.heldout_keys)
    conditions = [dataset.object_names[i] for i in dataset.object_ids[index] for _ in range(dataset.steps)]
    latents = world_model.encode_mean(dataset.images[index].reshape(-1, *dataset.image_size, 3), conditions)
    return latents.astype(float), dataset.object_rel_pose[index].reshape(-1, 4).astype(float)


def test_a_yaw_reading_misses_mod_180_degrees_and_within_45_degrees_of_the_target():
    from cnvae_suite.world_model.metrics import yaw_misses

    # a reading of 89 degrees for -89 misses by 2 (the half-turn-symmetric gripper), one of 30 for 0 by 30
    predicted, truth = np.array([89.0, 30.0, 10.0, 20.0, 60.0]), np.array([-89.0, 0.0, 10.0, 20.0, 50.0])
    misses = yaw_misses(predicted, truth, ["a", "b", "b", "b", "b"])
    assert misses["rms_error_deg_mod_180"] == round(float(np.sqrt((4 + 900 + 100) / 5)), 2)
    assert misses["rms_error_deg_mod_180_per_object"] == {"a": 2.0, "b": round(float(np.sqrt(1000 / 4)), 2)}
    # only the frames within 45 degrees (0, 10, 20) are correlated: predicted 30, 10, 20
    assert misses["abs_r_within_45_deg"] == round(abs(float(np.corrcoef([30.0, 10.0, 20.0], [0.0, 10.0, 20.0])[0, 1])), 4)
    with pytest.raises(CnvaeError, match="got 2, 2, 1"):
        yaw_misses(predicted[:2], truth[:2], ["a"])


def test_the_4dof_latent_correlates_with_x_y_z_and_yaw_on_synthetic_data(tmp_path):
    from cnvae_suite.world_model.checkpoint import load_world_model
    from cnvae_suite.world_model.config import TrainConfig
    from cnvae_suite.world_model.metrics import matched_correlation
    from cnvae_suite.world_model.training import train

    episodes, names = synthetic_4dof_episodes(n_episodes=16, steps=15, seed=0)
    write_dataset(tmp_path / "data.hdf5", episodes, names, POSE_4DOF_ENV_ARGS, 0)
    config = TrainConfig(model="cnvae", latent_size=4, epochs=20, batch_size=4, holdout_fraction=0.2, num_threads=1, seed=0)
    world_model = load_world_model(train(config, tmp_path / "data.hdf5", tmp_path / "cnvae", progress=False))
    dataset = load_dataset(tmp_path / "data.hdf5")
    latents, truth = heldout_latents_and_pose(world_model, dataset)
    _, r = matched_correlation(latents, truth)
    assert np.all(np.abs(r) > 0.9), dict(zip(("x", "y", "z", "yaw"), np.round(r, 3)))
    assert np.asarray(world_model.latent_to_action).shape == (4, 4)
    assert world_model.fit_stats["latent_to_action_r2"] > 0.8


def test_trained_on_its_achieved_moves_the_4dof_latent_is_the_pose_in_action_steps(tmp_path):
    """The commanded actions here say half of what happened; the achieved moves drive the transition,
    so one latent unit is one full-scale step of the gripper on every axis (commanded: half a step)."""
    import dataclasses

    from cnvae_suite.world_model.checkpoint import load_world_model
    from cnvae_suite.world_model.config import TrainConfig
    from cnvae_suite.world_model.training import train

    episodes, names = synthetic_4dof_episodes(n_episodes=16, steps=15, seed=0)
    halved = [dataclasses.replace(episode, actions=episode.actions * 0.5) for episode in episodes]
    write_dataset(tmp_path / "data.hdf5", halved, names, POSE_4DOF_ENV_ARGS, 0)
    dataset = load_dataset(tmp_path / "data.hdf5")
    assert_the_achieved_steps_carry_the_pose_error(dataset, atol=1e-4)
    config = TrainConfig(model="cnvae", latent_size=4, epochs=20, batch_size=4, holdout_fraction=0.2, num_threads=1, seed=0,
                         transition="fixed", transition_input="achieved", heading_turn_rad=float(dataset.action_scale[3]))
    world_model = load_world_model(train(config, tmp_path / "data.hdf5", tmp_path / "cnvae", progress=False))
    latents, truth = heldout_latents_and_pose(world_model, dataset)
    physical = -truth / dataset.action_scale
    slopes = [np.polyfit(physical[:, axis], latents[:, axis], 1)[0] for axis in range(4)]
    r = [np.corrcoef(physical[:, axis], latents[:, axis])[0, 1] for axis in range(4)]
    assert np.all(np.array(r) > 0.9), dict(zip(("x", "y", "z", "yaw"), np.round(r, 3)))
    assert np.all((np.array(slopes) > 0.8) & (np.array(slopes) < 1.25)), dict(zip(("x", "y", "z", "yaw"), np.round(slopes, 3)))


# -- the benchmark command ---------------------------------------------------------------------------------
@needs_ycb
def test_fourdof_command_writes_both_tables_with_provenance_and_resumes(tmp_path):
    from cnvae_suite.bench.experiments.fourdof import METHODS, RESULT_FILES
    from cnvae_suite.cli import main

    # the tables go to the run folder's results/ (the default for a profile other than paper)
    args = ["fourdof", "--profile", "smoke", "--runs-dir", str(tmp_path / "runs"), "--no-progress"]
    results = tmp_path / "runs" / "fourdof_smoke" / "results"
    assert main(args) == 0
    for name in RESULT_FILES:
        assert (results / name).is_file(), name
    sidecar = json.loads((results / "table2_4dof.json").read_text())
    # The command is this process's argv (pytest's here), as in every cnvae-suite sidecar.
    assert sidecar["seed"] == 0 and sidecar["command"][0] == "cnvae-suite" and "git_commit" in sidecar
    assert sidecar["profile"]["name"] == "smoke" and sidecar["success"]["yaw_deg"] == 15.0
    assert sidecar["fresh_run"] is True  # the results folder inside the run folder does not count as earlier work
    assert set(sidecar["latent_4dof"]["abs_r"]) == {"x", "y", "z", "yaw"}
    trials = tmp_path / "runs" / "fourdof_smoke" / "trials.jsonl"
    rows = [json.loads(line) for line in trials.read_text().splitlines()]
    # two objects' pose trials, and grasps of the elongated one only (the profile's grasp_objects), with each gripper
    assert {row["method"] for row in rows} == set(METHODS) and len(rows) == 4 * len(METHODS)
    assert {row["object_name"] for row in rows if row["task"] in ("grasping", "grasping_2f85")} == {"cracker_box"}
    assert sidecar["grasp_2f85_objects"] == ["cracker_box"]
    assert "Elongated objects" in (results / "table3_4dof_2f85.md").read_text()
    assert set(sidecar["latent_4dof_nvae"]["abs_r"]) == {"x", "y", "z", "yaw"} and sidecar["grasp_objects"] == ["cracker_box"]
    # the test |r| reads every walk of a collection of its own seed, none of which the models trained on
    run = tmp_path / "runs" / "fourdof_smoke"
    train_set, test_set = load_dataset(run / "data_4dof.hdf5"), load_dataset(run / "data_4dof_test.hdf5")
    assert sidecar["test_data"]["seed"] == test_set.attrs["seed"] == 10_000 and test_set.num_episodes == 2
    assert not set(test_set.episode_seeds) & set(train_set.episode_seeds)
    for key in ("latent_4dof_test", "latent_4dof_nvae_test"):
        assert sidecar[key]["frames"] == 2 * test_set.steps and set(sidecar[key]["abs_r"]) == {"x", "y", "z", "yaw"}
    # the can's yaw is neither scored nor correlated; the 4-D models turn their xy by each step's yaw
    assert sidecar["yaw_symmetric"] == ["tomato_soup_can"] and sidecar["latent_4dof"]["yaw_measured_on"] == ["cracker_box"]
    misses = sidecar["latent_4dof_test"]["yaw_misses"]
    assert set(misses["rms_error_deg_mod_180_per_object"]) == {"cracker_box"} and 0 <= misses["rms_error_deg_mod_180"] <= 90
    assert {row["yaw_scored"] for row in rows if row["object_name"] == "tomato_soup_can"} == {False}
    models = tmp_path / "runs" / "fourdof_smoke" / "models"
    configs = {m: json.loads((models / m / "config.json").read_text()) for m in ("cnvae_4dof", "nvae_4dof", "cnvae_xy")}
    turns = {m: config["heading_turn_rad"] for m, config in configs.items()}
    assert turns == {"cnvae_4dof": pytest.approx(np.deg2rad(15.0)), "nvae_4dof": pytest.approx(np.deg2rad(15.0)), "cnvae_xy": 0.0}
    # the 4-D models' fixed transition reads each step's achieved move; the xy-only model keeps the paper's
    inputs = {m: (config["transition"], config["transition_input"]) for m, config in configs.items()}
    assert inputs == {"cnvae_4dof": ("fixed", "achieved"), "nvae_4dof": ("fixed", "achieved"),
                      "cnvae_xy": ("damped", "commanded")}
    # the 4-D models are trained with overshooting and the start anchor; the xy-only model keeps the paper's loss
    losses = {m: (config["overshooting"], config["anchor_to_start"]) for m, config in configs.items()}
    assert losses == {"cnvae_4dof": (14, True), "nvae_4dof": (14, True), "cnvae_xy": (0, False)}
    # only the 4-D CNVAE's encoder reads the condition in its first conv (the NVAE has none)
    assert {m: config["condition_planes"] for m, config in configs.items()} == {
        "cnvae_4dof": True, "nvae_4dof": False, "cnvae_xy": False}
    table2 = (results / "table2_4dof.md").read_text()
    assert "NewtonianVAE 4-DoF, one goal: Successes within 10 mm, 5 deg, 10 mm" in table2
    table3 = (results / "table3_4dof.md").read_text()
    assert "Elongated objects" in table3 and "66 x 160" in table3 and "Tomato soup can" not in table3
    assert main(args) == 0  # resumes: nothing is collected, trained or run again
    assert trials.read_text().count("\n") == len(rows)

    # a second training seed resumes the single-seed run: seed 0 keeps its models and rows, seed 1 adds its own
    first_checkpoint = models / "cnvae_4dof" / "checkpoint.pt"
    trained_at = first_checkpoint.stat().st_mtime_ns
    assert main([*args, "--train-seeds", "0,1"]) == 0
    assert first_checkpoint.stat().st_mtime_ns == trained_at and trials.read_text().count("\n") == len(rows)
    learned = [m for m in METHODS if not m.startswith("oracle")]
    seed1 = [json.loads(line) for line in (run / "trials_seed1.jsonl").read_text().splitlines()]
    assert {row["method"] for row in seed1} == set(learned) and len(seed1) == 4 * len(learned)
    assert all((models / "seed1" / m / "checkpoint.pt").is_file() for m in ("cnvae_4dof", "nvae_4dof", "cnvae_xy"))
    seeded = json.loads((results / "table2_4dof.json").read_text())
    assert seeded["train_seeds"] == [0, 1] and set(seeded["latents_by_train_seed"]) == {"0", "1"}
    assert seeded["latents_by_train_seed"]["0"]["cnvae_4dof"]["held-out"] == seeded["latent_4dof"] == sidecar["latent_4dof"]
    assert seeded["checkpoints"]["seed1/cnvae_4dof"] == str(models / "seed1" / "cnvae_4dof" / "checkpoint.pt")
    # the counts pool both seeds' trials; the learned methods, not the oracles, get the spread over seeds
    table = pd.read_csv(results / "table2_4dof.csv").set_index("Object")
    title = "Conditional NewtonianVAE 4-DoF"
    assert table.loc["Total", f"{title}: Successes"] == (
        f"{sum(r['success'] for r in rows + seed1 if r['method'] == 'cnvae.4dof' and r['task'] == 'positioning')}/4")
    assert table.loc["Total", f"{title}: Success over seeds"].endswith("(2 seeds)")
    assert not [c for c in table.columns if "racle" in c and "over seeds" in c]
    # Table I: both 4-D latents on both walk sets, a line per seed and their mean, each seed's |r| its sidecar's
    latents = pd.read_csv(results / "table1_4dof.csv", dtype=str)
    assert len(latents) == 2 * 2 * 3 and set(latents["Training seed"]) == {"0", "1", "mean over 2 seeds"}
    line = latents[(latents["Latent"] == title) & (latents["Training seed"] == "1")
                   & latents["Walks"].str.startswith("test walks")].iloc[0]
    assert float(line["yaw |r|"]) == pytest.approx(seeded["latents_by_train_seed"]["1"]["cnvae_4dof"]["test"]["abs_r"]["yaw"], abs=5e-4)
    assert "issue 24" in (results / "table1_4dof.md").read_text()


def test_the_4dof_latent_table_gives_each_seed_their_mean_and_how_far_the_lowest_axis_misses():
    from cnvae_suite.bench.report.fourdof_tables import latent_table_4dof

    def reading(x, yaw, frames=30):
        return {"abs_r": {"x": x, "y": 0.99, "z": 0.97, "yaw": yaw}, "frames": frames}

    measured = {0: {"cnvae_4dof": {"held-out": reading(0.99, 0.9476), "test": reading(0.99, 0.951, 20)}},
                3: {"cnvae_4dof": {"held-out": reading(0.97, 0.9524), "test": reading(0.93, 0.975, 20)}}}
    table = latent_table_4dof(measured, {"cnvae_4dof": "CNVAE"}, ("x", "y", "z", "yaw")).set_index(["Walks", "Training seed"])
    target = "Target 0.95 on every axis"
    assert list(table.index.get_level_values(1)) == ["0", "3", "mean over 2 seeds"] * 2
    held = table.loc["held-out walks (30 frames)"]
    assert held.loc["0", target] == "short by 0.002 (yaw)" and held.loc["0", "Lowest axis"] == "yaw 0.948"
    assert held.loc["3", target] == "met"
    # the mean line: mean ± sample std per axis, and the target read on the means (yaw 0.950)
    assert held.loc["mean over 2 seeds", "x |r|"] == "0.980 ± 0.014" and held.loc["mean over 2 seeds", target] == "met"
    test = table.loc["test walks (20 frames)"]
    assert test.loc["3", target] == "short by 0.020 (x)" and test.loc["mean over 2 seeds", "Lowest axis"] == "x 0.960"
    # a gap too small for three decimals still reads as one
    close = latent_table_4dof({0: {"m": {"test": reading(0.9498, 0.99)}}}, {"m": "M"}, ("x", "y", "z", "yaw"))
    assert close.loc[0, target] == "short by 0.0002 (x)" and len(close) == 1


def test_tight_pose_success_needs_every_axis_within_its_threshold_and_the_table_counts_both():
    from cnvae_suite.bench.report.fourdof_tables import positioning_table_4dof, tight_success

    def row(error_mm, yaw_deg, height_mm, success=True):
        return {"task": "positioning", "method": "oracle.4dof", "object_name": "cracker_box", "success": success,
                "final_error_m": error_mm / 1000, "yaw_error_deg": yaw_deg, "height_error_m": height_mm / 1000}

    rows = [row(9.9, -4.9, 9.9), row(10.0, 0.0, 0.0), row(1.0, 5.0, 0.0), row(1.0, 0.0, -10.0), row(60.0, 14.0, 19.0),
            row(80.0, 1.0, 1.0, success=False)]
    assert [tight_success(r) for r in rows] == [True, False, False, False, False, False]
    table = positioning_table_4dof(rows, ["oracle.4dof"], {"cracker_box": "Cracker box"}, ["cracker_box"])
    total = table.set_index("Object").loc["Total"]
    assert total["Oracle 4-DoF (true state): Successes"] == "5/6"
    assert total["Oracle 4-DoF (true state): Successes within 10 mm, 5 deg, 10 mm"] == "1/6"


def test_a_yaw_symmetric_objects_yaw_counts_in_no_success_and_no_yaw_column():
    from cnvae_suite.bench.report.fourdof_tables import positioning_table_4dof, tight_success

    def row(name, yaw_deg, scored):
        return {"task": "positioning", "method": "oracle.4dof", "object_name": name, "success": True, "final_error_m": 0.001,
                "yaw_error_deg": yaw_deg, "height_error_m": 0.001, **({} if scored is None else {"yaw_scored": scored})}

    rows = [row("tomato_soup_can", 60.0, False), row("tomato_soup_can", -30.0, False), row("cracker_box", 6.0, True),
            row("cracker_box", 2.0, None)]
    assert [tight_success(r) for r in rows] == [True, True, False, True]  # rows without the flag score yaw
    table = positioning_table_4dof(rows, ["oracle.4dof"], {}, ["tomato_soup_can", "cracker_box"]).set_index("Object")
    yaw = "Oracle 4-DoF (true state): Yaw error (deg)"
    assert table.loc["tomato_soup_can", yaw] == "not scored"
    assert table.loc["Total", yaw] == "4.0 ± 2.0"  # the cracker box's two rows only
    assert table.loc["Total", "Oracle 4-DoF (true state): Successes within 10 mm, 5 deg, 10 mm"] == "3/4"
