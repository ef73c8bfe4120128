"""The pixel ceiling: the object's true centre as the image shows it, and the factors no image method can reach."""
from __future__ import annotations

import numpy as np
import pytest
from conftest import needs_ycb

from cnvae_suite.bench.engine.methods import MethodContext, resolve_method
from cnvae_suite.envs.factory import default_env_meta, make_env

pytestmark = needs_ycb


def positioned(perturbation, start=(0.08, 0.03)):
    """(the seen-minus-true offset at the start, the final error) of the pixel ceiling from `start` (m)."""
    env = make_env(default_env_meta(), object="mustard_bottle", use_camera_obs=False, has_offscreen_renderer=False,
                   ignore_done=True, perturbation=perturbation)
    try:
        obs = env.reset(start_offset_xy_m=start)
        offset = float(np.linalg.norm(obs["object_rel_xy_seen"] - obs["object_rel_xy"]))
        method = resolve_method("pixel_oracle")
        policy = method.factory(MethodContext("mustard_bottle", "mustard_bottle", None, env.controller.max_step_m))
        for _ in range(25):
            obs, _, _, _ = env.step(policy(obs))
            if policy.done(obs):
                break
        return offset, env.pregrasp_error_m(), method
    finally:
        env.close()


def test_without_a_camera_change_the_pixel_ceiling_sees_the_truth_and_positions():
    for perturbation in (None, {"factor": "image_noise", "level": 4, "seed": 0}, {"factor": "light_colour", "level": 4, "seed": 0}):
        offset, final, method = positioned(perturbation)
        assert offset < 1e-9 and final < 0.001, (perturbation, offset, final)
    assert method.privileged and not method.uses_camera


def test_a_shifted_or_tilted_camera_leaves_the_pixel_ceiling_where_the_image_cannot_tell():
    shifted, final, _ = positioned({"factor": "camera_offset", "level": 3, "seed": 0})  # 10 mm in the image plane
    assert shifted == pytest.approx(0.010, abs=1e-5) and final == pytest.approx(0.010, abs=0.001)
    tilted, final, _ = positioned({"factor": "camera_tilt", "level": 2, "seed": 0})  # 2 degrees, the centre ~0.31 m below
    assert 0.008 < tilted < 0.014 and final > 0.008
