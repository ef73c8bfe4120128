"""Command-line flags that several subcommands share, built once from the options object.

Every shared flag comes from a field of ``bench.experiments.options.RunOptions`` (its help is the
field's), so ``--workers``, ``--executor`` or ``--results-dir`` mean the same in every command::

    add_run_options(parser)                      # every shared flag
    add_run_options(parser, "seed", "ycb_root")  # some of them
    options = BenchmarkOptions(**RunOptions.fields_from_args(args), profile=args.profile)
"""
from __future__ import annotations

import argparse
import dataclasses
import inspect
from typing import Any, Callable

from cnvae_suite.bench.experiments.options import RunOptions
from cnvae_suite.errors import CnvaeError

SHARED = tuple(f.name for f in dataclasses.fields(RunOptions) if f.metadata.get("flag", "") is not None)


def add_command(subparsers: argparse._SubParsersAction, name: str,
                func: Callable[[argparse.Namespace], int]) -> argparse.ArgumentParser:
    """A subcommand's parser, documented by its handler: the docstring's first paragraph is its line in
    ``cnvae-suite --help``, the whole docstring its own ``--help`` description."""
    doc = inspect.cleandoc(func.__doc__ or name)
    summary = " ".join(doc.split("\n\n")[0].split()).rstrip(".")
    parser = subparsers.add_parser(name, help=summary, description=doc)
    parser.set_defaults(func=func)
    return parser


def add_run_options(parser: argparse.ArgumentParser, *names: str, without: tuple[str, ...] = (), **help_text: str) -> None:
    """Add the shared flags `names` (default: all but `without`) to `parser`; `help_text` replaces a flag's help
    by field name."""
    fields = {f.name: f for f in dataclasses.fields(RunOptions)}
    for name in names or [n for n in SHARED if n not in without]:
        if name not in SHARED:
            raise ValueError(f"{name!r} is not a shared option; allowed: {', '.join(SHARED)}")
        meta, item = fields[name].metadata, fields[name]
        flag = meta.get("flag") or "--" + name.replace("_", "-")
        kwargs: dict[str, Any] = {"help": help_text.get(name, meta["help"])}
        if item.type in ("bool", bool):
            kwargs["action"] = "store_true"
        elif name == "objects_file":
            kwargs.update(action="append", default=[])
        else:
            kwargs["default"] = item.default
            if "choices" in meta:
                kwargs["choices"] = meta["choices"]
            elif name in ("seed", "workers"):
                kwargs["type"] = int
        parser.add_argument(flag, **kwargs)


def add_checkpoint_option(parser: argparse.ArgumentParser, help_text: str, required: bool = False) -> None:
    """``--checkpoint [NAME=]PATH``, repeatable, the same in every command (read it with :func:`named_checkpoints`)."""
    parser.add_argument("--checkpoint", action="append", default=[], required=required, metavar="[NAME=]PATH",
                        help=help_text)


def at_least_one(value: str) -> int:
    """argparse type: a whole number >= 1."""
    try:
        number = int(value)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a whole number >= 1, got {value!r}") from None
    if number < 1:
        raise argparse.ArgumentTypeError(f"expected a whole number >= 1, got {value!r}")
    return number


def seed_list(value: str) -> tuple[int, ...]:
    """argparse type: "0,1,2" -> (0, 1, 2), distinct whole numbers."""
    try:
        seeds = tuple(int(part) for part in value.split(",") if part.strip())
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected comma-separated whole numbers such as 0,1,2, got {value!r}") from None
    if not seeds or len(set(seeds)) != len(seeds):
        raise argparse.ArgumentTypeError(f"expected distinct comma-separated seeds such as 0,1,2, got {value!r}")
    return seeds


def names_list(value: str) -> tuple[str, ...]:
    """argparse type: "a,b" -> ("a", "b")."""
    return tuple(part.strip() for part in value.split(",") if part.strip())


def counts_list(value: str | None, flag: str) -> tuple[int, ...] | None:
    """"2,5,10" -> (2, 5, 10) (None stays None); a one-line CnvaeError naming the flag for anything else."""
    if value is None:
        return None
    try:
        return tuple(int(part) for part in value.split(","))
    except ValueError:
        raise CnvaeError(f"{flag} {value!r} must be whole numbers separated by commas, e.g. 2,5,10") from None


def require_at_least_one(args: argparse.Namespace, *names: str) -> None:
    """CnvaeError naming the first of the given options (attribute names) that is set below 1."""
    for name in names:
        value = getattr(args, name, None)
        if value is not None and value < 1:
            raise CnvaeError(f"--{name.replace('_', '-')} {value} must be >= 1")


def named_checkpoints(values: list[str], default_name: str | None = None) -> dict[str, str]:
    """``--checkpoint [NAME=]PATH`` (repeatable) -> {name: path}; a bare PATH is `default_name`'s.

    CnvaeError for an empty name or path, a name given twice, or a bare PATH where no default name applies.
    """
    found: dict[str, str] = {}
    for value in values:
        name, sep, path = value.partition("=")
        if not sep:
            if default_name is None:
                raise CnvaeError(f"--checkpoint {value!r} must be NAME=PATH here")
            name, path = default_name, value
        if not name or not path:
            raise CnvaeError(f"--checkpoint {value!r} must be NAME=PATH or PATH")
        if name in found:
            raise CnvaeError(f"--checkpoint names {name!r} twice")
        found[name] = path
    return found
