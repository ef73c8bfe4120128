"""Build a command's flags from its options class, and its options object back from the parsed flags.

Every flag comes from ``bench/experiments/flags.py: FLAGS`` (its help and kind of value), named by
a field of the command's options class, so a flag means the same in every command::

    add_options(parser, StressOptions)                # one flag per field of StressOptions
    add_flags(parser, "list_factors")                 # a flag that is no field of the options
    options = options_from_args(StressOptions, args)  # the options object, command line included
"""
from __future__ import annotations

import argparse
import dataclasses
import inspect
from typing import Any, Callable

from cnvae_suite.bench.experiments.flags import FLAGS, flag_fields
from cnvae_suite.errors import CnvaeError

def add_command(subparsers: argparse._SubParsersAction, name: str,
                func: Callable[[argparse.Namespace], int]) -> argparse.ArgumentParser:
    """A subcommand's parser, documented by its handler: the docstring's first paragraph is its line in
    ``cnvae-suite --help``, the whole docstring its own ``--help`` description."""
    doc = inspect.cleandoc(func.__doc__ or name)
    summary = " ".join(doc.split("\n\n")[0].split()).rstrip(".")
    parser = subparsers.add_parser(name, help=summary, description=doc)
    parser.set_defaults(func=func)
    return parser


def flag_name(flag: str) -> str:
    """``"trials_per_object"`` -> ``"--trials-per-object"``."""
    return "--" + flag.replace("_", "-")


def shown_default(value: Any) -> str:
    """How a default reads in a help line: tuples as comma lists, paths and words as they are."""
    if isinstance(value, (tuple, list)):
        return ",".join(map(str, value)) if value else "none"
    return str(value)


def add_flag(parser: argparse.ArgumentParser, flag: str, *, dest: str | None = None, default: Any = None,
             required: bool = False, choices: tuple[str, ...] | None = None, shown: str | None = None) -> None:
    """Add ``FLAGS[flag]`` to `parser`: its help, then the default (`shown`, else the value), its kind's parser."""
    spec = FLAGS[flag]
    kwargs: dict[str, Any] = {"dest": dest or flag}
    if spec.kind in ("switch", "switch_off"):
        kwargs["action"] = "store_true" if spec.kind == "switch" else "store_false"
        kwargs["default"] = spec.kind == "switch_off"
        kwargs["help"] = spec.help
    else:
        if spec.kind == "repeat":
            kwargs.update(action="append", default=list(default or ()))
        else:
            kwargs.update(type=KIND_PARSERS[spec.kind], default=default)
        kwargs["help"] = spec.help if required else f"{spec.help} (default: {shown or shown_default(default)})"
        kwargs["required"] = required
        if choices:
            kwargs["choices"] = choices
        if not choices:
            kwargs["metavar"] = spec.metavar or flag.upper()  # the flag's name, also where the field's differs
    parser.add_argument(flag_name(flag), **kwargs)


def add_options(parser: argparse.ArgumentParser, options_class: type, **defaults: Any) -> None:
    """One flag per field of `options_class` that names one (``flags.opt``); a field without a default is
    required, `defaults` replaces a field's default (and how it reads) for this command."""
    for item in flag_fields(options_class):
        meta = item.metadata
        if item.name in defaults:
            default, required = defaults[item.name], False
        elif item.default is not dataclasses.MISSING:
            default, required = item.default, False
        elif item.default_factory is not dataclasses.MISSING:
            default, required = item.default_factory(), False
        else:
            default, required = None, True
        add_flag(parser, meta["flag"], dest=item.name, default=default, required=required, choices=meta["choices"],
                 shown=None if item.name in defaults else meta["shown"])


def add_flags(parser: argparse.ArgumentParser, *flags: str, required: tuple[str, ...] = (),
              shown: dict[str, str] | None = None, **defaults: Any) -> None:
    """Flags of `FLAGS` for a command that has no options class, or that are no field of it (``--list-factors``);
    those in `required` must be given, `defaults` sets the others' defaults (else none), `shown` how they read."""
    for flag in flags:
        add_flag(parser, flag, default=defaults.get(flag), required=flag in required, shown=(shown or {}).get(flag))


def options_from_args(options_class: type, args: argparse.Namespace, **values: Any) -> Any:
    """The options object of the parsed flags (`values` on top), with the command line for the sidecars."""
    fields = {item.name: item for item in dataclasses.fields(options_class)}
    parsed = {name: getattr(args, name) for name in (f.name for f in flag_fields(options_class)) if hasattr(args, name)}
    parsed = {name: tuple(value) if isinstance(value, list) else value for name, value in parsed.items()}
    if "command" in fields:
        parsed["command"] = tuple(getattr(args, "command_line", ()))
    return options_class(**{**parsed, **values})


def at_least_one(value: str) -> int:
    """argparse type: a whole number >= 1."""
    try:
        number = int(value)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a whole number >= 1, got {value!r}") from None
    if number < 1:
        raise argparse.ArgumentTypeError(f"expected a whole number >= 1, got {value!r}")
    return number


def comma_ints(value: str) -> tuple[int, ...] | None:
    """"0,1,2" -> (0, 1, 2); None for anything that is not whole numbers separated by commas (or is empty)."""
    try:
        numbers = tuple(int(part) for part in names_list(value))
    except ValueError:
        return None
    return numbers or None


def seed_list(value: str) -> tuple[int, ...]:
    """argparse type: "0,1,2" -> (0, 1, 2), distinct whole numbers."""
    seeds = comma_ints(value)
    if seeds is None or len(set(seeds)) != len(seeds):
        raise argparse.ArgumentTypeError(f"expected distinct comma-separated seeds such as 0,1,2, got {value!r}")
    return seeds


def names_list(value: str) -> tuple[str, ...]:
    """argparse type: "a,b" -> ("a", "b")."""
    return tuple(part.strip() for part in value.split(",") if part.strip())


def whole_numbers(value: str) -> tuple[int, ...]:
    """argparse type: "2,5,10" -> (2, 5, 10)."""
    numbers = comma_ints(value)
    if numbers is None:
        raise argparse.ArgumentTypeError(f"expected whole numbers separated by commas such as 2,5,10, got {value!r}")
    return numbers


def level_list(value: str) -> tuple[int, ...]:
    """argparse type: "0,1,2" -> (0, 1, 2); the options object checks that each is a level."""
    levels = comma_ints(value)
    if levels is None:
        raise argparse.ArgumentTypeError(f"levels {value!r} must be whole numbers 0-4 separated by commas")
    return levels


KIND_PARSERS: dict[str, Callable[[str], Any]] = {
    "str": str, "int": int, "float": float, "count": at_least_one, "seeds": seed_list, "ints": whole_numbers,
    "levels": level_list, "names": names_list, "repeat": str,
}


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
