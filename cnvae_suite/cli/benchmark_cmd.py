"""`cnvae-suite benchmark`: the whole pipeline (collect, train, Tables I-III) with one command."""
from __future__ import annotations

import argparse

from cnvae_suite.cli.options import add_executor_options, require_at_least_one


def register(subparsers: argparse._SubParsersAction) -> None:
    parser = subparsers.add_parser(
        "benchmark",
        help="run the whole pipeline: collect, train NVAE and CNVAE, Tables I, II and III",
        description="Collect (if the data set is missing), train (if checkpoints are missing), then Table I "
        "(latent correlation), Table II (positioning) and Table III (grasping). Rerun to resume.",
    )
    parser.add_argument("--profile", default="quick", help="quick (a smoke run of a few minutes) or paper (the paper's sizes)")
    parser.add_argument("--seed", type=int, default=0, help="seed of collection, training and trial manifest (default 0)")
    parser.add_argument("--train-seeds", type=_seed_list, default=(), metavar="K,K,...",
                        help="train NVAE/CNVAE once per seed and run the same trials with each; tables report the mean "
                        "and spread over seeds (default: --seed alone; seed --seed keeps the single-seed paths)")
    parser.add_argument("--workers", type=int, default=None, help="trial processes (default: the number of cores)")
    parser.add_argument("--runs-dir", default="runs", help="data sets, checkpoints and trial files (default runs/)")
    parser.add_argument("--results-dir", default=None,
                        help="tables and pictures (default results/ for paper, runs/<profile>/results otherwise)")
    parser.add_argument("--objects-file", action="append", default=[], help="extra object spec TOML (repeatable)")
    parser.add_argument("--object-set", default=None,
                        help="a packaged object set instead of the Table II objects: paper_real (the paper's Table III "
                        "objects, primitive proxies where YCB_sim has no mesh); runs go to runs/<profile>_<set>/")
    parser.add_argument("--ycb-root", default=None, help="YCB_sim folder (else $CNVAE_YCB_ROOT, else the cache)")
    parser.add_argument("--epochs", type=int, default=None, help="override the profile's training epochs")
    add_executor_options(parser)
    parser.add_argument("--overwrite", action="store_true", help="replace result files that cnvae-suite did not write")
    parser.add_argument("--no-progress", action="store_true", help="no progress bars")
    parser.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from cnvae_suite.bench.pipeline import BenchmarkOptions, get_profile, run_benchmark

    get_profile(args.profile)
    require_at_least_one(args, "workers")
    _ensure_assets(args.ycb_root)
    run_benchmark(BenchmarkOptions(
        profile=args.profile, seed=args.seed, workers=args.workers, runs_dir=args.runs_dir,
        results_dir=args.results_dir, objects_file=tuple(args.objects_file), object_set=args.object_set, ycb_root=args.ycb_root,
        train_seeds=args.train_seeds,
        epochs=args.epochs, progress=not args.no_progress, overwrite=args.overwrite, executor=args.executor,
        ray_address=args.ray_address, command=args.command_line,
    ))
    return 0


def _seed_list(value: str) -> tuple[int, ...]:
    """"0,1,2" -> (0, 1, 2)."""
    try:
        seeds = tuple(int(part) for part in value.split(",") if part.strip())
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected comma-separated whole numbers such as 0,1,2, got {value!r}") from None
    if not seeds or len(set(seeds)) != len(seeds):
        raise argparse.ArgumentTypeError(f"expected distinct comma-separated seeds such as 0,1,2, got {value!r}")
    return seeds


def _ensure_assets(ycb_root: str | None) -> None:
    """Fetch the YCB assets into the cache when none are found (the main job's first run)."""
    from cnvae_suite.errors import CnvaeError
    from cnvae_suite.objects.assets import fetch_assets, resolve_ycb_root

    try:
        resolve_ycb_root(ycb_root)
    except CnvaeError:
        if ycb_root is not None:
            raise
        print("YCB assets not found: fetching them into the cache (set CNVAE_YCB_ROOT to use a local copy)")
        fetch_assets()
