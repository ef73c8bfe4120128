"""`cnvae-suite rollouts`: per stress factor, a failing and a succeeding method's rollout of one trial, drawn."""
from __future__ import annotations

import argparse

from cnvae_suite.bench.experiments.options import RolloutOptions
from cnvae_suite.cli.options import add_command, add_options, options_from_args


def register(subparsers: argparse._SubParsersAction) -> None:
    add_options(add_command(subparsers, "rollouts", run), RolloutOptions)


def run(args: argparse.Namespace) -> int:
    """Show why methods fail: per stress factor, one trial a failing method misses and a succeeding one makes.

    Reads a stress run's folder (--stress), picks per factor the level (2, then 3, 4, 1) where the image methods
    differ most plainly, reruns its weakest and strongest image method on the first trial the weakest misses, and
    writes rollouts.jpg (start, middle and end frame of each, with the error in mm) and rollouts.json into that
    folder, for the report page.
    """
    from cnvae_suite.bench.experiments.rollouts import run_rollouts

    run_rollouts(options_from_args(RolloutOptions, args))
    return 0
