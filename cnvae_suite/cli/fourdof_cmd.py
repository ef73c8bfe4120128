"""`cnvae-suite fourdof`: pre-grasp in x, y, z and yaw, 4-DoF CNVAE against xy-only CNVAE and the oracle."""
from __future__ import annotations

import argparse

from cnvae_suite.bench.experiments.options import RunOptions
from cnvae_suite.cli.options import add_command, add_run_options, require_at_least_one, seed_list


def register(subparsers: argparse._SubParsersAction) -> None:
    parser = add_command(subparsers, "fourdof", run)
    parser.add_argument("--profile", default="small", help="paper (the published one: the paper's 10 objects, 120 walks and 50 trials each; 4,802 s with --train-seeds 0,1 on 2 AVX-512 BF16 cores, beside the test suite for 40 minutes), small (default, about 40 minutes with one worker) or smoke (under a minute, numbers mean nothing)")
    parser.add_argument("--train-seeds", type=seed_list, default=(), metavar="K,K,...",
                        help="train the 4-D CNVAE, the 4-D NVAE and the xy-only CNVAE once per seed and run the same "
                        "trials with each; tables pool them and report the mean and spread over seeds (default: --seed "
                        "alone; seed --seed keeps the single-seed paths, so a single-seed run resumes into this)")
    parser.add_argument("--epochs", type=int, default=None, help="override the profile's training epochs (of the 4-D models; the paper profile's xy-only model keeps its 30)")
    add_run_options(parser, results_dir="where the tables go (default results/ for paper, runs/fourdof_<profile>/results "
                    "otherwise)")


def run(args: argparse.Namespace) -> int:
    """Pre-grasp in x, y, z and yaw (PreGrasp4DoF): 4-DoF Tables II and III.

    Collect 4-D (POSE_4DOF) and planar random walks, train a 4-D-latent CNVAE and NVAE and the xy-only CNVAE (once
    per --train-seeds seed), run them and the 4-DoF and xy-only oracles on one frozen manifest (random object yaw
    and start height), and write table2_4dof and table3_4dof (.csv, .md, .json sidecar). Rerun to resume.
    """
    from cnvae_suite.bench.experiments.fourdof import FourDoFOptions, get_profile, run_fourdof

    get_profile(args.profile)
    require_at_least_one(args, "workers", "epochs")
    run_fourdof(FourDoFOptions(**RunOptions.fields_from_args(args), profile=args.profile, epochs=args.epochs,
                               train_seeds=args.train_seeds))
    return 0
