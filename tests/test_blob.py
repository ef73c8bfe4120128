"""The `blob` baseline: classical visual servoing fitted on a data set, with no learning."""
from __future__ import annotations

import numpy as np
import pytest
import robosuite.macros as macros
from synthetic_data import SYNTHETIC_OBJECTS, make_synthetic_dataset, render_frames

from cnvae_suite.bench.engine.methods import MethodContext, resolve_method
from cnvae_suite.data.dataset import load_dataset
from cnvae_suite.errors import CnvaeError
from cnvae_suite.policies.blob import BlobModel, BlobPolicy, blob_centroid, fit_blob, save_blob

METRES_PER_PIXEL = 0.006  # synthetic_data's default
MAX_STEP_M = 0.02
START_PX = np.array([0.4 * 64, 0.5 * 64])  # the target view's object centre in synthetic_data


@pytest.fixture(scope="module")
def fitted(tmp_path_factory):
    path = tmp_path_factory.mktemp("blob") / "data.hdf5"
    names = make_synthetic_dataset(path, n_objects=2, episodes_per_object=10)
    return fit_blob(load_dataset(path)), names


def frame_at(rel_xy, object_index: int = 0, scale: float = 1.0) -> np.ndarray:
    """A synthetic frame with the object at `rel_xy` (m) from the pre-grasp point; `scale` dims the light."""
    name, colour, shape, size = SYNTHETIC_OBJECTS[object_index]
    centre = START_PX + np.array([-rel_xy[1], rel_xy[0]]) / METRES_PER_PIXEL
    image = render_frames(centre[None], colour, shape, size, 64, np.random.default_rng(0))[0]
    return np.clip(image.astype(float) * scale, 0, 255).astype(np.uint8)


def obs_of(image: np.ndarray) -> dict:
    """An observation holding `image` in robosuite's image convention."""
    return {"robot0_eye_in_hand_image": image[::-1] if macros.IMAGE_CONVENTION == "opengl" else image}


def test_the_fit_finds_the_image_jacobian_the_goal_pixels_and_leaves_the_fingers_out(fitted):
    model, names = fitted
    # synthetic_data: the gripper moves +x -> the object's column -1/mpp per metre; +y -> its row +1/mpp
    expected = np.array([[0.0, 1.0], [-1.0, 0.0]]) / METRES_PER_PIXEL
    assert np.allclose(model.jacobian_px_per_m, expected, atol=8.0), model.jacobian_px_per_m
    assert set(model.goal_px) == set(names)
    for goal in model.goal_px.values():
        assert np.allclose(goal, START_PX, atol=0.6)
    assert len(model.static_pixels) > 50 and model.fit["motion_r2"] > 0.95  # the grey fingers, fixed in view


def test_the_policy_commands_the_move_that_brings_the_object_to_its_goal(fitted):
    model, names = fitted
    policy = BlobPolicy(model, model.goal_of(names[0], "per_object"), MAX_STEP_M)
    for rel in ([0.012, -0.006], [-0.03, 0.02], [0.0, 0.0]):
        action = policy(obs_of(frame_at(rel)))
        commanded_m = action * MAX_STEP_M
        if np.linalg.norm(rel) <= MAX_STEP_M:  # inside one step: the command is the move itself
            assert np.allclose(commanded_m, rel, atol=0.0015), (rel, commanded_m)
        else:  # beyond: clipped into the action box, pointing at the object
            assert np.dot(commanded_m, rel) / (np.linalg.norm(commanded_m) * np.linalg.norm(rel)) > 0.98
    assert policy.done(obs_of(frame_at([0.0, 0.0])))


def test_segmenting_against_each_image_s_own_table_holds_under_a_darker_light(fitted):
    model, _ = fitted
    bright = blob_centroid(frame_at([0.01, 0.01]), model.chroma_threshold, model.brightness_threshold, model.static_pixels)
    dark = blob_centroid(frame_at([0.01, 0.01], scale=0.6), model.chroma_threshold, model.brightness_threshold,
                         model.static_pixels)
    assert np.allclose(bright, dark, atol=0.5)


def test_one_goal_is_the_mean_goal_and_an_unknown_condition_is_named(fitted):
    model, names = fitted
    assert np.allclose(model.goal_of("anything", "one_goal"), np.mean(list(model.goal_px.values()), axis=0))
    with pytest.raises(CnvaeError, match="no goal pixel for 'mug'"):
        model.goal_of("mug", "per_object")


def test_the_registered_method_reads_the_saved_model(fitted, tmp_path):
    model, names = fitted
    path = save_blob(model, tmp_path / "blob.json")
    assert BlobModel.load(path).jacobian_px_per_m.tolist() == model.jacobian_px_per_m.tolist()
    for ref, goal in (("blob", model.goal_px[names[1]]), ("blob.one_goal", model.goal_of(names[1], "one_goal"))):
        method = resolve_method(ref)
        assert method.needs_artifact and method.uses_camera
        policy = method.factory(MethodContext(object_name=names[1], condition=names[1], artifact=str(path),
                                              max_step_m=MAX_STEP_M))
        assert np.allclose(policy.goal_px, goal)
    (tmp_path / "bad.json").write_text("{not json")
    with pytest.raises(CnvaeError, match="bad.json cannot be read"):
        BlobModel.load(tmp_path / "bad.json")
