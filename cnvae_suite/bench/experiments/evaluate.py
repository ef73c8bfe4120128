"""Any registered method on a frozen trial manifest: resumable trials, then Tables II and III.

This is how a user evaluates their own method on the benchmark's exact trials (the manifest a
`cnvae-suite benchmark` run froze, e.g. runs/paper/manifest.json): the rows go into the same
resumable results file as the built-in methods', and the tables are rebuilt with every method
that file holds, in the paper's order first (NVAE, CNVAE, oracle), then the others.
"""
from __future__ import annotations

import json
from pathlib import Path

from cnvae_suite.bench.engine.manifest import TrialSpec, load_manifest, load_manifest_meta
from cnvae_suite.bench.engine.methods import resolve_method
from cnvae_suite.bench.engine.store import TrialStore
from cnvae_suite.bench.engine.trial import DEFAULT_MAX_STEPS
from cnvae_suite.bench.experiments.benchmark import TABLE_METHODS
from cnvae_suite.bench.experiments.options import MethodTrialsOptions, compute_fields, results_folder
from cnvae_suite.bench.experiments.stages import run_method_trials
from cnvae_suite.bench.report.provenance import run_metadata
from cnvae_suite.bench.report.summary import command_summary, positioning_lines
from cnvae_suite.bench.report.tables import TIGHT_THRESHOLDS_MM, grasping_table, positioning_table, write_table
from cnvae_suite.errors import CnvaeError
from cnvae_suite.io_utils import guard_results
from cnvae_suite.objects.specs import load_object_specs


TABLE_FILES = tuple(f"{stem}.{ext}" for stem in ("table2_positioning", "table3_grasping", "table3_grasping_2f85")
                    for ext in ("csv", "md", "json"))




def evaluate_method(options: MethodTrialsOptions) -> dict[str, Path]:
    """Run the method's missing trials of the manifest and write Tables II and III; returns the table paths."""
    manifest_path = Path(options.manifest)
    manifest, meta = load_manifest(manifest_path), load_manifest_meta(manifest_path)
    env_meta = meta.get("env_meta")
    if not isinstance(env_meta, dict):
        raise CnvaeError(f"trial manifest {manifest_path} records no env_meta (made by an older version); "
                         "delete it and rerun `cnvae-suite benchmark` to freeze a new one")
    method = resolve_method(options.method, options.name)
    if method.needs_artifact and options.checkpoint is None:
        raise CnvaeError(f"method {method.name!r} needs a checkpoint; pass --checkpoint")
    if options.checkpoint is not None and not Path(options.checkpoint).exists():
        raise CnvaeError(f"checkpoint {options.checkpoint!r} does not exist")
    max_steps = options.max_steps or int(meta.get("max_steps", DEFAULT_MAX_STEPS))
    results_dir = results_folder(options, manifest_path.parent, published=False)
    guard_results(results_dir, TABLE_FILES, options.overwrite)
    store_path = Path(options.trials_file or manifest_path.with_name("trials.jsonl"))
    rows = run_method_trials(method.name, options.checkpoint, manifest, store_path, options, env_meta, max_steps,
                             method_ref=method.ref)
    paths = write_method_tables(TrialStore(store_path).rows(), manifest, results_dir, options,
                                titles={method.name: method.title or method.name})
    print(command_summary(f"cnvae-suite evaluate trials: {method.name} on {manifest_path} ({len(rows)} trials)",
                          positioning_lines(rows, [method.name], "Positioning (Table II)"), paths.values()))
    return paths


def method_order(rows: list[dict]) -> list[str]:
    """The methods of the rows: the paper's columns first (nvae, cnvae, oracle), then the others by first row."""
    present = list(dict.fromkeys(row["method"] for row in rows))
    return [m for m in TABLE_METHODS if m in present] + [m for m in present if m not in TABLE_METHODS]


def write_method_tables(rows: list[dict], manifest: list[TrialSpec], results_dir: Path, options: MethodTrialsOptions,
                        titles: dict[str, str]) -> dict[str, Path]:
    """Tables II and III over every method with rows for this manifest; nothing is written unless both build.

    Each table's sidecar keeps what its earlier sidecar recorded (a benchmark's per-seed values,
    seeds, stage times and checkpoints) and adds, under ``evaluated_methods``, this method's own
    command, commit, checkpoint and title beside those of the methods evaluated before it.
    """
    ids = {spec.trial_id for spec in manifest}
    rows = [row for row in rows if row["trial_id"] in ids]
    methods = method_order(rows)
    catalog = load_object_specs(options.objects_file)
    known = list(dict.fromkeys(s.object_name for s in manifest if s.object_set == "known"))
    unseen = list(dict.fromkeys(s.object_name for s in manifest if s.object_set == "unseen"))
    display = {name: catalog[name].display_name if name in catalog else name for name in known + unseen}
    complete = [m for m in methods if {r["trial_id"] for r in rows if r["method"] == m} == ids]
    positioning = [r for r in rows if r["task"] == "positioning"]
    grasping = [r for r in rows if r["task"] == "grasping"]
    grasping_2f85 = [r for r in rows if r["task"] == "grasping_2f85"]
    known_2f85 = list(dict.fromkeys(s.object_name for s in manifest if s.task == "grasping_2f85"))
    records = {name: run_metadata(list(options.command), {**compute_fields(options), "method_ref": options.method, "title": title,
                                                          "checkpoint": options.checkpoint, "manifest": str(options.manifest)})
               for name, title in titles.items()}  # this run's methods: one record for both tables
    tables = {}
    for stem, task_rows in (("table2_positioning", positioning), ("table3_grasping", grasping),
                            ("table3_grasping_2f85", grasping_2f85)):
        if not task_rows:
            continue
        sidecar = _merged_sidecar(results_dir / f"{stem}.json", records, methods, complete, options)
        shown = [m for m in methods if any(r["method"] == m for r in task_rows)]
        all_titles = {m: record.get("title") for m, record in sidecar["evaluated_methods"].items()}
        if stem == "table2_positioning":
            table = positioning_table(task_rows, shown, display, known, method_titles=all_titles,
                                      thresholds_mm=TIGHT_THRESHOLDS_MM, paper=True)
        elif stem == "table3_grasping_2f85":
            table = grasping_table(task_rows, display, known_2f85, [], methods=shown, method_titles=all_titles,
                                   thresholds_mm=TIGHT_THRESHOLDS_MM, task="grasping_2f85")
        else:
            on_unseen = [m for m in methods if any(r["method"] == m and r["object_set"] == "unseen" for r in task_rows)]
            table = grasping_table(task_rows, display, known, unseen, methods=shown, methods_on_unseen=on_unseen,
                                   method_titles=all_titles, thresholds_mm=TIGHT_THRESHOLDS_MM, paper=True)
        tables[stem] = (table, sidecar)
    paths = {}
    for stem, (table, sidecar) in tables.items():  # every table built: only now is any file replaced
        prefix = "table3_2f85" if stem.endswith("2f85") else stem.split("_")[0]
        paths.update({f"{prefix}_{k}": v for k, v in write_table(table, results_dir, stem, sidecar).items()})
    return paths


def _merged_sidecar(path: Path, records: dict[str, dict], methods: list[str], complete: list[str],
                    options: MethodTrialsOptions) -> dict:
    """The table's earlier sidecar (if cnvae-suite wrote one) with ``records`` (method -> its run's
    metadata) added to its ``evaluated_methods``; the metadata of this run (``options``) where there was none."""


    try:
        previous = json.loads(path.read_text())
    except (OSError, ValueError):
        previous = None
    if not isinstance(previous, dict) or "git_commit" not in previous:
        previous = run_metadata(list(options.command), {**compute_fields(options), "manifest": str(options.manifest)})
    evaluated = {**(previous.get("evaluated_methods") or {}), **records}
    return {**previous, "methods": methods, "methods_complete": complete, "evaluated_methods": evaluated}
