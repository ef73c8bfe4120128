"""The one options object every experiment command shares, and the one rule for default output folders.

Each command's options (BenchmarkOptions, StressOptions, ...) extend :class:`RunOptions` with what is
its own. Every field names its flag in ``flags.FLAGS`` (:func:`flags.opt`), and ``cli/options.py``
builds each command's parser from its options class, so ``--workers`` means the same in every command.
"""
from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, ClassVar, Mapping, Sequence, TypeVar

from cnvae_suite.bench.experiments.flags import opt
from cnvae_suite.errors import CnvaeError
from cnvae_suite.objects.assets import PINNED_URL
from cnvae_suite.world_model.compute import DEVICES, PRECISIONS, compute_record, resolve_device, resolve_precision

PUBLISHED_RESULTS = Path("results")
P = TypeVar("P")  # where the published profile of each command writes by default
SUITES = ("dev", "test")  # the development suite (envs/perturbations.py) and the held-out test suite (envs/heldout_suite.py)
STRESS_TRIALS_PER_OBJECT = 5  # 50 trials a cell at 10 objects


@dataclass(frozen=True, kw_only=True)
class RunOptions:
    """Where and how an experiment runs: seeds, workers, executor, folders, objects, progress.

    Each field names its flag (``flags.FLAGS``); a command's options class re-declares ``seed`` with its
    own default or flag where it seeds something else, and lists in ``NO_FLAGS`` the fields it has no
    use for.
    """

    NO_FLAGS: ClassVar[tuple[str, ...]] = ()
    seed: int = opt("seed", 0)
    workers: int | None = opt("workers", None, shown="the usable cores")
    executor: str = opt("executor", "process", choices=("process", "ray"))
    ray_address: str | None = opt("ray_address", None, shown="none")
    runs_dir: str = opt("runs_dir", "runs")
    results_dir: str | None = opt("results_dir", None, shown="results/ for the published profile, the run folder's "
                                  "results/ otherwise")
    objects_file: tuple[str, ...] = opt("objects_file", ())
    ycb_root: str | None = opt("ycb_root", None, shown="none")
    device: str = opt("device", "auto", choices=DEVICES)
    precision: str = opt("precision", "auto", choices=PRECISIONS)
    progress: bool = opt("no_progress", True)
    overwrite: bool = opt("overwrite", False)
    command: Sequence[str] = ()  # the command line, for the sidecars


@dataclass(frozen=True, kw_only=True)
class CollectOptions(RunOptions):
    """One `cnvae-suite collect` run: random walks over the objects into one HDF5 file."""

    NO_FLAGS = ("runs_dir", "results_dir", "device", "precision")
    seed: int = opt("data_seed", 0)
    data_out: str = opt("data_out")
    objects: tuple[str, ...] = opt("objects", ("known",))  # names, or one set name of the catalog
    episodes: int = opt("episodes", 30)  # per object, as the paper
    steps: int = opt("steps", 15)  # images per episode, as the paper
    image_size: int = opt("image_size", 64)


@dataclass(frozen=True, kw_only=True)
class BenchmarkOptions(RunOptions):
    """One `cnvae-suite benchmark` run: the shared options plus the profile and its overrides."""

    profile: str = opt("profile", "quick")
    train_seeds: tuple[int, ...] = opt("train_seeds", (), shown="--seed alone")  # empty: the single-seed run
    data_seeds: tuple[int, ...] = opt("data_seeds", (), shown="--seed alone")  # each its own data set and manifest
    object_set: str | None = opt("object_set", None, shown="none")  # its own runs/ and results/ folders
    epochs: int | None = opt("epochs", None, shown="the profile's")
    results_dir: str | None = opt("results_dir", None, shown="results/ for paper, results/<set> with --object-set; "
                                  "runs/<profile>/results otherwise")


@dataclass(frozen=True, kw_only=True)
class AblationOptions(RunOptions):
    """One `cnvae-suite ablation` run: the shared options, the benchmark profile whose data set it uses, the trial count."""

    profile: str = opt("profile", "paper")  # the benchmark profile whose data set it uses
    epochs: int | None = opt("epochs", None, shown="40")  # every rung's epoch cap (default MAX_EPOCHS)
    trials_per_object: int = opt("trials_per_object", 10)
    early_stop_patience: int = opt("early_stop_patience", 5)  # every rung's stopping rule (0: every epoch up to the cap)
    results_dir: str | None = opt("results_dir", None, shown="results/ for paper, runs/<profile>/results otherwise")


@dataclass(frozen=True, kw_only=True)
class ScoreOptions(RunOptions):
    """One `cnvae-suite score` run: the shared options, the benchmark run, the method and the board."""

    NO_FLAGS = ("seed", "runs_dir", "precision")
    run: str = opt("run", "runs/paper")  # the benchmark run whose manifest the board's tables were made on
    method: str = opt("method")  # a method reference (engine.methods.resolve_method)
    name: str | None = opt("name", None, shown="the method's own")  # the method's rows and row take this name
    checkpoint: str | None = None  # from --checkpoint (cli: named_checkpoints)
    board: str | None = opt("board", None, shown="results/")
    results_dir: str | None = opt("results_dir", None, shown="RUN/results/score/NAME")


@dataclass(frozen=True, kw_only=True)
class MethodTrialsOptions(RunOptions):
    """One `cnvae-suite evaluate trials` run: the shared options plus the manifest and the method."""

    NO_FLAGS = ("seed", "runs_dir", "precision")
    manifest: str = opt("manifest")
    method: str = opt("method")  # a method reference (engine.methods.resolve_method)
    name: str | None = opt("name", None, shown="the method's own")  # store the rows under this name
    checkpoint: str | None = None  # from --checkpoint (cli: named_checkpoints)
    trials_file: str | None = opt("trials_file", None, shown="trials.jsonl beside the manifest")
    max_steps: int | None = opt("max_steps", None, shown="the manifest's")  # else 40
    results_dir: str | None = opt("results_dir", None, shown="results/ beside the manifest")


@dataclass(frozen=True, kw_only=True)
class StressOptions(RunOptions):
    """One ``cnvae-suite stress`` run: the shared options, the benchmark run it reads, the cells and methods."""

    NO_FLAGS = ("runs_dir", "precision")
    seed: int = opt("stress_seed", 0)  # seeds the base manifest and the perturbations' draws
    run: str | None = opt("run", None, shown="none; needed unless --list-factors")  # e.g. runs/paper
    methods: tuple[str, ...] | None = opt("methods", None, shown="the stress suite's default methods")  # None: those
    suite: str = opt("suite", "dev", choices=SUITES)  # the factors run when `factors` is None, and the results folder
    factors: tuple[str, ...] | None = opt("factors", None, shown="all of --suite")  # None: every factor of the suite
    levels: tuple[int, ...] = opt("levels", (0, 1, 2, 3, 4))
    trials_per_object: int = opt("trials_per_object", STRESS_TRIALS_PER_OBJECT)  # per object and task
    objects: tuple[str, ...] | None = opt("objects", None, shown="the run's positioning objects")
    checkpoints: Mapping[str, str] = field(default_factory=dict)  # method name -> artifact (else the run's)
    names: Mapping[str, str] = field(default_factory=dict)  # method reference -> the name its rows take (else its own)
    max_steps: int | None = opt("max_steps", None, shown="the run's")
    results_dir: str | None = opt("results_dir", None, shown="results/stress (results/stress_test with --suite test) "
                                  "for runs/paper, RUN/results/stress otherwise")


@dataclass(frozen=True, kw_only=True)
class RolloutOptions(RunOptions):
    """One `cnvae-suite rollouts` run: the stress folder whose factors it shows, the run whose models it runs."""

    NO_FLAGS = ("seed", "workers", "executor", "ray_address", "runs_dir", "results_dir", "precision")
    stress: str = opt("stress", "results/stress_test")
    run: str | None = opt("run", None, shown="the stress run's own")


@dataclass(frozen=True, kw_only=True)
class ScalingOptions(RunOptions):
    """One `cnvae-suite scaling` run: the shared options plus a size, with any of its axes or counts replaced."""

    NO_FLAGS = ("objects_file",)  # the catalog's YCB objects and the run's own procedural family
    profile: str = opt("profile", "default")
    object_counts: tuple[int, ...] | None = opt("object_counts", None, shown="2,5,10,20,40")  # None: the profile's
    episodes: tuple[int, ...] | None = opt("episode_counts", None, shown="5,10,30")
    count_axis_episodes: int | None = opt("count_axis_episodes", None, shown="10")
    size_axis_objects: int | None = opt("size_axis_objects", None, shown="10")
    trials_per_object: int | None = opt("trials_per_object", None, shown="10")
    update_budget: int | None = opt("update_budget", None, shown="1000")
    results_dir: str | None = opt("results_dir", None, shown="results/ for the default profile, the run folder's "
                                  "results/ otherwise")


@dataclass(frozen=True, kw_only=True)
class GraspCurveOptions(RunOptions):
    """One `cnvae-suite grasp-curve` run: the shared options plus its size."""

    NO_FLAGS = ("device", "precision")
    seed: int = opt("error_seed", 0)
    profile: str = opt("profile", "default")
    results_dir: str | None = opt("results_dir", None, shown="results/grasp_curve/ for the default profile, the run "
                                  "folder's results/grasp_curve/ otherwise")


@dataclass(frozen=True, kw_only=True)
class FourDoFOptions(RunOptions):
    """One `cnvae-suite fourdof` run: the shared options plus the profile."""

    profile: str = opt("profile", "small")
    epochs: int | None = opt("epochs", None, shown="the profile's; the paper profile's xy-only model keeps its 30")
    train_seeds: tuple[int, ...] = opt("train_seeds", (), shown="--seed alone")  # of the three models; empty: the single-seed run
    results_dir: str | None = opt("results_dir", None, shown="results/ for paper, runs/fourdof_<profile>/results "
                                  "otherwise")


# ---- the commands that run no experiment: their flags, one field each -------------------------------------
@dataclass(frozen=True, kw_only=True)
class CheckpointEvaluationOptions:
    """What `evaluate correlation`, `traversal` and `auto-condition` share: the checkpoints and the tables' folder."""

    checkpoint: tuple[str, ...] = opt("checkpoint")  # NAME=PATH, repeated
    results_dir: str = opt("results_dir")
    overwrite: bool = opt("overwrite", False)


@dataclass(frozen=True, kw_only=True)
class CorrelationOptions(CheckpointEvaluationOptions):
    """`cnvae-suite evaluate correlation`: Table I of checkpoints on a data set."""

    data: str = opt("data")
    stem: str = opt("stem", "table1_correlation")
    bootstrap: int = opt("bootstrap", 1000)
    confidence: float = opt("confidence", 0.95)
    seed: int = opt("bootstrap_seed", 0)


@dataclass(frozen=True, kw_only=True)
class TraversalOptions(CheckpointEvaluationOptions):
    """`cnvae-suite evaluate traversal`: Fig. 3 of checkpoints."""

    grid: int = opt("grid", 25)


@dataclass(frozen=True, kw_only=True)
class AutoConditionOptions(CheckpointEvaluationOptions):
    """`cnvae-suite evaluate auto-condition`: the condition a CNVAE infers from the image."""

    data: str = opt("data")
    unseen_data: str | None = opt("unseen_data", None, shown="none")


@dataclass(frozen=True, kw_only=True)
class ForgetOptions:
    """`cnvae-suite evaluate forget`: drop one method's rows from a trials file."""

    trials_file: str = opt("trials_file")
    name: str = opt("name")


@dataclass(frozen=True, kw_only=True)
class ResultsFolderOptions:
    """`cnvae-suite leaderboard` and `cnvae-suite report`: the results folder they read and add to."""

    results: str = opt("results", "results")
    overwrite: bool = opt("overwrite", False)


@dataclass(frozen=True, kw_only=True)
class ResultsDocOptions:
    """`cnvae-suite results-doc`: the results folder it reads, the markdown file it writes."""

    results: str = opt("results", "results")
    doc_out: str = opt("doc_out", "docs/results.md")


@dataclass(frozen=True, kw_only=True)
class TrainFilesOptions:
    """`cnvae-suite train`'s files and switches (every other flag is a field of world_model.config.TrainConfig)."""

    data: str = opt("data")
    model_out: str = opt("model_out")
    resume: bool = opt("resume", False)
    quiet: bool = opt("quiet", False)


@dataclass(frozen=True, kw_only=True)
class AssetsFetchOptions:
    """`cnvae-suite assets fetch`: where the YCB_sim archive comes from and goes to."""

    dest: str | None = opt("dest", None, shown="the user cache, see `cnvae-suite assets where`")
    url: str = opt("url", PINNED_URL, shown="the pinned GitHub commit")
    force: bool = opt("force", False)
    timeout_s: float = opt("timeout_s", 60.0)


@dataclass(frozen=True, kw_only=True)
class YcbRootOptions:
    """`cnvae-suite assets verify` and `assets where`: the YCB_sim folder to check."""

    ycb_root: str | None = opt("ycb_root", None, shown="none")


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

