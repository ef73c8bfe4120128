"""`cnvae-suite stress`: every method x perturbation factor x level on a benchmark run (resumable)."""
from __future__ import annotations

import argparse

from cnvae_suite.bench.experiments.options import RunOptions
from cnvae_suite.cli.options import add_command, add_checkpoint_option, add_run_options, names_list, named_checkpoints, require_at_least_one
from cnvae_suite.envs.perturbations import factor_of
from cnvae_suite.errors import CnvaeError


def register(subparsers: argparse._SubParsersAction) -> None:
    """Add `stress`."""
    parser = add_command(subparsers, "stress", run)
    parser.add_argument("--run", default=None, help="benchmark run folder, e.g. runs/paper (its manifest.json and models/)")
    parser.add_argument("--methods", type=names_list, default=None, metavar="M,M,...",
                        help="method references (default oracle,blob,regressor,regressor.aug,nvae,cnvae,nvae.robust,cnvae.robust)")
    parser.add_argument("--suite", choices=("dev", "test"), default="dev",
                        help="dev: the development suite (20 factors); test: the held-out test suite (14 factors no "
                        "training recipe saw; default folder results/stress_test)")
    parser.add_argument("--factors", type=names_list, default=None, metavar="F,F,...",
                        help="perturbation factors (default: all of --suite; see --list-factors)")
    parser.add_argument("--levels", type=_levels, default=(0, 1, 2, 3, 4), metavar="L,L,...",
                        help="levels 0 (none) to 4 (hardest) (default 0,1,2,3,4)")
    parser.add_argument("--trials-per-object", type=int, default=None,
                        help="trials per object and task in every cell (default 5)")
    parser.add_argument("--objects", type=names_list, default=None, metavar="O,O,...",
                        help="objects (default: the run's positioning objects)")
    add_checkpoint_option(parser, "a method's artifact as NAME=PATH, repeatable (default: RUN/models/<model>/checkpoint.pt "
                          "for the latent methods, RUN/models/blob.json and RUN/models/regressor*/regressor.pt for the baselines)")
    parser.add_argument("--max-steps", type=int, default=None, help="control steps before positioning gives up (default: the run's)")
    parser.add_argument("--list-factors", action="store_true", help="print the factors and their levels, then stop")
    add_run_options(parser, without=("runs_dir", "precision"),
                    seed="seed of the stress manifest and the perturbations (default 0)",
                    results_dir="outputs, manifest and trials (default results/stress for runs/paper, RUN/results/stress "
                    "otherwise)")


def _levels(text: str) -> tuple[int, ...]:
    try:
        return tuple(int(part) for part in names_list(text))
    except ValueError:
        raise argparse.ArgumentTypeError(f"levels {text!r} must be whole numbers 0-4 separated by commas") from None


def run(args: argparse.Namespace) -> int:
    """Stress suite: success of each method under lighting, camera, image, object, dynamics and action
    perturbations.

    Read a benchmark run's env_meta and checkpoints, freeze a seeded stress manifest in the results folder and
    run every method x factor x level (level 0 once, shared). Writes stress_long.csv, summary.csv/.md,
    stress_<factor>.png and stress.json. Rerun the same command to resume.
    """
    from cnvae_suite.bench.experiments.stress import StressOptions, run_stress

    if args.list_factors:
        from cnvae_suite.bench.experiments.stress import suite_factors

        for name in suite_factors(args.suite):
            factor = factor_of(name)
            levels = ", ".join(f"{m:g}" for m in factor.magnitudes)
            print(f"{name:22s} levels 0..4: {levels} {factor.unit}; {factor.description}")
        return 0
    if args.run is None:
        raise CnvaeError("--run is required, e.g. --run runs/paper")
    require_at_least_one(args, "workers", "max_steps")
    given = {"methods": args.methods, "trials_per_object": args.trials_per_object}  # None: StressOptions' default
    run_stress(StressOptions(
        **RunOptions.fields_from_args(args), run=args.run, suite=args.suite, factors=args.factors, levels=args.levels, objects=args.objects,
        checkpoints=named_checkpoints(args.checkpoint), max_steps=args.max_steps,
        **{name: value for name, value in given.items() if value is not None}))
    return 0
