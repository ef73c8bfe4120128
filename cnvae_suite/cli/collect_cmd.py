"""`cnvae-suite collect`: random-walk data collection into one HDF5 file."""
from __future__ import annotations

import argparse

from cnvae_suite.bench.experiments.options import CollectOptions
from cnvae_suite.cli.options import add_command, add_options, options_from_args

# The CollectOptions fields CollectionConfig takes under the same name.
SHARED_FIELDS = ("seed", "image_size", "objects_file", "ycb_root")


def register(subparsers: argparse._SubParsersAction) -> None:
    add_options(add_command(subparsers, "collect", run), CollectOptions)


def resolve_object_names(names: tuple[str, ...], objects_files: tuple[str, ...]) -> tuple[str, ...]:
    """Object names from a list of names, or one set name of the catalog (known, unseen, table1)."""
    from cnvae_suite.objects.specs import load_object_specs

    catalog = load_object_specs(list(objects_files))
    sets = {"known": catalog.known, "unseen": catalog.unseen, "table1": catalog.table1}
    if len(names) == 1 and names[0] in sets:
        return tuple(sets[names[0]])
    for name in names:
        catalog.get(name)
    return tuple(names)


def run(args: argparse.Namespace) -> int:
    """Collect random-walk episodes per object into an HDF5 data set.

    Random walks of the eye-in-hand camera over each object, starting at the target view. Resumable: rerun the
    same command after an interruption.
    """
    from cnvae_suite.bench.engine.runner import default_workers
    from cnvae_suite.data.collection import CollectionConfig, collect, existing_collection

    options = options_from_args(CollectOptions, args)
    config = CollectionConfig(objects=resolve_object_names(options.objects, options.objects_file),
                              episodes_per_object=options.episodes, steps_per_episode=options.steps,
                              **{name: getattr(options, name) for name in SHARED_FIELDS})
    if existing_collection(options.data_out, config, overwrite=options.overwrite):
        print(f"{options.data_out} already holds this collection: nothing to do")
        return 0
    workers = default_workers() if options.workers is None else options.workers
    path = collect(options.data_out, config, progress=options.progress, workers=workers, executor=options.executor,
                   ray_address=options.ray_address)
    print(f"wrote {path} ({len(config.objects)} objects x {config.episodes_per_object} episodes x "
          f"{config.steps_per_episode} images)")
    return 0
