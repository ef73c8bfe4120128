"""The strict grasp rule, the Robotiq 2F-85 with the camera kept in place, the do-nothing baseline and the
grasp-vs-error curve."""
from __future__ import annotations

import json

import numpy as np
import pytest
from conftest import needs_ycb

from cnvae_suite.bench.engine.methods import MethodContext, resolve_method
from cnvae_suite.cli import main
from cnvae_suite.envs.factory import default_env_meta, make_env
from cnvae_suite.envs.pregrasp_positioning import CAMERA_ABOVE_GRIP_SITE_M, eye_in_hand_image, gripper_swap_kwargs
from cnvae_suite.errors import CnvaeError

pytestmark = needs_ycb


def grasping_env(gripper: str | None, name: str, **overrides):
    meta = default_env_meta("PreGraspGrasping")
    swap = gripper_swap_kwargs(meta["env_kwargs"], gripper) if gripper else {}
    return make_env(meta, object=name, ignore_done=True, **{**swap, **overrides})


def grasp_with_offset(env, offset_xy_m) -> dict:
    """A grasp from the home pose with the object `offset_xy_m` off the grip site."""
    env.reset(start_offset_xy_m=offset_xy_m)
    return env.grasp()


@pytest.fixture(scope="module")
def env_140():
    env = grasping_env(None, "mustard_bottle", use_camera_obs=False, has_offscreen_renderer=False)
    yield env
    env.close()


def test_a_centred_grasp_passes_every_part_of_the_rule(env_140):
    result = grasp_with_offset(env_140, (0.0, 0.0))
    assert result["grasp_success"] and env_140._check_success()
    assert all(result[k] for k in ("grasp_lifted", "grasp_pads_contact", "grasp_centred", "grasp_held_after_shake"))
    assert result["grasp_centre_offset_m"] < 0.01


def test_an_object_lifted_by_its_edge_does_not_count(env_140):
    # 40 mm along the finger faces (world x; the fingers close along y): the pads pinch the bottle's
    # edge and lift it, which the old rule (lifted, within 70 mm) counted as a grasp.
    result = grasp_with_offset(env_140, (0.04, 0.0))
    assert result["grasp_lifted"] and result["object_lift_m"] > 0.05
    assert not result["grasp_centred"] and result["grasp_centre_offset_m"] > 0.025
    assert not result["grasp_success"] and not env_140._check_success()


def test_the_2f85_sees_what_the_2f140_sees_and_holds_the_pudding_box():
    images, cameras = {}, {}
    for gripper in ("Robotiq140Gripper", "Robotiq85Gripper"):
        env = grasping_env(gripper, "pudding_box")
        obs = env.reset(start_offset_xy_m=(0.08, 0.02))
        images[gripper] = eye_in_hand_image(obs).astype(int)
        cameras[gripper] = env._home_camera_pose[0]
        if gripper == "Robotiq85Gripper":
            assert env.robots[0].gripper_type["right"] == gripper
            result = grasp_with_offset(env, (0.0, 0.0))
            assert result["grasp_success"] and result["grasp_pads_contact"], result
        env.close()
    assert np.allclose(cameras["Robotiq140Gripper"], cameras["Robotiq85Gripper"], atol=1e-6)
    # The object's yaw follows each gripper's closing axis (0.05 deg apart): a few edge pixels differ.
    difference = np.abs(images["Robotiq140Gripper"] - images["Robotiq85Gripper"])
    assert (difference > 2).mean() < 0.005 and difference.mean() < 0.1


def test_the_gripper_swap_moves_the_grip_site_by_the_camera_offsets_and_refuses_an_unknown_gripper():
    kwargs = default_env_meta("PreGraspGrasping")["env_kwargs"]
    swap = gripper_swap_kwargs(kwargs, "Robotiq85Gripper")
    shift = CAMERA_ABOVE_GRIP_SITE_M["Robotiq140Gripper"] - CAMERA_ABOVE_GRIP_SITE_M["Robotiq85Gripper"]
    assert swap == {"gripper_types": "Robotiq85Gripper", "working_height_m": pytest.approx(kwargs["working_height_m"] + shift)}
    assert gripper_swap_kwargs(kwargs, "Robotiq140Gripper")["working_height_m"] == pytest.approx(kwargs["working_height_m"])
    with pytest.raises(CnvaeError, match="PandaGripper"):
        gripper_swap_kwargs(kwargs, "PandaGripper")


def test_do_nothing_is_registered_and_never_moves():
    method = resolve_method("stay")
    assert not method.needs_artifact and not method.uses_camera
    policy = method.factory(MethodContext(object_name="mustard_bottle", condition="mustard_bottle", artifact=None,
                                          max_step_m=0.02))
    policy.reset()
    assert np.array_equal(policy({}), np.zeros(2)) and policy.done({})


def test_the_grasp_curve_writes_its_table_and_resumes(tmp_path, capsys):
    args = ["grasp-curve", "--profile", "smoke", "--runs-dir", str(tmp_path / "runs"), "--workers", "1", "--no-progress"]
    assert main(args) == 0
    results = tmp_path / "runs" / "grasp_curve" / "smoke" / "results" / "grasp_curve"
    for ext in ("csv", "md", "png", "json"):
        assert (results / f"grasp_curve.{ext}").is_file()
    rows = [json.loads(line) for line in (tmp_path / "runs" / "grasp_curve" / "smoke" / "trials.jsonl").read_text().splitlines()]
    assert len(rows) == 4 and {r["gripper"] for r in rows} == {"Robotiq140Gripper", "Robotiq85Gripper"}
    assert sorted({round(r["injected_error_mm"], 3) for r in rows}) == [0.0, 40.0]
    at_zero = [r for r in rows if r["injected_error_mm"] == 0.0]
    assert all(r["success"] for r in at_zero)  # both grippers hold their object when straight above it
    sidecar = json.loads((results / "grasp_curve.json").read_text())
    assert sidecar["size"] == "smoke" and "holds_up_to_mm" in sidecar and sidecar["git_commit"]
    before = (tmp_path / "runs" / "grasp_curve" / "smoke" / "trials.jsonl").read_bytes()
    assert main([*args, "--results-dir", str(tmp_path / "again")]) == 0
    assert (tmp_path / "runs" / "grasp_curve" / "smoke" / "trials.jsonl").read_bytes() == before  # nothing rerun
    assert (tmp_path / "again" / "grasp_curve.md").read_text() == (results / "grasp_curve.md").read_text()


def test_the_grasp_curve_refuses_an_unknown_size(tmp_path, capsys):
    assert main(["grasp-curve", "--profile", "huge", "--runs-dir", str(tmp_path)]) != 0
    err = capsys.readouterr().err
    assert "huge" in err and "default" in err and len(err.strip().splitlines()) == 1
