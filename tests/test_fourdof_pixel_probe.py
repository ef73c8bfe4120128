"""research/fourdof_pixel_probe.py: a supervised CNN's |r| per axis on a run's 4-DoF test walks."""
from __future__ import annotations

import importlib.util
from pathlib import Path

import pytest
from test_4dof import POSE_4DOF_ENV_ARGS, synthetic_4dof_episodes

from cnvae_suite.data.dataset import write_dataset
from cnvae_suite.errors import CnvaeError

ROOT = Path(__file__).resolve().parents[1]
_spec = importlib.util.spec_from_file_location("fourdof_pixel_probe", ROOT / "research" / "fourdof_pixel_probe.py")
probe = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(probe)


def write_run(run_dir: Path, test_names: list[str] | None = None) -> Path:
    """A run folder with synthetic 4-DoF training walks (seed 0) and test walks of another seed
    (under `test_names` instead of the training walks' object names when given)."""
    run_dir.mkdir()
    train, names = synthetic_4dof_episodes(n_episodes=12, steps=15, seed=0)
    write_dataset(run_dir / "data_4dof.hdf5", train, names, POSE_4DOF_ENV_ARGS, 0)
    test, _ = synthetic_4dof_episodes(n_episodes=3, steps=15, seed=1)
    write_dataset(run_dir / "data_4dof_test.hdf5", test, test_names or names, POSE_4DOF_ENV_ARGS, 1)
    return run_dir


def test_the_probe_reads_every_axis_of_walks_it_never_trained_on(tmp_path):
    record = probe.probe_run(write_run(tmp_path / "run"), epochs=40, seed=0)  # z is the last axis it learns
    assert record["train_frames"] == 2 * 12 * 15 and record["test_frames"] == 2 * 3 * 15 and record["test_seed"] == 1
    assert min(record["final"]["abs_r"].values()) > 0.9, record["final"]["abs_r"]
    assert set(record["final"]["abs_r_z_per_object"]) == {"red_bar", "blue_bar"}
    assert set(record["every_10_epochs"]) == {10, 20, 30, 40}


def test_test_walks_of_an_object_the_probe_never_saw_are_refused(tmp_path):
    run_dir = write_run(tmp_path / "run", test_names=["red_bar", "green_bar"])
    with pytest.raises(CnvaeError, match="green_bar"):
        probe.probe_run(run_dir, epochs=1, seed=0)


def test_condition_planes_give_the_convs_the_object_and_are_recorded(tmp_path):
    import torch

    images, ids = torch.rand(1, 3, 64, 64).expand(2, -1, -1, -1), torch.tensor([0, 1])
    differences = {}
    for planes in (False, True):
        torch.manual_seed(0)
        model = probe.ConditionedProbe(64, 2, condition_planes=planes)
        with torch.no_grad():
            model.head[0].weight[:, -2:] = 0  # the head no longer reads the one-hot
            out = model(images, ids)
        differences[planes] = (out[0] - out[1]).abs().max().item()
    assert differences[False] < 1e-6 < 1e-4 < differences[True]
    record = probe.probe_run(write_run(tmp_path / "run"), epochs=1, seed=0, condition="planes")
    assert record["condition"] == "planes" and set(record["every_10_epochs"]) == {1}


def test_the_doubled_yaw_is_read_back_as_an_angle_and_its_misses_are_kept(tmp_path):
    import torch

    labels = torch.tensor([[0.1, -0.2, 0.3, 0.4], [0.0, 0.0, 0.0, -0.7]])
    mask = torch.tensor([[1.0, 1.0, 1.0, 1.0], [1.0, 1.0, 1.0, 0.0]])
    outputs, loss_mask = probe.targets(labels, mask, "doubled", 2.0)
    assert outputs.shape == (2, 5) and loss_mask[1].tolist() == [1, 1, 1, 0, 0]
    assert torch.allclose(probe.pose_reading(outputs, "doubled", 2.0), labels, atol=1e-6)
    # a reading of 89 degrees for -89 misses by 2 (mod 180), one of 30 for 0 by 30
    with pytest.raises(CnvaeError, match="'sine'"):
        probe.ConditionedProbe(64, 2, yaw="sine")
    record = probe.probe_run(write_run(tmp_path / "run"), epochs=40, seed=0, yaw="doubled")
    assert record["yaw"] == "doubled" and min(record["final"]["abs_r"].values()) > 0.9, record["final"]["abs_r"]
    assert record["final"]["yaw_misses"]["rms_error_deg_mod_180"] < 15, record["final"]["yaw_misses"]
