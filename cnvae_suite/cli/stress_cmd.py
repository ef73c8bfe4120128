"""`cnvae-suite stress`: every method x perturbation factor x level on a benchmark run (resumable)."""
from __future__ import annotations

import argparse

from cnvae_suite.cli.options import require_at_least_one


def register(subparsers: argparse._SubParsersAction) -> None:
    """Add `stress`."""
    from cnvae_suite.bench.stress import DEFAULT_METHODS, DEFAULT_TRIALS_PER_OBJECT

    parser = subparsers.add_parser(
        "stress",
        help="stress suite: success of each method under lighting, camera, image, object, dynamics and action perturbations",
        description="Read a benchmark run's env_meta and checkpoints, freeze a seeded stress manifest in the results "
        "folder and run every method x factor x level (level 0 once, shared). Writes stress_long.csv, summary.csv/.md, "
        "stress_<factor>.png and stress.json. Rerun the same command to resume.",
    )
    parser.add_argument("--run", default=None, help="benchmark run folder, e.g. runs/paper (its manifest.json and models/)")
    parser.add_argument("--methods", type=_names, default=DEFAULT_METHODS, metavar="M,M,...",
                        help=f"method references (default {','.join(DEFAULT_METHODS)})")
    parser.add_argument("--factors", type=_names, default=None, metavar="F,F,...",
                        help="perturbation factors (default: all; see --list-factors)")
    parser.add_argument("--levels", type=_levels, default=(0, 1, 2, 3, 4), metavar="L,L,...",
                        help="levels 0 (none) to 4 (hardest) (default 0,1,2,3,4)")
    parser.add_argument("--trials-per-object", type=int, default=DEFAULT_TRIALS_PER_OBJECT,
                        help=f"trials per object and task in every cell (default {DEFAULT_TRIALS_PER_OBJECT})")
    parser.add_argument("--objects", type=_names, default=None, metavar="O,O,...",
                        help="objects (default: the run's positioning objects)")
    parser.add_argument("--workers", type=int, default=None, help="trial processes (default: the usable cores)")
    parser.add_argument("--results-dir", default="results/stress", help="outputs, manifest and trials (default results/stress)")
    parser.add_argument("--seed", type=int, default=0, help="seed of the stress manifest and the perturbations (default 0)")
    parser.add_argument("--checkpoint", action="append", default=[], metavar="NAME=PATH",
                        help="a method's artifact (default: RUN/models/NAME/checkpoint.pt for nvae/cnvae)")
    parser.add_argument("--max-steps", type=int, default=None, help="control steps before positioning gives up (default: the run's)")
    parser.add_argument("--objects-file", action="append", default=[], help="extra object spec TOML (repeatable)")
    parser.add_argument("--ycb-root", default=None, help="YCB_sim folder (else $CNVAE_YCB_ROOT, else the cache)")
    parser.add_argument("--list-factors", action="store_true", help="print the factors and their levels, then stop")
    parser.add_argument("--no-progress", action="store_true", help="no progress bars")
    parser.add_argument("--overwrite", action="store_true", help="replace result files that cnvae-suite did not write")
    parser.set_defaults(func=run)


def _names(text: str) -> tuple[str, ...]:
    return tuple(part.strip() for part in text.split(",") if part.strip())


def _levels(text: str) -> tuple[int, ...]:
    try:
        return tuple(int(part) for part in _names(text))
    except ValueError:
        raise argparse.ArgumentTypeError(f"levels {text!r} must be whole numbers 0-4 separated by commas") from None


def run(args: argparse.Namespace) -> int:
    """Run the stress suite and print where the outputs went."""
    from cnvae_suite.bench.stress import StressOptions, run_stress
    from cnvae_suite.errors import CnvaeError

    if args.list_factors:
        from cnvae_suite.envs.perturbations import FACTORS

        for name, factor in FACTORS.items():
            levels = ", ".join(f"{m:g}" for m in factor.magnitudes)
            print(f"{name:16s} levels 0..4: {levels} {factor.unit}; {factor.description}")
        return 0
    if args.run is None:
        raise CnvaeError("--run is required, e.g. --run runs/paper")
    require_at_least_one(args, "workers", "max_steps")
    checkpoints = {}
    for item in args.checkpoint:
        name, sep, path = item.partition("=")
        if not sep or not name or not path:
            raise CnvaeError(f"--checkpoint {item!r} must be NAME=PATH")
        checkpoints[name] = path
    paths = run_stress(StressOptions(
        run=args.run, methods=args.methods, factors=args.factors, levels=args.levels,
        trials_per_object=args.trials_per_object, objects=args.objects, workers=args.workers,
        results_dir=args.results_dir, seed=args.seed, checkpoints=checkpoints, max_steps=args.max_steps,
        objects_file=tuple(args.objects_file), ycb_root=args.ycb_root, progress=not args.no_progress,
        overwrite=args.overwrite, command=args.command_line,
    ))
    for path in paths.values():
        print(f"wrote {path}")
    return 0
