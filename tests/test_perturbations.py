"""Stress perturbations: each factor changes what it names above level 0, nothing at level 0, the same way per seed."""
from __future__ import annotations

import json

import numpy as np
import pytest
import robosuite
from conftest import needs_ycb

from cnvae_suite.envs.factory import default_env_meta, make_env
from cnvae_suite.envs.perturbations import (
    FACTOR_NAMES,
    FACTORS,
    distractor_fraction_in_view,
    set_perturbation,
)
from cnvae_suite.envs.pregrasp_positioning import (
    EYE_IN_HAND_CAMERA,
    PreGraspPositioning,
    eye_in_hand_image,
)
from cnvae_suite.errors import CnvaeError

pytestmark = needs_ycb

OBJECT = "mustard_bottle"
START_OFFSET_M = (0.08, 0.02)
ACTIONS = [np.array([0.5, 0.2])] * 3
LEVEL = 3


KEEP = "keep the env's perturbation"


def episode(env, perturbation=KEEP, rng_seed: int = 5) -> dict:
    """Reset (env.rng reseeded as a trial does) and take three steps; what the tests compare."""
    if perturbation is not KEEP:
        set_perturbation(env, perturbation)
    env.rng = np.random.default_rng(rng_seed)
    obs = env.reset(start_offset_xy_m=START_OFFSET_M)
    model = env.sim.model._model
    camera = model.camera(EYE_IN_HAND_CAMERA).id
    out = {"image_0": eye_in_hand_image(obs), "object_qpos_0": np.array(env.sim.data.get_joint_qpos(env.object_joint)),
           "eef_0": env.grip_site_pos(), "light": np.concatenate([model.light_diffuse.ravel(), model.light_dir.ravel()]),
           "table_rgba": model.mat_rgba[model.material("table_green").id].copy(),
           "camera": np.concatenate([model.cam_pos[camera], model.cam_quat[camera], [model.cam_fovy[camera]]]),
           "mass": float(model.body_mass[env.object_body_id]),
           "friction": model.geom_friction[model.geom(env.object_model.contact_geoms[0]).id].copy(),
           "object_size": model.geom_size[model.geom(env.object_model.contact_geoms[0]).id].copy(),
           "values": dict(env.perturber.last_values)}
    eef = []
    for action in ACTIONS:
        obs, _, _, _ = env.step(action)
        eef.append(env.grip_site_pos())
    out.update(image_3=eye_in_hand_image(obs), eef=np.array(eef), qpos_3=np.array(env.sim.data.qpos),
               object_qpos_3=np.array(env.sim.data.get_joint_qpos(env.object_joint)))
    return out


@pytest.fixture(scope="module")
def base_env():
    env = make_env(default_env_meta(), object=OBJECT, ignore_done=True, seed=3)
    yield env
    env.close()


@pytest.fixture(scope="module")
def reference(base_env):
    return episode(base_env, None)


@pytest.fixture(scope="module")
def model_envs():
    """Envs whose model a factor changes; the distractor one built through robosuite.make."""
    envs = {
        "table_texture": make_env(default_env_meta(), object=OBJECT, ignore_done=True, seed=3,
                                  perturbation={"factor": "table_texture", "level": LEVEL, "seed": 0}),
        "distractor": robosuite.make("PreGraspPositioning", object=OBJECT, ignore_done=True, seed=3,
                                     perturbation={"factor": "distractor", "level": LEVEL, "seed": 0}),
    }
    yield envs
    for env in envs.values():
        env.close()


def perturbed(base_env, model_envs, factor: str, level: int = LEVEL, seed: int = 0) -> dict:
    spec = {"factor": factor, "level": level, "seed": seed}
    if FACTORS[factor].edits_model:
        return episode(model_envs[factor], spec)
    return episode(base_env, spec)


def differs(a: np.ndarray, b: np.ndarray, tol: float = 1e-9) -> bool:
    return float(np.abs(np.asarray(a, float) - np.asarray(b, float)).max()) > tol


def image_only(out, ref) -> None:
    assert differs(out["image_0"], ref["image_0"]) and differs(out["image_3"], ref["image_3"])
    np.testing.assert_array_equal(out["qpos_3"], ref["qpos_3"])  # the world is untouched


def check_light(out, ref):
    assert differs(out["light"], ref["light"]) and differs(out["image_0"], ref["image_0"])


def check_table(out, ref):
    assert differs(out["image_0"], ref["image_0"])
    np.testing.assert_array_equal(out["qpos_3"], ref["qpos_3"])


def check_camera(out, ref):
    assert differs(out["camera"], ref["camera"]) and differs(out["image_0"], ref["image_0"])
    np.testing.assert_array_equal(out["qpos_3"], ref["qpos_3"])


def check_object_yaw(out, ref):
    np.testing.assert_allclose(out["object_qpos_0"][:3], ref["object_qpos_0"][:3])  # same place
    turn = 2 * np.degrees(np.arccos(min(1.0, abs(float(np.dot(out["object_qpos_0"][3:], ref["object_qpos_0"][3:]))))))
    assert turn == pytest.approx(FACTORS["object_yaw"].magnitudes[LEVEL], abs=1e-6)
    assert differs(out["image_0"], ref["image_0"])


def check_object_tilt(out, ref):
    z_axis = np.zeros(9)
    import mujoco

    mujoco.mju_quat2Mat(z_axis, out["object_qpos_0"][3:])
    tilt = np.degrees(np.arccos(z_axis.reshape(3, 3)[2, 2]))
    assert tilt == pytest.approx(FACTORS["object_tilt"].magnitudes[LEVEL], abs=1e-6)
    # Held where it was put for the trial: it neither falls back upright nor sinks.
    assert np.abs(out["object_qpos_3"] - out["object_qpos_0"]).max() < 1e-3
    assert differs(out["image_0"], ref["image_0"])


def check_object_appearance(out, ref):
    assert differs(out["image_0"], ref["image_0"])
    np.testing.assert_array_equal(out["qpos_3"], ref["qpos_3"])


def check_object_scale(out, ref):
    assert differs(out["image_0"], ref["image_0"])
    np.testing.assert_allclose(out["qpos_3"], ref["qpos_3"], atol=1e-5)  # scaled contacts: the object settles a hair differently
    assert out["object_size"] / ref["object_size"] == pytest.approx(out["values"]["object_scale"])


def check_distractor(out, ref):
    assert differs(out["image_0"], ref["image_0"])


def check_mass(out, ref):
    assert out["mass"] == pytest.approx(ref["mass"] * FACTORS["object_mass"].magnitudes[LEVEL])


def check_friction(out, ref):
    assert out["friction"][0] == pytest.approx(ref["friction"][0] * FACTORS["object_friction"].magnitudes[LEVEL])


def check_action_noise(out, ref):
    np.testing.assert_array_equal(out["image_0"], ref["image_0"])
    assert differs(out["eef"], ref["eef"], tol=1e-4)


def check_action_delay(out, ref):
    np.testing.assert_array_equal(out["image_0"], ref["image_0"])
    # Three zero actions first: after three steps the gripper has not left its start (the
    # reference has moved several centimetres).
    assert np.linalg.norm(out["eef"][-1][:2] - out["eef_0"][:2]) < 0.002
    assert np.linalg.norm(ref["eef"][-1][:2] - ref["eef_0"][:2]) > 0.02


CHECKS = {
    "light_intensity": check_light, "light_direction": check_light, "light_colour": check_light,
    "table_colour": check_table, "table_texture": check_table,
    "camera_offset": check_camera, "camera_tilt": check_camera, "camera_fovy": check_camera,
    "image_noise": image_only, "image_blur": image_only, "image_jpeg": image_only,
    "object_yaw": check_object_yaw, "object_tilt": check_object_tilt,
    "object_hue": check_object_appearance, "object_scale": check_object_scale,
    "distractor": check_distractor, "object_mass": check_mass, "object_friction": check_friction,
    "action_noise": check_action_noise, "action_delay": check_action_delay,
}


def test_every_factor_has_a_check():
    assert set(CHECKS) == set(FACTOR_NAMES)


@pytest.mark.parametrize("factor", FACTOR_NAMES)
def test_each_factor_changes_what_it_names_and_level_zero_changes_nothing(base_env, model_envs, reference, factor):
    CHECKS[factor](perturbed(base_env, model_envs, factor), reference)
    if not FACTORS[factor].edits_model:
        # Back at level 0 on the same env: every change undone, image and state identical.
        again = perturbed(base_env, model_envs, factor, level=0)
        for key in ("image_0", "image_3", "qpos_3", "light", "table_rgba", "camera", "friction", "object_size"):
            np.testing.assert_array_equal(again[key], reference[key], err_msg=key)
        assert again["mass"] == reference["mass"]


def test_level_zero_of_a_model_factor_is_the_unperturbed_env(reference):
    env = make_env(default_env_meta(), object=OBJECT, ignore_done=True, seed=3,
                   perturbation={"factor": "distractor", "level": 0, "seed": 0})
    try:
        assert env.perturber.distractor is None
        out = episode(env)
        for key in ("image_0", "image_3", "qpos_3"):
            np.testing.assert_array_equal(out[key], reference[key], err_msg=key)
    finally:
        env.close()


def test_the_same_seed_gives_the_same_perturbation(base_env, model_envs):
    for factor in ("light_colour", "camera_tilt", "image_noise", "table_texture"):
        first, second = (perturbed(base_env, model_envs, factor, seed=7) for _ in range(2))
        np.testing.assert_array_equal(first["image_0"], second["image_0"], err_msg=factor)
        np.testing.assert_array_equal(first["image_3"], second["image_3"], err_msg=factor)
        other = perturbed(base_env, model_envs, factor, seed=8)
        assert differs(other["image_0"], first["image_0"]), factor
    # A trial's own seed (env.rng) varies the draw too, without moving the start.
    a = episode(base_env, {"factor": "light_colour", "level": 2, "seed": 7}, rng_seed=1)
    b = episode(base_env, {"factor": "light_colour", "level": 2, "seed": 7}, rng_seed=2)
    assert a["values"] != b["values"]
    np.testing.assert_array_equal(a["object_qpos_0"], b["object_qpos_0"])


def test_a_new_env_and_a_switched_env_perturb_alike(base_env, model_envs):
    spec = {"factor": "camera_offset", "level": 4, "seed": 3}
    switched = perturbed(base_env, model_envs, "camera_offset", level=4, seed=3)
    env = make_env(default_env_meta(), object=OBJECT, ignore_done=True, seed=3, perturbation=spec)
    try:
        built = episode(env)
        np.testing.assert_array_equal(built["image_0"], switched["image_0"])
        np.testing.assert_array_equal(built["qpos_3"], switched["qpos_3"])
    finally:
        env.close()


def test_the_distractor_shows_the_fraction_its_level_names(model_envs):
    env = model_envs["distractor"]
    assert isinstance(env, PreGraspPositioning) and "distractor_main" in env.sim.model.body_names
    seen = []
    for level in (1, 2, 3, 4):
        episode(env, {"factor": "distractor", "level": level, "seed": 0})
        env.rng = np.random.default_rng(5)
        env.reset(start_offset_xy_m=START_OFFSET_M)
        seen.append(distractor_fraction_in_view(env))
        distance = np.linalg.norm(env.sim.data.get_joint_qpos("distractor_joint0")[:2] - env.object_pos()[:2])
        assert distance > env.object_geometry.horizontal_radius_m + env.perturber.distractor.geometry.horizontal_radius_m
    assert seen[0] == pytest.approx(0.25, abs=0.05) and seen[1] == pytest.approx(0.5, abs=0.05)
    assert seen[2] == pytest.approx(0.75, abs=0.05) and seen[3] == 1.0


def test_bad_perturbations_are_one_line_errors(model_envs):
    with pytest.raises(CnvaeError, match="unknown; allowed: light_intensity, .*action_delay"):
        PreGraspPositioning(object=OBJECT, perturbation={"factor": "fog", "level": 1})
    with pytest.raises(CnvaeError, match="level 5 is not allowed"):
        PreGraspPositioning(object=OBJECT, perturbation={"factor": "image_noise", "level": 5})
    with pytest.raises(CnvaeError, match="unknown: \\['strength'\\]"):
        PreGraspPositioning(object=OBJECT, perturbation={"factor": "image_noise", "level": 1, "strength": 2})
    with pytest.raises(CnvaeError, match="PreGraspPositioning only, not PreGraspGrasping"):
        make_env(default_env_meta(), env_name="PreGraspGrasping", object=OBJECT,
                 perturbation={"factor": "object_tilt", "level": 1})
    with pytest.raises(CnvaeError, match="needs an env built for model 'base'"):
        set_perturbation(model_envs["distractor"], {"factor": "image_noise", "level": 1})
    assert "perturbation" not in default_env_meta()["env_kwargs"]  # not a property of the training data


def test_the_stress_command_runs_resumes_and_writes_its_outputs(tmp_path):
    from cnvae_suite.bench.engine.manifest import TrialSpec, save_manifest
    from cnvae_suite.cli import main

    run = tmp_path / "runs" / "tiny"
    spec = TrialSpec("positioning/known/mustard_bottle/000", "positioning", OBJECT, "known", OBJECT, (0.08, 0.0), 1)
    save_manifest(run / "manifest.json", [spec], {"env_meta": default_env_meta(), "max_steps": 12, "seed": 0})
    out = tmp_path / "stress"
    argv = ["stress", "--run", str(run), "--methods", "oracle", "--factors", "object_yaw,object_mass", "--levels", "0,2",
            "--trials-per-object", "1", "--workers", "1", "--results-dir", str(out), "--no-progress"]
    assert main(argv) == 0
    rows = [json.loads(line) for line in (out / "trials.jsonl").read_text().splitlines()]
    # Level 0 once (positioning and grasping), object_yaw on positioning, object_mass on grasping.
    assert sorted((r["factor"], r["level"], r["task"]) for r in rows) == [
        ("none", 0, "grasping"), ("none", 0, "positioning"), ("object_mass", 2, "grasping"), ("object_yaw", 2, "positioning")]
    import pandas as pd

    long = pd.read_csv(out / "stress_long.csv")
    assert set(zip(long["factor"], long["level"])) == {("object_yaw", 0), ("object_yaw", 2), ("object_mass", 0), ("object_mass", 2)}
    assert {"rate_5mm", "ci_low_10mm", "rate_70mm", "median_error_mm", "rate_grasp"} <= set(long.columns)
    summary = (out / "summary.md").read_text()
    assert "Where the oracle stays >= 95%" in summary and "| object_yaw |" in summary
    assert (out / "stress_object_yaw.png").stat().st_size > 0 and (out / "stress_object_mass.png").exists()
    sidecar = json.loads((out / "stress.json").read_text())
    assert sidecar["status"] == "complete" and sidecar["seed"] == 0 and "git_commit" in sidecar
    assert main(argv) == 0  # resumes: nothing is run twice
    assert len((out / "trials.jsonl").read_text().splitlines()) == len(rows)
    with pytest.raises(SystemExit):
        main([*argv[:-1], "--trials-per-object", "x"])
    # another trial count remakes the manifest from the seed: the trials both share keep their rows
    assert main([*argv[:-3], "--trials-per-object", "2", *argv[-3:]]) == 0
    grown = [json.loads(line) for line in (out / "trials.jsonl").read_text().splitlines()]
    assert grown[:len(rows)] == rows and len(grown) == 2 * len(rows)
    assert main([*argv, "--stress-seed", "1"]) == 2  # another seed is refused: the rows run are not its trials


def test_stress_refuses_a_level_list_without_a_perturbed_level_before_writing_anything(tmp_path):
    from cnvae_suite.cli import main

    out = tmp_path / "stress"
    base = ["stress", "--run", str(tmp_path / "runs" / "none"), "--methods", "oracle", "--results-dir", str(out), "--no-progress"]
    for levels in ("0", "0,0"):
        assert main([*base, "--levels", levels]) == 2
    assert main([*base, "--levels", "1", "--factors", "no_such_factor"]) == 2
    assert not out.exists()


def test_stress_runs_level_0_itself_when_the_list_leaves_it_out():
    from cnvae_suite.bench.experiments.stress import StressOptions, check_options

    factors, levels = check_options(StressOptions(run="runs/x", factors=("image_noise",), levels=(2, 1)))
    assert factors == ("image_noise",) and levels == (0, 1, 2)


def test_the_summary_names_where_the_oracle_holds_and_a_learned_method_falls():
    from cnvae_suite.bench.report.stress_report import long_table, separation, summary_markdown, summary_table

    def rows(method, factor, level, errors_mm):
        return [{"method": method, "factor": factor, "level": level, "task": "positioning", "success": e < 70,
                 "final_error_m": e / 1000} for e in errors_mm]

    fake = (rows("oracle", "none", 0, [1] * 10) + rows("cnvae", "none", 0, [2] * 10)
            + rows("oracle", "camera_tilt", 4, [1] * 10) + rows("cnvae", "camera_tilt", 4, [2] * 5 + [15] * 5)
            + rows("oracle", "image_noise", 4, [1] * 10) + rows("cnvae", "image_noise", 4, [3] * 10))
    long = long_table(fake, ["camera_tilt", "image_noise"], [0, 4], ["oracle", "cnvae"], 70.0)
    found = {(f["factor"], f["metric"]): f["hits"] for f in separation(long, ["oracle", "cnvae"], 70.0)}
    assert found[("camera_tilt", "10mm")] == [("cnvae", 4, 1.0, 0.5)]
    assert found[("camera_tilt", "20mm")] == [] and found[("image_noise", "5mm")] == []
    text = summary_markdown(long, summary_table(long, 70.0), {"objects": []}, 70.0, ["oracle", "cnvae"])
    assert "| camera_tilt | 10mm | cnvae: L4 (100 / 50) |" in text
    assert "| image_noise | 100 / 100 | 100 / 100 | 100 / 100 | 100 / 100 |" in text
