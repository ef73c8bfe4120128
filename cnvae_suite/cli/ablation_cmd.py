"""`cnvae-suite ablation`: the ladder from the paper-exact variant to our default, one change at a time."""
from __future__ import annotations

import argparse

from cnvae_suite.bench.experiments.options import RunOptions
from cnvae_suite.cli.options import add_command, add_run_options, require_at_least_one


def register(subparsers: argparse._SubParsersAction) -> None:
    parser = add_command(subparsers, "ablation", run)
    parser.add_argument("--profile", default="paper", help="benchmark profile whose data set to use (default paper)")
    parser.add_argument("--trials-per-object", type=int, default=10,
                        help="positioning trials per known object and rung/model/goal (default 10)")
    parser.add_argument("--epochs", type=int, default=None, help="every rung's epoch cap (default 40)")
    parser.add_argument("--early-stop-patience", type=int, default=5,
                        help="every rung stops once held-out |r| and loss did not improve for this many epochs (0: never; default 5)")
    add_run_options(parser, results_dir="where ablation.* go (default results/ for paper, runs/<profile>/results otherwise)")


def run(args: argparse.Namespace) -> int:
    """From the paper-exact variant to our default one change at a time: Table I |r| and positioning per rung.

    Train NVAE and CNVAE per rung (cnvae_suite.bench.experiments.ablation.RUNGS) on the benchmark profile's data
    set, then Table I (held-out |r|) and positioning trials with both goal protocols; writes ablation.csv, .md,
    .json and .png to the results folder. Every rung stops on a plateau (--early-stop-patience). Rerun to
    resume.
    """
    from cnvae_suite.bench.experiments.ablation import AblationOptions, run_ablation
    from cnvae_suite.bench.experiments.benchmark import get_profile

    get_profile(args.profile)
    require_at_least_one(args, "workers", "trials_per_object", "epochs")
    run_ablation(AblationOptions(**RunOptions.fields_from_args(args), profile=args.profile, epochs=args.epochs,
                                 trials_per_object=args.trials_per_object, early_stop_patience=args.early_stop_patience))
    return 0
