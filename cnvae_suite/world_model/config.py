"""Every hyperparameter of a (C)NVAE training run, and the model a config describes.

Defaults (chosen with benchmarks/train_throughput.py; see cnvae_suite/world_model/model.py, and
docs/history.md for the figures): Adam at lr 1e-3 (3e-4, the paper's, needs more epochs),
batch 8 sequences, 40 epochs, the damped transition with dt = 1, a N(0, 0.3^2) prior on x_0, bf16
autocast where torch's CPU kernels do bf16 natively (faster than fp32, same learning curve;
world_model/compute.py says when that is).
`TrainConfig.for_variant("paper")` is the paper's Eq. (1)-(4) as written (docs/paper_variant.md:
the author's A = B = 0, C_u = I transition, no x_0 prior, the full-resolution decoder, the plain ELBO).
On a machine shared with other jobs, set num_threads=1: two OpenMP threads competing with another
process for the cores run far slower than one thread.
"""
from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

from cnvae_suite.errors import CnvaeError
from cnvae_suite.world_model.compute import DEVICES, PRECISIONS, resolve_device, resolve_precision

# Training-time randomization (world_model/augment.py): level -> recipe.
AUGMENT_LEVELS = {0: "off", 1: "light", 2: "cell"}

if TYPE_CHECKING:
    from cnvae_suite.world_model.model import NewtonianVAE

# torch and the model are imported inside functions: the CLI reads TrainConfig for `--help`
# without paying for torch's import.

MODELS = ("cnvae", "nvae")
TRANSITIONS = ("fixed", "damped", "learned", "acceleration")  # the forms cnvae_suite.world_model.model implements
TRANSITION_INPUTS = ("commanded", "achieved")  # what the transition reads as u_t (training.py)

# Named presets: the fields each fixes (docs/paper_variant.md explains "paper" line by line against
# the paper's Eq. 1-6). "default" fixes nothing: every field keeps its default above.
VARIANTS: dict[str, dict[str, Any]] = {
    "default": {},
    "paper": {
        "transition": "acceleration",  # Eq. (3) as the author's code ran it: A = B = 0, C_u = I
        "initial_prior_std": 0.0,  # Eq. (4) alone: no prior on x_0
        "decoder_downsample": 1,  # Eq. (2): the reference broadcast decoder at full resolution
        "kl_weight": 1.0,  # Eq. (4) as written: the plain ELBO, no KL weight ...
        "kl_weight_start": 1.0,
        "kl_anneal_epochs": 0,  # ... and no annealing
        "augment": 0,  # the paper trains on its images as they are
        "transition_input": "commanded",  # Eq. (3): u_t is the action sent
        "overshooting": 0,  # Eq. (4): one-step KL terms only
        "anchor_to_start": False,
        "condition_planes": False,  # Fig. 2: C joins the encoder after its convs
    },
}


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
    transition_input: str = _help("what drives the transition: commanded (the actions, as in the paper) or achieved "
                                  "(each step's measured gripper move in action units, SequenceDataset.achieved_steps; "
                                  "use with transition fixed)", default="commanded")
    heading_turn_rad: float = _help("4-D latents: gripper yaw (rad) per latent yaw unit; > 0 turns the latent's x, y by "
                                    "each step's yaw (xy in the turning camera's heading frame; 0 = off)", default=0.0)
    overshooting: int = _help("latent overshooting (PlaNet): each frame's posterior is also held, with the KL weight, to the "
                              "transition rolled open loop from every frame 2..K steps before (mean over distances); "
                              "K = this (0 or 1 = off, the paper's Eq. 4)", default=0)
    anchor_to_start: bool = _help("hold every frame, with the KL weight, to the transition rolled through its walk from the x_0 "
                                  "prior's mean (all walks start in the target view): pins each object's latent origin on "
                                  "every frame, not on the first alone; needs initial_prior_std > 0", default=False)
    condition_planes: bool = _help("CNVAE: the encoder's first conv also reads the condition as constant input planes (every "
                                   "conv knows the object; the paper: the condition at the linear heads only)", default=False)
    decoder_channels: int = _help("channels of the broadcast decoder's 3x3 convs", default=64)
    decoder_downsample: int = _help("broadcast grid = image side / this, then transposed-conv upsampling (1 = reference)", default=4)
    min_std: float = _help("floor on the encoder's std", default=1e-3)
    initial_prior_std: float = _help("std of the prior N(0, s^2) on x_0, which all start views share (0 = Eq. 4 only)", default=0.3)
    kl_weight: float = _help("weight of the KL term (1 = the ELBO)", default=1.0)
    kl_weight_start: float = _help("KL weight at epoch 0 when annealing", default=1.0)
    kl_anneal_epochs: int = _help("epochs to anneal the KL weight linearly from kl_weight_start (0 = off)", default=0)
    grad_clip: float = _help("clip the gradient norm to this (0 = off)", default=0.0)
    augment: int = _help("the encoder sees every training sequence randomized and the decoder redraws the clean frames "
                         "(world_model/augment.py; its own ranges, seeded by the run): 1 = light gain, tint and pixel "
                         "noise; 2 = also hue and a blotch field (the robust models); 0 = off", default=0)
    holdout_fraction: float = _help("fraction of each object's episodes held out for evaluation (the last ones)", default=0.1)
    objects: list[str] = _help("train on these objects of the data set only (empty = all)", default_factory=list)
    train_episodes_per_object: int = _help("train on the first this many non-held-out episodes of each object (0 = all)", default=0)
    precision: str = _help("auto (bf16 autocast where torch's CPU kernels do bf16 natively, else fp32; fp32 on CUDA) "
                           "| fp32 | bf16", default="auto")
    device: str = _help("where torch trains: auto (CUDA where torch sees one, else the CPU) | cpu | cuda", default="auto")
    num_threads: int = _help("torch CPU threads of the run, recorded in the checkpoint (0 = the process's: one, "
                             "as cnvae_suite pins it)", default=1)
    eval_every: int = _help("log held-out |correlation| every this many epochs (0 = never)", default=1)
    early_stop_patience: int = _help(
        "stop once neither held-out |r| nor the loss improved for this many epochs (0 = train every epoch)", default=0)
    early_stop_min_epochs: int = _help("never stop before this many epochs", default=5)
    early_stop_corr_delta: float = _help("a held-out min |r| gain that counts as improvement", default=0.002)
    early_stop_loss_delta: float = _help("a relative loss drop that counts as improvement (the loss is ~1e4 nats "
                                         "per transition, most of it constant)", default=1e-4)
    variant: str = _help(f"named preset the run started from: {' | '.join(VARIANTS)} (paper = Eq. 1-6 as written)", default="default")

    @classmethod
    def for_variant(cls, variant: str, **fields: Any) -> "TrainConfig":
        """The config of preset `variant`, with `fields` set on top (a field the preset fixes must agree)."""
        if variant not in VARIANTS:
            raise CnvaeError(f"variant must be one of {', '.join(VARIANTS)}, got {variant!r}")
        return cls(**{**VARIANTS[variant], **fields, "variant": variant})

    def validate(self) -> None:
        """CnvaeError naming the first bad field."""
        if self.model not in MODELS:
            raise CnvaeError(f"model must be one of {', '.join(MODELS)}, got {self.model!r}")
        if self.transition not in TRANSITIONS:
            raise CnvaeError(f"transition must be one of {', '.join(TRANSITIONS)}, got {self.transition!r}")
        if self.transition_input not in TRANSITION_INPUTS:
            raise CnvaeError(f"transition_input must be one of {', '.join(TRANSITION_INPUTS)}, got {self.transition_input!r}")
        if self.precision not in PRECISIONS:
            raise CnvaeError(f"precision must be one of {', '.join(PRECISIONS)}, got {self.precision!r}")
        if self.device not in DEVICES:
            raise CnvaeError(f"device must be one of {', '.join(DEVICES)}, got {self.device!r}")
        for name in ("epochs", "batch_size", "latent_size", "transition_hidden", "decoder_channels", "decoder_downsample"):
            if getattr(self, name) < 1:
                raise CnvaeError(f"{name} must be at least 1, got {getattr(self, name)}")
        for name in ("lr", "dt", "transition_std_init", "min_std"):
            if not getattr(self, name) > 0:
                raise CnvaeError(f"{name} must be positive, got {getattr(self, name)}")
        for name in ("kl_weight", "kl_weight_start", "grad_clip", "num_threads", "kl_anneal_epochs", "eval_every", "initial_prior_std",
                     "early_stop_patience", "early_stop_min_epochs", "train_episodes_per_object", "early_stop_corr_delta", "early_stop_loss_delta",
                     "heading_turn_rad", "overshooting"):
            if getattr(self, name) < 0:
                raise CnvaeError(f"{name} must be >= 0, got {getattr(self, name)}")
        if self.anchor_to_start and self.initial_prior_std <= 0:
            raise CnvaeError(f"anchor_to_start rolls the transition from the x_0 prior: initial_prior_std must be > 0, "
                             f"got {self.initial_prior_std}")
        if self.condition_planes and self.model != "cnvae":
            raise CnvaeError(f"condition_planes feeds the object condition to the encoder: it needs model cnvae, got {self.model!r}")
        if self.heading_turn_rad > 0 and self.latent_size != 4:
            raise CnvaeError(f"heading_turn_rad={self.heading_turn_rad} needs latent_size 4 (x, y, z, yaw), got "
                             f"{self.latent_size}; allowed: 0 (off) with any latent")
        if self.early_stop_patience and self.holdout_fraction == 0:
            raise CnvaeError("early stopping reads held-out |r|: holdout_fraction must be > 0, got 0")
        if self.early_stop_patience and self.eval_every != 1:
            raise CnvaeError(f"early stopping reads held-out |r| every epoch: eval_every must be 1, got {self.eval_every}")
        if isinstance(self.augment, bool) or self.augment not in AUGMENT_LEVELS:
            raise CnvaeError(f"augment must be one of {', '.join(f'{k} ({v})' for k, v in AUGMENT_LEVELS.items())}, "
                             f"got {self.augment!r}")
        if not 0.0 <= self.holdout_fraction < 1.0:
            raise CnvaeError(f"holdout_fraction must be in [0, 1), got {self.holdout_fraction}")
        if self.variant not in VARIANTS:
            raise CnvaeError(f"variant must be one of {', '.join(VARIANTS)}, got {self.variant!r}")
        for name, value in VARIANTS[self.variant].items():
            if getattr(self, name) != value:
                raise CnvaeError(f"variant {self.variant!r} fixes {name} = {value!r}, got {getattr(self, name)!r}; "
                                 "drop the option or the variant")

    def kl_weight_at(self, epoch: int) -> float:
        """KL weight during `epoch` (0-based)."""
        if self.kl_anneal_epochs == 0 or epoch >= self.kl_anneal_epochs:
            return self.kl_weight
        return self.kl_weight_start + (self.kl_weight - self.kl_weight_start) * epoch / self.kl_anneal_epochs

    def compute(self) -> tuple[str, str]:
        """(device, precision) this config trains with on this machine: "cpu" or "cuda", "fp32" or "bf16"."""
        device = resolve_device(self.device)
        return device, resolve_precision(self.precision, device)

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


# The TrainConfig fields NewtonianVAE takes as keywords of the same name (build_model).
MODEL_FIELDS = ("latent_size", "transition", "dt", "decoder_channels", "decoder_downsample", "transition_hidden",
                "transition_std_init", "min_std", "initial_prior_std", "heading_turn_rad", "overshooting",
                "anchor_to_start", "condition_planes")


def build_model(config: TrainConfig, image_size: tuple[int, int], condition_size: int, action_size: int = 2) -> "NewtonianVAE":
    """The model a config describes, its conv weights in channels-last layout.

    Channels-last matches the (H, W, 3) uint8 images and makes oneDNN's training steps faster; it
    changes memory layout only, not the maths.
    """
    import torch

    from cnvae_suite.world_model.model import NewtonianVAE

    model = NewtonianVAE(image_size=image_size, condition_size=condition_size, action_size=action_size,
                         **{name: getattr(config, name) for name in MODEL_FIELDS})
    return model.to(memory_format=torch.channels_last)


