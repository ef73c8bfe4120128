"""Training of the (Conditional) NewtonianVAE, its checkpoints, and the trained world model.

`train(config, data_path, out_dir)` reads the data set, holds out the last `holdout_fraction` of
each object's episodes, and trains with Adam on batches of whole sequences. After every epoch the
checkpoint `out_dir/checkpoint.pt` is replaced atomically (model, optimiser, every RNG state, config,
data-set fingerprint, epoch, split), and `out_dir/log.csv` gets the epoch's losses. After the last
epoch it fits what the controller needs and stores it in the same checkpoint:

- `goal_latents[object]`: the mean encoding of the t = 0 frames of that object's training episodes
  (all walks start from the target view); for the NewtonianVAE encoded without a condition;
- `latent_to_action` W (action x latent): the action that moves the gripper by a latent
  displacement, u ~ W dx, by least squares over every frame of the training episodes
  (dx = x_t - x_0 of encoder means, u = (eef_t - eef_0) / max_step_m, the achieved gripper
  displacement in action units), so no axis flip is ever set by hand. Achieved displacements, not
  the commanded actions: the arm lags its target, and the controller needs where the gripper must
  go. Displacements from the episode's first frame, not single steps: they span the whole start
  range, so the fit is not dominated by per-step encoder noise;
- traversal helpers: the latent range of the training encodings, the static background, and
  colour prototypes per object taken from the model's reconstructions of its training frames.

`load_world_model(path)` returns a `WorldModel`, the inference-only view the controller uses.

Defaults (measured with benchmarks/train_throughput.py on a 2-core CPU; see its docstring and
cnvae_suite/model.py): Adam at lr 1e-3 (3e-4, the paper's, needs 2-3x the epochs), batch 8
sequences, 40 epochs, the damped transition with dt = 1, a N(0, 0.3^2) prior on x_0, bf16 autocast
where the CPU has native bf16 (1.5x the fp32 speed, same learning curve). On 10 objects x 30
episodes x 15 steps that trains at ~1,000-1,250 transitions/s (~2.3 min for 40 epochs); held-out
min-axis |corr| passes 0.99 within 5 epochs on synthetic data and reaches ~0.98 on the simulated
UR5e data. Data sets 5x smaller (the two-object Table I setting) give 5x fewer updates per
epoch: give them ~60 epochs.
On a machine shared with other jobs, set num_threads=1: two OpenMP threads competing with another
process ran 20x slower than one thread here (51 vs 770 transitions/s).
"""
from __future__ import annotations

import csv
import dataclasses
import importlib.util
import io
import math
import os
import random
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any, Sequence

import numpy as np

from cnvae_suite.dataset import SequenceDataset, load_dataset
from cnvae_suite.errors import CnvaeError
from cnvae_suite.io_utils import atomic_path, write_json_atomic, write_text_atomic

if TYPE_CHECKING:
    import torch

    from cnvae_suite.model import NewtonianVAE

# torch and the model are imported inside functions: the CLI reads TrainConfig for `--help`
# without paying for torch's import.

CHECKPOINT_NAME = "checkpoint.pt"
LOG_NAME = "log.csv"
CHECKPOINT_FORMAT = "cnvae-suite-checkpoint"
CHECKPOINT_VERSION = 1
MODELS = ("cnvae", "nvae")
PRECISIONS = ("auto", "fp32", "bf16")
TRANSITIONS = ("fixed", "damped", "learned")  # the forms cnvae_suite.model implements
# Decoded pixels further than this (RGB Euclidean, 0-255) from the static background count as
# object; the same value as evaluation.classify_objects' default pixel_threshold.
RECONSTRUCTION_PIXEL_THRESHOLD = 30.0


def _help(text: str, **kwargs: Any) -> Any:
    return field(metadata={"help": text}, **kwargs)


@dataclass
class TrainConfig:
    """Every hyperparameter of a training run; saved with each checkpoint."""

    model: str = _help("cnvae (one-hot object condition) or nvae (no condition)", default="cnvae")
    seed: int = _help("seed of torch, numpy and python RNGs", default=0)
    epochs: int = _help("total training epochs (one pass over the training episodes each)", default=40)
    batch_size: int = _help("sequences per batch (each gives T-1 transitions)", default=8)
    lr: float = _help("Adam learning rate", default=1e-3)
    latent_size: int = _help("size of the latent x_t (2 = xy)", default=2)
    transition: str = _help(f"Newtonian transition form: {' | '.join(TRANSITIONS)}", default="damped")
    dt: float = _help("time step of the transition; the fixed form moves the latent dt*u per step", default=1.0)
    transition_std_init: float = _help("initial transition std sigma_tr (latent units; learned)", default=0.1)
    transition_hidden: int = _help("hidden units of the learned transition's MLP f(x, v, u)", default=32)
    decoder_channels: int = _help("channels of the broadcast decoder's 3x3 convs", default=64)
    decoder_downsample: int = _help("broadcast grid = image side / this, then transposed-conv upsampling (1 = reference)", default=4)
    min_std: float = _help("floor on the encoder's std", default=1e-3)
    initial_prior_std: float = _help("std of the prior N(0, s^2) on x_0, which all start views share (0 = Eq. 4 only)", default=0.3)
    kl_weight: float = _help("weight of the KL term (1 = the ELBO)", default=1.0)
    kl_weight_start: float = _help("KL weight at epoch 0 when annealing", default=1.0)
    kl_anneal_epochs: int = _help("epochs to anneal the KL weight linearly from kl_weight_start (0 = off)", default=0)
    grad_clip: float = _help("clip the gradient norm to this (0 = off)", default=0.0)
    holdout_fraction: float = _help("fraction of each object's episodes held out for evaluation (the last ones)", default=0.1)
    objects: list[str] = _help("train on these objects of the data set only (empty = all)", default_factory=list)
    precision: str = _help("auto (bf16 autocast where the CPU has native bf16) | fp32 | bf16", default="auto")
    num_threads: int = _help("torch CPU threads (0 = torch's default)", default=0)
    eval_every: int = _help("log held-out |correlation| every this many epochs (0 = never)", default=1)

    def validate(self) -> None:
        """CnvaeError naming the first bad field."""
        if self.model not in MODELS:
            raise CnvaeError(f"model must be one of {', '.join(MODELS)}, got {self.model!r}")
        if self.transition not in TRANSITIONS:
            raise CnvaeError(f"transition must be one of {', '.join(TRANSITIONS)}, got {self.transition!r}")
        if self.precision not in PRECISIONS:
            raise CnvaeError(f"precision must be one of {', '.join(PRECISIONS)}, got {self.precision!r}")
        for name in ("epochs", "batch_size", "latent_size", "transition_hidden", "decoder_channels", "decoder_downsample"):
            if getattr(self, name) < 1:
                raise CnvaeError(f"{name} must be at least 1, got {getattr(self, name)}")
        for name in ("lr", "dt", "transition_std_init", "min_std"):
            if not getattr(self, name) > 0:
                raise CnvaeError(f"{name} must be positive, got {getattr(self, name)}")
        for name in ("kl_weight", "kl_weight_start", "grad_clip", "num_threads", "kl_anneal_epochs", "eval_every", "initial_prior_std"):
            if getattr(self, name) < 0:
                raise CnvaeError(f"{name} must be >= 0, got {getattr(self, name)}")
        if not 0.0 <= self.holdout_fraction < 1.0:
            raise CnvaeError(f"holdout_fraction must be in [0, 1), got {self.holdout_fraction}")

    def kl_weight_at(self, epoch: int) -> float:
        """KL weight during `epoch` (0-based)."""
        if self.kl_anneal_epochs == 0 or epoch >= self.kl_anneal_epochs:
            return self.kl_weight
        return self.kl_weight_start + (self.kl_weight - self.kl_weight_start) * epoch / self.kl_anneal_epochs

    def use_bf16(self) -> bool:
        """Whether to run convs under bf16 autocast (about 2x faster on CPUs with AMX/AVX512-BF16)."""
        import torch

        if self.precision != "auto":
            return self.precision == "bf16"
        try:
            return bool(torch.cpu._is_amx_tile_supported() or torch.cpu._is_avx512_bf16_supported())
        except AttributeError:  # older torch: stay exact
            return False

    def describe(self) -> str:
        """One `name = value  # help` line per field."""
        lines = []
        for f in dataclasses.fields(self):
            lines.append(f"  {f.name:20s} = {getattr(self, f.name)!r:12}  # {f.metadata['help']}")
        return "TrainConfig\n" + "\n".join(lines)

    @classmethod
    def from_dict(cls, values: dict) -> "TrainConfig":
        known = {f.name for f in dataclasses.fields(cls)}
        unknown = sorted(set(values) - known)
        if unknown:
            raise CnvaeError(f"unknown config field(s) {', '.join(unknown)}; known: {', '.join(sorted(known))}")
        return cls(**values)


def build_model(config: TrainConfig, image_size: tuple[int, int], condition_size: int, action_size: int = 2) -> "NewtonianVAE":
    """The model a config describes, its conv weights in channels-last layout.

    Channels-last matches the (H, W, 3) uint8 images and measured ~15-20 % faster training steps
    on this CPU (oneDNN); it changes memory layout only, not the maths.
    """
    import torch

    from cnvae_suite.model import NewtonianVAE

    model = NewtonianVAE(
        image_size=image_size,
        latent_size=config.latent_size,
        condition_size=condition_size,
        action_size=action_size,
        transition=config.transition,
        dt=config.dt,
        decoder_channels=config.decoder_channels,
        decoder_downsample=config.decoder_downsample,
        transition_hidden=config.transition_hidden,
        transition_std_init=config.transition_std_init,
        min_std=config.min_std,
        initial_prior_std=config.initial_prior_std,
    )
    return model.to(memory_format=torch.channels_last)


# -- data split and conditions ------------------------------------------------------------------
def select_objects(dataset: SequenceDataset, objects: Sequence[str]) -> list[str]:
    """The model's objects (data-set order), CnvaeError naming an unknown one."""
    if not objects:
        return list(dataset.object_names)
    for name in objects:
        dataset.object_id(name)
    if len(set(objects)) != len(objects):
        raise CnvaeError(f"objects lists a name twice: {', '.join(objects)}")
    return [name for name in dataset.object_names if name in set(objects)]


def split_episodes(dataset: SequenceDataset, object_names: Sequence[str], holdout_fraction: float) -> tuple[list[str], list[str]]:
    """(train keys, held-out keys): the last round(fraction * n) episodes of each object are held out.

    The split depends only on the data, not on the seed, so models trained on the same data share
    their held-out episodes (Table I compares them on the same frames).
    """
    train, heldout = [], []
    for name in object_names:
        keys = [dataset.episode_keys[i] for i in np.flatnonzero(dataset.object_ids == dataset.object_id(name))]
        n_hold = int(round(holdout_fraction * len(keys)))
        if holdout_fraction > 0 and len(keys) >= 2:
            n_hold = max(n_hold, 1)
        n_hold = min(n_hold, len(keys) - 1)
        if len(keys) - n_hold < 1:
            raise CnvaeError(f"object {name!r} has no training episode in {dataset.path}")
        train += keys[: len(keys) - n_hold]
        heldout += keys[len(keys) - n_hold:]
    return train, heldout


def one_hot_conditions(object_ids: np.ndarray, dataset_names: Sequence[str], model_names: Sequence[str], condition_size: int) -> "torch.Tensor":
    """(N, condition_size) one-hot conditions of data-set object ids; (N, 0) for the NewtonianVAE."""
    import torch

    conditions = torch.zeros(len(object_ids), condition_size)
    if condition_size:
        index = [model_names.index(dataset_names[i]) for i in object_ids]
        conditions[torch.arange(len(object_ids)), torch.tensor(index)] = 1.0
    return conditions


# -- RNG state ----------------------------------------------------------------------------------
def _rng_state(shuffle_rng: np.random.Generator) -> dict:
    import torch

    name, keys, pos, has_gauss, cached = np.random.get_state()
    return {
        "torch": torch.get_rng_state(),
        "numpy_global": [name, keys.tolist(), int(pos), int(has_gauss), float(cached)],
        "python": random.getstate(),
        "shuffle": shuffle_rng.bit_generator.state,
    }


def _set_rng_state(state: dict, shuffle_rng: np.random.Generator) -> None:
    import torch

    torch.set_rng_state(state["torch"])
    name, keys, pos, has_gauss, cached = state["numpy_global"]
    np.random.set_state((name, np.array(keys, dtype=np.uint32), pos, has_gauss, cached))
    random.setstate(state["python"])
    shuffle_rng.bit_generator.state = state["shuffle"]


# -- checkpoints --------------------------------------------------------------------------------
def read_checkpoint(path: str | os.PathLike) -> dict:
    """The checkpoint dict at `path`; CnvaeError if missing, truncated or not a cnvae-suite checkpoint."""
    import torch

    path = Path(path)
    if not path.is_file():
        raise CnvaeError(f"checkpoint {path} does not exist")
    try:
        # weights_only: a checkpoint is data, never code to run
        checkpoint = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as exc:  # torch raises many types for a damaged zip/pickle
        first_line = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
        raise CnvaeError(f"checkpoint {path} is truncated or not a torch file ({first_line})") from None
    if not isinstance(checkpoint, dict) or checkpoint.get("format") != CHECKPOINT_FORMAT:
        raise CnvaeError(f"checkpoint {path} is not a cnvae-suite checkpoint")
    if checkpoint.get("format_version") != CHECKPOINT_VERSION:
        raise CnvaeError(f"checkpoint {path} has format_version {checkpoint.get('format_version')}, this code reads {CHECKPOINT_VERSION}")
    return checkpoint


def _write_checkpoint(path: Path, checkpoint: dict) -> None:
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
        self.goal_latents: dict[str, np.ndarray] = {k: np.asarray(v, dtype=np.float32) for k, v in fit.get("goal_latents", {}).items()}
        self.latent_to_action: np.ndarray | None = np.asarray(fit["latent_to_action"], dtype=np.float32) if fit else None
        self.latent_range: np.ndarray | None = np.asarray(fit["latent_range"], dtype=np.float32) if fit else None
        self.background: np.ndarray | None = fit["background"].numpy() if fit else None
        self.reference_colours: dict[str, np.ndarray] = {k: np.asarray(v, dtype=np.float32) for k, v in fit.get("reference_colours", {}).items()}
        self.object_areas: dict[str, float] = dict(fit.get("object_areas", {}))
        self.fit_stats: dict = dict(fit.get("stats", {}))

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

    def goal_latent(self, object_name: str) -> np.ndarray:
        """x_goal (latent,) of the target view of `object_name`."""
        self._require_fit()
        return self.goal_latents[self._check_object(object_name)].copy()

    def _require_fit(self) -> None:
        if not self.fitted:
            raise CnvaeError(
                f"checkpoint {self.path} stopped at epoch {self.epoch} of {self.config.epochs} before goal latents "
                "were fitted; finish it with `cnvae-suite train ... --resume`"
            )

    def encode_mean(self, images_uint8: np.ndarray, object_names: Sequence[str] | str | None, batch_size: int = 256) -> np.ndarray:
        """Encoder means (B, latent) of (B, H, W, 3) uint8 images under each image's condition."""
        import torch

        from cnvae_suite.model import preprocess_images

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
                means.append(self.model.encode(batch, condition[start:start + batch_size])[0])
        if not means:
            return np.zeros((0, self.latent_size), dtype=np.float32)
        return torch.cat(means).numpy().astype(np.float32)

    def decode(self, latents: np.ndarray, object_names: Sequence[str] | str | None = None, batch_size: int = 256) -> np.ndarray:
        """Decoded images (B, H, W, 3) uint8 of latents (B, latent) under each condition (None for NVAE)."""
        import torch

        from cnvae_suite.model import images_to_uint8

        latents = np.asarray(latents, dtype=np.float32)
        if latents.ndim != 2 or latents.shape[1] != self.latent_size:
            raise CnvaeError(f"latents must have shape (B, {self.latent_size}), got {latents.shape}")
        names = self._names(object_names, len(latents), needed=True)
        condition = self.condition(names, len(latents))
        out = []
        with torch.no_grad():
            for start in range(0, len(latents), batch_size):
                z = torch.from_numpy(latents[start:start + batch_size])
                out.append(images_to_uint8(self.model.decode(z, condition[start:start + batch_size])))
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


def load_world_model(path: str | os.PathLike, require_fit: bool = True) -> WorldModel:
    """The trained world model in checkpoint `path` (one-line CnvaeError if it cannot be used)."""
    path = Path(path)
    checkpoint = read_checkpoint(path)
    world_model = WorldModel(model_from_checkpoint(checkpoint, path), checkpoint, path)
    if require_fit:
        world_model._require_fit()
    return world_model


# -- post-training fit --------------------------------------------------------------------------
def encode_episodes(model: "NewtonianVAE", images: np.ndarray, conditions: "torch.Tensor", batch_size: int = 512) -> np.ndarray:
    """Encoder means (N, T, latent) of episodes' images (N, T, H, W, 3) with one condition per episode."""
    import torch

    from cnvae_suite.model import preprocess_images

    n, steps = images.shape[:2]
    flat = images.reshape(n * steps, *images.shape[2:])
    frame_conditions = conditions.repeat_interleave(steps, dim=0)
    was_training = model.training
    model.eval()
    means = []
    with torch.no_grad():
        for start in range(0, len(flat), batch_size):
            batch = preprocess_images(torch.from_numpy(flat[start:start + batch_size]), dequantise=False)
            means.append(model.encode(batch, frame_conditions[start:start + batch_size])[0].float())
    model.train(was_training)
    return torch.cat(means).numpy().reshape(n, steps, -1)


def fit_latent_to_action(latents: np.ndarray, eef_xy: np.ndarray, max_step_m: float) -> tuple[np.ndarray, float]:
    """W (action x latent) minimising ||u - W dx||^2 with dx = x_t - x_0, u = (eef_t - eef_0) / max_step_m
    over all episodes (N, T, ...) and t >= 1, and the R^2 of that fit."""
    dx = (latents[:, 1:] - latents[:, :1]).reshape(-1, latents.shape[-1]).astype(np.float64)
    u = ((eef_xy[:, 1:] - eef_xy[:, :1]) / max_step_m).reshape(-1, eef_xy.shape[-1]).astype(np.float64)
    w_transposed, *_ = np.linalg.lstsq(dx, u, rcond=None)
    residual = u - dx @ w_transposed
    r2 = 1.0 - float((residual ** 2).sum() / max(((u - u.mean(0)) ** 2).sum(), 1e-12))
    return w_transposed.T.astype(np.float32), r2


def colour_prototypes(pixels: np.ndarray, count: int = 4, iterations: int = 10) -> np.ndarray:
    """`count` representative RGB colours (count, 3) of pixels (n, 3): k-means, deterministic."""
    if len(pixels) == 0:
        return np.full((1, 3), np.nan, dtype=np.float32)
    pixels = pixels[:: max(1, len(pixels) // 20000)].astype(np.float32)
    order = np.argsort(pixels.sum(1))  # seed with brightness quantiles: no RNG, same every run
    centres = pixels[order[np.linspace(0, len(pixels) - 1, count).astype(int)]].copy()
    for _ in range(iterations):
        nearest = np.linalg.norm(pixels[:, None] - centres[None], axis=-1).argmin(1)
        for k in range(count):
            if np.any(nearest == k):
                centres[k] = pixels[nearest == k].mean(0)
    return centres


def static_background(images: np.ndarray) -> np.ndarray:
    """(H, W, 3) uint8 per-pixel median over frames of images (..., H, W, 3).

    The object moves, so the median is the table plus anything fixed to the camera (gripper
    fingers); what differs from it is the object.
    """
    frames = images.reshape(-1, *images.shape[-3:])
    return np.median(frames[:: max(1, len(frames) // 1500)], axis=0).astype(np.uint8)


def reference_colours(
    model: "NewtonianVAE", latents: np.ndarray, object_ids: np.ndarray, object_names: Sequence[str],
    dataset_names: Sequence[str], condition_size: int, background: np.ndarray, per_object: int = 200,
) -> tuple[dict[str, list], dict[str, float]]:
    """(colour prototypes (4, 3) per object, median object area in pixels) from the model's own
    reconstructions of that object's training frames.

    Fig. 3 classifies decoded images; calibrating on decoded (blurred, green-blended) objects
    rather than raw frames matched the conditioned object in 74 % of grid cells on the simulated
    YCB set against 51 % for raw-frame colours. Several prototypes keep multi-coloured objects
    (a red can with a white label) apart from similar ones.
    """
    import torch

    from cnvae_suite.model import images_to_uint8

    colours, areas = {}, {}
    for name in object_names:
        own = latents[object_ids == dataset_names.index(name)].reshape(-1, latents.shape[-1])
        own = own[:: max(1, len(own) // per_object)]
        condition = one_hot_conditions(np.full(len(own), dataset_names.index(name)), dataset_names, object_names, condition_size)
        with torch.no_grad():
            decoded = images_to_uint8(model.decode(torch.from_numpy(own.astype(np.float32)), condition)).numpy()
        decoded = decoded.astype(np.float32)
        mask = np.linalg.norm(decoded - background.astype(np.float32), axis=-1) > RECONSTRUCTION_PIXEL_THRESHOLD
        colours[name] = colour_prototypes(decoded[mask]).tolist()
        areas[name] = float(np.median(mask.sum((1, 2))))
    return colours, areas


def fit_world_model(model: "NewtonianVAE", dataset: SequenceDataset, object_names: list[str], train_keys: list[str], condition_size: int) -> dict:
    """Goal latents, latent-to-action map and traversal helpers from the training episodes."""
    import torch

    index = dataset.episode_indices(train_keys)
    conditions = one_hot_conditions(dataset.object_ids[index], dataset.object_names, object_names, condition_size)
    latents = encode_episodes(model, dataset.images[index], conditions)
    goal_latents = {}
    for name in object_names:
        own = dataset.object_ids[index] == dataset.object_id(name)
        goal_latents[name] = latents[own, 0].mean(0).tolist()
    w, r2 = fit_latent_to_action(latents, dataset.eef_xy[index], dataset.max_step_m)
    flat = latents.reshape(-1, latents.shape[-1])
    latent_range = np.stack([np.percentile(flat, 1, axis=0), np.percentile(flat, 99, axis=0)], axis=1)
    background = static_background(dataset.images[index])
    was_training = model.training
    model.eval()
    colours, areas = reference_colours(model, latents, dataset.object_ids[index], object_names, dataset.object_names, condition_size, background)
    model.train(was_training)
    return {
        "goal_latents": goal_latents,
        "latent_to_action": w.tolist(),
        "latent_range": latent_range.tolist(),
        "background": torch.from_numpy(background),
        "reference_colours": colours,
        "object_areas": areas,
        "stats": {"latent_to_action_r2": r2, "train_transitions": int(latents.shape[0] * (latents.shape[1] - 1))},
    }


# -- the training loop --------------------------------------------------------------------------
def _heldout_correlation(model: "NewtonianVAE", dataset: SequenceDataset, object_names: list[str], heldout_keys: list[str], condition_size: int) -> float:
    """Smallest per-axis |Pearson r| between encoder means and object_rel_xy on held-out episodes."""
    from cnvae_suite.evaluation import matched_correlation

    index = dataset.episode_indices(heldout_keys)
    conditions = one_hot_conditions(dataset.object_ids[index], dataset.object_names, object_names, condition_size)
    latents = encode_episodes(model, dataset.images[index], conditions)
    _, corr = matched_correlation(latents.reshape(-1, latents.shape[-1]), dataset.object_rel_xy[index].reshape(-1, 2))
    return float(np.min(np.abs(corr)))


def _write_log(path: Path, history: list[dict]) -> None:
    buffer = io.StringIO()
    columns = list(history[0].keys()) if history else []
    writer = csv.DictWriter(buffer, fieldnames=columns)
    writer.writeheader()
    writer.writerows(history)
    write_text_atomic(path, buffer.getvalue())


def _open_tensorboard(out_dir: Path) -> Any:
    if importlib.util.find_spec("tensorboard") is None:
        return None
    from torch.utils.tensorboard import SummaryWriter

    return SummaryWriter(log_dir=str(out_dir / "tensorboard"))


def _resume_config(stored: TrainConfig, requested: TrainConfig, overrides: set[str]) -> TrainConfig:
    """The stored config, with `epochs` taken from the request; CnvaeError on another changed field."""
    for name in sorted(overrides - {"epochs"}):
        if getattr(stored, name) != getattr(requested, name):
            raise CnvaeError(
                f"--resume continues the stored run: {name} is {getattr(stored, name)!r} there, not "
                f"{getattr(requested, name)!r}; drop the option or use another --out"
            )
    return dataclasses.replace(stored, epochs=requested.epochs)


def train(
    config: TrainConfig,
    data_path: str | os.PathLike,
    out_dir: str | os.PathLike,
    resume: bool = False,
    progress: bool = True,
    overrides: set[str] | None = None,
    dataset: SequenceDataset | None = None,
) -> Path:
    """Train (or, with `resume`, continue) a model; return the path of its final checkpoint.

    `overrides` names the config fields the user set explicitly; on resume those must agree with
    the stored run (except `epochs`, which may extend it). `dataset` skips re-reading `data_path`.
    torch's thread count is set from `config.num_threads` for the run and restored afterwards.
    """
    import torch

    config.validate()
    threads = torch.get_num_threads()
    if config.num_threads:
        torch.set_num_threads(config.num_threads)
    try:
        return _train(config, data_path, out_dir, resume, progress, overrides, dataset)
    finally:
        torch.set_num_threads(threads)


def _train(
    config: TrainConfig,
    data_path: str | os.PathLike,
    out_dir: str | os.PathLike,
    resume: bool,
    progress: bool,
    overrides: set[str] | None,
    dataset: SequenceDataset | None,
) -> Path:
    import torch

    from cnvae_suite.model import preprocess_images

    config.validate()
    out_dir = Path(out_dir)
    checkpoint_path = out_dir / CHECKPOINT_NAME
    dataset = dataset if dataset is not None else load_dataset(data_path)
    stored = None
    if checkpoint_path.exists():
        if not resume:
            raise CnvaeError(f"{checkpoint_path} already exists; pass --resume to continue it or choose another --out")
        stored = read_checkpoint(checkpoint_path)
        config = _resume_config(TrainConfig.from_dict(stored["config"]), config, overrides if overrides is not None else set())
        if config.epochs < int(stored["epoch"]):
            raise CnvaeError(f"{checkpoint_path} has already trained {stored['epoch']} epochs; --epochs must be at least that, got {config.epochs}")
        if stored["dataset"]["fingerprint"] != dataset.fingerprint:
            raise CnvaeError(
                f"{checkpoint_path} was trained on other data (fingerprint {stored['dataset']['fingerprint'][:12]}) "
                f"than {dataset.path} ({dataset.fingerprint[:12]}); use the same data set or another --out"
            )
    object_names = select_objects(dataset, config.objects)
    condition_size = len(object_names) if config.model == "cnvae" else 0
    train_keys, heldout_keys = split_episodes(dataset, object_names, config.holdout_fraction)

    random.seed(config.seed)
    np.random.seed(config.seed)
    torch.manual_seed(config.seed)
    shuffle_rng = np.random.default_rng(config.seed)
    model = build_model(config, dataset.image_size, condition_size, dataset.actions.shape[-1])
    optimiser = torch.optim.Adam(model.parameters(), lr=config.lr)
    history: list[dict] = []
    start_epoch = 0
    if stored is not None:
        model = model_from_checkpoint(stored, checkpoint_path)
        optimiser = torch.optim.Adam(model.parameters(), lr=config.lr)
        optimiser.load_state_dict(stored["optimizer_state"])
        _set_rng_state(stored["rng"], shuffle_rng)
        history = list(stored["history"])
        start_epoch = int(stored["epoch"])
        if stored.get("fit") and start_epoch >= config.epochs:
            if progress:
                print(f"{checkpoint_path} is already trained for {start_epoch} epochs")
            return checkpoint_path

    if progress:
        print(config.describe())
        print(f"data {dataset.path}: {len(train_keys)} training / {len(heldout_keys)} held-out episodes of "
              f"{len(object_names)} objects, T={dataset.steps}, images {dataset.image_size}; condition size {condition_size}")
    out_dir.mkdir(parents=True, exist_ok=True)
    write_json_atomic(out_dir / "config.json", dataclasses.asdict(config))

    train_index = dataset.episode_indices(train_keys)
    images = torch.from_numpy(dataset.images[train_index])  # uint8; scaled per batch to save memory
    actions = torch.from_numpy(dataset.actions[train_index])
    conditions = one_hot_conditions(dataset.object_ids[train_index], dataset.object_names, object_names, condition_size)
    use_bf16 = config.use_bf16()
    tensorboard = _open_tensorboard(out_dir) if start_epoch < config.epochs else None

    def checkpoint(epoch: int, fit: dict | None) -> dict:
        return {
            "format": CHECKPOINT_FORMAT,
            "format_version": CHECKPOINT_VERSION,
            "config": dataclasses.asdict(config),
            "model_state": model.state_dict(),
            "optimizer_state": optimiser.state_dict(),
            "rng": _rng_state(shuffle_rng),
            "epoch": epoch,
            "history": history,
            "dataset": {"fingerprint": dataset.fingerprint, "path": str(dataset.path), "object_names": dataset.object_names},
            "object_names": object_names,
            "condition_size": condition_size,
            "image_size": list(dataset.image_size),
            "action_size": int(actions.shape[-1]),
            "train_keys": train_keys,
            "heldout_keys": heldout_keys,
            "fit": fit,
        }

    n_batches = math.ceil(len(train_index) / config.batch_size)
    bar = None
    if progress and start_epoch < config.epochs:
        from tqdm import tqdm

        bar = tqdm(total=(config.epochs - start_epoch) * n_batches, unit="batch", file=sys.stderr, dynamic_ncols=True)
    model.train()
    for epoch in range(start_epoch, config.epochs):
        kl_weight = config.kl_weight_at(epoch)
        sums = {"loss": 0.0, "recon_nll": 0.0, "kl": 0.0, "initial_kl": 0.0}
        n_transitions = 0
        started = time.perf_counter()
        order = shuffle_rng.permutation(len(train_index))
        for b in range(n_batches):
            batch = torch.from_numpy(order[b * config.batch_size:(b + 1) * config.batch_size])
            x = preprocess_images(images[batch], dequantise=True)
            with torch.autocast("cpu", dtype=torch.bfloat16, enabled=use_bf16):
                terms = model.elbo_terms(x, actions[batch], conditions[batch])
            loss = terms.loss(kl_weight)
            if not torch.isfinite(loss):
                raise CnvaeError(
                    f"the loss became {loss.item()} at epoch {epoch + 1} batch {b + 1}; stopped, and the last good "
                    f"checkpoint (epoch {epoch}) is kept at {checkpoint_path}; try a lower --lr"
                )
            optimiser.zero_grad(set_to_none=True)
            loss.backward()
            if config.grad_clip:
                torch.nn.utils.clip_grad_norm_(model.parameters(), config.grad_clip)
            optimiser.step()
            count = terms.kl.numel()
            n_transitions += count
            sums["loss"] += loss.item() * count
            sums["recon_nll"] += terms.recon_nll.mean().item() * count
            sums["kl"] += terms.kl.mean().item() * count
            sums["initial_kl"] += terms.initial_kl.mean().item() * count
            if bar is not None:
                bar.update(1)
                bar.set_postfix_str(
                    f"epoch {epoch + 1}/{config.epochs} loss {sums['loss'] / n_transitions:.1f} "
                    f"recon {sums['recon_nll'] / n_transitions:.1f} kl {sums['kl'] / n_transitions:.2f}"
                )
        seconds = time.perf_counter() - started
        row = {
            "epoch": epoch + 1,
            **{k: round(v / n_transitions, 5) for k, v in sums.items()},
            "kl_weight": kl_weight,
            "transition_std": round(float(model.transition.log_std.detach().exp().mean()), 6),
            "persistence": round(float(model.transition.persistence.detach().mean()), 4) if config.transition == "damped" else "",
            "seconds": round(seconds, 3),
            "transitions_per_s": round(n_transitions / seconds, 1),
            "heldout_min_abs_corr": "",
        }
        if config.eval_every and heldout_keys and ((epoch + 1) % config.eval_every == 0 or epoch + 1 == config.epochs):
            row["heldout_min_abs_corr"] = round(_heldout_correlation(model, dataset, object_names, heldout_keys, condition_size), 5)
            if bar is not None:
                bar.set_postfix_str(bar.postfix + f" |corr| {row['heldout_min_abs_corr']:.3f}")
        history.append(row)
        if tensorboard is not None:
            for key, value in row.items():
                if key != "epoch" and value != "":
                    tensorboard.add_scalar(key, value, epoch + 1)
        _write_checkpoint(checkpoint_path, checkpoint(epoch + 1, None))
        _write_log(out_dir / LOG_NAME, history)
    if bar is not None:
        bar.close()
    if tensorboard is not None:
        tensorboard.close()
    fit = fit_world_model(model, dataset, object_names, train_keys, condition_size)
    _write_checkpoint(checkpoint_path, checkpoint(config.epochs, fit))
    if progress:
        print(f"saved {checkpoint_path}: latent-to-action R^2 {fit['stats']['latent_to_action_r2']:.3f}")
    return checkpoint_path
