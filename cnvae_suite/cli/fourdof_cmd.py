"""`cnvae-suite fourdof`: pre-grasp in x, y, z and yaw, 4-DoF CNVAE against xy-only CNVAE and the oracle."""
from __future__ import annotations

import argparse

from cnvae_suite.bench.experiments.options import FourDoFOptions
from cnvae_suite.cli.options import add_command, add_options, options_from_args


def register(subparsers: argparse._SubParsersAction) -> None:
    add_options(add_command(subparsers, "fourdof", run), FourDoFOptions)


def run(args: argparse.Namespace) -> int:
    """Pre-grasp in x, y, z and yaw (PreGrasp4DoF): 4-DoF Tables II and III.

    Collect 4-D (POSE_4DOF) and planar random walks, train a 4-D-latent CNVAE and NVAE and the xy-only CNVAE (once
    per --train-seeds seed), run them and the 4-DoF and xy-only oracles on one frozen manifest (random object yaw
    and start height), and write table2_4dof and table3_4dof (.csv, .md, .json sidecar). Rerun to resume.
    Profiles: paper (the published one: the paper's 10 objects, 120 walks and 50 trials each), small (the
    default) and smoke (under a minute, numbers mean nothing).
    """
    from cnvae_suite.bench.experiments.fourdof import get_profile, run_fourdof

    get_profile(args.profile)
    run_fourdof(options_from_args(FourDoFOptions, args))
    return 0
