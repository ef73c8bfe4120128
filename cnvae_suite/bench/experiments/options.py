"""The one options object every experiment command shares, and the one rule for default output folders.

Each command's options (BenchmarkOptions, StressOptions, ...) extend :class:`RunOptions` with what is
its own. The help text of every shared flag lives here, beside its field: ``cli/options.py`` builds
the flags from these fields, so ``--workers`` means the same in every command.
"""
from __future__ import annotations

import argparse
import dataclasses
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Mapping, Sequence, TypeVar

from cnvae_suite.errors import CnvaeError
from cnvae_suite.world_model.compute import DEVICES, PRECISIONS, compute_record, resolve_device, resolve_precision

PUBLISHED_RESULTS = Path("results")
P = TypeVar("P")  # where the published profile of each command writes by default


def _help(text: str, **extra: Any) -> dict[str, Any]:
    return {"help": text, **extra}


@dataclass(frozen=True, kw_only=True)
class RunOptions:
    """Where and how an experiment runs: seeds, workers, executor, folders, objects, progress."""

    seed: int = field(default=0, metadata=_help("seed of collection, training and the trial manifest (default 0)"))
    workers: int | None = field(default=None, metadata=_help(
        "processes for collection, training and trials (default: the usable cores); the results do not depend on it"))
    executor: str = field(default="process", metadata=_help(
        "what runs the workers: spawned processes (default) or Ray; the results do not depend on it",
        choices=("process", "ray")))
    ray_address: str | None = field(default=None, metadata=_help(
        "Ray cluster to join with --executor ray (else $RAY_ADDRESS, else a local Ray on --workers cores)"))
    runs_dir: str = field(default="runs", metadata=_help("data sets, checkpoints and trial files (default runs/)"))
    results_dir: str | None = field(default=None, metadata=_help(
        "tables and pictures (default: results/ for the published profile, the run folder's results/ otherwise)"))
    objects_file: tuple[str, ...] = field(default=(), metadata=_help("extra object spec TOML (repeatable)"))
    ycb_root: str | None = field(default=None, metadata=_help("YCB_sim folder (else $CNVAE_YCB_ROOT, else the cache)"))
    device: str = field(default="auto", metadata=_help(
        "where torch trains and runs the methods' models: auto (CUDA where torch sees one, else the CPU), cpu or cuda",
        choices=DEVICES))
    precision: str = field(default="auto", metadata=_help(
        "training precision: auto (bf16 autocast where torch's CPU kernels do bf16 natively, else fp32; fp32 on CUDA), "
        "fp32 or bf16", choices=PRECISIONS))
    progress: bool = field(default=True, metadata=_help("no progress bars", flag="--no-progress"))
    overwrite: bool = field(default=False, metadata=_help("replace output files that cnvae-suite did not write"))
    command: Sequence[str] = field(default=(), metadata=_help("", flag=None))  # the command line, for the sidecars

    @classmethod
    def fields_from_args(cls, args: argparse.Namespace) -> dict[str, Any]:
        """This class's shared fields, read from parsed arguments (those a command does not declare are left out)."""
        values: dict[str, Any] = {}
        for item in dataclasses.fields(RunOptions):
            if item.name == "command":
                values["command"] = tuple(getattr(args, "command_line", ()))
            elif item.name == "progress" and hasattr(args, "no_progress"):
                values["progress"] = not args.no_progress
            elif hasattr(args, item.name):
                value = getattr(args, item.name)
                values[item.name] = tuple(value) if item.name == "objects_file" else value
        return values


def compute_fields(options: RunOptions) -> dict[str, Any]:
    """A sidecar's record of where torch ran: the resolved device and training precision (world_model/compute.py)."""
    device = resolve_device(options.device)
    return {"compute": compute_record(device, resolve_precision(options.precision, device))}


def results_folder(options: RunOptions, run_dir: Path, published: bool, subfolder: str = "") -> Path:
    """The one rule for every command: --results-dir if given; else results/[subfolder] for the command's
    published profile (the one README quotes); else <run folder>/results/[subfolder]."""
    if options.results_dir is not None:
        return Path(options.results_dir)
    return (PUBLISHED_RESULTS if published else run_dir / "results") / subfolder


def choose_profile(profiles: Mapping[str, P], name: str, what: str = "profile", epochs: int | None = None) -> P:
    """`profiles[name]`, its epochs replaced when given; a one-line CnvaeError naming the allowed ones."""
    if name not in profiles:
        raise CnvaeError(f"{what} {name!r} is unknown; allowed: {', '.join(profiles)}")
    profile = profiles[name]
    return profile if epochs is None else dataclasses.replace(profile, epochs=epochs)

