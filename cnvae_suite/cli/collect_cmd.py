"""`cnvae-suite collect`: random-walk data collection into one HDF5 file."""
from __future__ import annotations

import argparse

from cnvae_suite.cli.options import add_command, add_run_options


def register(subparsers: argparse._SubParsersAction) -> None:
    parser = add_command(subparsers, "collect", run)
    parser.add_argument("--out", required=True, help="output HDF5 file")
    parser.add_argument("--objects", default="known",
                        help="comma-separated object names, or a set name from the specs: known, table1 (default: known)")
    parser.add_argument("--episodes", type=int, default=30, help="episodes per object (default 30, as the paper)")
    parser.add_argument("--steps", type=int, default=15, help="images per episode (default 15, as the paper)")
    parser.add_argument("--image-size", type=int, default=64, help="camera image side in pixels (default 64)")
    add_run_options(parser, without=("runs_dir", "results_dir", "device", "precision"), seed="collection seed (default 0)")


def resolve_object_names(value: str, objects_files: list[str]) -> tuple[str, ...]:
    """Object names from a comma-separated list or a set name of the catalog."""
    from cnvae_suite.objects.specs import load_object_specs

    catalog = load_object_specs(objects_files)
    sets = {"known": catalog.known, "unseen": catalog.unseen, "table1": catalog.table1}
    if value in sets:
        return tuple(sets[value])
    names = tuple(name.strip() for name in value.split(",") if name.strip())
    for name in names:
        catalog.get(name)
    return names


def run(args: argparse.Namespace) -> int:
    """Collect random-walk episodes per object into an HDF5 data set.

    Random walks of the eye-in-hand camera over each object, starting at the target view. Resumable: rerun the
    same command after an interruption.
    """
    from cnvae_suite.bench.engine.runner import default_workers
    from cnvae_suite.data.collection import CollectionConfig, collect, existing_collection

    config = CollectionConfig(
        objects=resolve_object_names(args.objects, args.objects_file),
        episodes_per_object=args.episodes,
        steps_per_episode=args.steps,
        seed=args.seed,
        image_size=args.image_size,
        objects_file=tuple(args.objects_file),
        ycb_root=args.ycb_root,
    )
    if existing_collection(args.out, config, overwrite=args.overwrite):
        print(f"{args.out} already holds this collection: nothing to do")
        return 0
    workers = default_workers() if args.workers is None else args.workers
    path = collect(args.out, config, progress=not args.no_progress, workers=workers, executor=args.executor,
                   ray_address=args.ray_address)
    print(f"wrote {path} ({len(config.objects)} objects x {config.episodes_per_object} episodes x "
          f"{config.steps_per_episode} images)")
    return 0
