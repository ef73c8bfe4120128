"""`cnvae-suite train`: train a NewtonianVAE or Conditional NewtonianVAE on a random-walk data set."""
from __future__ import annotations

import argparse
import dataclasses
from pathlib import Path

from cnvae_suite.errors import CnvaeError
from cnvae_suite.world_model.config import (  # torch-free: --help stays fast
    DEVICES,
    MODELS,
    PRECISIONS,
    TRANSITIONS,
    VARIANTS,
    TrainConfig,
)
from cnvae_suite.bench.experiments.options import TrainFilesOptions
from cnvae_suite.cli.options import add_command, add_flag, add_options, shown_default


def _boolean(value: str) -> bool:
    """A yes/no option's value: true or false (also 1 / 0, yes / no)."""
    words = {"true": True, "1": True, "yes": True, "false": False, "0": False, "no": False}
    if value.strip().lower() not in words:
        raise argparse.ArgumentTypeError(f"expected true or false, got {value!r}")
    return words[value.strip().lower()]


_TYPES = {"int": int, "float": float, "str": str, "bool": _boolean}
# TrainConfig fields whose flag other commands share: the shared flag (flags.FLAGS), its one meaning.
SHARED_FLAGS = {"seed": "train_seed", "epochs": "epochs", "objects": "objects", "device": "device",
                "precision": "precision", "early_stop_patience": "early_stop_patience"}
CHOICES = {"model": MODELS, "precision": PRECISIONS, "device": DEVICES, "transition": TRANSITIONS,
           "variant": tuple(VARIANTS)}


def register(subparsers: argparse._SubParsersAction) -> None:
    """Add the `train` parser: its files, then one option per TrainConfig field."""
    parser = add_command(subparsers, "train", handler)
    add_options(parser, TrainFilesOptions)
    defaults = TrainConfig()
    for f in dataclasses.fields(TrainConfig):
        default = getattr(defaults, f.name)
        if f.name in SHARED_FLAGS:
            add_flag(parser, SHARED_FLAGS[f.name], dest=f.name, default=argparse.SUPPRESS, choices=CHOICES.get(f.name),
                     shown=shown_default(default))
            continue
        kwargs: dict = {"dest": f.name, "default": argparse.SUPPRESS,
                        "help": f"{f.metadata['help']} (default: {default!r})"}
        if f.name in CHOICES:
            kwargs["choices"] = CHOICES[f.name]
        else:
            kwargs["type"] = _TYPES[f.type]
        parser.add_argument("--" + f.name.replace("_", "-"), **kwargs)


def handler(args: argparse.Namespace) -> int:
    """Train a (Conditional) NewtonianVAE world model.

    Train a world model on a random-walk data set. Writes MODEL_OUT/checkpoint.pt (replaced after every epoch),
    MODEL_OUT/log.csv and MODEL_OUT/config.json. Every config field is an option; unset ones keep their default (or the
    --variant preset's value), or with --resume the stored run's value. --variant paper trains the paper's Eq.
    (1)-(4) as written (docs/paper_variant.md).
    """
    from cnvae_suite.world_model.training import train  # imports torch

    names = {f.name for f in dataclasses.fields(TrainConfig)}
    given = {name: getattr(args, name) for name in names if hasattr(args, name)}
    if "objects" in given:
        given["objects"] = list(given["objects"])
    variant = given.pop("variant", "default")
    config = TrainConfig.for_variant(variant, **given)
    # A preset's fields count as set by the user: --resume checks them against the stored run.
    overrides = set(given) | set(VARIANTS[variant]) | ({"variant"} if hasattr(args, "variant") else set())
    if not Path(args.data).exists():
        raise CnvaeError(f"data set {args.data} does not exist; create it with `cnvae-suite collect`")
    path = train(config, Path(args.data), Path(args.model_out), resume=args.resume, progress=not args.quiet,
                 overrides=overrides)
    print(path)
    return 0
