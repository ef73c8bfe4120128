"""The pre-grasp tasks: registration, the view, the action, seeding, the oracle's grasp, bad input."""
from __future__ import annotations

import numpy as np
import pytest
import robosuite
from conftest import needs_ycb

import cnvae_suite  # noqa: F401  (registers the tasks)
from cnvae_suite.envs import PreGraspGrasping, PreGraspPositioning
from cnvae_suite.envs.pregrasp_positioning import box_filter_down, eye_in_hand_image
from cnvae_suite.errors import CnvaeError
from cnvae_suite.objects.specs import load_object_specs
from cnvae_suite.policies.oracle import OraclePolicy

pytestmark = needs_ycb


def object_mask(image: np.ndarray) -> np.ndarray:
    """Pixels that are not the green table (a green-screen key)."""
    r, g, b = (image[..., i].astype(int) for i in range(3))
    return ~((g > r + 25) & (g > b + 25))


def centroid(mask: np.ndarray) -> np.ndarray:
    rows, cols = np.nonzero(mask)
    return np.array([rows.mean(), cols.mean()])


def body_mask(image: np.ndarray) -> np.ndarray:
    """The object's pixels: not green (the gripper is hidden from the eye-in-hand view)."""
    return object_mask(image)


@pytest.fixture(scope="module")
def env():
    environment = robosuite.make(
        "PreGraspPositioning", robots="UR5e", object="mustard_bottle", has_renderer=False,
        has_offscreen_renderer=True, use_camera_obs=True, camera_names="robot0_eye_in_hand",
        camera_heights=64, camera_widths=64, seed=0,
    )
    yield environment
    environment.close()


def test_tasks_register_on_import():
    from robosuite.environments.base import REGISTERED_ENVS

    assert "PreGraspPositioning" in REGISTERED_ENVS and "PreGraspGrasping" in REGISTERED_ENVS


def test_reset_shows_the_object_centred_at_the_start_pose(env):
    obs = env.reset(start_offset_xy_m=(0.0, 0.0))
    image = obs["robot0_eye_in_hand_image"]
    assert image.shape == (64, 64, 3) and image.dtype == np.uint8
    mask = body_mask(eye_in_hand_image(obs))
    assert mask.sum() > 15
    # The target view: the object below the pre-grasp point, which the camera sees near the image
    # centre (it hangs 6 cm beside the approach axis).
    assert np.all(np.abs(centroid(mask) - 32) < 16)
    assert env.pregrasp_error_m() < 1e-3


def test_random_start_is_in_view_and_beyond_the_threshold(env):
    for _ in range(10):
        obs = env.reset()
        mask = body_mask(eye_in_hand_image(obs))
        assert mask.sum() > 15
        assert not (mask[0].any() or mask[-1].any() or mask[:, 0].any() or mask[:, -1].any())
        assert obs["pregrasp_error_m"] >= env.success_threshold_m


def test_doing_nothing_fails(env):
    failures = 0
    for _ in range(20):
        env.reset()
        for _ in range(3):
            _, reward, _, info = env.step(np.zeros(2))
        failures += not info["success"]
    assert failures >= 19


def test_plus_x_action_moves_the_object_consistently_in_the_image(env):
    obs = env.reset(start_offset_xy_m=(0.08, 0.0))  # start on the far side, so the walk stays in view
    centres = [centroid(body_mask(eye_in_hand_image(obs)))]
    rel = [env.object_rel_xy()]
    for _ in range(3):
        obs, _, _, _ = env.step(np.array([1.0, 0.0]))
        centres.append(centroid(body_mask(eye_in_hand_image(obs))))
        rel.append(env.object_rel_xy())
    shifts = np.diff(np.array(centres), axis=0)
    axis = int(np.argmax(np.abs(shifts.sum(0))))
    assert np.all(np.sign(shifts[:, axis]) == np.sign(shifts[0, axis])) and np.abs(shifts[:, axis]).min() > 0.5
    # The object moves opposite to the gripper, and height is held.
    assert np.all(np.diff(np.array(rel)[:, 0]) < -0.005)
    assert abs(env.grip_site_pos()[2] - env.home_pos_world[2]) < 0.01


def test_the_start_view_is_not_special(env):
    """The first frame after a reset equals the same view after the arm has run: no falling object,
    no settling fingers (the encoder would learn "first frame" instead of position)."""
    first = eye_in_hand_image(env.reset(start_offset_xy_m=(0.0, 0.0))).astype(int)
    for _ in range(10):
        obs, _, _, _ = env.step(np.zeros(2))
    later = eye_in_hand_image(obs).astype(int)
    assert np.abs(first - later).max() <= 16, np.abs(first - later).max()


@pytest.mark.parametrize("offset", [(0.13, 0.0), (-0.13, 0.0), (0.0, 0.13), (0.0, -0.13), (0.1, 0.1)])
def test_only_table_and_object_are_seen_at_the_edge_of_the_walk(env, offset):
    """No table edge, floor or gripper in view anywhere the random walks go: they would tell the
    encoder where the gripper is on the table instead of where the object is relative to it."""
    env.reset(start_offset_xy_m=(0.0, 0.0))
    env.place_object(env.home_pos_world[:2] + np.array([0.5, 0.5]))  # far out of view
    env.controller.latch(np.r_[env.home_pos_world[:2] + np.asarray(offset), env.home_pos_world[2]],
                         env.home_rot_world)
    env.advance(10)
    assert np.linalg.norm(env.grip_site_pos()[:2] - env.home_pos_world[:2] - offset) < 0.002
    image = env.render_eye_in_hand(64, 64)
    assert not object_mask(image).any(), "something other than the green table is in view"
    assert np.ptp(image.reshape(-1, 3), axis=0).max() <= 2


def test_eye_in_hand_render_is_antialiased_and_is_the_observation(env):
    obs = env.reset(start_offset_xy_m=(0.031, 0.017))
    image = env.render_eye_in_hand(64, 64)
    assert np.array_equal(image, eye_in_hand_image(obs))
    table = np.median(image.reshape(-1, 3), axis=0)
    inside = object_mask(image)
    # Edge pixels blend object and table: colours that are neither appear along the silhouette.
    edge = inside & ~np.roll(inside, 1, 0) | inside & ~np.roll(inside, 1, 1)
    blended = np.abs(image[edge].astype(int) - table).sum(1)
    assert edge.sum() > 5 and np.median(blended) < np.median(np.abs(image[inside & ~edge].astype(int) - table).sum(1))



@pytest.mark.parametrize("factor", [1, 2, 3, 4])
def test_box_filter_down_is_the_rounded_block_mean(factor):
    raw = np.random.default_rng(factor).integers(0, 256, (16 * factor, 8 * factor, 3), dtype=np.uint8)
    raw[:factor, :factor] = 255  # a saturated block: the sums must not wrap
    blocks = raw.reshape(16, factor, 8, factor, 3).astype(np.int64).sum(axis=(1, 3))
    expected = (blocks + factor * factor // 2) // (factor * factor)
    out = box_filter_down(raw, factor)
    assert out.dtype == np.uint8 and out.shape == (16, 8, 3)
    np.testing.assert_array_equal(out, expected)
    assert out[0, 0].tolist() == [255, 255, 255]

def test_action_is_a_displacement_from_where_the_gripper_is(env):
    env.reset(start_offset_xy_m=(0.08, 0.0))
    start = env.grip_site_pos()[:2].copy()
    env.step(np.array([1.0, -0.5]))
    for _ in range(3):
        env.step(np.zeros(2))  # zero holds the gripper where it is, with no accumulated target
    moved = env.grip_site_pos()[:2] - start
    np.testing.assert_allclose(moved, [0.02, -0.01], atol=0.004)
    target_lead = env.controller.target_pos_world[:2] - env.grip_site_pos()[:2]
    assert np.linalg.norm(target_lead) < 0.002


def test_seed_reproduces_the_first_images():
    images = []
    for seed in (7, 7, 8):
        e = PreGraspPositioning(object="tomato_soup_can", seed=seed)
        images.append(e.reset()["robot0_eye_in_hand_image"])
        e.close()
    assert np.array_equal(images[0], images[1])
    assert not np.array_equal(images[0], images[2])


def test_gym_wrapper_works_on_both_tasks():
    from robosuite.wrappers import GymWrapper

    for task in ("PreGraspPositioning", "PreGraspGrasping"):
        gym_env = GymWrapper(robosuite.make(task, object="tuna_fish_can", use_camera_obs=False,
                                            has_offscreen_renderer=False, seed=1))
        obs, _ = gym_env.reset(seed=1)
        obs, reward, terminated, truncated, info = gym_env.step(gym_env.action_space.sample())
        assert gym_env.action_space.shape == (2,) and "pregrasp_error_m" in info
        gym_env.close()


def test_oracle_positions_and_grasps_every_object():
    catalog = load_object_specs()
    failures = []
    for name in list(catalog.known) + list(catalog.unseen):
        e = PreGraspGrasping(object=name, seed=3, use_camera_obs=False, has_offscreen_renderer=False)
        policy = OraclePolicy(e.controller.max_step_m)
        obs = e.reset()
        for _ in range(60):
            obs, _, _, info = e.step(policy(obs))
            if policy.done(obs):
                break
        result = e.grasp()
        if not (info["pregrasp_error_m"] < 0.005 and result["grasp_success"] and e._check_success()):
            failures.append((name, info["pregrasp_error_m"], result))
        e.close()
    assert not failures


@pytest.mark.parametrize("kwargs, message", [
    (dict(object="no_such_object"), "no_such_object"),
    (dict(robots="Panda"), "Panda"),
    (dict(gripper_types="PandaGripper"), "PandaGripper"),
    (dict(start_radius_m=(0.1, 0.05)), "start_radius_m"),
    (dict(working_height_m=2.0), "working_height_m"),
])
def test_bad_task_arguments_fail_with_one_clear_line(kwargs, message):
    with pytest.raises(CnvaeError) as error:
        PreGraspPositioning(use_camera_obs=False, has_offscreen_renderer=False, **kwargs)
    assert message in str(error.value) and "\n" not in str(error.value)
