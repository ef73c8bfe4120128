"""`cnvae-suite evaluate`: Table I and Fig. 3 from checkpoints; any method on a frozen trial manifest."""
from __future__ import annotations

import argparse

from cnvae_suite.cli.options import add_executor_options, require_at_least_one
from pathlib import Path


def register(subparsers: argparse._SubParsersAction) -> None:
    """Add `evaluate correlation`, `evaluate traversal`, `evaluate auto-condition` and `evaluate trials`."""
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
    correlation.add_argument("--overwrite", action="store_true", help="replace output files that cnvae-suite did not write")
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
    traversal.add_argument("--overwrite", action="store_true", help="replace output files that cnvae-suite did not write")
    traversal.set_defaults(func=traversal_handler)

    auto = commands.add_parser(
        "auto-condition",
        help="the condition inferred from the image: confusion on held-out images, unseen objects vs similar_to",
        description="Pick each held-out image's condition by reconstruction likelihood (the default of "
        "\"condition\": \"auto\") and by a feature classifier; writes OUT/auto_condition.{csv,md,json}.",
    )
    auto.add_argument("--checkpoint", required=True, type=Path, help="a CNVAE checkpoint")
    auto.add_argument("--data", required=True, type=Path, help="the data set it was trained on (its held-out episodes are scored)")
    auto.add_argument("--unseen-data", default=None, type=Path, help="a data set of unseen objects (`cnvae-suite collect --objects unseen`)")
    auto.add_argument("--out", default=Path("results"), type=Path, help="results folder (default: results)")
    auto.add_argument("--overwrite", action="store_true", help="replace output files that cnvae-suite did not write")
    auto.set_defaults(func=auto_condition_handler)

    trials = commands.add_parser(
        "trials",
        help="Tables II/III: run any registered method (yours too) on a frozen trial manifest",
        description="Run the method's trials of the manifest that are not in the results file yet (resumable), "
        "then write Tables II and III with every method that file holds. METHOD is a registered name "
        "(oracle, nvae, cnvae), an entry point of the group cnvae_suite.methods, or package.module:factory.",
    )
    trials.add_argument("--manifest", required=True, help="trial manifest, e.g. runs/paper/manifest.json")
    trials.add_argument("--method", required=True, help="method reference (see above)")
    trials.add_argument("--name", default=None, help="store and show the method under this name")
    trials.add_argument("--checkpoint", default=None, help="the method's artifact (a checkpoint for nvae/cnvae)")
    trials.add_argument("--trials-file", default=None, help="results file (default: trials.jsonl beside the manifest)")
    trials.add_argument("--results-dir", default=None, help="tables folder (default: results/ beside the manifest)")
    trials.add_argument("--workers", type=int, default=None, help="trial processes (default: the usable cores)")
    trials.add_argument("--max-steps", type=int, default=None, help="control steps before positioning gives up (default: the manifest's)")
    trials.add_argument("--objects-file", action="append", default=[], help="extra object spec TOML (repeatable)")
    trials.add_argument("--ycb-root", default=None, help="YCB_sim folder (else $CNVAE_YCB_ROOT, else the cache)")
    trials.add_argument("--no-progress", action="store_true", help="no progress bars")
    add_executor_options(trials)
    trials.add_argument("--overwrite", action="store_true", help="replace table files that cnvae-suite did not write")
    trials.set_defaults(func=trials_handler)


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

    from cnvae_suite.bench.provenance import run_metadata
    from cnvae_suite.data.dataset import load_dataset
    from cnvae_suite.errors import CnvaeError
    from cnvae_suite.io_utils import guard_results, write_json_atomic

    if args.bootstrap < 1:
        raise CnvaeError(f"--bootstrap must be at least 1, got {args.bootstrap}")
    guard_results(args.out, [f"{args.stem}.{ext}" for ext in ("csv", "md", "json")], args.overwrite)
    models = _load_models(args.checkpoint, require_fit=False)
    table = correlation_table(models, load_dataset(args.data), n_bootstrap=args.bootstrap, seed=args.seed, confidence=args.confidence)
    csv_path, md_path = write_correlation_table(table, args.out, args.stem)
    write_json_atomic(Path(args.out) / f"{args.stem}.json", run_metadata(
        args.command_line, {"data": str(args.data), "checkpoints": list(args.checkpoint), "seed": args.seed}))
    print(correlation_markdown(table))
    print(f"wrote {csv_path} and {md_path}")
    return 0


def traversal_handler(args: argparse.Namespace) -> int:
    """Write one Fig. 3 PNG per checkpoint."""
    from cnvae_suite.bench.fig3 import safe_name, traversal_figures
    from cnvae_suite.bench.table1 import parse_named_checkpoints
    from cnvae_suite.errors import CnvaeError
    from cnvae_suite.io_utils import guard_results

    if args.grid < 2:
        raise CnvaeError(f"--grid must be at least 2, got {args.grid}")
    names = [f"fig3_traversal_{safe_name(name)}.png" for name in parse_named_checkpoints(args.checkpoint)]
    guard_results(args.out, names, args.overwrite)
    for path in traversal_figures(_load_models(args.checkpoint, require_fit=True), args.out, grid_size=args.grid):
        print(f"wrote {path}")
    return 0


def auto_condition_handler(args: argparse.Namespace) -> int:
    """Write results/auto_condition.{csv,md,json} and print the summary."""

    from cnvae_suite.bench.auto_condition import RESULT_STEM, auto_condition_report, write_auto_condition
    from cnvae_suite.bench.provenance import run_metadata
    from cnvae_suite.data.dataset import load_dataset
    from cnvae_suite.io_utils import guard_results, write_json_atomic
    from cnvae_suite.world_model.checkpoint import load_world_model

    guard_results(args.out, [f"{RESULT_STEM}.{ext}" for ext in ("csv", "md", "json")], args.overwrite)
    world_model = load_world_model(args.checkpoint)
    unseen = load_dataset(args.unseen_data) if args.unseen_data else None
    report = auto_condition_report(world_model, load_dataset(args.data), unseen)
    csv_path, md_path = write_auto_condition(report, world_model, args.out)
    write_json_atomic(Path(args.out) / f"{RESULT_STEM}.json", run_metadata(args.command_line, {
        "checkpoint": str(args.checkpoint), "data": str(args.data),
        "unseen_data": str(args.unseen_data) if args.unseen_data else None, "epoch": world_model.epoch,
        "summary": report["summary"].to_dict(orient="records")}))
    print(report["summary"].to_string(index=False))
    print(f"wrote {csv_path} and {md_path}")
    return 0


def trials_handler(args: argparse.Namespace) -> int:
    """Run a method on a manifest and write Tables II/III."""

    from cnvae_suite.bench.method_trials import MethodTrialsOptions, evaluate_method

    require_at_least_one(args, "workers", "max_steps")
    paths = evaluate_method(MethodTrialsOptions(
        manifest=args.manifest, method=args.method, name=args.name, checkpoint=args.checkpoint,
        trials_file=args.trials_file, results_dir=args.results_dir, workers=args.workers, max_steps=args.max_steps,
        objects_file=tuple(args.objects_file), ycb_root=args.ycb_root, progress=not args.no_progress,
        command=args.command_line, overwrite=args.overwrite, executor=args.executor, ray_address=args.ray_address,
    ))
    for path in paths.values():
        print(f"wrote {path}")
    return 0
