"""`cnvae-suite evaluate`: Table I and Fig. 3 from checkpoints; any method on a frozen trial manifest."""
from __future__ import annotations

import argparse
from pathlib import Path

from cnvae_suite.bench.experiments.options import (
    AutoConditionOptions,
    CorrelationOptions,
    ForgetOptions,
    MethodTrialsOptions,
    TraversalOptions,
)
from cnvae_suite.cli.options import add_command, add_flags, add_options, named_checkpoints, options_from_args
from cnvae_suite.errors import CnvaeError

def register(subparsers: argparse._SubParsersAction) -> None:
    """Add `evaluate correlation`, `evaluate traversal`, `evaluate auto-condition`, `evaluate trials` and
    `evaluate forget`."""
    parser = subparsers.add_parser("evaluate", help="Table I and Fig. 3 of the paper from checkpoints")
    commands = parser.add_subparsers(dest="evaluation", metavar="EVALUATION", required=True)

    add_options(add_command(commands, "correlation", correlation_handler), CorrelationOptions)
    add_options(add_command(commands, "traversal", traversal_handler), TraversalOptions)
    add_options(add_command(commands, "auto-condition", auto_condition_handler), AutoConditionOptions)
    trials = add_command(commands, "trials", trials_handler)
    add_options(trials, MethodTrialsOptions)
    add_flags(trials, "checkpoint")
    add_options(add_command(commands, "forget", forget_handler), ForgetOptions)


def _load_models(values: list[str], require_fit: bool) -> dict:
    from cnvae_suite.world_model.checkpoint import load_world_model  # imports torch

    return {name: load_world_model(path, require_fit=require_fit) for name, path in named_checkpoints(values).items()}


def correlation_handler(args: argparse.Namespace) -> int:
    """Table I: latent vs true position correlation on held-out episodes.

    Per-axis Pearson r between encoder-mean latents and the true object position, axes matched, with bootstrap
    CIs. Writes RESULTS_DIR/<stem>.csv, .md and .json.
    """
    from cnvae_suite.bench.report.provenance import run_metadata
    from cnvae_suite.bench.report.table1 import correlation_table, write_correlation_table
    from cnvae_suite.data.dataset import load_dataset
    from cnvae_suite.io_utils import guard_results, write_json_atomic

    out = Path(args.results_dir)
    guard_results(out, [f"{args.stem}.{ext}" for ext in ("csv", "md", "json")], args.overwrite)
    models = _load_models(args.checkpoint, require_fit=False)
    table = correlation_table(models, load_dataset(args.data), n_bootstrap=args.bootstrap, seed=args.seed, confidence=args.confidence)
    csv_path, md_path = write_correlation_table(table, out, args.stem)
    write_json_atomic(out / f"{args.stem}.json", run_metadata(
        args.command_line, {"data": str(args.data), "checkpoints": list(args.checkpoint), "seed": args.seed}))
    for _, row in table.iterrows():
        print(f"{row['model']}: held-out |r| x {row['abs_corr_x']:.3f}, y {row['abs_corr_y']:.3f}")
    print(f"wrote {csv_path}, {md_path} and {args.stem}.json")
    return 0


def traversal_handler(args: argparse.Namespace) -> int:
    """Fig. 3: which object the decoder draws across the latent space.

    Decode a grid over the latent range under each condition and colour cells by object. Writes
    RESULTS_DIR/fig3_traversal_<NAME>.png per checkpoint.
    """
    from cnvae_suite.bench.report.fig3 import safe_name, traversal_figures
    from cnvae_suite.io_utils import guard_results

    if args.grid < 2:
        raise CnvaeError(f"--grid {args.grid} must be at least 2")
    out = Path(args.results_dir)
    guard_results(out, [f"fig3_traversal_{safe_name(name)}.png" for name in named_checkpoints(args.checkpoint)], args.overwrite)
    for path in traversal_figures(_load_models(args.checkpoint, require_fit=True), out, grid_size=args.grid):
        print(f"wrote {path}")
    return 0


def auto_condition_handler(args: argparse.Namespace) -> int:
    """The condition inferred from the image: confusion on held-out images, unseen objects vs similar_to.

    Pick each held-out image's condition by reconstruction likelihood (the default of "condition": "auto") and
    by a feature classifier; writes RESULTS_DIR/auto_condition.{csv,md,json}.
    """
    from cnvae_suite.bench.report.auto_condition_report import RESULT_STEM, auto_condition_report, write_auto_condition
    from cnvae_suite.bench.report.provenance import run_metadata
    from cnvae_suite.data.dataset import load_dataset
    from cnvae_suite.io_utils import guard_results, write_json_atomic
    from cnvae_suite.world_model.checkpoint import load_world_model

    out = Path(args.results_dir)
    checkpoints = named_checkpoints(args.checkpoint, default_name="cnvae")
    if len(checkpoints) != 1:
        raise CnvaeError(f"--checkpoint is given {len(checkpoints)} times; auto-condition scores one CNVAE")
    (checkpoint,) = checkpoints.values()
    guard_results(out, [f"{RESULT_STEM}.{ext}" for ext in ("csv", "md", "json")], args.overwrite)
    world_model = load_world_model(checkpoint)
    unseen = load_dataset(args.unseen_data) if args.unseen_data else None
    report = auto_condition_report(world_model, load_dataset(args.data), unseen)
    csv_path, md_path = write_auto_condition(report, world_model, out)
    write_json_atomic(out / f"{RESULT_STEM}.json", run_metadata(args.command_line, {
        "checkpoint": str(checkpoint), "data": str(args.data),
        "unseen_data": str(args.unseen_data) if args.unseen_data else None, "epoch": world_model.epoch,
        "summary": report["summary"].to_dict(orient="records")}))
    print(report["summary"].to_string(index=False))
    print(f"wrote {csv_path} and {md_path}")
    return 0


def trials_handler(args: argparse.Namespace) -> int:
    """Tables II/III: run any registered method (yours too) on a frozen trial manifest.

    Run the method's trials of the manifest that are not in the results file yet (resumable), then write Tables
    II and III with every method that file holds. METHOD is a registered name (oracle, nvae, cnvae), an entry
    point of the group cnvae_suite.methods, or package.module:factory.
    """
    from cnvae_suite.bench.experiments.evaluate import evaluate_method

    name = args.name or args.method
    checkpoints = named_checkpoints(args.checkpoint, default_name=name)
    if set(checkpoints) - {name}:
        raise CnvaeError(f"--checkpoint names {sorted(set(checkpoints) - {name})}; this run evaluates {name!r} alone")
    evaluate_method(options_from_args(MethodTrialsOptions, args, checkpoint=checkpoints.get(name)))
    return 0


def forget_handler(args: argparse.Namespace) -> int:
    """Drop one method's rows from a trials file, so its trials run again (a retrained model, say).

    The other methods' rows stay byte for byte; the file is rewritten atomically, and the method's
    entry in the model record beside it (<name>.models.json) goes too. Rerun the command that made the
    file to run that method's trials again and rewrite its tables.
    """
    from cnvae_suite.bench.engine.model_identity import forget_method

    dropped = forget_method(Path(args.trials_file), args.name)
    print(f"dropped {dropped} rows of method {args.name!r} from {args.trials_file}")
    return 0
