"""The `cnvae-suite` console script: one subcommand per pipeline stage."""
from __future__ import annotations

import argparse
import importlib
import sys

from cnvae_suite.errors import CnvaeError
from cnvae_suite.faults import arm_for_this_run
from cnvae_suite.io_utils import outputs_transaction
from cnvae_suite.runtime import clear_mujoco_warning_record

# Each module defines register(subparsers) and sets `func` on its parser(s). Handlers import their
# experiment inside the function: importing them all (torch, pandas, matplotlib) would make
# `cnvae-suite --help` take about 5 s instead of 2.
SUBCOMMAND_MODULES = (
    "cnvae_suite.cli.assets_cmd",
    "cnvae_suite.cli.collect_cmd",
    "cnvae_suite.cli.train_cmd",
    "cnvae_suite.cli.evaluate_cmd",
    "cnvae_suite.cli.benchmark_cmd",
    "cnvae_suite.cli.ablation_cmd",
    "cnvae_suite.cli.stress_cmd",
    "cnvae_suite.cli.rollouts_cmd",
    "cnvae_suite.cli.scaling_cmd",
    "cnvae_suite.cli.grasp_curve_cmd",
    "cnvae_suite.cli.fourdof_cmd",
    "cnvae_suite.cli.results_doc_cmd",
    "cnvae_suite.cli.leaderboard_cmd",
    "cnvae_suite.cli.score_cmd",
    "cnvae_suite.cli.report_cmd",
)


class OneLineParser(argparse.ArgumentParser):
    """argparse, but a bad argument is one line naming it and where the help is, not the usage block."""

    def error(self, message: str, prog: str | None = None):
        prog = prog or self.prog
        print(f"{prog}: error: {message} (see {prog} --help)", file=sys.stderr)
        raise SystemExit(2)

    def parse_args(self, args=None, namespace=None):
        """As argparse's, but an unknown flag is reported against the subcommand it was given to."""
        parsed, extra = self.parse_known_args(args, namespace)
        if extra:
            command = getattr(parsed, "command", None)
            self.error(f"unrecognized arguments: {' '.join(extra)}", f"{self.prog} {command}" if command else None)
        return parsed


def build_parser() -> argparse.ArgumentParser:
    """The top-level parser with every available subcommand (each one an OneLineParser too)."""
    parser = OneLineParser(
        prog="cnvae-suite",
        description="Conditional NewtonianVAE pre-grasp positioning benchmark for robosuite.",
    )
    subparsers = parser.add_subparsers(dest="command", metavar="COMMAND")
    for module_name in SUBCOMMAND_MODULES:
        try:
            module = importlib.import_module(module_name)
        except ModuleNotFoundError as exc:
            if exc.name == module_name:
                continue  # a stage not built yet
            raise
        module.register(subparsers)
    return parser


def main(argv: list[str] | None = None) -> int:
    """Parse arguments, run the subcommand, turn CnvaeError into a one-line message."""
    parser = build_parser()
    args = parser.parse_args(argv)
    # What sidecars record as the command: the arguments parsed, also when main() is called in-process.
    args.command_line = ["cnvae-suite", *(sys.argv[1:] if argv is None else argv)]
    arm_for_this_run()
    clear_mujoco_warning_record()  # what this command's sidecars record (runtime.record_mujoco_warnings)
    if not getattr(args, "func", None):
        parser.print_help()
        return 2
    try:
        # A command that fails leaves no results folder or ledger it made before its first output (io_utils).
        with outputs_transaction() as outputs:
            result = args.func(args)
            if result:
                outputs.undo()
    except CnvaeError as exc:
        print(f"cnvae-suite: error: {exc}", file=sys.stderr)
        return 2
    except (FileExistsError, NotADirectoryError, IsADirectoryError, PermissionError) as exc:
        # A folder option naming a file (or the reverse), or a folder not ours to write: the path, in one line.
        print(f"cnvae-suite: error: cannot use {exc.filename}: {exc.strerror.lower()}; give a folder path that is "
              "not a file (or a file path that is not a folder) and that you may write", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("cnvae-suite: interrupted; rerun the same command to resume", file=sys.stderr)
        return 130
    return int(result or 0)


if __name__ == "__main__":
    sys.exit(main())
