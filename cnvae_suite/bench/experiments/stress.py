"""The stress suite: every method x perturbation factor x level on one frozen set of trials.

A stress run reads a benchmark run (``runs/<profile>``: its manifest's ``env_meta`` and
``max_steps``, its checkpoints ``models/<method>/checkpoint.pt``), freezes its own seeded base
manifest in ``<results>/manifest.json`` (positioning trials per object, and grasping trials per
object for the dynamics factors, whose effect only shows in a grasp), and runs each cell
``(factor, level)`` as the base trials under that perturbation: the same start offsets and seeds
in every cell, so levels compare trial by trial. Level 0 is run once (cell "none") and shared by
every factor. All rows go to one resumable results file, ``<results>/trials.jsonl``, under the
method's own key ("cnvae"), with trial ids ``<factor>/<level>/<base trial id>``.

Outputs (Colosseum style): ``stress_long.csv`` (one row per method, factor and level: success at
5, 10, 20 mm and the task's threshold with Wilson intervals, errors, grasp success),
``summary.csv`` / ``summary.md`` (success drop against level 0, and where the oracle stays
>= 95% while a learned method falls below 80%), ``stress_<factor>.png`` and the sidecar
``stress.json``.

Default size, for the paper run (10 objects, 20 factors, levels 0-4, 5 trials per object and task):
per method 73 positioning cells and 9 grasping cells of 50 trials, 4,100 trials. In one cell of 50
a 20-point gap lies outside both Wilson intervals near the ends of the scale (100% [93-100] against
80% [67-89]) and not in the middle (60% [46-72] against 80%); the leaderboard's means pool 1,400
trials a method (+/- 2.6 points at 50%). A learned method's trial costs more than the oracle's,
most when it runs all its steps (the worst case), and building an env costs more than a trial;
the timings are in docs/history.md.
"""
from __future__ import annotations

import dataclasses
import time
from collections.abc import Mapping, Sequence
from pathlib import Path

from cnvae_suite.bench.engine.manifest import TrialSpec, load_manifest, load_manifest_meta
from cnvae_suite.bench.engine.methods import Method, method_model, methods_where, resolve_method
from cnvae_suite.bench.engine.store import TrialStore
from cnvae_suite.bench.engine.trial import DEFAULT_MAX_STEPS
from cnvae_suite.bench.experiments.options import STRESS_TRIALS_PER_OBJECT, SUITES, StressOptions, compute_fields, results_folder
from cnvae_suite.bench.experiments.stages import (
    artifact_dir,
    baseline_artifact,
    frozen_manifest,
    run_method_trials,
    trial_pool,
)
from cnvae_suite.bench.report.provenance import run_metadata
from cnvae_suite.bench.report.stress_report import (
    BASELINE,
    LONG_CSV,
    SIDECAR,
    SUMMARY,
    cell_task,
    factor_plot_name,
    long_table,
    summary_table,
    write_outputs,
)
from cnvae_suite.bench.report.summary import command_summary
from cnvae_suite.envs.perturbations import DYNAMICS_FACTORS, FACTOR_NAMES, LEVELS, factor_of, model_key
from cnvae_suite.errors import CnvaeError
from cnvae_suite.io_utils import guard_results, write_json_atomic
from cnvae_suite.world_model.checkpoint import CHECKPOINT_NAME


DEFAULT_METHODS = methods_where(stress=True)  # every suite's, from the one table of methods (MethodSpec.stress)
DEFAULT_TRIALS_PER_OBJECT = STRESS_TRIALS_PER_OBJECT  # 50 trials a cell at 10 objects (see the module docstring)
# A saved base manifest with other values of these is refused; one with another trial count is remade
# from the seed, and the trials both share keep their rows (stages.frozen_manifest), as in the benchmark.
MANIFEST_KEYS = ("seed", "objects", "env_meta")


PUBLISHED_RUN = "paper"  # a stress run of runs/paper writes to results/stress (results/stress_test for the test suite)
SUITE_FOLDERS = {"dev": "stress", "test": "stress_test"}


def suite_factors(suite: str) -> tuple[str, ...]:
    """Every factor of a suite: "dev" (the development suite) or "test" (the held-out one); one-line error otherwise."""
    if suite == "dev":
        return FACTOR_NAMES
    if suite == "test":
        from cnvae_suite.envs import heldout_suite  # imported by the stress command only, never by training

        return heldout_suite.FACTOR_NAMES
    raise CnvaeError(f"suite {suite!r} is unknown; allowed: {', '.join(SUITES)}")



# ---- cells and the manifest --------------------------------------------------------------------------
def cells(factors: Sequence[str], levels: Sequence[int]) -> list[tuple[str, int]]:
    """The (factor, level) cells to run: ("none", 0) once if level 0 is asked, then every factor above 0."""
    out = [(BASELINE, 0)] if 0 in levels else []
    return out + [(f, level) for f in factors for level in sorted(set(levels)) if level > 0]


def cell_specs(base: Sequence, factor: str, level: int, tasks: Sequence[str] | None = None) -> list:
    """The base trials under one cell: ids ``<factor>/<level>/<base id>``, offsets and seeds unchanged."""
    tasks = cell_task(factor) if tasks is None else tasks
    return [dataclasses.replace(s, trial_id=f"{factor}/{level}/{s.trial_id}") for s in base if s.task in tasks]


def parse_cell(trial_id: str) -> tuple[str, int]:
    """(factor, level) of a stress trial id."""
    factor, level, _ = trial_id.split("/", 2)
    return factor, int(level)


def stress_specs(base: Sequence, factors: Sequence[str], levels: Sequence[int], need_grasping: bool) -> list:
    """Every cell's trials, ordered so a worker reuses one env per model, task and object."""
    specs = []
    for factor, level in cells(factors, levels):
        tasks = cell_task(factor) if need_grasping else tuple(t for t in cell_task(factor) if t == "positioning")
        specs += cell_specs(base, factor, level, tasks)
    order = {cell: i for i, cell in enumerate(cells(factors, levels))}

    def key(spec) -> tuple:
        factor, level = parse_cell(spec.trial_id)
        model = model_key(None if level == 0 else {"factor": factor, "level": level})
        return (model != "base", model, spec.task, spec.object_name, order[(factor, level)])

    return sorted(specs, key=key)  # stable: base trials keep their order within a cell


def base_manifest(path: Path, options: StressOptions, env_meta: dict, objects: Sequence[str]) -> list[TrialSpec]:
    """The stress run's frozen base manifest (stages.frozen_manifest): positioning and grasping trials
    per object; refused when it was frozen with another seed, objects or env (MANIFEST_KEYS)."""
    groups = [(task, "known", name, name, options.trials_per_object) for name in objects for task in ("positioning", "grasping")]
    meta = {"seed": options.seed, "objects": list(objects), "trials_per_object": options.trials_per_object,
            "env_meta": env_meta, "run": str(options.run)}
    return frozen_manifest(path, groups, env_meta, options, meta, checked=MANIFEST_KEYS)


def read_run(run_dir: Path) -> tuple[dict, int, list[str]]:
    """(env_meta, max_steps, positioning objects) of a benchmark run's frozen manifest."""
    path = run_dir / "manifest.json"
    if not path.exists():
        raise CnvaeError(f"no trial manifest at {path}; run `cnvae-suite benchmark` for that run first")
    meta = load_manifest_meta(path)
    if not isinstance(meta.get("env_meta"), dict):
        raise CnvaeError(f"trial manifest {path} records no env_meta (made by an older version); rerun the benchmark")
    objects = list(dict.fromkeys(s.object_name for s in load_manifest(path) if s.object_set == "known"))
    return meta["env_meta"], int(meta.get("max_steps", DEFAULT_MAX_STEPS)), objects

# ---- the worker side -----------------------------------------------------------------------------------
@dataclasses.dataclass(frozen=True)
class CellPerturbation:
    """The stress workers' perturbation hook (TrialWorker.perturbation_for): a trial's cell, read from its
    id, under the run's seed; none at level 0."""

    seed: int

    def __call__(self, spec: TrialSpec) -> dict | None:
        factor, level = parse_cell(spec.trial_id)
        return None if level == 0 else {"factor": factor, "level": level, "seed": int(self.seed)}


def cell_fields(spec: TrialSpec) -> dict:
    """The stress workers' row_fields hook (TrialWorker.row_fields): the factor and level of a trial's cell."""
    factor, level = parse_cell(spec.trial_id)
    return {"factor": factor, "level": level}

# ---- the run -------------------------------------------------------------------------------------------
def check_options(options: StressOptions) -> tuple[tuple[str, ...], tuple[int, ...]]:
    """(factors, levels) after validation; one-line CnvaeError for anything else."""
    factors = tuple(options.factors or suite_factors(options.suite))
    for factor in factors:
        factor_of(factor)  # unknown names and a user factor's import: a one-line error before anything is written
    if any(level not in LEVELS for level in options.levels):
        raise CnvaeError(f"levels {list(options.levels)} are not allowed; allowed: 0, 1, 2, 3, 4")
    if not any(level > 0 for level in options.levels):
        raise CnvaeError(f"levels {list(options.levels)} hold no perturbed level; give at least one of 1, 2, 3, 4 "
                         "(level 0, the clean cell every level is compared with, always runs)")
    levels = tuple(sorted(set(options.levels) | {0}))  # every drop is measured against level 0
    if options.trials_per_object < 1:
        raise CnvaeError(f"trials per object is {options.trials_per_object}; need at least 1")
    if options.methods is not None and not options.methods:  # None: the suite's default methods
        raise CnvaeError("no methods given; e.g. --methods oracle,nvae,cnvae")
    return factors, levels


def output_names(factors: Sequence[str]) -> list[str]:
    return [SIDECAR, LONG_CSV, f"{SUMMARY}.csv", f"{SUMMARY}.md", "manifest.json", "trials.jsonl",
            *(factor_plot_name(f) for f in factors)]


def run_stress(options: StressOptions) -> dict[str, Path]:
    """Run every missing trial of every method and cell (resumable), then write the outputs; returns their paths."""
    if options.methods is None:  # the suite's default methods
        options = dataclasses.replace(options, methods=DEFAULT_METHODS)
    factors, levels = check_options(options)
    run_dir = Path(options.run)
    results_dir = results_folder(options, run_dir, run_dir.name == PUBLISHED_RUN, SUITE_FOLDERS[options.suite])
    env_meta, run_max_steps, run_objects = read_run(run_dir)
    objects = list(options.objects or run_objects)
    max_steps = options.max_steps or run_max_steps
    methods = [resolve_method(ref, options.names.get(ref)) for ref in options.methods]
    artifacts = {m.name: method_artifact(m, run_dir, options.checkpoints) for m in methods}
    guard_results(results_dir, output_names(factors), options.overwrite)
    sidecar_extra = {"run": str(run_dir), "suite": options.suite, "seed": options.seed, "methods": [m.name for m in methods],
                     "checkpoints": artifacts, "factors": list(factors), "levels": list(levels), "objects": objects,
                     "trials_per_object": options.trials_per_object, "max_steps": max_steps, "workers": options.workers}
    sidecar_path = results_dir / SIDECAR
    # Written first, so a killed run's folder is recognised as ours when it is resumed.
    write_json_atomic(sidecar_path, run_metadata(list(options.command), {**compute_fields(options), **sidecar_extra, "status": "running"}))
    base = base_manifest(results_dir / "manifest.json", options, env_meta, objects)
    specs = stress_specs(base, factors, levels, need_grasping=any(f in DYNAMICS_FACTORS for f in factors))
    wall: dict[str, float] = {}
    n_grasp = sum(s.task == "grasping" for s in specs)
    with trial_pool(options) as pool:  # one set of workers (and envs) for every method
        for method in methods:
            started = time.perf_counter()
            run_method_trials(method.name, artifacts[method.name], specs, results_dir / "trials.jsonl", options, env_meta,
                              max_steps, label=f" ({len(specs) - n_grasp} positioning, {n_grasp} grasping)", pool=pool,
                              method_ref=method.ref, perturbation_for=CellPerturbation(options.seed),
                              row_fields=cell_fields)
            wall[method.name] = round(time.perf_counter() - started, 1)
    ids = {s.trial_id for s in specs}
    rows = [r for r in TrialStore(results_dir / "trials.jsonl").rows() if r["trial_id"] in ids and r["method"] in artifacts]
    threshold_mm = 1000.0 * float(env_meta["env_kwargs"].get("success_threshold_m", 0.07))
    long = long_table(rows, factors, levels, [m.name for m in methods], threshold_mm)
    summary = summary_table(long, threshold_mm)
    sidecar = run_metadata(list(options.command), {**compute_fields(options), **sidecar_extra, "status": "complete", "wall_time_s": wall,
                                                   "n_trials": len(rows), "sizes": _sizes(specs)})
    paths = write_outputs(long, summary, results_dir, sidecar, threshold_mm, [m.name for m in methods])
    write_json_atomic(sidecar_path, sidecar)
    paths = {"sidecar": sidecar_path, **paths}
    print(command_summary(f"cnvae-suite stress: run {run_dir}, seed {options.seed}, {len(rows)} trials",
                          stress_lines(summary, [m.name for m in methods], threshold_mm), paths.values()))
    return paths


def method_artifact(method: Method, run_dir: Path, checkpoints: Mapping[str, str]) -> str | None:
    """The method's checkpoint: --checkpoint NAME=PATH, else the run's baseline artifact (stages.baseline_artifact),
    else the run's models/<model>/checkpoint.pt."""
    # built-ins by their registered name (method.ref), also when renamed
    baseline = baseline_artifact(run_dir / "models", method.ref)
    if method.name in checkpoints:
        path = Path(checkpoints[method.name])
    elif baseline is not None:
        path = baseline
    elif method.needs_artifact:
        # built-in variants (e.g. "cnvae.one_goal") run the checkpoint of their model
        path = artifact_dir(run_dir / "models", method_model(method.ref) or method.name) / CHECKPOINT_NAME
    else:
        return None
    if not path.exists():
        raise CnvaeError(f"method {method.name!r}: checkpoint {path} does not exist; pass --checkpoint {method.name}=PATH")
    return str(path)


def _sizes(specs: Sequence) -> dict[str, int]:
    sizes: dict[str, int] = {}
    for spec in specs:
        factor, level = parse_cell(spec.trial_id)
        key = f"{factor}/{level}/{spec.task}"
        sizes[key] = sizes.get(key, 0) + 1
    return sizes


def stress_lines(summary, methods: Sequence[str], threshold_mm: float) -> list[str]:
    """Per method: success within 10 mm at level 0, and the factors where it falls most at the top level."""
    lines = [f"{'Method (within 10 mm)':<24} {'level 0':>8}  factors falling most (level 0 -> top level, %)"]
    rows = summary[summary["metric"] == "10mm"] if len(summary) else summary
    for method in methods:
        mine = rows[rows["method"] == method] if len(rows) else rows
        if not len(mine):
            continue
        top = [c for c in ("L4_pct", "L3_pct", "L2_pct", "L1_pct") if c in mine and mine[c].notna().any()][0]
        worst = mine.assign(drop=mine["L0_pct"] - mine[top]).sort_values("drop", ascending=False).head(3)
        falls = ", ".join(f"{r['factor']} {r['L0_pct']:.0f}->{r[top]:.0f}" for _, r in worst.iterrows())
        lines.append(f"{method:<24} {mine['L0_pct'].iloc[0]:>7.0f}%  {falls}")
    return lines

