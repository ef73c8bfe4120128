"""`cnvae-suite leaderboard`: rank every method from a results folder's Tables II/III and stress suite."""
from __future__ import annotations

import argparse
from pathlib import Path

from cnvae_suite.bench.experiments.options import ResultsFolderOptions
from cnvae_suite.cli.options import add_command, add_options


def register(subparsers: argparse._SubParsersAction) -> None:
    add_options(add_command(subparsers, "leaderboard", run), ResultsFolderOptions)


def run(args: argparse.Namespace) -> int:
    """Rank every method: clean Tables II/III beside the stress suite, into RESULTS/leaderboard.{csv,md,json}.

    Reads RESULTS/table2_positioning.csv, table3_grasping.csv and stress/stress_long.csv (a benchmark run and a
    stress run of it), and writes one row per method, sorted by its mean success over the image-side stress factors
    at levels 1-2, then over those its training never randomized, then by clean success. Where RESULTS also
    holds a 4-DoF run's tables (table2_4dof.csv, table3_4dof.csv), it writes leaderboard_4dof.{csv,md,json} too:
    one row per 4-DoF method, sorted by tight pose success.
    """
    # Imported here, not at the top: the CLI imports every subcommand module, and `--help` stays fast.
    from cnvae_suite.bench.report.leaderboard import BOARD_FILES, write_leaderboard
    from cnvae_suite.bench.report.leaderboard_4dof import BOARD_4DOF_FILES, has_fourdof_tables, write_leaderboard_4dof
    from cnvae_suite.io_utils import guard_results

    results_dir = Path(args.results)
    fourdof = has_fourdof_tables(results_dir)
    guard_results(results_dir, BOARD_FILES + (BOARD_4DOF_FILES if fourdof else ()), args.overwrite)
    paths = list(write_leaderboard(results_dir, args.command_line).values())
    if fourdof:
        paths += write_leaderboard_4dof(results_dir, args.command_line).values()
    print(f"wrote {', '.join(str(p) for p in paths)}")
    return 0
