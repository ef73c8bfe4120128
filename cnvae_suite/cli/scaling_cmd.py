"""`cnvae-suite scaling`: NVAE against CNVAE as the number of training objects and the data grow."""
from __future__ import annotations

import argparse

from cnvae_suite.bench.experiments.options import ScalingOptions
from cnvae_suite.cli.options import add_command, add_options, options_from_args
from cnvae_suite.errors import CnvaeError


def register(subparsers: argparse._SubParsersAction) -> None:
    """Add `scaling`."""
    add_options(add_command(subparsers, "scaling", run), ScalingOptions)


def run(args: argparse.Namespace) -> int:
    """Scaling curves: Table I |r| and positioning of NVAE and CNVAE against object count and episodes per object.

    Collect one data set (the YCB objects, then seeded procedural boxes and cylinders), train NVAE and CNVAE on
    every point of the object-count and data-size axes with the same update budget, then Table I (held-out |r|)
    and positioning trials per point; writes scaling.csv, .md, .json and .png. Rerun to resume
    (docs/scaling.md). Profiles: default (the published one) and smoke (seconds, numbers mean nothing).
    """
    from cnvae_suite.bench.experiments.scaling import run_scaling

    if args.seed < 0:
        raise CnvaeError(f"--seed {args.seed} must be >= 0")
    run_scaling(options_from_args(ScalingOptions, args))
    return 0
