"""`cnvae-suite ablation`: the ladder from the paper-exact variant to our default, one change at a time."""
from __future__ import annotations

import argparse

from cnvae_suite.bench.experiments.options import AblationOptions
from cnvae_suite.cli.options import add_command, add_options, options_from_args


def register(subparsers: argparse._SubParsersAction) -> None:
    add_options(add_command(subparsers, "ablation", run), AblationOptions)


def run(args: argparse.Namespace) -> int:
    """From the paper-exact variant to our default one change at a time: Table I |r| and positioning per rung.

    Train NVAE and CNVAE per rung (cnvae_suite.bench.experiments.ablation.RUNGS) on the data set of the
    benchmark profile --profile, then Table I (held-out |r|) and positioning trials with both goal protocols;
    writes ablation.csv, .md, .json and .png to the results folder. Every rung stops on a plateau
    (--early-stop-patience). Rerun to resume.
    """
    from cnvae_suite.bench.experiments.ablation import run_ablation
    from cnvae_suite.bench.experiments.benchmark import get_profile

    get_profile(args.profile)
    run_ablation(options_from_args(AblationOptions, args))
    return 0
