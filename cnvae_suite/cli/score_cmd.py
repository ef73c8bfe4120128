"""`cnvae-suite score`: one method through everything the leaderboard reads, ranked among the shipped methods."""
from __future__ import annotations

import argparse

from cnvae_suite.bench.experiments.options import RunOptions
from cnvae_suite.cli.options import add_checkpoint_option, add_command, add_run_options, named_checkpoints, require_at_least_one
from cnvae_suite.errors import CnvaeError


def register(subparsers: argparse._SubParsersAction) -> None:
    """Add `score`."""
    parser = add_command(subparsers, "score", run)
    parser.add_argument("--run", default="runs/paper", help="the benchmark run the board was made on (default runs/paper)")
    parser.add_argument("--method", required=True, help="method reference: a registered name, an entry point or "
                        "package.module:factory")
    parser.add_argument("--name", default=None, help="its name in the tables and on the board (default: the method's own)")
    add_checkpoint_option(parser, "the method's artifact, PATH or NAME=PATH")
    parser.add_argument("--board", default=None, help="results folder of the shipped leaderboard: Tables II/III, "
                        "stress/ and leaderboard.csv (default results/)")
    add_run_options(parser, without=("seed", "runs_dir", "precision"), results_dir="outputs (default RUN/results/score/NAME)")


def run(args: argparse.Namespace) -> int:
    """Score a method: its clean Tables II/III, the board's stress cells, and its leaderboard row ranked.

    Runs the method (resumably) on RUN's frozen manifest and on the image-side stress factors at the board's size
    (its seed, levels and trials per object), then writes the board with the method's row in its place to
    RESULTS_DIR/leaderboard.{csv,md,json,png} and prints the ranking. Rerun the same command to resume.
    """
    from cnvae_suite.bench.engine.methods import resolve_method
    from cnvae_suite.bench.experiments.score import ScoreOptions, run_score

    require_at_least_one(args, "workers")
    name = args.name or resolve_method(args.method).name
    checkpoints = named_checkpoints(args.checkpoint, default_name=name)
    if set(checkpoints) - {name}:
        raise CnvaeError(f"--checkpoint names {sorted(set(checkpoints) - {name})}; this run scores {name!r} alone")
    run_score(ScoreOptions(**RunOptions.fields_from_args(args), run=args.run, method=args.method, name=args.name,
                           checkpoint=checkpoints.get(name), board=args.board))
    return 0
