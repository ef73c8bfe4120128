"""The training loop of the (Conditional) NewtonianVAE.

`train(config, data_path, out_dir)` reads the data set, holds out the last `holdout_fraction` of
each object's episodes, and trains with Adam on batches of whole sequences. After every epoch the
checkpoint `out_dir/checkpoint.pt` is replaced atomically (model, optimiser, every RNG state, config,
data-set fingerprint and env_meta, epoch, split), and `out_dir/log.csv` gets the epoch's losses.
After the last epoch it fits what the controller needs (`fit.fit_world_model`) into the same
checkpoint. Data sets 5x smaller (the two-object Table I setting) give 5x fewer updates per epoch:
give them more epochs (~60). Its speed and learning curves are in docs/history.md.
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
from pathlib import Path
from typing import TYPE_CHECKING, Any, Sequence

import numpy as np

from cnvae_suite.data.dataset import SequenceDataset, load_dataset
from cnvae_suite.errors import CnvaeError
from cnvae_suite.faults import kill_point
from cnvae_suite.io_utils import refuse_foreign_output, write_json_atomic, write_text_atomic
from cnvae_suite.world_model.checkpoint import (
    CHECKPOINT_FORMAT,
    CHECKPOINT_NAME,
    CHECKPOINT_VERSION,
    model_from_checkpoint,
    read_checkpoint,
    write_checkpoint,
)
from cnvae_suite.world_model.compute import autocast, compute_record
from cnvae_suite.world_model.conditions import one_hot_conditions
from cnvae_suite.world_model.config import TrainConfig, build_model
from cnvae_suite.world_model.fit import encode_episodes, fit_world_model
from cnvae_suite.world_model.metrics import matched_correlation

if TYPE_CHECKING:
    from cnvae_suite.world_model.model import NewtonianVAE

LOG_NAME = "log.csv"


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


def split_episodes(dataset: SequenceDataset, object_names: Sequence[str], holdout_fraction: float,
                   train_episodes_per_object: int = 0) -> tuple[list[str], list[str]]:
    """(train keys, held-out keys): the last round(fraction * n) episodes of each object are held out.

    The split depends only on the data, not on the seed, so models trained on the same data share
    their held-out episodes (Table I compares them on the same frames). `train_episodes_per_object`
    (0 = all) trains on the first that many of the rest; the held-out episodes stay the same, so
    models trained on less data are scored on the same frames (the data-size scaling curve).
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
        kept = len(keys) - n_hold if not train_episodes_per_object else min(train_episodes_per_object, len(keys) - n_hold)
        train += keys[:kept]
        heldout += keys[len(keys) - n_hold:]
    return train, heldout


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


# -- the training loop --------------------------------------------------------------------------
def _heldout_correlation(model: "NewtonianVAE", dataset: SequenceDataset, object_names: list[str], heldout_keys: list[str], condition_size: int) -> float:
    """Smallest per-axis |Pearson r| between encoder means and the true state on held-out episodes:
    object_rel_xy, or object_rel_pose (x, y, z, yaw) for a 4-D latent on a 4-DoF data set."""
    index = dataset.episode_indices(heldout_keys)
    conditions = one_hot_conditions(dataset.object_ids[index], dataset.object_names, object_names, condition_size)
    latents = encode_episodes(model, dataset.images[index], conditions)
    four_dof = model.latent_size == 4 and dataset.object_rel_pose is not None
    truth = dataset.object_rel_pose[index] if four_dof else dataset.object_rel_xy[index]
    _, corr = matched_correlation(latents.reshape(-1, latents.shape[-1]), truth.reshape(-1, truth.shape[-1]))
    return float(np.min(np.abs(corr)))


def early_stop_reason(history: list[dict], config: TrainConfig) -> str | None:
    """Why training stops after the last epoch of `history`, or None to go on.

    It stops once, over the last `early_stop_patience` epochs, neither the held-out min |r| rose
    by `early_stop_corr_delta` over its best before them nor the loss fell by
    `early_stop_loss_delta` (relative) below its best before them. Epochs of KL annealing do not
    count (their loss moves with the weight). The rule reads only the logged history, so it stops
    at the same epoch for the same seed, and a resumed run stops where an unbroken one would.
    """
    patience = config.early_stop_patience
    done = len(history)
    if not patience or done < max(config.early_stop_min_epochs, config.kl_anneal_epochs + patience + 1):
        return None
    before, recent = history[:-patience], history[-patience:]
    corr_before = max(float(row["heldout_min_abs_corr"]) for row in before)
    corr_recent = max(float(row["heldout_min_abs_corr"]) for row in recent)
    loss_before = min(float(row["loss"]) for row in before[config.kl_anneal_epochs:])
    loss_recent = min(float(row["loss"]) for row in recent)
    if corr_recent > corr_before + config.early_stop_corr_delta:
        return None
    if loss_recent < loss_before - config.early_stop_loss_delta * abs(loss_before):
        return None
    return (f"plateau: over epochs {done - patience + 1}-{done} held-out |r| {corr_recent:.4f} (best before {corr_before:.4f}) "
            f"and loss {loss_recent:.2f} (best before {loss_before:.2f}) did not improve")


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


# What a training run writes into its --out folder (checkpoint temporaries included).
TRAINING_OUTPUTS = (CHECKPOINT_NAME, LOG_NAME, "config.json", "tensorboard")


def _is_training_folder(folder: Path) -> bool:
    """A folder holding nothing but a training run's own outputs (so it may be resumed)."""
    return folder.is_dir() and all(
        entry.name in TRAINING_OUTPUTS or (entry.name.startswith(".") and entry.name.endswith(".tmp")) for entry in folder.iterdir()
    )


# Fields that only decide when a run ends: a resumed run takes them from the request.
STOPPING_FIELDS = ("epochs", "early_stop_patience", "early_stop_min_epochs", "early_stop_corr_delta", "early_stop_loss_delta")


def _resume_config(stored: TrainConfig, requested: TrainConfig, overrides: set[str]) -> TrainConfig:
    """The stored config, with the stopping fields taken from the request; CnvaeError on another changed field."""
    for name in sorted(overrides - set(STOPPING_FIELDS)):
        if getattr(stored, name) != getattr(requested, name):
            raise CnvaeError(
                f"--resume continues the stored run: {name} is {getattr(stored, name)!r} there, not "
                f"{getattr(requested, name)!r}; drop the option or use another --out"
            )
    return dataclasses.replace(stored, **{name: getattr(requested, name) for name in STOPPING_FIELDS})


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

    from cnvae_suite.world_model.augment import augment_images
    from cnvae_suite.world_model.model import preprocess_images

    config.validate()
    out_dir = Path(out_dir)
    checkpoint_path = out_dir / CHECKPOINT_NAME
    refuse_foreign_output(out_dir, _is_training_folder, overwrite=False, flag="another --out")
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
    train_keys, heldout_keys = split_episodes(dataset, object_names, config.holdout_fraction, config.train_episodes_per_object)

    random.seed(config.seed)
    np.random.seed(config.seed)
    torch.manual_seed(config.seed)
    shuffle_rng = np.random.default_rng(config.seed)
    device, precision = config.compute()
    model = build_model(config, dataset.image_size, condition_size, dataset.actions.shape[-1]).to(device)
    optimiser = torch.optim.Adam(model.parameters(), lr=config.lr)
    history: list[dict] = []
    start_epoch = 0
    if stored is not None:
        model = model_from_checkpoint(stored, checkpoint_path).to(device)
        optimiser = torch.optim.Adam(model.parameters(), lr=config.lr)
        optimiser.load_state_dict(stored["optimizer_state"])
        _set_rng_state(stored["rng"], shuffle_rng)
        history = list(stored["history"])
        start_epoch = int(stored["epoch"])
        if stored.get("fit") and (start_epoch >= config.epochs or stored.get("early_stop")):
            if progress:
                print(f"{checkpoint_path} is already trained for {start_epoch} epochs")
            return checkpoint_path
        stop_reason = early_stop_reason(history, config)
        if stop_reason is not None:  # killed between the stopping epoch and the fit
            return _finish(model, dataset, object_names, train_keys, condition_size, checkpoint_path,
                           lambda fit: {**stored, "fit": fit, "early_stop": {"epoch": start_epoch, "reason": stop_reason}},
                           progress)

    if progress:
        print(config.describe())
        print(f"data {dataset.path}: {len(train_keys)} training / {len(heldout_keys)} held-out episodes of "
              f"{len(object_names)} objects, T={dataset.steps}, images {dataset.image_size}; condition size {condition_size}")
    train_index = dataset.episode_indices(train_keys)
    start_states = dataset.start_states()[train_index]
    if start_states.any() and start_states.shape[-1] != config.latent_size:
        raise CnvaeError(f"data set {dataset.path} has walks that start away from the target view ({start_states.shape[-1]}-D "
                         f"offsets); a latent of size {config.latent_size} cannot take them: train a "
                         f"{start_states.shape[-1]}-D latent, or collect walks from the target view")
    out_dir.mkdir(parents=True, exist_ok=True)
    write_json_atomic(out_dir / "config.json", dataclasses.asdict(config))

    images = torch.from_numpy(dataset.images[train_index])  # uint8; scaled per batch to save memory
    moves = dataset.achieved_steps() if config.transition_input == "achieved" else dataset.actions
    actions = torch.from_numpy(moves[train_index])
    starts = torch.from_numpy(start_states) if start_states.any() else None  # None: every walk starts at the origin
    conditions = one_hot_conditions(dataset.object_ids[train_index], dataset.object_names, object_names, condition_size)
    tensorboard = _open_tensorboard(out_dir) if start_epoch < config.epochs else None

    def checkpoint(epoch: int, fit: dict | None, early_stop: dict | None = None) -> dict:
        return {
            "format": CHECKPOINT_FORMAT,
            "format_version": CHECKPOINT_VERSION,
            "config": dataclasses.asdict(config),
            "model_state": model.state_dict(),
            "optimizer_state": optimiser.state_dict(),
            "rng": _rng_state(shuffle_rng),
            "epoch": epoch,
            "torch_threads": torch.get_num_threads(),  # the run's own setting (config.num_threads, else the pin)
            "compute": compute_record(device, precision),  # the device and precision resolved on this machine
            "history": history,
            "dataset": {"fingerprint": dataset.fingerprint, "path": str(dataset.path), "object_names": dataset.object_names},
            "env_meta": dataset.env_meta,
            "object_names": object_names,
            "condition_size": condition_size,
            "image_size": list(dataset.image_size),
            "action_size": int(actions.shape[-1]),
            "train_keys": train_keys,
            "heldout_keys": heldout_keys,
            "fit": fit,
            "early_stop": early_stop,
        }

    n_batches = math.ceil(len(train_index) / config.batch_size)
    bar = None
    if progress and start_epoch < config.epochs:
        from tqdm import tqdm

        bar = tqdm(total=(config.epochs - start_epoch) * n_batches, unit="batch", file=sys.stderr, dynamic_ncols=True)
    model.train()
    epoch, early_stop = start_epoch, None
    for epoch in range(start_epoch, config.epochs):
        kl_weight = config.kl_weight_at(epoch)
        sums = {"loss": 0.0, "recon_nll": 0.0, "kl": 0.0, "initial_kl": 0.0}
        n_transitions = 0
        started = time.perf_counter()
        order = shuffle_rng.permutation(len(train_index))
        for b in range(n_batches):
            batch = torch.from_numpy(order[b * config.batch_size:(b + 1) * config.batch_size])
            x = preprocess_images(images[batch], dequantise=True)
            # augmented inputs, clean targets: the decoder redraws the clean frame, so the latent ignores the light;
            # drawn from torch's generator, which the checkpoint keeps: a resumed run draws the same
            seen = augment_images(x, level=config.augment) if config.augment else x
            # preprocessing and augmentation draw on the CPU (the same draws on every device); the batch then moves
            seen, target = seen.to(device), x.to(device) if config.augment else None
            with autocast(device, precision):
                terms = model.elbo_terms(seen, actions[batch].to(device), conditions[batch], targets=target,
                                         starts=None if starts is None else starts[batch].to(device))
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
        write_checkpoint(checkpoint_path, checkpoint(epoch + 1, None))
        kill_point("train")
        _write_log(out_dir / LOG_NAME, history)
        reason = early_stop_reason(history, config)
        if reason is not None:
            early_stop = {"epoch": epoch + 1, "reason": reason}
            break
    if bar is not None:
        bar.close()
        if early_stop is not None:
            print(f"stopped early at epoch {early_stop['epoch']}: {early_stop['reason']}")
    if tensorboard is not None:
        tensorboard.close()
    trained = early_stop["epoch"] if early_stop is not None else config.epochs
    return _finish(model, dataset, object_names, train_keys, condition_size, checkpoint_path,
                   lambda fit: checkpoint(trained, fit, early_stop), progress)


def _finish(model, dataset, object_names, train_keys, condition_size, checkpoint_path: Path, make_checkpoint, progress: bool) -> Path:
    """Fit goal latents and the latent-to-action map, and write the final checkpoint."""
    fit = fit_world_model(model, dataset, object_names, train_keys, condition_size)
    write_checkpoint(checkpoint_path, make_checkpoint(fit))
    if progress:
        print(f"saved {checkpoint_path}: latent-to-action R^2 {fit['stats']['latent_to_action_r2']:.3f}")
    return checkpoint_path

