"""RL-ready tasks: reward_shaping gives a dense reward that rises as the gripper nears the pre-grasp pose."""
from __future__ import annotations

import gymnasium
import numpy as np
import pytest
import robosuite
from conftest import needs_ycb

import cnvae_suite  # noqa: F401  (registers the tasks and the gymnasium ids)
from cnvae_suite.envs.gymnasium_env import GYMNASIUM_IDS
from cnvae_suite.envs.pregrasp_positioning import DEFAULT_HORIZON, SHAPING_DISTANCE_M

pytestmark = needs_ycb


def make(**kwargs):
    return robosuite.make("PreGraspPositioning", object="tomato_soup_can", use_camera_obs=False,
                          has_offscreen_renderer=False, ignore_done=True, **kwargs)


def test_the_shaped_reward_is_one_minus_tanh_of_the_error_and_rises_towards_the_goal():
    env = make(reward_shaping=True)
    try:
        env.reset(start_offset_xy_m=(0.10, 0.0))
        rewards, errors = [env.reward()], [env.pregrasp_error_m()]
        for _ in range(6):  # the oracle's move: towards the object
            _, reward, _, info = env.step(np.clip(env.object_rel_xy() / env.controller.max_step_m, -1.0, 1.0))
            rewards.append(reward)
            errors.append(info["pregrasp_error_m"])
        np.testing.assert_allclose(rewards, 1.0 - np.tanh(np.array(errors) / SHAPING_DISTANCE_M), rtol=1e-9)
        assert all(0.0 < r <= 1.0 for r in rewards)
        assert all(later > earlier for earlier, later in zip(rewards, rewards[1:])), rewards
        assert rewards[0] < 0.05 and rewards[-1] > 0.9  # 100 mm away: about 0.04; within a few mm: above 0.9
    finally:
        env.close()


def test_without_shaping_the_reward_stays_sparse():
    env = make()
    try:
        env.reset(start_offset_xy_m=(0.10, 0.0))
        assert env.reward() == 0.0
        env.reset(start_offset_xy_m=(0.01, 0.0))
        assert env.reward() == 1.0
    finally:
        env.close()


def test_the_shaped_4dof_reward_counts_height_and_yaw():
    env = robosuite.make("PreGrasp4DoF", object="cracker_box", use_camera_obs=False, has_offscreen_renderer=False,
                         ignore_done=True, reward_shaping=True)
    try:
        env.reset(start_offset_xy_m=(0.0, 0.0), start_yaw_deg=0.0, start_height_m=0.0)
        aligned = env.reward()
        env.reset(start_offset_xy_m=(0.0, 0.0), start_yaw_deg=20.0, start_height_m=0.03)
        assert env.reward() < aligned - 0.3 and aligned > 0.9
    finally:
        env.close()


@pytest.mark.parametrize("env_id", list(GYMNASIUM_IDS.values()))
def test_every_gymnasium_id_ends_an_episode_at_the_task_horizon(env_id):
    assert gymnasium.spec(env_id).max_episode_steps == DEFAULT_HORIZON
