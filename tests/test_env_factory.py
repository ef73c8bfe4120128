"""One way to build an env: from the recorded {env_name, env_kwargs}, refusing mismatched rendering."""
from __future__ import annotations

import pytest
from conftest import needs_ycb

import robosuite
from cnvae_suite.envs.factory import check_same_rendering, default_env_meta, env_meta, make_env, max_step_m_of
from cnvae_suite.errors import CnvaeError

pytestmark = needs_ycb


def test_recorded_kwargs_are_constructor_keywords_and_rebuild_the_same_env():
    meta = default_env_meta(camera_supersample=2)
    env = make_env(meta, object="tomato_soup_can", use_camera_obs=False)
    try:
        assert env_meta(env) == meta
        assert env.camera_supersample == 2 and max_step_m_of(meta) == env.controller.max_step_m == 0.02
        # robosuite.make takes the same keywords: the record is robomimic's env_meta.
        again = robosuite.make(meta["env_name"], **meta["env_kwargs"], object="tomato_soup_can", use_camera_obs=False)
        assert env_meta(again) == meta
        again.close()
    finally:
        env.close()


def test_the_task_can_be_swapped_but_not_the_rendering():
    meta = default_env_meta()
    grasping = make_env(meta, env_name="PreGraspGrasping", object="tomato_soup_can", use_camera_obs=False)
    assert type(grasping).__name__ == "PreGraspGrasping"
    check_same_rendering(meta, env_meta(grasping), "test")  # positioning data, grasping trials: fine
    grasping.close()
    with pytest.raises(CnvaeError, match="camera_supersample"):
        check_same_rendering(meta, default_env_meta(camera_supersample=1), "checkpoint x")
    with pytest.raises(CnvaeError, match="camera_fovy_deg"):
        check_same_rendering(meta, default_env_meta(camera_fovy_deg=60.0), "checkpoint x")


def test_a_4dof_model_needs_its_z_and_yaw_steps_and_a_planar_model_runs_xy_only_in_the_4dof_task():
    import copy

    four = default_env_meta("PreGrasp4DoF")
    check_same_rendering(default_env_meta(), four, "planar checkpoint")  # xy-only: z and yaw never moved
    check_same_rendering(four, copy.deepcopy(four), "4-DoF checkpoint")
    for key, value in (("max_step_z_m", 0.02), ("max_step_yaw_deg", 10.0)):
        other = copy.deepcopy(four)
        other["env_kwargs"]["controller_configs"]["composite_controller_specific_configs"][key] = value
        with pytest.raises(CnvaeError, match="controller_configs"):
            check_same_rendering(four, other, "4-DoF checkpoint")


def test_bad_records_are_one_line_errors():
    with pytest.raises(CnvaeError, match="not a cnvae-suite task"):
        make_env({"env_name": "Lift", "env_kwargs": {}})
    with pytest.raises(CnvaeError, match="env_meta must be"):
        make_env({"env_kwargs": {}})
    with pytest.raises(CnvaeError, match="not recorded keywords"):
        default_env_meta(object="mustard_bottle")


def test_a_trial_env_that_renders_unlike_the_training_data_is_refused(cnvae_path, tmp_path):
    import torch

    from cnvae_suite.bench.engine.trial import check_checkpoint_env

    stored = torch.load(cnvae_path, weights_only=True)
    stored["env_meta"] = default_env_meta(camera_supersample=1)
    path = tmp_path / "checkpoint.pt"
    torch.save(stored, path)
    with pytest.raises(CnvaeError, match="camera_supersample"):
        check_checkpoint_env(str(path), default_env_meta())
    check_checkpoint_env(str(path), default_env_meta(camera_supersample=1))
