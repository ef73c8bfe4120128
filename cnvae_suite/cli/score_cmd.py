"""`cnvae-suite score`: one method through everything the leaderboard reads, ranked among the shipped methods."""
from __future__ import annotations

import argparse

from cnvae_suite.bench.experiments.options import ScoreOptions
from cnvae_suite.cli.options import add_command, add_flags, add_options, named_checkpoints, options_from_args
from cnvae_suite.errors import CnvaeError


def register(subparsers: argparse._SubParsersAction) -> None:
    """Add `score`."""
    parser = add_command(subparsers, "score", run)
    add_options(parser, ScoreOptions)
    add_flags(parser, "checkpoint")


def run(args: argparse.Namespace) -> int:
    """Score a method: its clean Tables II/III, the board's stress cells, and its leaderboard row ranked.

    Runs the method (resumably) on RUN's frozen manifest and on the board's stress cells at the board's size
    (its seed, levels and trials per object), then writes the board with the method's row in its place to
    RESULTS_DIR/leaderboard.{csv,md,json,png} and prints the ranking. Rerun the same command to resume.
    """
    from cnvae_suite.bench.engine.methods import resolve_method
    from cnvae_suite.bench.experiments.score import run_score

    name = args.name or resolve_method(args.method).name
    checkpoints = named_checkpoints(args.checkpoint, default_name=name)
    if set(checkpoints) - {name}:
        raise CnvaeError(f"--checkpoint names {sorted(set(checkpoints) - {name})}; this run scores {name!r} alone")
    run_score(options_from_args(ScoreOptions, args, checkpoint=checkpoints.get(name)))
    return 0
