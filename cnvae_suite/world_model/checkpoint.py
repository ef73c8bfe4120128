"""Checkpoints of a training run and the trained world model the controller uses.

`load_world_model(path)` returns a `WorldModel`, the inference-only view: encoder means, decoding,
goal latents and the latent-to-action map that `fit.fit_world_model` stored after training.
"""
from __future__ import annotations

import os
from pathlib import Path
from typing import TYPE_CHECKING, Sequence

import numpy as np

from cnvae_suite.errors import CnvaeError
from cnvae_suite.io_utils import atomic_path
from cnvae_suite.world_model.conditions import one_hot_conditions
from cnvae_suite.world_model.compute import resolve_device
from cnvae_suite.world_model.config import TrainConfig, build_model

if TYPE_CHECKING:
    import torch

    from cnvae_suite.data.dataset import SequenceDataset
    from cnvae_suite.world_model.model import NewtonianVAE

CHECKPOINT_NAME = "checkpoint.pt"
CHECKPOINT_FORMAT = "cnvae-suite-checkpoint"
CHECKPOINT_VERSION = 1
# Where x_goal comes from (WorldModel.goal_latent): "per_object", the encoding of that object's own
# start frames (an unseen object: its condition's); "one_goal", one goal for every object, the mean
# over the training objects of their start-frame encodings (shared/docs/findings.md: per-object goals hand
# the NewtonianVAE the object's identity).
GOAL_PROTOCOLS = ("per_object", "one_goal")


def read_checkpoint(path: str | os.PathLike, formats: tuple[str, ...] = (CHECKPOINT_FORMAT,)) -> dict:
    """The checkpoint dict at `path`; CnvaeError if missing, truncated or not of one of `formats`
    (a world model by default; the regressor baseline's too where asked)."""
    import torch

    path = Path(path)
    if not path.is_file():
        raise CnvaeError(f"checkpoint {path} does not exist")
    try:
        # weights_only: a checkpoint is data, never code to run
        checkpoint = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as exc:  # torch raises many types for a damaged zip/pickle
        raise CnvaeError(f"checkpoint {path} {_load_failure(path, exc)}") from None
    damaged = _checksum_failure(path)  # torch's reader does not check the archive's checksums
    if damaged is not None:
        raise CnvaeError(f"checkpoint {path} {damaged}")
    if not isinstance(checkpoint, dict) or checkpoint.get("format") not in formats:
        raise CnvaeError(f"checkpoint {path} is not a cnvae-suite checkpoint")
    if checkpoint["format"] == CHECKPOINT_FORMAT and checkpoint.get("format_version") != CHECKPOINT_VERSION:
        raise CnvaeError(f"checkpoint {path} has format_version {checkpoint.get('format_version')}, this code reads {CHECKPOINT_VERSION}")
    return checkpoint


def _load_failure(path: Path, exc: Exception) -> str:
    """What is wrong with a file torch's safe loader refused, in our words: torch's own message
    advises turning the safe loader off, which is never the fix for a damaged or foreign file."""
    import pickle
    import zipfile

    with open(path, "rb") as handle:
        head = handle.read(4)
    if head != b"PK\x03\x04":
        return "is not a torch checkpoint (not a torch zip archive); point at the checkpoint.pt a training run wrote"
    if "Weights only load failed" in str(exc) or isinstance(exc, pickle.UnpicklingError):
        return ("holds Python objects beyond tensors and plain data, so it is not a cnvae-suite checkpoint; "
                "it was not loaded, since loading it would run code from the file")
    try:
        damaged = _checksum_failure(path)
    except (zipfile.BadZipFile, OSError, EOFError):
        return "is truncated or damaged (its zip archive is incomplete); train it again, or resume its training run"
    return damaged or f"could not be read ({type(exc).__name__}); train it again, or resume its training run"


def _checksum_failure(path: Path) -> str | None:
    """What is wrong with the zip archive at ``path`` if an entry fails its CRC, else None."""
    import zipfile

    with zipfile.ZipFile(path) as archive:
        damaged = archive.testzip()
    return None if damaged is None else f"is damaged (its entry {damaged} fails its checksum); train it again, or resume its training run"


def write_checkpoint(path: Path, checkpoint: dict) -> None:
    import torch

    with atomic_path(path) as tmp:
        torch.save(checkpoint, tmp)


def model_from_checkpoint(checkpoint: dict, path: str | os.PathLike) -> "NewtonianVAE":
    """Rebuild the model and load its weights; one-line CnvaeError on any shape mismatch."""
    config = TrainConfig.from_dict(checkpoint["config"])
    model = build_model(config, tuple(checkpoint["image_size"]), int(checkpoint["condition_size"]), int(checkpoint["action_size"]))
    try:
        model.load_state_dict(checkpoint["model_state"])
    except RuntimeError as exc:
        mismatch = [line.strip() for line in str(exc).splitlines() if "size mismatch" in line or "Missing" in line]
        detail = mismatch[0] if mismatch else str(exc).splitlines()[0]
        raise CnvaeError(
            f"checkpoint {path} does not fit a model with condition size {checkpoint['condition_size']} "
            f"and latent size {config.latent_size}: {detail}"
        ) from None
    return model


# -- the trained world model ----------------------------------------------------------------------
class WorldModel:
    """A trained (C)NVAE for inference: encoder means, decoding, goal latents, latent-to-action map."""

    def __init__(self, model: "NewtonianVAE", checkpoint: dict, path: Path):
        self.path = path
        self.model = model.eval()
        self.config = TrainConfig.from_dict(checkpoint["config"])
        self.object_names: list[str] = list(checkpoint["object_names"])
        self.condition_size: int = int(checkpoint["condition_size"])
        self.image_size: tuple[int, int] = tuple(int(v) for v in checkpoint["image_size"])
        self.latent_size: int = self.config.latent_size
        self.epoch: int = int(checkpoint["epoch"])
        self.dataset_fingerprint: str = checkpoint["dataset"]["fingerprint"]
        self.train_keys: list[str] = list(checkpoint["train_keys"])
        self.heldout_keys: list[str] = list(checkpoint["heldout_keys"])
        self.history: list[dict] = list(checkpoint["history"])
        fit = checkpoint.get("fit") or {}
        self.fitted = bool(fit)
        self.early_stop: dict | None = checkpoint.get("early_stop")  # {"epoch", "reason"} when training stopped on a plateau
        self.goal_latents: dict[str, np.ndarray] = {k: np.asarray(v, dtype=np.float32) for k, v in fit.get("goal_latents", {}).items()}
        # Checkpoints from before one_goal was stored: the same equal-weight mean of the goals.
        one_goal = fit.get("one_goal_latent")
        if one_goal is None and self.goal_latents:
            one_goal = np.mean(list(self.goal_latents.values()), axis=0)
        self.one_goal_latent: np.ndarray | None = None if one_goal is None else np.asarray(one_goal, dtype=np.float32)
        self.latent_to_action: np.ndarray | None = np.asarray(fit["latent_to_action"], dtype=np.float32) if fit else None
        self.latent_range: np.ndarray | None = np.asarray(fit["latent_range"], dtype=np.float32) if fit else None
        self.background: np.ndarray | None = fit["background"].numpy() if fit else None
        self.reference_colours: dict[str, np.ndarray] = {k: np.asarray(v, dtype=np.float32) for k, v in fit.get("reference_colours", {}).items()}
        self.object_areas: dict[str, float] = dict(fit.get("object_areas", {}))
        self.fit_stats: dict = dict(fit.get("stats", {}))
        # The env the training data came from ({"env_name", "env_kwargs"}); None in older checkpoints.
        self.env_meta: dict | None = checkpoint.get("env_meta")

    @property
    def finished(self) -> bool:
        """Training ended (all epochs, or a plateau) and the controller's fit is stored."""
        return self.fitted and (self.epoch >= self.config.epochs or self.early_stop is not None)

    @property
    def is_conditional(self) -> bool:
        return self.condition_size > 0

    def __repr__(self) -> str:
        kind = "CNVAE" if self.is_conditional else "NVAE"
        return f"WorldModel({kind}, {len(self.object_names)} objects, latent {self.latent_size}, epoch {self.epoch}, {self.path})"

    def _check_object(self, object_name: str) -> str:
        if object_name not in self.object_names:
            raise CnvaeError(
                f"object {object_name!r} is not known to checkpoint {self.path} (known: {', '.join(self.object_names)})"
            )
        return object_name

    def _names(self, object_names: Sequence[str] | str | None, count: int, needed: bool) -> list[str] | None:
        if object_names is None:
            if needed and self.is_conditional:
                raise CnvaeError(f"the CNVAE in {self.path} needs an object name per image (known: {', '.join(self.object_names)})")
            return None
        names = [object_names] * count if isinstance(object_names, str) else list(object_names)
        if len(names) != count:
            raise CnvaeError(f"got {len(names)} object names for {count} inputs")
        return [self._check_object(name) for name in names]

    def condition(self, object_names: Sequence[str] | None, count: int) -> "torch.Tensor":
        """(count, condition_size) one-hot conditions; zero-width for the NewtonianVAE."""
        import torch

        if not self.is_conditional or object_names is None:
            if self.is_conditional:
                raise CnvaeError(f"the CNVAE in {self.path} needs object names")
            return torch.zeros(count, 0)
        return one_hot_conditions(np.array([self.object_names.index(n) for n in object_names]), self.object_names, self.object_names, self.condition_size)

    def goal_latent(self, object_name: str, protocol: str = "per_object") -> np.ndarray:
        """x_goal (latent,) of the target view of `object_name` under goal `protocol` (GOAL_PROTOCOLS)."""
        self._require_fit()
        name = self._check_object(object_name)
        if protocol == "per_object":
            return self.goal_latents[name].copy()
        if protocol == "one_goal":
            return self.one_goal_latent.copy()
        raise CnvaeError(f"goal protocol must be one of {', '.join(GOAL_PROTOCOLS)}, got {protocol!r}")

    def _require_fit(self) -> None:
        if not self.fitted:
            raise CnvaeError(
                f"checkpoint {self.path} stopped at epoch {self.epoch} of {self.config.epochs} before goal latents "
                "were fitted; finish it with `cnvae-suite train ... --resume`"
            )

    def encode_mean(self, images_uint8: np.ndarray, object_names: Sequence[str] | str | None, batch_size: int = 256) -> np.ndarray:
        """Encoder means (B, latent) of (B, H, W, 3) uint8 images under each image's condition."""
        import torch

        from cnvae_suite.world_model.model import preprocess_images

        images = np.asarray(images_uint8)
        if images.dtype != np.uint8 or images.ndim != 4 or images.shape[1:] != (*self.image_size, 3):
            raise CnvaeError(
                f"images must be (B, {self.image_size[0]}, {self.image_size[1]}, 3) uint8 for checkpoint {self.path}, "
                f"got {images.dtype} {images.shape}"
            )
        names = self._names(object_names, len(images), needed=True)
        condition = self.condition(names, len(images))
        means = []
        with torch.no_grad():
            for start in range(0, len(images), batch_size):
                batch = preprocess_images(torch.from_numpy(images[start:start + batch_size]), dequantise=False)
                means.append(self.model.encode(batch, condition[start:start + batch_size])[0].float().cpu())
        if not means:
            return np.zeros((0, self.latent_size), dtype=np.float32)
        return torch.cat(means).numpy().astype(np.float32)

    def decode(self, latents: np.ndarray, object_names: Sequence[str] | str | None = None, batch_size: int = 256) -> np.ndarray:
        """Decoded images (B, H, W, 3) uint8 of latents (B, latent) under each condition (None for NVAE)."""
        import torch

        from cnvae_suite.world_model.model import images_to_uint8

        latents = np.asarray(latents, dtype=np.float32)
        if latents.ndim != 2 or latents.shape[1] != self.latent_size:
            raise CnvaeError(f"latents must have shape (B, {self.latent_size}), got {latents.shape}")
        names = self._names(object_names, len(latents), needed=True)
        condition = self.condition(names, len(latents))
        out = []
        with torch.no_grad():
            for start in range(0, len(latents), batch_size):
                z = torch.from_numpy(latents[start:start + batch_size])
                out.append(images_to_uint8(self.model.decode(z, condition[start:start + batch_size])).cpu())
        if not out:
            return np.zeros((0, *self.image_size, 3), dtype=np.uint8)
        return torch.cat(out).numpy()

    def check_dataset(self, dataset: SequenceDataset) -> None:
        """CnvaeError if `dataset` lacks one of the model's objects or has another image size."""
        missing = [name for name in self.object_names if name not in dataset.object_names]
        if missing:
            raise CnvaeError(
                f"data set {dataset.path} has other objects than checkpoint {self.path}: it lacks "
                f"{', '.join(missing)} (data set: {', '.join(dataset.object_names)})"
            )
        if dataset.image_size != self.image_size:
            raise CnvaeError(f"data set {dataset.path} has {dataset.image_size} images, checkpoint {self.path} takes {self.image_size}")


def load_world_model(path: str | os.PathLike, require_fit: bool = True, device: str = "cpu") -> WorldModel:
    """The trained world model in checkpoint `path`, on `device` (auto, cpu or cuda: world_model/compute.py;
    a checkpoint trained on either loads on either); a one-line CnvaeError if it cannot be used."""
    path = Path(path)
    checkpoint = read_checkpoint(path)
    world_model = WorldModel(model_from_checkpoint(checkpoint, path).to(resolve_device(device)), checkpoint, path)
    if require_fit:
        world_model._require_fit()
    return world_model


