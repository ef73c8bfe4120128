"""`cnvae-suite benchmark`: the whole pipeline (collect, train, Tables I-III) with one command."""
from __future__ import annotations

import argparse

from cnvae_suite.bench.experiments.options import BenchmarkOptions
from cnvae_suite.cli.options import add_command, add_options, options_from_args
from cnvae_suite.errors import CnvaeError
from cnvae_suite.objects.assets import fetch_assets, resolve_ycb_root


def register(subparsers: argparse._SubParsersAction) -> None:
    add_options(add_command(subparsers, "benchmark", run), BenchmarkOptions)


def run(args: argparse.Namespace) -> int:
    """Run the whole pipeline: collect, train NVAE and CNVAE, Tables I, II and III.

    Collect (if the data set is missing), train (if checkpoints are missing), then Table I (latent correlation),
    Table II (positioning) and Table III (grasping). Rerun to resume. Profiles: smoke (every stage wired, numbers
    mean nothing), quick (the default, a few minutes) and paper (the paper's sizes, tables to results/).
    """
    from cnvae_suite.bench.experiments.benchmark import get_profile, run_benchmark

    get_profile(args.profile)
    _ensure_assets(args.ycb_root)
    run_benchmark(options_from_args(BenchmarkOptions, args))
    return 0


def _ensure_assets(ycb_root: str | None) -> None:
    """Fetch the YCB assets into the cache when none are found (the main job's first run)."""
    try:
        resolve_ycb_root(ycb_root)
    except CnvaeError:
        if ycb_root is not None:
            raise
        print("YCB assets not found: fetching them into the cache (set CNVAE_YCB_ROOT to use a local copy)")
        fetch_assets()
