"""`cnvae-suite grasp-curve`: grasp success against pre-grasp error, per gripper (the oracle with injected offsets)."""
from __future__ import annotations

import argparse

from cnvae_suite.bench.experiments.options import GraspCurveOptions
from cnvae_suite.cli.options import add_command, add_options, options_from_args
from cnvae_suite.errors import CnvaeError


def register(subparsers: argparse._SubParsersAction) -> None:
    """Add `grasp-curve`."""
    add_options(add_command(subparsers, "grasp-curve", run), GraspCurveOptions)


def run(args: argparse.Namespace) -> int:
    """Grasp with the gripper a known distance off the object (random direction), under the strict grasp rule.

    The 2F-140 on every catalog object, the 2F-85 on the benchmark's 2F-85 objects; writes grasp_curve.csv, .md,
    .png and .json. Rerun to resume. Profiles: default (8 errors from 0 to 40 mm, 8 grasps per object and
    error) and smoke (seconds, numbers mean nothing).
    """
    from cnvae_suite.bench.experiments.grasp_curve import run_grasp_curve

    if args.seed < 0:
        raise CnvaeError(f"--error-seed {args.seed} must be >= 0")
    run_grasp_curve(options_from_args(GraspCurveOptions, args))
    return 0
