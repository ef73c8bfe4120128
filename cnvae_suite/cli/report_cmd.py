"""`cnvae-suite report`: results/index.html, one static page of everything in results/."""
from __future__ import annotations

import argparse
from pathlib import Path

from cnvae_suite.bench.experiments.options import ResultsFolderOptions
from cnvae_suite.cli.options import add_command, add_options


def register(subparsers: argparse._SubParsersAction) -> None:
    """Add `report`."""
    add_options(add_command(subparsers, "report", run), ResultsFolderOptions)


def run(args: argparse.Namespace) -> int:
    """Write RESULTS/index.html: the leaderboard, a stress heat map, every table with its command, seed and
    commit, the figures and rollouts, from RESULTS alone (opens from disk, no server)."""
    # Imported here, not at the top: the CLI imports every subcommand module, and `--help` stays fast.
    from cnvae_suite.bench.report.report_page import PAGE, write_report
    from cnvae_suite.io_utils import guard_results

    guard_results(Path(args.results), [PAGE], args.overwrite)
    print(f"wrote {write_report(Path(args.results), args.overwrite)}")
    return 0
