"""`cnvae-suite fourdof`: pre-grasp in x, y, z and yaw, 4-DoF CNVAE against xy-only CNVAE and the oracle."""
from __future__ import annotations

import argparse

from cnvae_suite.cli.options import add_executor_options, require_at_least_one


def register(subparsers: argparse._SubParsersAction) -> None:
    parser = subparsers.add_parser(
        "fourdof",
        help="pre-grasp in x, y, z and yaw (PreGrasp4DoF): 4-DoF Tables II and III",
        description="Collect 4-D (POSE_4DOF) and planar random walks, train a 4-D-latent CNVAE and the xy-only CNVAE, "
        "run 4-DoF CNVAE, xy-only CNVAE and the 4-DoF and xy-only oracles on one frozen manifest (random object yaw "
        "and start height), and write table2_4dof and table3_4dof (.csv, .md, .json sidecar). Rerun to resume.",
    )
    parser.add_argument("--profile", default="small", help="small (default, about 10 minutes) or smoke (under a minute, numbers mean nothing)")
    parser.add_argument("--seed", type=int, default=0, help="seed of collection, training and trial manifest (default 0)")
    parser.add_argument("--epochs", type=int, default=None, help="override the profile's training epochs")
    parser.add_argument("--workers", type=int, default=1, help="collection, training and trial processes (default 1)")
    parser.add_argument("--runs-dir", default="runs", help="data sets, checkpoints and trial files (default runs/, in runs/fourdof_<profile>)")
    parser.add_argument("--results-dir", default=None,
                        help="where the tables go (default results/ for small, runs/fourdof_<profile>/results otherwise)")
    parser.add_argument("--objects-file", action="append", default=[], help="extra object spec TOML (repeatable)")
    parser.add_argument("--ycb-root", default=None, help="YCB_sim folder (else $CNVAE_YCB_ROOT, else the cache)")
    parser.add_argument("--overwrite", action="store_true", help="replace result files that cnvae-suite did not write")
    parser.add_argument("--no-progress", action="store_true", help="no progress bars")
    add_executor_options(parser)
    parser.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from cnvae_suite.bench.fourdof import FourDoFOptions, get_profile, run_fourdof

    get_profile(args.profile)
    require_at_least_one(args, "workers", "epochs")
    sidecar = run_fourdof(FourDoFOptions(
        profile=args.profile, seed=args.seed, workers=args.workers, executor=args.executor, ray_address=args.ray_address,
        runs_dir=args.runs_dir, results_dir=args.results_dir, objects_file=tuple(args.objects_file), ycb_root=args.ycb_root,
        epochs=args.epochs, progress=not args.no_progress, overwrite=args.overwrite, command=args.command_line,
    ))
    print(f"wall time: {sidecar['wall_time_s']}")
    return 0
