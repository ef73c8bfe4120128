"""Command-line options that several subcommands share, defined once."""
from __future__ import annotations

import argparse

from cnvae_suite.errors import CnvaeError


def add_executor_options(parser: argparse.ArgumentParser) -> None:
    """--executor and --ray-address: what runs the workers (cnvae_suite.parallel)."""
    parser.add_argument("--executor", choices=("process", "ray"), default="process",
                        help="what runs the workers: spawned processes (default) or Ray; the results do not depend on it")
    parser.add_argument("--ray-address", default=None,
                        help="Ray cluster to join with --executor ray (else $RAY_ADDRESS, else a local Ray on --workers cores)")


def require_at_least_one(args: argparse.Namespace, *names: str) -> None:
    """CnvaeError naming the first of the given options (attribute names) that is set below 1."""
    for name in names:
        value = getattr(args, name)
        if value is not None and value < 1:
            raise CnvaeError(f"--{name.replace('_', '-')} {value} must be >= 1")
