"""The data set file: what the collector writes is exactly what training reads, and bad files fail clearly."""
from __future__ import annotations

import json

import h5py
import numpy as np
import pytest
from synthetic_data import make_synthetic_dataset, make_synthetic_episodes

from cnvae_suite.data.dataset import (
    ACTION_CONVENTION,
    Episode,
    load_dataset,
    write_dataset,
)
from cnvae_suite.errors import CnvaeError


@pytest.fixture(scope="module")
def small_file(tmp_path_factory):
    path = tmp_path_factory.mktemp("data") / "walks.hdf5"
    names = make_synthetic_dataset(path, n_objects=2, episodes_per_object=3, steps=6, seed=5)
    return path, names


def test_round_trip_keeps_every_array_and_attribute(tmp_path):
    episodes, names = make_synthetic_episodes(n_objects=2, episodes_per_object=2, steps=5, seed=1)
    # hand them over out of object order: the writer sorts demos by object, then episode
    shuffled = [episodes[2], episodes[0], episodes[3], episodes[1]]
    path = tmp_path / "d.hdf5"
    write_dataset(path, shuffled, names, {"env_name": "X", "camera": [64, 64]}, seed=42)
    data = load_dataset(path)
    assert data.episode_keys == ["demo_0", "demo_1", "demo_2", "demo_3"]
    assert data.object_ids.tolist() == [0, 0, 1, 1]
    expected = [episodes[0], episodes[1], episodes[2], episodes[3]]
    for i, episode in enumerate(expected):
        np.testing.assert_array_equal(data.images[i], episode.images)
        np.testing.assert_array_equal(data.object_rel_xy[i], episode.object_rel_xy)
        np.testing.assert_array_equal(data.eef_xy[i], episode.eef_xy)
        np.testing.assert_array_equal(data.actions[i, :-1], episode.actions[:-1])
        assert data.episode_seeds[i] == episode.episode_seed
    assert np.all(data.actions[:, -1] == 0), "the last action leads nowhere and is stored as zero"
    assert data.dones.tolist() == [[0, 0, 0, 0, 1]] * 4
    assert data.images.dtype == np.uint8 and data.images.shape == (4, 5, 64, 64, 3)
    assert data.actions.dtype == np.float32
    assert data.object_names == names
    assert data.attrs["env_args"] == {"env_name": "X", "camera": [64, 64]}
    assert data.attrs["seed"] == 42 and data.attrs["total"] == 20
    assert data.attrs["format_version"] == 1 and data.attrs["image_key"] == "eye_in_hand_image"
    assert data.attrs["action_convention"] == ACTION_CONVENTION
    with h5py.File(path) as h5:
        assert h5["data/demo_2"].attrs["object_name"] == names[1]
        assert h5["data/demo_2"].attrs["num_samples"] == 5
        assert json.loads(h5["data"].attrs["object_names"]) == names
    assert not list(tmp_path.glob("*.tmp")), "no temporary file is left behind"


def test_synthetic_actions_are_the_displacements_that_happened(small_file):
    path, _ = small_file
    data = load_dataset(path)
    step = data.max_step_m
    # actions[t] leads from obs[t] to obs[t+1]: the gripper moves +a * max_step, the object -a * max_step
    moved = data.eef_xy[:, 1:] - data.eef_xy[:, :-1]
    np.testing.assert_allclose(moved, data.actions[:, :-1] * step, atol=1e-6)
    np.testing.assert_allclose(data.object_rel_xy[:, 0], 0.0)  # every walk starts in the target view
    assert np.abs(data.actions).max() <= 1.0


def test_planar_achieved_steps_are_each_steps_gripper_move_in_action_units(small_file):
    data = load_dataset(load_dataset(small_file[0]).path)
    steps = data.achieved_steps()
    assert steps.shape == data.actions.shape and steps.dtype == np.float32
    np.testing.assert_allclose(steps[:, :-1], np.diff(data.eef_xy, axis=1) / data.max_step_m, atol=1e-5)
    assert np.all(steps[:, -1] == 0), "the last frame leads nowhere"


def test_fingerprint_identifies_content(small_file, tmp_path):
    path, names = small_file
    assert load_dataset(path).fingerprint == load_dataset(path).fingerprint
    other = tmp_path / "other.hdf5"
    make_synthetic_dataset(other, n_objects=2, episodes_per_object=3, steps=6, seed=6)
    assert load_dataset(other).fingerprint != load_dataset(path).fingerprint


def test_max_step_m_is_read_from_env_args_or_errors(small_file, tmp_path):
    assert load_dataset(small_file[0]).max_step_m == 0.02
    episodes, names = make_synthetic_episodes(n_objects=1, episodes_per_object=1, steps=3, seed=0)
    path = tmp_path / "no_step.hdf5"
    write_dataset(path, episodes, names, {"env_name": "X"}, seed=0)
    with pytest.raises(CnvaeError, match="max_step_m"):
        load_dataset(path).max_step_m


def test_object_lookup_names_the_known_objects(small_file):
    data = load_dataset(small_file[0])
    assert data.object_id(small_file[1][1]) == 1
    with pytest.raises(CnvaeError, match="red_disc, yellow_box"):
        data.object_id("power_drill")


@pytest.mark.parametrize("content", [b"", b"not an hdf5 file at all", b"\x89HDF\r\n\x1a\n" + b"\0" * 40])
def test_non_hdf5_or_empty_file_is_a_clear_error(tmp_path, content):
    path = tmp_path / "bad.hdf5"
    path.write_bytes(content)
    with pytest.raises(CnvaeError, match="bad.hdf5"):
        load_dataset(path)


def test_missing_and_truncated_files_are_clear_errors(small_file, tmp_path):
    with pytest.raises(CnvaeError, match="does not exist"):
        load_dataset(tmp_path / "nope.hdf5")
    whole = small_file[0].read_bytes()
    cut = tmp_path / "cut.hdf5"
    cut.write_bytes(whole[: len(whole) // 2])
    with pytest.raises(CnvaeError, match="cut.hdf5"):
        load_dataset(cut)


def _copy(small_file, tmp_path):
    path = tmp_path / "copy.hdf5"
    path.write_bytes(small_file[0].read_bytes())
    return path


def test_missing_key_is_named(small_file, tmp_path):
    path = _copy(small_file, tmp_path)
    with h5py.File(path, "a") as h5:
        del h5["data/demo_1/obs/object_rel_xy"]
    with pytest.raises(CnvaeError, match="missing 'obs/object_rel_xy'"):
        load_dataset(path)


def test_wrong_dtype_is_named(small_file, tmp_path):
    path = _copy(small_file, tmp_path)
    with h5py.File(path, "a") as h5:
        images = h5["data/demo_0/obs/eye_in_hand_image"][()]
        del h5["data/demo_0/obs/eye_in_hand_image"]
        h5["data/demo_0/obs/eye_in_hand_image"] = images.astype(np.float32) / 255
    with pytest.raises(CnvaeError, match="dtype float32, expected uint8"):
        load_dataset(path)


def test_unequal_episode_lengths_are_refused(tmp_path):
    episodes, names = make_synthetic_episodes(n_objects=1, episodes_per_object=2, steps=5, seed=2)
    short, _ = make_synthetic_episodes(n_objects=1, episodes_per_object=1, steps=4, seed=3)
    path = tmp_path / "ragged.hdf5"
    write_dataset(path, episodes + short, names, {}, seed=0)
    with pytest.raises(CnvaeError, match="same length"):
        load_dataset(path)


def test_missing_data_attribute_is_named(small_file, tmp_path):
    path = _copy(small_file, tmp_path)
    with h5py.File(path, "a") as h5:
        del h5["data"].attrs["object_names"]
    with pytest.raises(CnvaeError, match="object_names"):
        load_dataset(path)


def _episode(**changes) -> Episode:
    fields = dict(
        images=np.zeros((3, 64, 64, 3), np.uint8),
        actions=np.zeros((3, 2), np.float32),
        eef_xy=np.zeros((3, 2), np.float32),
        object_rel_xy=np.zeros((3, 2), np.float32),
        object_id=0,
        episode_seed=0,
    )
    fields.update(changes)
    return Episode(**fields)


@pytest.mark.parametrize(
    "changes, message",
    [
        (dict(images=np.zeros((3, 64, 64, 3), np.float32)), "uint8"),
        (dict(images=np.zeros((1, 64, 64, 3), np.uint8)), "at least 2 frames"),
        (dict(actions=np.full((3, 2), 2.0, np.float32)), r"\[-1, 1\]"),
        (dict(eef_xy=np.zeros((3, 3), np.float32)), "eef_xy must have shape"),
        (dict(object_rel_xy=np.full((3, 2), np.nan, np.float32)), "NaN"),
        (dict(object_id=4), "object_id 4"),
    ],
)
def test_writer_refuses_bad_episodes(tmp_path, changes, message):
    path = tmp_path / "w.hdf5"
    with pytest.raises(CnvaeError, match=message):
        write_dataset(path, [_episode(**changes)], ["a", "b"], {}, seed=0)
    assert not path.exists(), "a failed write leaves no file"


def test_writer_refuses_bad_object_names(tmp_path):
    with pytest.raises(CnvaeError, match="distinct"):
        write_dataset(tmp_path / "w.hdf5", [_episode()], ["a", "a"], {}, seed=0)
