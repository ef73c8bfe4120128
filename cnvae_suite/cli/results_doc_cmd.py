"""`cnvae-suite results-doc`: regenerate docs/results.md from the tables and sidecars in results/."""
from __future__ import annotations

import argparse
from pathlib import Path

from cnvae_suite.bench.experiments.options import ResultsDocOptions
from cnvae_suite.cli.options import add_command, add_options


def register(subparsers: argparse._SubParsersAction) -> None:
    """Add `results-doc`."""
    add_options(add_command(subparsers, "results-doc", run), ResultsDocOptions)


def run(args: argparse.Namespace) -> int:
    """Regenerate docs/results.md from results/ (every table with its command, seed and commit).

    Write docs/results.md from the tables (*.md) and sidecars (*.json) in the results folder: each table with
    the command that made it, its seed, commit and wall time, and its pictures. Nothing in it is typed by hand;
    rerun after a command writes new results (cnvae_suite/bench/report/results_doc.py).
    """
    # Imported here, not at the top: the CLI imports every subcommand module, and `--help` stays fast.
    from cnvae_suite.bench.report.results_doc import write_results_doc

    out = write_results_doc(Path(args.results), Path(args.doc_out))
    print(f"wrote {out}")
    return 0
