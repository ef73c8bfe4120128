"""`cnvae-suite evaluate`: Table I (correlation) and Fig. 3 (latent traversal) from trained checkpoints."""
from __future__ import annotations

import argparse
from pathlib import Path


def register(subparsers: argparse._SubParsersAction) -> None:
    """Add `evaluate correlation` and `evaluate traversal`."""
    parser = subparsers.add_parser("evaluate", help="Table I and Fig. 3 of the paper from checkpoints")
    commands = parser.add_subparsers(dest="evaluation", metavar="EVALUATION", required=True)

    correlation = commands.add_parser(
        "correlation",
        help="Table I: latent vs true position correlation on held-out episodes",
        description="Per-axis Pearson r between encoder-mean latents and the true object position, axes matched, "
        "with bootstrap CIs. Writes OUT/<stem>.csv and OUT/<stem>.md.",
    )
    correlation.add_argument("--data", required=True, type=Path, help="the data set the models were trained on (or a new one)")
    correlation.add_argument("--checkpoint", required=True, action="append", metavar="NAME=PATH", help="a model to evaluate (repeat)")
    correlation.add_argument("--out", required=True, type=Path, help="results folder")
    correlation.add_argument("--stem", default="table1_correlation", help="output file name without extension")
    correlation.add_argument("--bootstrap", type=int, default=1000, help="bootstrap resamples of episodes")
    correlation.add_argument("--confidence", type=float, default=0.95, help="confidence level of the intervals")
    correlation.add_argument("--seed", type=int, default=0, help="bootstrap seed")
    correlation.set_defaults(func=correlation_handler)

    traversal = commands.add_parser(
        "traversal",
        help="Fig. 3: which object the decoder draws across the latent space",
        description="Decode a grid over the latent range under each condition and colour cells by object. "
        "Writes OUT/fig3_traversal_<NAME>.png per checkpoint.",
    )
    traversal.add_argument("--checkpoint", required=True, action="append", metavar="NAME=PATH", help="a model to draw (repeat)")
    traversal.add_argument("--out", required=True, type=Path, help="results folder")
    traversal.add_argument("--grid", type=int, default=25, help="grid cells per latent axis")
    traversal.set_defaults(func=traversal_handler)


def _load_models(values: list[str], require_fit: bool) -> dict:
    from cnvae_suite.bench.table1 import parse_named_checkpoints
    from cnvae_suite.world_model.checkpoint import load_world_model  # imports torch

    return {name: load_world_model(path, require_fit=require_fit) for name, path in parse_named_checkpoints(values).items()}


def correlation_handler(args: argparse.Namespace) -> int:
    """Write Table I and print it."""
    from cnvae_suite.bench.table1 import (
        correlation_markdown,
        correlation_table,
        write_correlation_table,
    )
    from cnvae_suite.data.dataset import load_dataset
    from cnvae_suite.errors import CnvaeError

    if args.bootstrap < 1:
        raise CnvaeError(f"--bootstrap must be at least 1, got {args.bootstrap}")
    models = _load_models(args.checkpoint, require_fit=False)
    table = correlation_table(models, load_dataset(args.data), n_bootstrap=args.bootstrap, seed=args.seed, confidence=args.confidence)
    csv_path, md_path = write_correlation_table(table, args.out, args.stem)
    print(correlation_markdown(table))
    print(f"wrote {csv_path} and {md_path}")
    return 0


def traversal_handler(args: argparse.Namespace) -> int:
    """Write one Fig. 3 PNG per checkpoint."""
    from cnvae_suite.bench.fig3 import traversal_figures
    from cnvae_suite.errors import CnvaeError

    if args.grid < 2:
        raise CnvaeError(f"--grid must be at least 2, got {args.grid}")
    for path in traversal_figures(_load_models(args.checkpoint, require_fit=True), args.out, grid_size=args.grid):
        print(f"wrote {path}")
    return 0
