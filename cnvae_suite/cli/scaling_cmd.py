"""`cnvae-suite scaling`: NVAE against CNVAE as the number of training objects and the data grow."""
from __future__ import annotations

import argparse

from cnvae_suite.bench.experiments.options import RunOptions
from cnvae_suite.cli.options import add_command, add_run_options, counts_list, require_at_least_one
from cnvae_suite.errors import CnvaeError


def register(subparsers: argparse._SubParsersAction) -> None:
    """Add `scaling`."""
    parser = add_command(subparsers, "scaling", run)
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
    # The objects are the catalog's YCB ones and the run's own procedural family: no --objects-file.
    add_run_options(parser, without=("objects_file",),
                    seed="seed of the procedural objects, collection, training and trial manifest (default 0)",
                    results_dir="where scaling.* go (default results/ for the default size, the run folder's results/ "
                    "otherwise)")


def run(args: argparse.Namespace) -> int:
    """Scaling curves: Table I |r| and positioning of NVAE and CNVAE against object count and episodes per object.

    Collect one data set (the YCB objects, then seeded procedural boxes and cylinders), train NVAE and CNVAE on
    every point of the object-count and data-size axes with the same update budget, then Table I (held-out |r|)
    and positioning trials per point; writes scaling.csv, .md, .json and .png. Rerun to resume
    (cnvae_suite/bench/experiments/scaling.py, docs/scaling.md).
    """
    from cnvae_suite.bench.experiments.scaling import ScalingOptions, run_scaling

    require_at_least_one(args, "workers", "trials_per_object", "update_budget", "count_axis_episodes", "size_axis_objects")
    if args.seed < 0:
        raise CnvaeError(f"--seed {args.seed} must be >= 0")
    run_scaling(ScalingOptions(
        **RunOptions.fields_from_args(args), size=args.size, object_counts=counts_list(args.object_counts, "--object-counts"),
        episodes=counts_list(args.episodes, "--episodes"),
        count_axis_episodes=args.count_axis_episodes, size_axis_objects=args.size_axis_objects,
        trials_per_object=args.trials_per_object, update_budget=args.update_budget))
    return 0
