"""`cnvae-suite grasp-curve`: grasp success against pre-grasp error, per gripper (the oracle with injected offsets)."""
from __future__ import annotations

import argparse

from cnvae_suite.bench.experiments.options import RunOptions
from cnvae_suite.cli.options import add_command, add_run_options
from cnvae_suite.errors import CnvaeError


def register(subparsers: argparse._SubParsersAction) -> None:
    """Add `grasp-curve`."""
    parser = add_command(subparsers, "grasp-curve", run)
    parser.add_argument("--size", default="default",
                        help="default (8 errors from 0 to 40 mm, 8 grasps per object and error; about 3 min on 2 cores) "
                             "or smoke (seconds)")
    add_run_options(parser, without=("device", "precision"), seed="seed of the injected errors' directions (default 0)",
                    results_dir="where grasp_curve.* go (default results/grasp_curve/ for the default size, the run "
                    "folder's results/grasp_curve/ otherwise)")


def run(args: argparse.Namespace) -> int:
    """Grasp with the gripper a known distance off the object (random direction), under the strict grasp rule:
    the 2F-140 on every catalog object, the 2F-85 on the benchmark's 2F-85 objects; writes grasp_curve.csv,
    .md, .png and .json. Rerun to resume (cnvae_suite/bench/experiments/grasp_curve.py)."""
    from cnvae_suite.bench.experiments.grasp_curve import GraspCurveOptions, run_grasp_curve

    if args.seed < 0:
        raise CnvaeError(f"--seed {args.seed} must be >= 0")
    run_grasp_curve(GraspCurveOptions(**RunOptions.fields_from_args(args), size=args.size))
    return 0
