"""One options object for every command: the same flag means the same thing everywhere, one rule for
output folders, one way to name a checkpoint, and one task list behind the factory, gymnasium and trials."""
from __future__ import annotations

import argparse
import re
from pathlib import Path

import pytest

from cnvae_suite.bench.engine.trial import TASK_HOOKS
from cnvae_suite.bench.experiments.flags import FLAGS
from cnvae_suite.bench.experiments.options import FourDoFOptions, RunOptions, choose_profile, results_folder
from cnvae_suite.cli import build_parser
from cnvae_suite.cli.options import named_checkpoints, options_from_args
from cnvae_suite.envs.factory import ENV_NAMES
from cnvae_suite.envs.gymnasium_env import GYMNASIUM_IDS
from cnvae_suite.errors import CnvaeError

# Every command that runs workers (collection, training or trials).
WORKER_COMMANDS = (("collect",), ("benchmark",), ("ablation",), ("stress",), ("scaling",), ("fourdof",),
                   ("evaluate", "trials"))


def subparser(*path: str) -> argparse.ArgumentParser:
    parser = build_parser()
    for name in path:
        action = next(a for a in parser._actions if isinstance(a, argparse._SubParsersAction))
        parser = action.choices[name]
    return parser


def option(parser: argparse.ArgumentParser, flag: str) -> argparse.Action | None:
    return next((a for a in parser._actions if flag in a.option_strings), None)


@pytest.mark.parametrize("path", WORKER_COMMANDS, ids=" ".join)
def test_every_command_that_runs_workers_takes_workers_and_executor_with_one_meaning(path):
    parser = subparser(*path)
    reference = subparser("benchmark")
    for flag in ("--workers", "--executor", "--ray-address", "--ycb-root", "--no-progress", "--overwrite"):
        mine, theirs = option(parser, flag), option(reference, flag)
        assert mine is not None, f"{' '.join(path)} has no {flag}"
        assert (mine.help, mine.default, mine.choices) == (theirs.help, theirs.default, theirs.choices), flag


def test_the_options_object_comes_back_from_the_parsed_arguments():
    args = build_parser().parse_args(["fourdof", "--profile", "smoke", "--workers", "3", "--executor", "ray",
                                      "--objects-file", "a.toml", "--objects-file", "b.toml", "--no-progress",
                                      "--results-dir", "out", "--train-seeds", "1,2"])
    args.command_line = ["cnvae-suite", "fourdof"]
    options = options_from_args(FourDoFOptions, args)
    assert (options.workers, options.executor, options.progress, options.profile) == (3, "ray", False, "smoke")
    assert options.objects_file == ("a.toml", "b.toml") and options.results_dir == "out"
    assert options.train_seeds == (1, 2) and options.epochs is None
    assert options.command == ("cnvae-suite", "fourdof") and options.runs_dir == "runs"


def all_parsers() -> dict[str, argparse.ArgumentParser]:
    """Every (sub)command's parser by its command line, e.g. "evaluate trials"."""
    found, todo = {}, [("", build_parser())]
    while todo:
        path, parser = todo.pop()
        found[path] = parser
        for action in parser._actions:
            if isinstance(action, argparse._SubParsersAction):
                todo += [(f"{path} {name}".strip(), sub) for name, sub in action.choices.items()]
    return found


def meaning(action: argparse.Action) -> tuple:
    """What a flag means, its default apart: its help up to " (default: ...)", its value's parser, its action."""
    help_text = re.sub(r" \(default: .*\)$", "", action.help or "", flags=re.S)
    return help_text, getattr(action.type, "__name__", action.type), type(action).__name__, action.metavar


def test_every_flag_has_one_meaning_across_commands():
    seen: dict[str, tuple[str, tuple]] = {}
    clashes = []
    for command, parser in all_parsers().items():
        for action in parser._actions:
            for flag in (s for s in action.option_strings if s.startswith("--") and s != "--help"):
                if flag in seen and seen[flag][1] != meaning(action):
                    clashes.append(f"{flag}: {seen[flag][0]!r} {seen[flag][1]} vs {command!r} {meaning(action)}")
                seen.setdefault(flag, (command, meaning(action)))
    assert not clashes, "\n".join(clashes)
    assert len(seen) > 60  # every command was walked


def test_the_catalog_names_every_flag_a_command_shares():
    """A flag two commands use comes from flags.FLAGS (train's own config fields may stand alone)."""
    uses: dict[str, set[str]] = {}
    for command, parser in all_parsers().items():
        for action in parser._actions:
            for flag in action.option_strings:
                uses.setdefault(flag, set()).add(command)
    shared = {flag for flag, commands in uses.items() if len(commands) > 1 and flag.startswith("--") and flag != "--help"}
    assert shared and shared <= {"--" + name.replace("_", "-") for name in FLAGS}, sorted(shared)


def test_a_seed_flag_names_what_it_seeds():
    flags = {command: {s for a in p._actions for s in a.option_strings if "seed" in s} for command, p in all_parsers().items()}
    assert flags["collect"] == {"--data-seed"} and flags["stress"] == {"--stress-seed"}
    assert flags["train"] == {"--train-seed"} and flags["grasp-curve"] == {"--error-seed"}
    assert flags["evaluate correlation"] == {"--bootstrap-seed"}
    assert flags["benchmark"] == {"--seed", "--train-seeds", "--data-seeds"}


def test_one_rule_for_default_results_folders(tmp_path):
    run_dir = tmp_path / "runs" / "quick"
    assert results_folder(RunOptions(), run_dir, published=True) == Path("results")
    assert results_folder(RunOptions(), run_dir, published=True, subfolder="stress") == Path("results/stress")
    assert results_folder(RunOptions(), run_dir, published=False) == run_dir / "results"
    assert results_folder(RunOptions(results_dir="mine"), run_dir, published=True) == Path("mine")


def test_a_checkpoint_is_named_the_same_way_everywhere():
    assert named_checkpoints(["a=x.pt", "b=y=z.pt"]) == {"a": "x.pt", "b": "y=z.pt"}
    assert named_checkpoints(["x.pt"], default_name="cnvae") == {"cnvae": "x.pt"}
    for bad, message in ((["x.pt"], "must be NAME=PATH here"), (["a=x.pt", "a=y.pt"], "names 'a' twice"),
                         (["=x.pt"], "NAME=PATH or PATH")):
        with pytest.raises(CnvaeError, match=message):
            named_checkpoints(bad)


def test_an_unknown_profile_names_the_allowed_ones():
    with pytest.raises(CnvaeError, match=r"profile 'fast' is unknown; allowed: quick, paper"):
        choose_profile({"quick": 1, "paper": 2}, "fast")


def test_every_task_of_the_factory_has_a_gymnasium_id_and_trial_hooks():
    assert set(GYMNASIUM_IDS) == set(ENV_NAMES) == set(TASK_HOOKS)


@pytest.mark.parametrize("argv, names", [
    (["benchmark", "--executor", "nonsense"], ["--executor", "nonsense", "cnvae-suite benchmark --help"]),
    (["benchmark", "--train-seeds", "a,b"], ["--train-seeds", "a,b"]),
    (["train", "--model", "foo"], ["--model", "'foo'"]),
    (["stress", "--nope"], ["cnvae-suite stress: error: unrecognized arguments: --nope"]),
])
def test_a_bad_argument_is_one_line_naming_it(argv, names, capsys):
    from cnvae_suite.cli import main

    with pytest.raises(SystemExit) as stop:
        main(argv)
    err = capsys.readouterr().err.strip()
    assert stop.value.code == 2 and len(err.splitlines()) == 1 and "usage:" not in err
    assert all(name in err for name in names), err


@pytest.mark.parametrize("argv", [["leaderboard", "--results", "{file}"], ["report", "--results", "{file}"]])
def test_a_folder_option_naming_a_file_is_one_line(argv, tmp_path, capsys):
    from cnvae_suite.cli import main

    path = tmp_path / "a_file"
    path.write_text("not a folder")
    assert main([arg.format(file=path) for arg in argv]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and f"cannot use {path}" in err and path.read_text() == "not a folder"
