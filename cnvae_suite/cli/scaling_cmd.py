"""`cnvae-suite scaling`: NVAE against CNVAE as the number of training objects and the data grow."""
from __future__ import annotations

import argparse

from cnvae_suite.cli.options import add_executor_options, require_at_least_one
from cnvae_suite.errors import CnvaeError


def register(subparsers: argparse._SubParsersAction) -> None:
    """Add `scaling`."""
    parser = subparsers.add_parser(
        "scaling",
        help="scaling curves: Table I |r| and positioning of NVAE and CNVAE against object count and episodes per object",
        description="Collect one data set (the YCB objects, then seeded procedural boxes and cylinders), train NVAE and "
        "CNVAE on every point of the object-count and data-size axes with the same update budget, then Table I "
        "(held-out |r|) and positioning trials per point; writes scaling.csv, .md, .json and .png. Rerun to resume "
        "(cnvae_suite/bench/scaling.py, docs/scaling.md).",
    )
    parser.add_argument("--size", default="default", help="default (about 25 min on 2 cores) or smoke (seconds)")
    parser.add_argument("--object-counts", default=None, metavar="N,N,...",
                        help="training objects along the object-count axis (default 2,5,10,20,40)")
    parser.add_argument("--episodes", default=None, metavar="K,K,...",
                        help="training episodes per object along the data-size axis (default 5,10,30)")
    parser.add_argument("--count-axis-episodes", type=int, default=None,
                        help="training episodes per object along the object-count axis (default 10)")
    parser.add_argument("--size-axis-objects", type=int, default=None,
                        help="training objects along the data-size axis (default 10)")
    parser.add_argument("--trials-per-object", type=int, default=None,
                        help="positioning trials per trial object, point and model (default 10)")
    parser.add_argument("--update-budget", type=int, default=None,
                        help="Adam updates per model whatever its data size (default 1000)")
    parser.add_argument("--seed", type=int, default=0,
                        help="seed of the procedural objects, collection, training and trial manifest (default 0)")
    parser.add_argument("--workers", type=int, default=None, help="collection, training and trial processes (default: the cores)")
    add_executor_options(parser)
    parser.add_argument("--runs-dir", default="runs", help="data, checkpoints and trial files go to RUNS/scaling* (default runs/)")
    parser.add_argument("--results-dir", default=None,
                        help="where scaling.* go (default results/ for the default size, the run folder's results/ otherwise)")
    parser.add_argument("--ycb-root", default=None, help="YCB_sim folder (else $CNVAE_YCB_ROOT, else the cache)")
    parser.add_argument("--overwrite", action="store_true", help="replace result files that cnvae-suite did not write")
    parser.add_argument("--no-progress", action="store_true", help="no progress bars")
    parser.set_defaults(func=run)


def _counts(text: str | None, flag: str) -> tuple[int, ...] | None:
    """"2,5,10" -> (2, 5, 10); CnvaeError naming the flag for anything else."""
    if text is None:
        return None
    try:
        return tuple(int(part) for part in text.split(","))
    except ValueError:
        raise CnvaeError(f"{flag} {text!r} must be whole numbers separated by commas, e.g. 2,5,10") from None


def run(args: argparse.Namespace) -> int:
    from cnvae_suite.bench.scaling import ScalingOptions, run_scaling

    require_at_least_one(args, "workers", "trials_per_object", "update_budget", "count_axis_episodes", "size_axis_objects")
    if args.seed < 0:
        raise CnvaeError(f"--seed {args.seed} must be >= 0")
    sidecar = run_scaling(ScalingOptions(
        size=args.size, object_counts=_counts(args.object_counts, "--object-counts"),
        episodes=_counts(args.episodes, "--episodes"),
        count_axis_episodes=args.count_axis_episodes, size_axis_objects=args.size_axis_objects,
        trials_per_object=args.trials_per_object, update_budget=args.update_budget, seed=args.seed,
        workers=args.workers, executor=args.executor, ray_address=args.ray_address, runs_dir=args.runs_dir,
        results_dir=args.results_dir, ycb_root=args.ycb_root, progress=not args.no_progress, overwrite=args.overwrite,
        command=args.command_line,
    ))
    print(f"wall time: {sidecar['wall_time_s']}")
    return 0
