"""The gymnasium interface: registered ids, Dict observations, seeding, env checker, AsyncVectorEnv."""
from __future__ import annotations

import subprocess
import sys
import warnings

import gymnasium
import numpy as np
import pytest
from conftest import needs_ycb
from gymnasium.utils.env_checker import check_env

import cnvae_suite  # noqa: F401  (registers the gymnasium ids)
from cnvae_suite.envs.gymnasium_env import (
    GYMNASIUM_IDS,
    PreGraspGymEnv,
    make_env_fns,
    register_gymnasium_ids,
)
from cnvae_suite.errors import CnvaeError

pytestmark = needs_ycb

POSITIONING = "cnvae_suite/PreGraspPositioning-v0"
GRASPING = "cnvae_suite/PreGraspGrasping-v0"
POSE_4DOF = "cnvae_suite/PreGrasp4DoF-v0"
IMAGE_KEY = "robot0_eye_in_hand_image"
OBJECT = "mustard_bottle"
HORIZON = 4


@pytest.fixture(scope="module")
def positioning():
    env = gymnasium.make(POSITIONING, object=OBJECT, horizon=HORIZON, render_mode="rgb_array")
    yield env
    env.close()


@pytest.fixture(scope="module")
def grasping():
    env = gymnasium.make(GRASPING, object=OBJECT)
    yield env
    env.close()


def _api_warnings(caught: list[warnings.WarningMessage]) -> list[str]:
    """Warnings other than check_env's note on unbounded Box limits (proprio is unbounded by design)."""
    return [str(w.message) for w in caught if "infinity" not in str(w.message)]


def test_ids_registered_and_idempotent():
    assert set(GYMNASIUM_IDS.values()) == {POSITIONING, GRASPING, POSE_4DOF}
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        register_gymnasium_ids()
        register_gymnasium_ids()
    for env_id in (POSITIONING, GRASPING, POSE_4DOF):
        assert gymnasium.spec(env_id).entry_point == "cnvae_suite.envs.gymnasium_env:PreGraspGymEnv"


def test_import_cnvae_suite_registers_the_ids():
    code = "import gymnasium, cnvae_suite; print(sorted(i for i in gymnasium.registry if i.startswith('cnvae_suite/')))"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout
    assert out.strip() == str(sorted([GRASPING, POSE_4DOF, POSITIONING]))


def test_the_4dof_task_runs_through_gymnasium_with_a_4d_action():
    env = gymnasium.make(POSE_4DOF, object="cracker_box", horizon=HORIZON)
    try:
        obs, info = env.reset(seed=3)
        assert env.action_space.shape == (4,) and obs[IMAGE_KEY].dtype == np.uint8
        before = info["pregrasp_error_m"]
        obs, reward, terminated, truncated, info = env.step(np.array([0.5, -0.5, 0.0, 0.3], dtype=np.float32))
        assert env.observation_space.contains(obs) and info["pregrasp_error_m"] != before
    finally:
        env.close()


@pytest.mark.parametrize("fixture, task_name", [("positioning", "PreGraspPositioning"), ("grasping", "PreGraspGrasping")])
def test_dict_observations(request, fixture, task_name):
    env = request.getfixturevalue(fixture)
    assert type(env.unwrapped.task).__name__ == task_name
    space = env.observation_space
    assert isinstance(space, gymnasium.spaces.Dict)
    assert space[IMAGE_KEY] == gymnasium.spaces.Box(0, 255, (64, 64, 3), np.uint8)
    assert {"robot0_eef_pos", "robot0_joint_pos", "object_rel_xy", "pregrasp_error_m"} <= set(space.keys())
    for key, box in space.items():
        assert box.dtype == (np.uint8 if key == IMAGE_KEY else np.float32), key
    assert space["object_rel_xy"].shape == (2,) and space["pregrasp_error_m"].shape == (1,)
    assert env.action_space == gymnasium.spaces.Box(-1, 1, (2,), np.float32)
    obs, info = env.reset(seed=0)
    assert obs in space
    assert obs[IMAGE_KEY].dtype == np.uint8 and obs[IMAGE_KEY].shape == (64, 64, 3)
    # Top row first: the task's own render (top row first by contract) gives the same pixels.
    np.testing.assert_array_equal(obs[IMAGE_KEY], env.unwrapped.task.render_eye_in_hand(64, 64))
    assert obs["pregrasp_error_m"][0] == pytest.approx(info["pregrasp_error_m"], abs=1e-6)
    np.testing.assert_allclose(obs["object_rel_xy"], info["start_offset_xy_m"], atol=1e-6)


def test_grasping_step_never_succeeds_without_grasp(grasping):
    grasping.reset(seed=0, options={"start_offset_xy_m": (0.0, 0.0)})
    obs, reward, terminated, truncated, info = grasping.step(np.zeros(2, np.float32))
    assert obs in grasping.observation_space
    assert (reward, terminated, truncated, info["success"], info["pregrasp_success"]) == (0.0, False, False, False, True)


@pytest.mark.parametrize("env_id", [POSITIONING, GRASPING])
def test_check_env_passes(env_id):
    env = gymnasium.make(env_id, object=OBJECT, render_mode="rgb_array")
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        # Alternative render modes are checked through a second construction; once is enough.
        check_env(env.unwrapped, skip_render_check=env_id != POSITIONING)
    env.close()
    assert _api_warnings(caught) == []


def test_seeded_reset_is_reproducible(positioning):
    obs_a, info_a = positioning.reset(seed=3)
    for _ in range(2):
        positioning.step(positioning.action_space.sample())
    obs_b, info_b = positioning.reset(seed=3)
    np.testing.assert_array_equal(info_a["start_offset_xy_m"], info_b["start_offset_xy_m"])
    np.testing.assert_array_equal(obs_a[IMAGE_KEY], obs_b[IMAGE_KEY])
    for key in obs_a:
        np.testing.assert_array_equal(obs_a[key], obs_b[key], err_msg=key)
    obs_c, info_c = positioning.reset(seed=4)
    assert np.linalg.norm(info_c["start_offset_xy_m"] - info_a["start_offset_xy_m"]) > 1e-3
    assert not np.array_equal(obs_c[IMAGE_KEY], obs_a[IMAGE_KEY])
    _, info_next = positioning.reset()  # continues seed 4's stream: a new start
    assert not np.array_equal(info_next["start_offset_xy_m"], info_c["start_offset_xy_m"])


def test_two_envs_in_one_process_render_their_own_scene(positioning):
    """robosuite renders into the current GL context: another env's creation or close must not leak in."""
    reference, _ = positioning.reset(seed=5)
    other = gymnasium.make(POSITIONING, object=OBJECT)
    other_obs, _ = other.reset(seed=6)
    after_create, _ = positioning.reset(seed=5)
    other_again, _ = other.reset(seed=6)
    other.close()
    after_close, _ = positioning.reset(seed=5)
    np.testing.assert_array_equal(after_create[IMAGE_KEY], reference[IMAGE_KEY])
    np.testing.assert_array_equal(other_again[IMAGE_KEY], other_obs[IMAGE_KEY])
    np.testing.assert_array_equal(after_close[IMAGE_KEY], reference[IMAGE_KEY])


def test_start_offset_option_and_success_terminates(positioning):
    obs, info = positioning.reset(seed=0, options={"start_offset_xy_m": [0.01, -0.02]})
    np.testing.assert_allclose(info["start_offset_xy_m"], [0.01, -0.02])
    np.testing.assert_allclose(obs["object_rel_xy"], [0.01, -0.02], atol=1e-6)
    obs, reward, terminated, truncated, info = positioning.step(np.zeros(2, np.float32))
    assert (reward, terminated, truncated, info["success"]) == (1.0, True, False, True)
    assert info["pregrasp_error_m"] < 0.07


def test_horizon_truncates(positioning):
    positioning.reset(seed=0, options={"start_offset_xy_m": (0.1, 0.0)})
    flags = [positioning.step(np.zeros(2, np.float32))[2:4] for _ in range(HORIZON)]
    assert flags == [(False, False)] * (HORIZON - 1) + [(False, True)]
    with pytest.raises(CnvaeError, match="reset"):
        positioning.step(np.zeros(2, np.float32))


def test_render_is_the_eye_in_hand_image(positioning):
    obs, _ = positioning.reset(seed=1)
    obs, *_ = positioning.step(np.array([0.5, -0.5], np.float32))
    image = positioning.render()
    assert image.dtype == np.uint8 and image.shape == (64, 64, 3)
    np.testing.assert_array_equal(image, obs[IMAGE_KEY])


def test_bad_input_raises_cnvae_error(positioning):
    with pytest.raises(CnvaeError, match="env_name='Lift'"):
        PreGraspGymEnv(env_name="Lift")
    with pytest.raises(CnvaeError, match="render_mode='human'"):
        PreGraspGymEnv(object=OBJECT, render_mode="human")
    with pytest.raises(CnvaeError, match="'start_xy'"):
        positioning.reset(options={"start_xy": (0.0, 0.0)})
    with pytest.raises(CnvaeError, match="start_offset_xy_m"):
        positioning.reset(options={"start_offset_xy_m": (0.0, 0.0, 0.0)})
    positioning.reset(seed=0)
    with pytest.raises(CnvaeError, match=r"shape \(3,\)"):
        positioning.step(np.zeros(3, np.float32))
    with pytest.raises(CnvaeError, match="num_envs=0"):
        make_env_fns(POSITIONING, 0)


def test_async_vector_env(positioning):
    """Two spawned workers (MuJoCo/EGL does not survive fork); the constructor seeds 3 and 4 seed their first reset."""
    vector = gymnasium.vector.AsyncVectorEnv(make_env_fns(POSITIONING, 2, object=OBJECT, seed=3), context="spawn")
    try:
        obs, info = vector.reset()
        assert obs[IMAGE_KEY].dtype == np.uint8 and obs[IMAGE_KEY].shape == (2, 64, 64, 3)
        assert obs["object_rel_xy"].shape == (2, 2) and obs["object_rel_xy"].dtype == np.float32
        for i, seed in enumerate((3, 4)):  # the workers reproduce a seeded reset of this process
            single, _ = positioning.reset(seed=seed)
            np.testing.assert_array_equal(obs[IMAGE_KEY][i], single[IMAGE_KEY])
        actions = np.array([[1.0, 0.0], [0.0, -1.0]], np.float32)
        for _ in range(2):
            obs, reward, terminated, truncated, info = vector.step(actions)
        assert obs[IMAGE_KEY].dtype == np.uint8 and obs[IMAGE_KEY].shape == (2, 64, 64, 3)
        assert reward.shape == terminated.shape == truncated.shape == (2,)
        assert info["pregrasp_error_m"].shape == (2,)
        assert not np.array_equal(obs[IMAGE_KEY][0], obs[IMAGE_KEY][1])
    finally:
        vector.close()
