"""`cnvae-suite assets {fetch,verify,where}`: get, check and locate the YCB_sim files."""
from __future__ import annotations

import argparse

from cnvae_suite.bench.experiments.options import AssetsFetchOptions, YcbRootOptions
from cnvae_suite.cli.options import add_command, add_options
from cnvae_suite.objects import assets


def register(subparsers: argparse._SubParsersAction) -> None:
    """Add the `assets` command and its three subcommands."""
    parser = subparsers.add_parser(
        "assets",
        help="fetch, verify or locate the YCB object meshes and textures",
        description=(
            "The YCB_sim meshes and textures are not shipped with cnvae-suite. They are looked up in "
            f"--ycb-root, then ${assets.ENV_YCB_ROOT}, then the user cache ({assets.default_ycb_cache()})."
        ),
    )
    commands = parser.add_subparsers(dest="assets_command", metavar="SUBCOMMAND", required=True)

    fetch = add_command(commands, "fetch", _fetch)
    add_options(fetch, AssetsFetchOptions)

    verify = add_command(commands, "verify", _verify)
    add_options(verify, YcbRootOptions)

    where = add_command(commands, "where", _where)
    add_options(where, YcbRootOptions)


def _fetch(args: argparse.Namespace) -> int:
    """Download the pinned YCB_sim archive and verify every file.

    Download the archive (--url, default: the pinned GitHub commit), keep the files in the SHA256 list, verify
    them and install them atomically.
    """
    assets.fetch_assets(dest=args.dest, url=args.url, force=args.force, timeout_s=args.timeout_s)
    return 0


def _verify(args: argparse.Namespace) -> int:
    """Check every YCB file against the pinned SHA256 list.

    Check every file of the resolved YCB folder against the SHA256 list shipped with cnvae-suite.
    """
    root = assets.resolve_ycb_root(args.ycb_root)
    assets.require_valid_assets(root)
    print(f"ok: {len(assets.expected_sha256())} files in {root} match the pinned SHA256 list")
    return 0


def _where(args: argparse.Namespace) -> int:
    """Print the YCB folder that would be used.

    Print the resolved YCB folder, or say which file is missing and how to get it.
    """
    print(assets.resolve_ycb_root(args.ycb_root))
    return 0
