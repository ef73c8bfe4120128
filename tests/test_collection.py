"""Random-walk collection: the HDF5 round trip, seeding, resume after an interruption, bad input."""
from __future__ import annotations

import h5py
import numpy as np
import pytest
from conftest import needs_ycb

import cnvae_suite.data.collection as collection
from cnvae_suite.data.collection import CollectionConfig, collect, shard_dir_for
from cnvae_suite.data.dataset import load_dataset
from cnvae_suite.errors import CnvaeError

pytestmark = needs_ycb

SMALL = dict(objects=("tomato_soup_can", "cracker_box"), episodes_per_object=2, steps_per_episode=5, seed=3)


def test_hdf5_round_trip_has_the_expected_shapes_and_dtypes(tmp_path):
    path = collect(tmp_path / "data.hdf5", CollectionConfig(**SMALL), progress=False)
    data = load_dataset(path)
    assert data.images.shape == (4, 5, 64, 64, 3) and data.images.dtype == np.uint8
    assert data.actions.shape == (4, 5, 2) and np.all(np.abs(data.actions) <= 1)
    assert np.all(data.actions[:, -1] == 0)
    assert list(data.object_names) == list(SMALL["objects"])
    # Every episode starts at the target view and the walk stays near it.
    assert np.all(np.linalg.norm(data.object_rel_xy[:, 0], axis=-1) < 1e-3)
    assert np.all(np.linalg.norm(data.object_rel_xy, axis=-1) < 0.14)
    with h5py.File(path) as h5:
        assert h5["data"].attrs["seed"] == 3
        assert h5["data/demo_0/obs/eye_in_hand_image"].dtype == np.uint8
    assert not shard_dir_for(path).exists()


def interrupted_collection(path, config, episodes, monkeypatch) -> list:
    """Collect `path` until the walk after `episodes` raises KeyboardInterrupt; the shards left behind."""
    original = collection.random_walk_episode
    calls = {"n": 0}

    def dies_after(*args, **kwargs):
        calls["n"] += 1
        if calls["n"] > episodes:
            raise KeyboardInterrupt
        return original(*args, **kwargs)

    monkeypatch.setattr(collection, "random_walk_episode", dies_after)
    with pytest.raises(KeyboardInterrupt):
        collect(path, config, progress=False)
    monkeypatch.setattr(collection, "random_walk_episode", original)
    assert not path.exists()
    return list(shard_dir_for(path).glob("*.npz"))


def test_same_seed_same_content_and_resume_loses_nothing(tmp_path, monkeypatch):
    first = load_dataset(collect(tmp_path / "a.hdf5", CollectionConfig(**SMALL), progress=False))
    assert len(interrupted_collection(tmp_path / "b.hdf5", CollectionConfig(**SMALL), 2, monkeypatch)) == 2
    # A worker killed mid-write (SIGKILL skips atomic_path's cleanup) leaves its temporary file.
    torn = shard_dir_for(tmp_path / "b.hdf5") / ".tomato_soup_can__0001__7.npz.abc123.tmp"
    torn.write_bytes(b"half an episode")
    resumed = load_dataset(collect(tmp_path / "b.hdf5", CollectionConfig(**SMALL), progress=False))
    assert resumed.fingerprint == first.fingerprint and not shard_dir_for(tmp_path / "b.hdf5").exists()
    other = load_dataset(collect(tmp_path / "c.hdf5", CollectionConfig(**{**SMALL, "seed": 4}), progress=False))
    assert other.fingerprint != first.fingerprint


def test_a_resume_with_other_walk_parameters_takes_none_of_the_old_episodes(tmp_path, monkeypatch):
    one = dict(SMALL, objects=("tomato_soup_can",))
    calmer = CollectionConfig(**one, action_scale=0.5)  # every action of a walk differs
    fresh = load_dataset(collect(tmp_path / "fresh.hdf5", calmer, progress=False))
    # One episode walked with the default action scale is left behind.
    assert len(interrupted_collection(tmp_path / "b.hdf5", CollectionConfig(**one), 1, monkeypatch)) == 1
    resumed = load_dataset(collect(tmp_path / "b.hdf5", calmer, progress=False))
    assert resumed.fingerprint == fresh.fingerprint and not shard_dir_for(tmp_path / "b.hdf5").exists()


BLOCK = """
[objects.block]
display_name = "Block"
kind = "primitive"
shape = "box"
size_m = [0.03, 0.03, 0.03]
rgba = [{colour}]
mass_kg = 0.1
"""


def test_a_resume_after_the_users_object_was_edited_takes_none_of_its_old_episodes(tmp_path, monkeypatch):
    spec = tmp_path / "objects.toml"
    spec.write_text(BLOCK.format(colour="0.9, 0.1, 0.1"))
    config = CollectionConfig(objects=("block",), episodes_per_object=2, steps_per_episode=4, seed=3, objects_file=(str(spec),))
    # One episode of the red block is left behind; then the user makes it blue.
    assert len(interrupted_collection(tmp_path / "b.hdf5", config, 1, monkeypatch)) == 1
    spec.write_text(BLOCK.format(colour="0.1, 0.1, 0.9"))
    resumed = load_dataset(collect(tmp_path / "b.hdf5", config, progress=False))
    fresh = load_dataset(collect(tmp_path / "fresh.hdf5", config, progress=False))
    assert resumed.fingerprint == fresh.fingerprint
    first_frame = resumed.images[:, 0].reshape(-1, 3).astype(int)
    assert not np.any((first_frame[:, 0] > 150) & (first_frame[:, 2] < 80)), "no red block is left in the data set"


def test_two_workers_write_the_same_data_set_as_one(tmp_path):
    serial = collect(tmp_path / "serial.hdf5", CollectionConfig(**SMALL), progress=False, workers=1)
    parallel = collect(tmp_path / "parallel.hdf5", CollectionConfig(**SMALL), progress=False, workers=2)
    one, two = load_dataset(serial), load_dataset(parallel)
    assert one.fingerprint == two.fingerprint
    assert one.attrs["env_args"] == two.attrs["env_args"]
    assert "object" not in one.attrs["env_args"]["env_kwargs"] and one.max_step_m == 0.02
    with pytest.raises(CnvaeError, match="workers"):
        collect(tmp_path / "x.hdf5", CollectionConfig(**SMALL), progress=False, workers=0)


@pytest.mark.parametrize("field, value", [("episodes_per_object", 0), ("steps_per_episode", 1), ("image_size", 50)])
def test_bad_collection_sizes_fail_clearly(tmp_path, field, value):
    with pytest.raises(CnvaeError, match=field):
        collect(tmp_path / "x.hdf5", CollectionConfig(**{**SMALL, field: value}), progress=False)
