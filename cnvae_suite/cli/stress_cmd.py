"""`cnvae-suite stress`: every method x perturbation factor x level on a benchmark run (resumable)."""
from __future__ import annotations

import argparse

from cnvae_suite.bench.experiments.options import StressOptions
from cnvae_suite.cli.options import add_command, add_flags, add_options, named_checkpoints, options_from_args
from cnvae_suite.errors import CnvaeError


def register(subparsers: argparse._SubParsersAction) -> None:
    """Add `stress`."""
    parser = add_command(subparsers, "stress", run)
    add_options(parser, StressOptions)
    add_flags(parser, "checkpoint", "list_factors")


def run(args: argparse.Namespace) -> int:
    """Stress suite: success of each method under lighting, camera, image, object, dynamics and action
    perturbations.

    Read a benchmark run's env_meta and checkpoints, freeze a seeded stress manifest in the results folder and
    run every method x factor x level (level 0 once, shared). Writes stress_long.csv, summary.csv/.md,
    stress_<factor>.png and stress.json. Rerun the same command to resume.
    """
    from cnvae_suite.bench.experiments.stress import run_stress

    if args.list_factors:
        from cnvae_suite.bench.experiments.stress import suite_factors
        from cnvae_suite.envs.perturbations import factor_of

        for name in suite_factors(args.suite):
            factor = factor_of(name)
            levels = ", ".join(f"{m:g}" for m in factor.magnitudes)
            print(f"{name:22s} levels 0..4: {levels} {factor.unit}; {factor.description}")
        return 0
    if args.run is None:
        raise CnvaeError("--run is required, e.g. --run runs/paper")
    run_stress(options_from_args(StressOptions, args, checkpoints=named_checkpoints(args.checkpoint)))
    return 0
