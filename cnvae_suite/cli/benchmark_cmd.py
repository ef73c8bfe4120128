"""`cnvae-suite benchmark`: the whole pipeline (collect, train, Tables I-III) with one command."""
from __future__ import annotations

import argparse

from cnvae_suite.bench.experiments.options import RunOptions
from cnvae_suite.cli.options import add_command, add_run_options, require_at_least_one, seed_list
from cnvae_suite.errors import CnvaeError
from cnvae_suite.objects.assets import fetch_assets, resolve_ycb_root


def register(subparsers: argparse._SubParsersAction) -> None:
    parser = add_command(subparsers, "benchmark", run)
    parser.add_argument("--profile", default="quick", help="smoke (every stage wired in about a minute; numbers mean nothing), quick (a few minutes; the default) or paper (the paper's sizes)")
    parser.add_argument("--train-seeds", type=seed_list, default=(), metavar="K,K,...",
                        help="train NVAE/CNVAE once per seed and run the same trials with each; tables report the mean "
                        "and spread over seeds (default: --seed alone; seed --seed keeps the single-seed paths)")
    parser.add_argument("--data-seeds", type=seed_list, default=(), metavar="D,D,...",
                        help="collect, train and freeze a manifest once per data seed; tables pool them and report the "
                        "spread over data seeds beside that over training seeds (default: --seed alone; the first "
                        "keeps runs/<profile>, data seed d runs in runs/<profile>_seed<d> with training seed d)")
    parser.add_argument("--object-set", default=None,
                        help="a packaged object set instead of the Table II objects: paper_real (the paper's Table III "
                        "objects, primitive proxies where YCB_sim has no mesh); runs go to runs/<profile>_<set>/")
    parser.add_argument("--epochs", type=int, default=None, help="override the profile's training epochs")
    add_run_options(parser, results_dir="tables and pictures (default results/ for paper, results/<set> with "
                    "--object-set; runs/<profile>/results otherwise)")


def run(args: argparse.Namespace) -> int:
    """Run the whole pipeline: collect, train NVAE and CNVAE, Tables I, II and III.

    Collect (if the data set is missing), train (if checkpoints are missing), then Table I (latent correlation),
    Table II (positioning) and Table III (grasping). Rerun to resume.
    """
    from cnvae_suite.bench.experiments.benchmark import BenchmarkOptions, get_profile, run_benchmark

    get_profile(args.profile)
    require_at_least_one(args, "workers", "epochs")
    _ensure_assets(args.ycb_root)
    run_benchmark(BenchmarkOptions(**RunOptions.fields_from_args(args), profile=args.profile, train_seeds=args.train_seeds,
                                   data_seeds=args.data_seeds, object_set=args.object_set, epochs=args.epochs))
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
