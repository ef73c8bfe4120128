"""The CNVAE_4DOF composite controller: robosuite's loader, the same moves as the cnvae.4dof method, and a reached pose."""
from __future__ import annotations

from importlib import resources

import numpy as np
import pytest
import robosuite
from conftest import needs_ycb

import cnvae_suite  # noqa: F401  (registers the tasks and controllers)
from cnvae_suite.data.collection import LEGACY_VIEW_MARGIN_PX, CollectionConfig, collect
from cnvae_suite.errors import CnvaeError
from cnvae_suite.policies.latent_p import CNVAEPolicy, ControllerSettings, LatentPController
from cnvae_suite.world_model.checkpoint import load_world_model
from cnvae_suite.world_model.config import TrainConfig
from cnvae_suite.world_model.training import train

pytestmark = needs_ycb
OBJECT = "cracker_box"
STEPS = 40  # the benchmark's max_steps
# Off in xy and yaw, at the working height: the small in-test model learns x, y and yaw, height only weakly.
START = dict(start_offset_xy_m=(0.07, -0.04), start_yaw_deg=25.0, start_height_m=0.0)


def packaged_config(name: str) -> str:
    return str(resources.files("cnvae_suite.controller_configs").joinpath(name))


def load_config(checkpoint, name: str = "cnvae_4dof.json", **overrides) -> dict:
    from robosuite.controllers import load_composite_controller_config

    config = load_composite_controller_config(controller=packaged_config(name))
    config["composite_controller_specific_configs"].update(checkpoint=str(checkpoint), **overrides)
    return config


@pytest.fixture(scope="module")
def checkpoint(tmp_path_factory):
    """A 4-D CNVAE on one object's 4-DoF walks (small: its xy axes are physical, z and yaw weakly).

    The walks keep the box fully in view (LEGACY_VIEW_MARGIN_PX): this tests the controller, and a model
    this small learns the box's height only from those (on 20 walks with the default -12 px it ended
    29 mm off in height)."""
    folder = tmp_path_factory.mktemp("cnvae_4dof")
    data = collect(folder / "data.hdf5", CollectionConfig(objects=(OBJECT,), episodes_per_object=20, seed=0, dof=4,
                                                          walk_view_margin_px=LEGACY_VIEW_MARGIN_PX), progress=False)
    return train(TrainConfig(model="cnvae", latent_size=4, epochs=25, seed=0, eval_every=0, num_threads=1), data,
                 folder / "model", progress=False)


def pose_errors(info: dict) -> np.ndarray:
    """(planar m, |yaw| deg, |height| m) of a step's info."""
    return np.array([info["pregrasp_error_m"], abs(info["yaw_error_deg"]), abs(info["height_error_m"])])


def test_cnvae_4dof_is_registered_and_loads_through_robosuite():
    from robosuite.controllers import load_composite_controller_config
    from robosuite.controllers.composite.composite_controller import REGISTERED_COMPOSITE_CONTROLLERS_DICT

    config = load_composite_controller_config(controller=packaged_config("cnvae_4dof.json"))
    assert config["type"] == "CNVAE_4DOF" and "right" in config["body_parts"]
    pose = load_composite_controller_config(controller=packaged_config("pose_4dof.json"))
    assert config["body_parts"] == pose["body_parts"]  # the same arm as the data's POSE_4DOF
    assert {"CNVAE_4DOF", "POSE_4DOF"} <= set(REGISTERED_COMPOSITE_CONTROLLERS_DICT)


def test_the_controller_reaches_the_pose_with_an_empty_action_as_the_cnvae_4dof_method_does(checkpoint):
    composite = robosuite.make("PreGrasp4DoF", object=OBJECT, controller_configs=load_config(checkpoint),
                               use_camera_obs=False, ignore_done=True)
    assert composite.action_dim == 0 and composite.controller.name == "CNVAE_4DOF"
    composite.reset(**START)
    start_info = composite.task_info()
    start, composite_start_success = pose_errors(start_info), start_info["pregrasp_success"]
    core, seen = composite.controller.core, []  # every image the controller encoded, and its action

    def recorded_act(image):
        action, info = act(image)
        seen.append((image.copy(), np.array(action)))
        return action, info

    act, core.act = core.act, recorded_act
    trajectory, reached = [], []
    for _ in range(STEPS):
        _, _, _, info = composite.step(np.zeros(0))
        trajectory.append(pose_errors(info))
        reached.append(info["pregrasp_success"])
    assert np.shape(info["controller"]["u"]) == (4,) and set(info["controller"]) >= {"latent", "goal_latent", "stopped"}
    final = trajectory[-1]
    composite.close()
    # Reached: from a start outside the task's thresholds (70 mm, 15 deg, 20 mm) in yaw, the pose is within
    # them for the last half of the run, and the planar and yaw errors end far below their starts.
    assert not composite_start_success and all(reached[STEPS // 2:]), (start, final, reached)
    assert final[0] < 0.25 * start[0] and final[1] < 0.25 * start[1], (start, final)

    # The benchmark's cnvae.4dof method is the same core as a plain obs -> action policy (POSE_4DOF
    # underneath): fed the images the controller rendered, it returns the controller's actions, step for step.
    world_model = load_world_model(checkpoint)
    method_core = LatentPController(world_model, OBJECT, ControllerSettings.kp, ControllerSettings.stop_tolerance)
    assert len(seen) == STEPS
    for step, (image, action) in enumerate(seen):
        np.testing.assert_allclose(method_core.act(image)[0], action, atol=1e-6, err_msg=f"step {step}")
    # Run on its own env, it makes the controller's first move and holds the pose over the same second
    # half. After that first move the two runs see slightly different images of the same state: robosuite
    # renders a step's observation from the kinematics of its last physics substep's start, while the
    # controller renders at the next step after sim.forward() (some pixels differ after one step). With
    # this small model the runs then drift apart a little on the approach (more on some CPUs than on
    # others), both reaching the pose.
    policy = CNVAEPolicy(LatentPController(world_model, OBJECT, ControllerSettings.kp, ControllerSettings.stop_tolerance))
    plain = robosuite.make("PreGrasp4DoF", object=OBJECT, ignore_done=True)
    obs = plain.reset(**START)
    plain_reached = []
    for step in range(STEPS):
        obs, _, _, info = plain.step(policy(obs))
        plain_reached.append(info["pregrasp_success"])
        if step == 0:
            assert np.all(np.abs(pose_errors(info) - trajectory[0]) <= [1e-5, 1e-3, 1e-5]), (info, trajectory[0])
    assert all(plain_reached[STEPS // 2:]), plain_reached
    plain.close()


def test_a_2d_checkpoint_is_refused_by_the_4dof_controller_and_a_4d_one_by_the_2d_controller(checkpoint, cnvae_path):
    with pytest.raises(CnvaeError, match="CNVAE_4DOF moves 4 axes.*maps its latent to 2; use CNVAE"):
        robosuite.make("PreGrasp4DoF", object=OBJECT, controller_configs=load_config(cnvae_path), use_camera_obs=False)
    with pytest.raises(CnvaeError, match="CNVAE moves 2 axes.*maps its latent to 4; use CNVAE_4DOF"):
        robosuite.make("PreGraspPositioning", object=OBJECT, controller_configs=load_config(checkpoint, "cnvae.json"),
                       use_camera_obs=False)


def test_unknown_keys_and_bad_step_sizes_fail_at_construction(checkpoint):
    with pytest.raises(CnvaeError, match=r"CNVAE_4DOF config has unknown keys \['gain'\]"):
        robosuite.make("PreGrasp4DoF", object=OBJECT, controller_configs=load_config(checkpoint, gain=2.0),
                       use_camera_obs=False)
    with pytest.raises(CnvaeError, match="max_step_yaw_deg=90"):
        robosuite.make("PreGrasp4DoF", object=OBJECT, controller_configs=load_config(checkpoint, max_step_yaw_deg=90.0),
                       use_camera_obs=False)
