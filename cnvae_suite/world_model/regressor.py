"""The supervised baseline's model (`regressor`): a CNN that reads the object's position off one image.

What pixels give when labels are available: the world model's encoder (the same four strided
convolutions) with a linear head, trained by mean squared error to predict the data set's
``object_rel_xy`` (the object relative to the pre-grasp point, m) from each frame, on the same
episodes the world models train on (the last ``holdout_fraction`` of each object's held out).
With ``augment`` every batch passes through world_model/augment.py first (seeded). Training is
seeded and runs on one torch thread; the checkpoint holds the config, the weights, the held-out
error and the data set's env record.
"""
from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch
from torch import nn
from tqdm import tqdm

from cnvae_suite.data.dataset import SequenceDataset
from cnvae_suite.errors import CnvaeError
from cnvae_suite.io_utils import atomic_path
from cnvae_suite.world_model.augment import augment_images
from cnvae_suite.world_model.checkpoint import read_checkpoint
from cnvae_suite.world_model.compute import resolve_device
from cnvae_suite.world_model.model import ENCODER_CHANNELS, preprocess_images
from cnvae_suite.world_model.training import split_episodes

REGRESSOR_FORMAT = "cnvae-suite regressor"
LABEL_SCALE_M = 0.05  # labels are learned in units of 5 cm


@dataclass(frozen=True)
class RegressorConfig:
    """How a regressor trains."""

    epochs: int = 30
    batch_size: int = 64
    learning_rate: float = 1e-3
    seed: int = 0
    holdout_fraction: float = 0.1
    augment: int = 0  # augmentation level (world_model/augment.py); 0 = off


class PoseRegressor(nn.Module):
    """(B, 3, H, W) images in [-0.5, 0.5] -> (B, 2) object_rel_xy in units of LABEL_SCALE_M."""

    def __init__(self, image_size: tuple[int, int]):
        super().__init__()
        layers: list[nn.Module] = []
        channels_in, (height, width) = 3, image_size
        for channels in ENCODER_CHANNELS:
            layers += [nn.Conv2d(channels_in, channels, kernel_size=4, stride=2), nn.ReLU()]
            channels_in, height, width = channels, (height - 4) // 2 + 1, (width - 4) // 2 + 1
        self.features = nn.Sequential(*layers, nn.Flatten())
        self.head = nn.Linear(ENCODER_CHANNELS[-1] * height * width, 2)

    def forward(self, images: torch.Tensor) -> torch.Tensor:
        return self.head(self.features(images))


class Regressor:
    """A trained regressor: `predict(images_uint8)` -> (B, 2) object_rel_xy in metres."""

    def __init__(self, path: Path, network: PoseRegressor, record: dict):
        self.path, self.network, self.record = path, network.eval(), record

    def predict(self, images_uint8: np.ndarray) -> np.ndarray:
        with torch.no_grad():
            images = preprocess_images(torch.from_numpy(np.ascontiguousarray(images_uint8)), dequantise=False)
            device = next(self.network.parameters()).device
            return self.network(images.to(device)).cpu().numpy().astype(np.float64) * LABEL_SCALE_M


def train_regressor(config: RegressorConfig, dataset: SequenceDataset, out_path: str | Path, progress: bool = True) -> Path:
    """Train on the (loaded) data set and write the checkpoint atomically at `out_path`; returns the path."""
    if config.epochs < 1 or config.batch_size < 1:
        raise CnvaeError(f"epochs {config.epochs} and batch size {config.batch_size} must be >= 1")
    torch.set_num_threads(1)
    torch.manual_seed(config.seed)
    generator = torch.Generator().manual_seed(config.seed)
    shuffle = np.random.default_rng(config.seed)
    train_keys, heldout_keys = split_episodes(dataset, dataset.object_names, config.holdout_fraction)
    images, labels = _frames(dataset, train_keys)
    network = PoseRegressor(dataset.image_size)
    optimiser = torch.optim.Adam(network.parameters(), lr=config.learning_rate)
    for _ in tqdm(range(config.epochs), desc="regressor epochs", unit="epoch", disable=not progress):
        order = shuffle.permutation(len(images))
        for start in range(0, len(order), config.batch_size):
            batch = order[start:start + config.batch_size]
            x = preprocess_images(torch.from_numpy(images[batch]), dequantise=False)
            if config.augment:
                x = augment_images(x, generator, level=config.augment)
            loss = nn.functional.mse_loss(network(x), torch.from_numpy(labels[batch]))
            optimiser.zero_grad()
            loss.backward()
            optimiser.step()
    held_images, held_labels = _frames(dataset, heldout_keys)
    trained = Regressor(Path(out_path), network, {})
    errors_mm = 1000.0 * LABEL_SCALE_M * np.linalg.norm(trained.predict(held_images) / LABEL_SCALE_M - held_labels, axis=1)
    record = {"format": REGRESSOR_FORMAT, "config": dataclasses.asdict(config), "image_size": list(dataset.image_size),
              "state_dict": network.state_dict(), "env_meta": dataset.env_meta, "data": str(dataset.path),
              "data_fingerprint": dataset.fingerprint, "heldout_error_mm_mean": float(errors_mm.mean()),
              "heldout_frames": int(len(errors_mm))}
    with atomic_path(out_path) as tmp:
        torch.save(record, tmp)
    print(f"[regressor] held-out error {errors_mm.mean():.2f} mm over {len(errors_mm)} frames -> {out_path}")
    return Path(out_path)


def load_regressor(path: str | Path, device: str = "cpu") -> Regressor:
    """A regressor written by :func:`train_regressor`, on `device` (auto, cpu, cuda); a one-line CnvaeError for anything else."""
    record = read_checkpoint(path, formats=(REGRESSOR_FORMAT,))
    network = PoseRegressor(tuple(record["image_size"]))
    network.load_state_dict(record["state_dict"])
    network.to(resolve_device(device))
    return Regressor(Path(path), network, {k: v for k, v in record.items() if k != "state_dict"})


def _frames(dataset, keys: list[str]) -> tuple[np.ndarray, np.ndarray]:
    """(frames (F, H, W, 3) uint8, labels (F, 2) float32 in units of LABEL_SCALE_M) of the episodes `keys`."""
    index = dataset.episode_indices(keys)
    images = dataset.images[index].reshape(-1, *dataset.images.shape[2:])
    labels = (dataset.object_rel_xy[index].reshape(-1, 2) / LABEL_SCALE_M).astype(np.float32)
    return np.ascontiguousarray(images), labels
