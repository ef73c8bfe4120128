"""Every command-line flag of `cnvae-suite`, once: its name, its help and the kind of value it takes.

A flag has one meaning across commands: a command's options object names the flags of its fields
(:func:`opt`), and ``cli/options.py`` builds the parser from them, so ``--trials-per-object`` has
the same help and the same type wherever it appears. Only the default differs from command to
command, and the help shows each command's own. Where two commands once used one name for two
things, the names now differ: ``--data-seed`` (collection), ``--train-seed`` (one training run),
``--stress-seed`` (a stress manifest and its perturbations), ``--bootstrap-seed``, ``--error-seed``
(the grasp curve's injected errors), and ``--seed`` for a whole run (collection, training and the
trial manifest). Inputs and outputs are apart: ``--data`` reads a data set, ``--data-out`` writes
one; ``--results`` reads a results folder, ``--results-dir`` is where a command writes its tables.
"""
from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from typing import Any

# Kinds of value (cli/options.py maps each to its parser): "str", "int", "float", "count" (a whole number
# >= 1), "seeds" (distinct comma-separated whole numbers), "ints" (comma-separated whole numbers), "levels"
# (comma-separated levels 0-4), "names" (comma-separated names), "switch" (on when given), "switch_off"
# (off when given), "repeat" (a string, repeatable).
KINDS = ("str", "int", "float", "count", "seeds", "ints", "levels", "names", "switch", "switch_off", "repeat")


@dataclass(frozen=True)
class Flag:
    """One flag: what it means (its help, without the default) and the kind of value it takes."""

    help: str
    kind: str = "str"
    metavar: str | None = None

    def __post_init__(self) -> None:
        if self.kind not in KINDS:
            raise ValueError(f"flag kind {self.kind!r} is unknown; allowed: {', '.join(KINDS)}")


FLAGS: dict[str, Flag] = {
    # where and how a command runs
    "workers": Flag("processes for collection, training and trials (the results do not depend on it)", "count"),
    "executor": Flag("what runs the workers: spawned processes or Ray (the results do not depend on it)"),
    "ray_address": Flag("Ray cluster to join with --executor ray (else $RAY_ADDRESS, else a local Ray on --workers "
                        "cores)"),
    "device": Flag("where torch trains and runs the methods' models: auto (CUDA where torch sees one, else the CPU), "
                   "cpu or cuda"),
    "precision": Flag("training precision: auto (bf16 autocast where torch's CPU kernels do bf16 natively, else fp32; "
                      "fp32 on CUDA), fp32 or bf16"),
    "no_progress": Flag("no progress bars", "switch_off"),
    "overwrite": Flag("replace output files that cnvae-suite did not write", "switch"),
    # folders and files
    "runs_dir": Flag("folder of the runs: data sets, checkpoints, manifests and trial files"),
    "results_dir": Flag("folder this command writes its tables and figures into"),
    "results": Flag("results folder to read (leaderboard and report also write their board and page into it)"),
    "objects_file": Flag("extra object spec TOML (repeatable; fields: tasks/objects.toml)", "repeat"),
    "ycb_root": Flag("YCB_sim folder (else $CNVAE_YCB_ROOT, else the cache)"),
    "data": Flag("HDF5 data set to read (written by `cnvae-suite collect`)"),
    "data_out": Flag("HDF5 data set to write"),
    "unseen_data": Flag("HDF5 data set of unseen objects to read (`cnvae-suite collect --objects unseen`)"),
    "model_out": Flag("folder to write the checkpoint, log and config into"),
    "doc_out": Flag("markdown file to write"),
    "run": Flag("benchmark run folder to read, e.g. runs/paper (its manifest.json and models/)"),
    "stress": Flag("a stress run's results folder to read (stress.json, manifest.json, stress_long.csv); its "
                   "rollouts are written into it"),
    "manifest": Flag("frozen trial manifest to read, e.g. runs/paper/manifest.json"),
    "trials_file": Flag("trials file (JSON lines, one row per trial) to read and extend"),
    "board": Flag("results folder of the shipped leaderboard to rank against (Tables II/III, stress/, "
                  "stress_test/, leaderboard.csv)"),
    "checkpoint": Flag("a model or method artifact as NAME=PATH, or PATH where the command knows the name "
                       "(repeatable; a relative PATH is relative to the working directory)", "repeat", "[NAME=]PATH"),
    "stem": Flag("output file name without extension"),
    # seeds: one name per thing seeded
    "seed": Flag("seed of the whole run: collection, training and the trial manifest (scaling: its procedural "
                 "objects too)", "int"),
    "data_seed": Flag("seed of the random walks", "int"),
    "data_seeds": Flag("collect, train and freeze a manifest once per data seed; tables pool them and report the "
                       "spread over data seeds beside that over training seeds (the first keeps runs/<profile>, data "
                       "seed d runs in runs/<profile>_seed<d> with training seed d)", "seeds", "D,D,..."),
    "train_seed": Flag("seed of torch's, numpy's and python's RNGs in training", "int"),
    "train_seeds": Flag("train every learned model once per seed and run the same trials with each; tables report "
                        "the mean and spread over seeds (--seed's seed keeps the single-seed paths)", "seeds",
                        "K,K,..."),
    "stress_seed": Flag("seed of the stress manifest and the perturbations' draws", "int"),
    "bootstrap_seed": Flag("seed of the bootstrap resampling", "int"),
    "error_seed": Flag("seed of the injected errors' directions", "int"),
    # what runs
    "profile": Flag("the size to run at"),
    "epochs": Flag("training epochs of every model the command trains", "count"),
    "early_stop_patience": Flag("stop training once neither held-out |r| nor the loss improved for this many epochs "
                                "(0: train every epoch)", "int"),
    "object_set": Flag("a packaged object set instead of the Table II objects: paper_real (the paper's Table III "
                       "objects, primitive proxies where YCB_sim has no mesh); runs go to runs/<profile>_<set>/"),
    "objects": Flag("objects, comma-separated names (collect also takes a set of the catalog: known, unseen, table1)",
                    "names", "O,O,..."),
    "method": Flag("method reference: a registered name, an entry point of cnvae_suite.methods or "
                   "package.module:factory"),
    "methods": Flag("method references, comma-separated", "names", "M,M,..."),
    "name": Flag("the name a method's rows are stored and shown under", "str"),
    "suite": Flag("dev: the development suite (20 factors); test: the held-out test suite (14 factors no training "
                  "recipe saw)"),
    "factors": Flag("perturbation factors, comma-separated (see --list-factors); a user's factor as "
                    "package.module:attribute or file.toml:name", "names", "F,F,..."),
    "levels": Flag("perturbation levels 0 (none) to 4 (hardest), comma-separated", "levels", "L,L,..."),
    "list_factors": Flag("print the suite's factors and their levels, then stop", "switch"),
    "trials_per_object": Flag("trials per object in every cell", "count"),
    "max_steps": Flag("control steps before positioning gives up", "count"),
    "episodes": Flag("random-walk episodes per object", "count"),
    "steps": Flag("images per episode", "count"),
    "image_size": Flag("camera image side in pixels", "count"),
    "object_counts": Flag("training objects along the object-count axis", "ints", "N,N,..."),
    "episode_counts": Flag("training episodes per object along the data-size axis", "ints", "K,K,..."),
    "count_axis_episodes": Flag("training episodes per object along the object-count axis", "count"),
    "size_axis_objects": Flag("training objects along the data-size axis", "count"),
    "update_budget": Flag("Adam updates per model whatever its data size", "count"),
    "bootstrap": Flag("bootstrap resamples of episodes", "count"),
    "confidence": Flag("confidence level of the intervals", "float"),
    "grid": Flag("grid cells per latent axis", "count"),
    "dest": Flag("folder to install the YCB_sim files into"),
    "url": Flag("archive URL to download"),
    "force": Flag("download again even if the folder already verifies", "switch"),
    "timeout_s": Flag("network timeout in seconds", "float"),
    "resume": Flag("continue the checkpoint in --model-out exactly where it stopped", "switch"),
    "quiet": Flag("no config print-out or progress bar", "switch"),
}


def opt(flag: str, default: Any = dataclasses.MISSING, *, default_factory: Any = dataclasses.MISSING,
        choices: tuple[str, ...] | None = None, shown: str | None = None) -> Any:
    """A dataclass field set by the flag ``FLAGS[flag]``; `shown` is how its default reads in the help (else the
    value itself), `choices` the values this command allows."""
    if flag not in FLAGS:
        raise ValueError(f"flag {flag!r} is not in FLAGS")
    metadata = {"flag": flag, "choices": choices, "shown": shown}
    if default_factory is not dataclasses.MISSING:
        return field(default_factory=default_factory, metadata=metadata)
    return field(default=default, metadata=metadata)


def flag_fields(options_class: type) -> list[dataclasses.Field]:
    """The fields of an options class that a flag sets, in declaration order, less the class's ``NO_FLAGS``."""
    skipped = set(getattr(options_class, "NO_FLAGS", ()))
    return [f for f in dataclasses.fields(options_class) if f.metadata.get("flag") and f.name not in skipped]
