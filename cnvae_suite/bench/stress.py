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

Default size, for the paper run (10 objects, 20 factors, levels 0-4, 2 trials per object and task):
per method 73 positioning cells and 9 grasping cells of 20 trials, 1640 trials; 4920 for the three
methods. Measured on the 2-core machine (CPU seconds per trial): oracle 0.04 positioning and 0.17
grasping; a learned method 0.47 positioning and 0.55 grasping when it runs all 40 steps (the
worst case), plus about 1 s per env built (4 models x 10 objects per worker). About 1900 CPU
seconds: some 16 minutes with 2 workers on an idle machine (3 trials per object: about 23).
"""
from __future__ import annotations

import dataclasses
import math
import time
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from cnvae_suite.errors import CnvaeError

BASELINE = "none"  # the level-0 cell every factor shares
THRESHOLDS_MM = (5.0, 10.0, 20.0)  # besides the task's own success threshold (70 mm)
DEFAULT_METHODS = ("oracle", "nvae", "cnvae")
DEFAULT_TRIALS_PER_OBJECT = 2
ORACLE_STAYS, LEARNED_FALLS = 0.95, 0.80  # item 4: the oracle at or above, a learned method below
SIDECAR, LONG_CSV, SUMMARY = "stress.json", "stress_long.csv", "summary"
MANIFEST_KEYS = ("seed", "objects", "trials_per_object", "env_meta")


@dataclass(frozen=True)
class StressOptions:
    """One ``cnvae-suite stress`` run."""

    run: str  # the benchmark run folder, e.g. runs/paper
    methods: tuple[str, ...] = DEFAULT_METHODS  # method references (bench.methods.resolve_method)
    factors: tuple[str, ...] | None = None  # None: every factor of envs.perturbations
    levels: tuple[int, ...] = (0, 1, 2, 3, 4)
    trials_per_object: int = DEFAULT_TRIALS_PER_OBJECT  # per object and task
    objects: tuple[str, ...] | None = None  # None: the run's positioning objects
    workers: int | None = None
    results_dir: str = "results/stress"
    seed: int = 0  # of the base manifest and of the perturbations' draws
    checkpoints: Mapping[str, str] = field(default_factory=dict)  # method name -> artifact (else the run's)
    max_steps: int | None = None  # default: the run manifest's
    objects_file: tuple[str, ...] = ()
    ycb_root: str | None = None
    progress: bool = True
    overwrite: bool = False
    command: Sequence[str] = field(default_factory=list)


# ---- cells and the manifest --------------------------------------------------------------------------
def cells(factors: Sequence[str], levels: Sequence[int]) -> list[tuple[str, int]]:
    """The (factor, level) cells to run: ("none", 0) once if level 0 is asked, then every factor above 0."""
    out = [(BASELINE, 0)] if 0 in levels else []
    return out + [(f, level) for f in factors for level in sorted(set(levels)) if level > 0]


def cell_task(factor: str) -> tuple[str, ...]:
    """The tasks a cell runs: grasping for the dynamics factors, positioning else; both at level 0."""
    from cnvae_suite.envs.perturbations import DYNAMICS_FACTORS

    if factor == BASELINE:
        return ("positioning", "grasping")
    return ("grasping",) if factor in DYNAMICS_FACTORS else ("positioning",)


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
    from cnvae_suite.envs.perturbations import model_key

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


def base_manifest(path: Path, options: StressOptions, env_meta: dict, objects: Sequence[str]) -> list:
    """The stress run's frozen base manifest (made once from the seed, then read back and checked)."""
    from cnvae_suite.bench.harness import (
        load_manifest,
        load_manifest_meta,
        make_manifest,
        save_manifest,
    )
    from cnvae_suite.envs.factory import make_env

    wanted = {"seed": options.seed, "objects": list(objects), "trials_per_object": options.trials_per_object,
              "env_meta": env_meta}
    if path.exists():
        meta = load_manifest_meta(path)
        for key in MANIFEST_KEYS:
            if meta.get(key) != wanted[key]:
                raise CnvaeError(f"{path} was frozen with {key}={str(meta.get(key))[:80]}, not {str(wanted[key])[:80]}; "
                                 "use the same options or another --results-dir")
        return load_manifest(path)
    manifest = []
    for name in objects:  # the start distribution depends on the object (it must be fully in view)
        env = make_env(env_meta, object=name, objects_file=list(options.objects_file) or None, ycb_root=options.ycb_root,
                       use_camera_obs=False, has_offscreen_renderer=False, ignore_done=True)
        groups = [(task, "known", name, name, options.trials_per_object) for task in ("positioning", "grasping")]
        manifest += make_manifest(groups, options.seed, lambda rng, env=env: tuple(env.sample_start_offset(rng)))
        env.close()
    save_manifest(path, manifest, {**wanted, "run": str(options.run)})
    return manifest


def read_run(run_dir: Path) -> tuple[dict, int, list[str]]:
    """(env_meta, max_steps, positioning objects) of a benchmark run's frozen manifest."""
    from cnvae_suite.bench.harness import load_manifest, load_manifest_meta
    from cnvae_suite.bench.trial import DEFAULT_MAX_STEPS

    path = run_dir / "manifest.json"
    if not path.exists():
        raise CnvaeError(f"no trial manifest at {path}; run `cnvae-suite benchmark` for that run first")
    meta = load_manifest_meta(path)
    if not isinstance(meta.get("env_meta"), dict):
        raise CnvaeError(f"trial manifest {path} records no env_meta (made by an older version); rerun the benchmark")
    objects = list(dict.fromkeys(s.object_name for s in load_manifest(path) if s.object_set == "known"))
    return meta["env_meta"], int(meta.get("max_steps", DEFAULT_MAX_STEPS)), objects


# ---- the worker side -----------------------------------------------------------------------------------
_STATE: dict[str, Any] = {}


def init_stress_worker(settings: dict, seed: int) -> None:
    """bench.trial.init_worker, plus the perturbations' seed."""
    from cnvae_suite.bench.trial import init_worker

    init_worker(settings)
    _STATE["seed"] = int(seed)


def run_stress_trial(spec) -> dict:
    """One trial of one cell: its base trial under the cell's perturbation (none at level 0)."""
    from cnvae_suite.bench.trial import run_trial

    factor, level = parse_cell(spec.trial_id)
    perturbation = None if level == 0 else {"factor": factor, "level": level, "seed": _STATE["seed"]}
    result = run_trial(spec, perturbation)
    result.update(factor=factor, level=level)
    return result


# ---- the run -------------------------------------------------------------------------------------------
def check_options(options: StressOptions) -> tuple[tuple[str, ...], tuple[int, ...]]:
    """(factors, levels) after validation; one-line CnvaeError for anything else."""
    from cnvae_suite.envs.perturbations import FACTOR_NAMES, LEVELS

    factors = tuple(options.factors or FACTOR_NAMES)
    unknown = [f for f in factors if f not in FACTOR_NAMES]
    if unknown:
        raise CnvaeError(f"unknown factors {unknown}; allowed: {', '.join(FACTOR_NAMES)}")
    levels = tuple(sorted(set(options.levels)))
    if not levels or any(level not in LEVELS for level in levels):
        raise CnvaeError(f"levels {list(options.levels)} are not allowed; allowed: 0, 1, 2, 3, 4")
    if options.trials_per_object < 1:
        raise CnvaeError(f"trials per object is {options.trials_per_object}; need at least 1")
    if not options.methods:
        raise CnvaeError("no methods given; e.g. --methods oracle,nvae,cnvae")
    return factors, levels


def output_names(factors: Sequence[str]) -> list[str]:
    return [SIDECAR, LONG_CSV, f"{SUMMARY}.csv", f"{SUMMARY}.md", "manifest.json", "trials.jsonl",
            *(f"stress_{f}.png" for f in factors)]


def run_stress(options: StressOptions) -> dict[str, Path]:
    """Run every missing trial of every method and cell (resumable), then write the outputs; returns their paths."""
    from cnvae_suite.bench.harness import TrialStore, run_trials
    from cnvae_suite.bench.methods import resolve_method
    from cnvae_suite.bench.provenance import run_metadata
    from cnvae_suite.bench.trial import TrialSettings, settings_dict
    from cnvae_suite.envs.perturbations import DYNAMICS_FACTORS
    from cnvae_suite.io_utils import guard_results, write_json_atomic

    factors, levels = check_options(options)
    run_dir, results_dir = Path(options.run), Path(options.results_dir)
    env_meta, run_max_steps, run_objects = read_run(run_dir)
    objects = list(options.objects or run_objects)
    max_steps = options.max_steps or run_max_steps
    methods = [resolve_method(ref) for ref in options.methods]
    artifacts = {m.name: _artifact(m, run_dir, options.checkpoints) for m in methods}
    guard_results(results_dir, output_names(factors), options.overwrite)
    sidecar_extra = {"run": str(run_dir), "seed": options.seed, "methods": [m.name for m in methods],
                     "checkpoints": artifacts, "factors": list(factors), "levels": list(levels), "objects": objects,
                     "trials_per_object": options.trials_per_object, "max_steps": max_steps, "workers": options.workers}
    sidecar_path = results_dir / SIDECAR
    # Written first, so a killed run's folder is recognised as ours when it is resumed.
    write_json_atomic(sidecar_path, run_metadata(list(options.command), {**sidecar_extra, "status": "running"}))
    base = base_manifest(results_dir / "manifest.json", options, env_meta, objects)
    specs = stress_specs(base, factors, levels, need_grasping=any(f in DYNAMICS_FACTORS for f in factors))
    store = TrialStore(results_dir / "trials.jsonl")
    wall: dict[str, float] = {}
    for method in methods:
        settings = TrialSettings(method=method.name, method_ref=method.ref, env_meta=env_meta,
                                 checkpoint=artifacts[method.name], max_steps=max_steps,
                                 objects_file=tuple(options.objects_file), ycb_root=options.ycb_root)
        n_grasp = sum(s.task == "grasping" for s in specs)
        print(f"[stress] {method.name}: {len(specs)} trials ({len(specs) - n_grasp} positioning, {n_grasp} grasping)")
        started = time.perf_counter()
        run_trials(method.name, specs, run_stress_trial, store, workers=options.workers, worker_init=init_stress_worker,
                   init_args=(settings_dict(settings), options.seed), progress=options.progress)
        wall[method.name] = round(time.perf_counter() - started, 1)
    ids = {s.trial_id for s in specs}
    rows = [r for r in store.rows() if r["trial_id"] in ids and r["method"] in artifacts]
    threshold_mm = 1000.0 * float(env_meta["env_kwargs"].get("success_threshold_m", 0.07))
    long = long_table(rows, factors, levels, [m.name for m in methods], threshold_mm)
    summary = summary_table(long, threshold_mm)
    sidecar = run_metadata(list(options.command), {**sidecar_extra, "status": "complete", "wall_time_s": wall,
                                                   "n_trials": len(rows), "sizes": _sizes(specs)})
    paths = write_outputs(long, summary, results_dir, sidecar, threshold_mm, [m.name for m in methods])
    write_json_atomic(sidecar_path, sidecar)
    return {"sidecar": sidecar_path, **paths}


def _artifact(method, run_dir: Path, checkpoints: Mapping[str, str]) -> str | None:
    """The method's checkpoint: --checkpoint NAME=PATH, else the run's models/<model>/checkpoint.pt."""
    from cnvae_suite.bench import methods as registry
    from cnvae_suite.world_model.checkpoint import CHECKPOINT_NAME

    # Built-in variants (e.g. "cnvae.one_goal") run the checkpoint of their model, where the registry says so.
    model_of = getattr(registry, "method_model", lambda name: None)
    if method.name in checkpoints:
        path = Path(checkpoints[method.name])
    elif method.needs_artifact:
        path = run_dir / "models" / (model_of(method.name) or method.name) / CHECKPOINT_NAME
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


# ---- tables --------------------------------------------------------------------------------------------
def metric_names(threshold_mm: float) -> list[str]:
    """Success metrics: at each stress threshold and the task's, then the grasp."""
    return [_metric(t) for t in sorted({*THRESHOLDS_MM, threshold_mm})] + ["grasp"]


def _metric(threshold_mm: float) -> str:
    return f"{threshold_mm:g}mm"


def long_table(rows: Sequence[Mapping], factors: Sequence[str], levels: Sequence[int], methods: Sequence[str],
               threshold_mm: float):
    """One row per method, factor and level (level 0 from the shared cell, restricted to the factor's task)."""
    import numpy as np
    import pandas as pd

    from cnvae_suite.bench.stats import wilson_interval
    from cnvae_suite.envs.perturbations import FACTORS

    by_cell: dict[tuple, list[Mapping]] = {}
    for row in rows:
        by_cell.setdefault((row["method"], row["factor"], int(row["level"]), row["task"]), []).append(row)
    out = []
    for method in methods:
        for factor in factors:
            task = cell_task(factor)[0]
            for level in sorted(set(levels)):
                cell = by_cell.get((method, BASELINE if level == 0 else factor, level, task), [])
                if not cell:
                    continue
                errors_mm = np.array([1000.0 * r["final_error_m"] for r in cell])
                line: dict[str, Any] = {
                    "method": method, "factor": factor, "level": level, "magnitude": FACTORS[factor].magnitudes[level],
                    "unit": FACTORS[factor].unit, "task": task, "baseline_shared": level == 0, "n": len(cell),
                    "mean_error_mm": float(errors_mm.mean()), "median_error_mm": float(np.median(errors_mm))}
                for t in sorted({*THRESHOLDS_MM, threshold_mm}):
                    _rate_columns(line, _metric(t), int((errors_mm < t).sum()), len(cell), wilson_interval)
                if task == "grasping":
                    _rate_columns(line, "grasp", sum(bool(r["success"]) for r in cell), len(cell), wilson_interval)
                out.append(line)
    return pd.DataFrame(out)


def _rate_columns(line: dict, metric: str, successes: int, n: int, wilson) -> None:
    low, high = wilson(successes, n)
    line.update({f"successes_{metric}": successes, f"rate_{metric}": successes / n,
                 f"ci_low_{metric}": low, f"ci_high_{metric}": high})


def summary_table(long, threshold_mm: float):
    """Per factor, method and metric: success (%) at each level and its drop against level 0 (points)."""
    import pandas as pd

    out = []
    for (factor, method), group in long.groupby(["factor", "method"], sort=False):
        by_level = group.set_index("level")
        for metric in metric_names(threshold_mm):
            column = f"rate_{metric}"
            if column not in by_level or by_level[column].isna().all():
                continue
            rates = {int(level): 100.0 * value for level, value in by_level[column].items() if not pd.isna(value)}
            line: dict[str, Any] = {"factor": factor, "method": method, "metric": metric}
            line.update({f"L{level}_pct": rates.get(level) for level in range(5)})
            drops = [rates[0] - rates[level] for level in rates if level > 0] if 0 in rates else []
            line["mean_drop_pp"] = sum(drops) / len(drops) if drops else None
            line["max_drop_pp"] = max(drops) if drops else None
            top = max(rates)
            line["change_at_top_level_pct"] = (100.0 * (rates[top] - rates[0]) / rates[0]
                                               if 0 in rates and top > 0 and rates[0] > 0 else None)
            out.append(line)
    return pd.DataFrame(out)


def separation(long, methods: Sequence[str], threshold_mm: float) -> list[dict[str, Any]]:
    """Per factor and metric: the levels above 0 where the oracle is >= 95% and a learned method below 80%.

    A learned method that is below 80% at level 0 already is not separated by the perturbation: it is
    listed in ``below_at_level_0`` instead.
    """
    if "oracle" not in methods or long.empty:
        return []
    learned = [m for m in methods if m != "oracle"]
    out = []
    for factor in dict.fromkeys(long["factor"]):
        rows = long[long["factor"] == factor]
        for metric in metric_names(threshold_mm):
            column = f"rate_{metric}"
            if column not in rows or rows[column].isna().all():
                continue
            rate = {(r.method, int(r.level)): getattr(r, column) for r in rows.itertuples()}
            below_at_0 = [m for m in learned if rate.get((m, 0), 1.0) < LEARNED_FALLS]
            hits = [(m, level, rate[("oracle", level)], rate[(m, level)])
                    for (m, level) in sorted(rate) if m in learned and m not in below_at_0 and level > 0
                    and ("oracle", level) in rate and rate[("oracle", level)] >= ORACLE_STAYS
                    and rate[(m, level)] < LEARNED_FALLS]
            out.append({"factor": factor, "metric": metric, "hits": hits, "below_at_level_0": below_at_0,
                        "oracle_min": min((v for (m, _), v in rate.items() if m == "oracle"), default=math.nan),
                        "learned_min": {m: min((v for (mm, _), v in rate.items() if mm == m), default=math.nan)
                                        for m in learned}})
    return out


# ---- files ---------------------------------------------------------------------------------------------
def write_outputs(long, summary, results_dir: Path, sidecar: dict, threshold_mm: float,
                  methods: Sequence[str]) -> dict[str, Path]:
    """stress_long.csv, summary.csv, summary.md and one PNG per factor."""
    from cnvae_suite.io_utils import write_text_atomic

    paths = {"long": results_dir / LONG_CSV, "summary_csv": results_dir / f"{SUMMARY}.csv",
             "summary_md": results_dir / f"{SUMMARY}.md"}
    write_text_atomic(paths["long"], long.to_csv(index=False, float_format="%.6g"))
    write_text_atomic(paths["summary_csv"], summary.to_csv(index=False, float_format="%.4g"))
    write_text_atomic(paths["summary_md"], summary_markdown(long, summary, sidecar, threshold_mm, methods))
    for factor in dict.fromkeys(long["factor"]) if not long.empty else []:
        paths[f"png_{factor}"] = factor_plot(long[long["factor"] == factor], factor, results_dir / f"stress_{factor}.png",
                                             threshold_mm, methods)
    return paths


def summary_markdown(long, summary, sidecar: dict, threshold_mm: float, methods: Sequence[str]) -> str:
    """The summary: drop tables per metric, then where the oracle and the learned methods separate."""
    from cnvae_suite.envs.perturbations import FACTORS

    provenance = (f"Run `{sidecar.get('run')}`, seed {sidecar.get('seed')}, commit {sidecar.get('git_commit')}"
                  f"{' (dirty)' if sidecar.get('git_dirty') else ''}; {sidecar.get('trials_per_object')} trials per "
                  f"object and task on {len(sidecar.get('objects', []))} objects; command "
                  f"`{sidecar.get('command_line')}`.")
    legend = ("Each cell: `L0 -> L4 (mean drop)`: success (%) at level 0 (shared by every factor) and at the highest "
              "level run, and the mean change in percentage points over the levels above 0. Positioning factors run "
              "positioning trials, the dynamics factors grasping trials (their error columns are the pre-grasp "
              "error before the grasp).")
    lines = ["# Stress suite: success against level 0 per factor", "", provenance, "", legend, ""]
    for metric in metric_names(threshold_mm):
        part = summary[summary["metric"] == metric] if not summary.empty else summary
        if part.empty:
            continue
        title = "grasp success" if metric == "grasp" else f"positioning success below {metric[:-2]} mm"
        lines += [f"## {title}", "", "| factor | " + " | ".join(methods) + " |", "|---|" + "---|" * len(methods)]
        for factor in dict.fromkeys(part["factor"]):
            cells_md = []
            for method in methods:
                row = part[(part["factor"] == factor) & (part["method"] == method)]
                cells_md.append(_drop_cell(row.iloc[0]) if len(row) else "-")
            lines.append(f"| {factor} | " + " | ".join(cells_md) + " |")
        lines.append("")
    lines += _separation_markdown(separation(long, methods, threshold_mm), methods)
    lines += ["## Factors", "", "| factor | levels 0..4 | unit | what changes |", "|---|---|---|---|"]
    for name in dict.fromkeys(long["factor"]) if not long.empty else []:
        f = FACTORS[name]
        lines.append(f"| {name} | {', '.join(f'{m:g}' for m in f.magnitudes)} | {f.unit} | {f.description} |")
    return "\n".join(lines) + "\n"


def _drop_cell(row) -> str:
    import pandas as pd

    levels = [level for level in range(5) if not pd.isna(row.get(f"L{level}_pct"))]
    if not levels:
        return "-"
    start, end = row.get("L0_pct"), row[f"L{max(levels)}_pct"]
    drop = row.get("mean_drop_pp")
    start_text = "?" if pd.isna(start) else f"{start:.0f}"
    drop_text = "" if drop is None or pd.isna(drop) else f" ({-drop:+.1f} pp)"
    return f"{start_text} -> {end:.0f}{drop_text}"


def _separation_markdown(found: list[dict[str, Any]], methods: Sequence[str]) -> list[str]:
    scope = (f"Levels above 0 only, for learned methods at or above {LEARNED_FALLS:.0%} at level 0 (else the "
             "perturbation is not what separates them).")
    lines = [f"## Where the oracle stays >= {ORACLE_STAYS:.0%} while a learned method falls below {LEARNED_FALLS:.0%}",
             "", scope, ""]
    if not found:
        return lines + ["Not evaluated: the oracle was not among the methods.", ""]
    hits = [f for f in found if f["hits"]]
    if hits:
        lines += ["| factor | metric | separating levels: method L<level> (oracle % / method %) |", "|---|---|---|"]
        for f in hits:
            by_method: dict[str, list[str]] = {}
            for m, level, oracle, value in f["hits"]:
                by_method.setdefault(m, []).append(f"L{level} ({100 * oracle:.0f} / {100 * value:.0f})")
            text = "; ".join(f"{m}: {', '.join(parts)}" for m, parts in by_method.items())
            lines.append(f"| {f['factor']} | {f['metric']} | {text} |")
        lines.append("")
    quiet = [f for f in found if not f["hits"]]
    if quiet:
        learned = [m for m in methods if m != "oracle"]
        metrics = list(dict.fromkeys(f["metric"] for f in quiet))
        lines += [("Nothing separates for any factor or metric. " if not hits else
                   "Nothing separates for these factors and metrics. ")
                  + f"Lowest success over the levels (%), oracle / {' / '.join(learned)}; * below "
                  f"{LEARNED_FALLS:.0%} at level 0 already:", "",
                  "| factor | " + " | ".join(metrics) + " |", "|---|" + "---|" * len(metrics)]
        for factor in dict.fromkeys(f["factor"] for f in quiet):
            cells_md = []
            for metric in metrics:
                f = next((q for q in quiet if q["factor"] == factor and q["metric"] == metric), None)
                cells_md.append("" if f is None else " / ".join(
                    [_pct(f["oracle_min"])] + [_pct(f["learned_min"].get(m)) + ("*" if m in f["below_at_level_0"] else "")
                                               for m in learned]))
            lines.append(f"| {factor} | " + " | ".join(cells_md) + " |")
        lines.append("")
    return lines


def _pct(value) -> str:
    return "-" if value is None or (isinstance(value, float) and math.isnan(value)) else f"{100 * value:.0f}"


def factor_plot(rows, factor: str, path: Path, threshold_mm: float, methods: Sequence[str]) -> Path:
    """Success vs level for one factor: one panel per metric, one line per method, Wilson 95% bands."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from cnvae_suite.envs.perturbations import FACTORS
    from cnvae_suite.io_utils import write_png_atomic

    metrics = [m for m in metric_names(threshold_mm) if f"rate_{m}" in rows and not rows[f"rate_{m}"].isna().all()]
    fig, axes = plt.subplots(1, len(metrics), figsize=(3.2 * len(metrics), 3.0), sharey=True, squeeze=False)
    spec = FACTORS[factor]
    for ax, metric in zip(axes[0], metrics):
        for method in methods:
            part = rows[rows["method"] == method].sort_values("level")
            if part.empty:
                continue
            (line,) = ax.plot(part["level"], 100 * part[f"rate_{metric}"], marker="o", label=method)
            ax.fill_between(part["level"], 100 * part[f"ci_low_{metric}"], 100 * part[f"ci_high_{metric}"],
                            color=line.get_color(), alpha=0.12)
        ax.set_title("grasp success" if metric == "grasp" else f"error < {metric[:-2]} mm")
        ax.set_xticks(range(5), [f"{level}\n{spec.magnitudes[level]:g}" for level in range(5)])
        ax.set_xlabel(f"level / {spec.unit}")
        ax.set_ylim(-3, 103)
    axes[0][0].set_ylabel("success (%)")
    axes[0][-1].legend(fontsize=8)
    fig.suptitle(f"{factor}: {spec.description}", fontsize=9)
    fig.tight_layout()
    write_png_atomic(fig, path, dpi=100)
    return path
