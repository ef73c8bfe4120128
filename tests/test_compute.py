"""Precision follows torch's kernels, not the chip; the device option is honoured and recorded."""
from __future__ import annotations

import dataclasses
import json
import os
import subprocess
import sys

import pytest
import torch
from synthetic_data import make_synthetic_dataset

from cnvae_suite.errors import CnvaeError
from cnvae_suite.world_model.checkpoint import load_world_model, read_checkpoint
from cnvae_suite.world_model.compute import resolve_device, resolve_precision
from cnvae_suite.world_model.config import TrainConfig
from cnvae_suite.world_model.training import train

AVX2_CAP = {"ATEN_CPU_CAPABILITY": "avx2", "ONEDNN_MAX_CPU_ISA": "AVX2"}
PROBE = ("import json; from cnvae_suite.world_model.config import TrainConfig; "
         "print(json.dumps(TrainConfig().compute()))")


def test_under_the_avx2_cap_the_default_trains_in_fp32():
    """A chip with AVX512-BF16 whose torch runs AVX2 kernels emulates bf16 (many times slower): auto picks fp32."""
    done = subprocess.run([sys.executable, "-c", PROBE], env={**os.environ, **AVX2_CAP}, capture_output=True, text=True,
                          check=True)
    assert json.loads(done.stdout.strip().splitlines()[-1]) == ["cpu", "fp32"]


def test_auto_precision_is_fp32_on_cuda_and_explicit_values_are_kept():
    assert resolve_precision("auto", "cuda") == "fp32"
    assert resolve_precision("fp32", "cpu") == "fp32" and resolve_precision("bf16", "cpu") == "bf16"
    with pytest.raises(CnvaeError, match="allowed: auto, fp32, bf16"):
        resolve_precision("fp16", "cpu")


def test_auto_device_is_cuda_only_where_torch_sees_one():
    assert resolve_device("auto") == ("cuda" if torch.cuda.is_available() else "cpu")
    assert resolve_device("cpu") == "cpu"
    with pytest.raises(CnvaeError, match="allowed: auto, cpu, cuda"):
        resolve_device("tpu")


@pytest.mark.skipif(torch.cuda.is_available(), reason="this machine has a CUDA device")
def test_cuda_without_a_gpu_is_refused_in_one_line():
    with pytest.raises(CnvaeError, match="sees no CUDA device"):
        resolve_device("cuda")


def test_the_checkpoint_records_device_and_precision_and_cpu_equals_auto_here(tmp_path):
    data = tmp_path / "tiny.hdf5"
    make_synthetic_dataset(data, n_objects=2, episodes_per_object=3, steps=5, seed=3)
    config = TrainConfig(epochs=1, batch_size=2, num_threads=1, holdout_fraction=0.34, precision="fp32")
    paths = {device: train(dataclasses.replace(config, device=device), data, tmp_path / device, progress=False)
             for device in ("cpu", "auto")}
    records = {device: read_checkpoint(path) for device, path in paths.items()}
    expected = "cuda" if torch.cuda.is_available() else "cpu"
    assert records["cpu"]["compute"]["device"] == "cpu" and records["auto"]["compute"]["device"] == expected
    assert records["cpu"]["compute"]["precision"] == "fp32"
    if expected == "cpu":  # the same code path: the same weights
        for name, tensor in records["cpu"]["model_state"].items():
            assert torch.equal(tensor, records["auto"]["model_state"][name]), name
    model = load_world_model(paths["auto"], device="cpu")
    assert model.model.device.type == "cpu"
