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

def _boolean(value: str) -> bool:
    """A yes/no option's value: true or false (also 1 / 0, yes / no)."""
    words = {"true": True, "1": True, "yes": True, "false": False, "0": False, "no": False}
    if value.strip().lower() not in words:
        raise argparse.ArgumentTypeError(f"expected true or false, got {value!r}")
    return words[value.strip().lower()]


_TYPES = {"int": int, "float": float, "str": str, "bool": _boolean}


def _object_list(value: str) -> list[str]:
    names = [name.strip() for name in value.split(",") if name.strip()]
    if not names:
        raise argparse.ArgumentTypeError(f"expected comma-separated object names, got {value!r}")
    return names

from cnvae_suite.cli.options import add_command


def register(subparsers: argparse._SubParsersAction) -> None:
    """Add the `train` parser: fixed options plus one option per TrainConfig field."""
    parser = add_command(subparsers, "train", handler)
    parser.add_argument("--data", required=True, type=Path, help="HDF5 data set written by `cnvae-suite collect`")
    parser.add_argument("--out", required=True, type=Path, help="run folder for the checkpoint and logs")
    parser.add_argument("--resume", action="store_true", help="continue the checkpoint in --out exactly where it stopped")
    parser.add_argument("--quiet", action="store_true", help="no config print-out or progress bar")
    defaults = TrainConfig()
    for f in dataclasses.fields(TrainConfig):
        flag = "--" + f.name.replace("_", "-")
        help_text = f"{f.metadata['help']} (default: {getattr(defaults, f.name)!r})"
        kwargs: dict = {"dest": f.name, "default": argparse.SUPPRESS, "help": help_text}
        if f.name == "model":
            kwargs["choices"] = MODELS
        elif f.name == "precision":
            kwargs["choices"] = PRECISIONS
        elif f.name == "device":
            kwargs["choices"] = DEVICES
        elif f.name == "transition":
            kwargs["choices"] = TRANSITIONS
        elif f.name == "variant":
            kwargs["choices"] = tuple(VARIANTS)
        elif f.name == "objects":
            kwargs.update(type=_object_list, metavar="A,B")
        else:
            kwargs["type"] = _TYPES[f.type]
        parser.add_argument(flag, **kwargs)


def handler(args: argparse.Namespace) -> int:
    """Train a (Conditional) NewtonianVAE world model.

    Train a world model on a random-walk data set. Writes OUT/checkpoint.pt (replaced after every epoch),
    OUT/log.csv and OUT/config.json. Every config field is an option; unset ones keep their default (or the
    --variant preset's value), or with --resume the stored run's value. --variant paper trains the paper's Eq.
    (1)-(4) as written (docs/paper_variant.md).
    """
    from cnvae_suite.world_model.training import train  # imports torch

    names = {f.name for f in dataclasses.fields(TrainConfig)}
    given = {name: getattr(args, name) for name in names if hasattr(args, name)}
    variant = given.pop("variant", "default")
    config = TrainConfig.for_variant(variant, **given)
    # A preset's fields count as set by the user: --resume checks them against the stored run.
    overrides = set(given) | set(VARIANTS[variant]) | ({"variant"} if hasattr(args, "variant") else set())
    if not args.data.exists():
        raise CnvaeError(f"data set {args.data} does not exist; create it with `cnvae-suite collect`")
    path = train(config, args.data, args.out, resume=args.resume, progress=not args.quiet, overrides=overrides)
    print(path)
    return 0
