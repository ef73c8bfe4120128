"""One options object for every command: the same flag means the same thing everywhere, one rule for
output folders, one way to name a checkpoint, and one task list behind the factory, gymnasium and trials."""
from __future__ import annotations

import argparse
from pathlib import Path

import pytest

from cnvae_suite.bench.engine.trial import TASK_HOOKS
from cnvae_suite.bench.experiments.options import RunOptions, choose_profile, results_folder
from cnvae_suite.cli import build_parser
from cnvae_suite.cli.options import named_checkpoints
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


def test_the_shared_options_come_back_from_the_parsed_arguments():
    args = build_parser().parse_args(["fourdof", "--profile", "smoke", "--workers", "3", "--executor", "ray",
                                      "--objects-file", "a.toml", "--objects-file", "b.toml", "--no-progress",
                                      "--results-dir", "out"])
    args.command_line = ["cnvae-suite", "fourdof"]
    fields = RunOptions.fields_from_args(args)
    assert fields["workers"] == 3 and fields["executor"] == "ray" and fields["progress"] is False
    assert fields["objects_file"] == ("a.toml", "b.toml") and fields["results_dir"] == "out"
    assert fields["command"] == ("cnvae-suite", "fourdof") and fields["runs_dir"] == "runs"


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


@pytest.mark.parametrize("argv", [["leaderboard", "--results-dir", "{file}"], ["report", "--results-dir", "{file}"]])
def test_a_folder_option_naming_a_file_is_one_line(argv, tmp_path, capsys):
    from cnvae_suite.cli import main

    path = tmp_path / "a_file"
    path.write_text("not a folder")
    assert main([arg.format(file=path) for arg in argv]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and f"cannot use {path}" in err and path.read_text() == "not a folder"
