"""`cnvae-suite ablation`: the ladder from the paper-exact variant to our default, one change at a time."""
from __future__ import annotations

import argparse

from cnvae_suite.cli.options import require_at_least_one


def register(subparsers: argparse._SubParsersAction) -> None:
    parser = subparsers.add_parser(
        "ablation",
        help="from the paper-exact variant to our default one change at a time: Table I |r| and positioning per rung",
        description="Train NVAE and CNVAE per rung (cnvae_suite.bench.ablation.RUNGS) on the benchmark profile's data "
        "set, then Table I (held-out |r|) and positioning trials with both goal protocols; writes ablation.csv, .md, "
        ".json and .png to the results folder. Every rung stops on a plateau (--early-stop-patience). Rerun to resume.",
    )
    parser.add_argument("--profile", default="paper", help="benchmark profile whose data set to use (default paper)")
    parser.add_argument("--seed", type=int, default=0, help="seed of collection, training and trial manifest (default 0)")
    parser.add_argument("--trials-per-object", type=int, default=10,
                        help="positioning trials per known object and rung/model/goal (default 10)")
    parser.add_argument("--epochs", type=int, default=None, help="every rung's epoch cap (default 40)")
    parser.add_argument("--early-stop-patience", type=int, default=5,
                        help="every rung stops once held-out |r| and loss did not improve for this many epochs (0: never; default 5)")
    parser.add_argument("--workers", type=int, default=None, help="trial processes (default: the number of cores)")
    parser.add_argument("--runs-dir", default="runs", help="data sets, checkpoints and trial files (default runs/)")
    parser.add_argument("--results-dir", default=None,
                        help="where ablation.* go (default results/ for paper, runs/<profile>/results otherwise)")
    parser.add_argument("--objects-file", action="append", default=[], help="extra object spec TOML (repeatable)")
    parser.add_argument("--ycb-root", default=None, help="YCB_sim folder (else $CNVAE_YCB_ROOT, else the cache)")
    parser.add_argument("--overwrite", action="store_true", help="replace result files that cnvae-suite did not write")
    parser.add_argument("--no-progress", action="store_true", help="no progress bars")
    parser.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from cnvae_suite.bench.ablation import AblationOptions, run_ablation
    from cnvae_suite.bench.pipeline import BenchmarkOptions, get_profile

    get_profile(args.profile)
    require_at_least_one(args, "workers", "trials_per_object")
    bench = BenchmarkOptions(
        profile=args.profile, seed=args.seed, workers=args.workers, runs_dir=args.runs_dir, results_dir=args.results_dir,
        objects_file=tuple(args.objects_file), ycb_root=args.ycb_root, epochs=args.epochs, progress=not args.no_progress,
        overwrite=args.overwrite, command=args.command_line,
    )
    sidecar = run_ablation(AblationOptions(benchmark=bench, trials_per_object=args.trials_per_object,
                                           early_stop_patience=args.early_stop_patience))
    print(f"wall time: {sidecar['wall_time_s']}")
    return 0
