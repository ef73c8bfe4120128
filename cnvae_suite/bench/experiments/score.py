"""`cnvae-suite score`: one method through everything the leaderboard reads, ranked among the shipped ones.

A user with a method (a registered name, an entry point or ``package.module:factory``) asks "where
does it rank?". The score runs it, resumably, on what the shipped leaderboard (the `board`,
``results/`` by default) was measured on:

1. the benchmark run's frozen manifest (``RUN/manifest.json``: Table II positioning, Table III
   grasps of known and unseen objects), through `evaluate trials` (experiments/evaluate.py);
2. the board's stress run at its size (its seed, levels and trials per object), on the image-side
   factors the leaderboard reads, through the stress suite (experiments/stress.py);
3. the leaderboard row of the method (report/leaderboard.py), ranked among the board's rows.

Outputs in ``RUN/results/score/<name>/`` (``--results-dir``): the method's Tables II and III and
trials, ``stress/``, and ``leaderboard.{csv,md,json,png}``: the board with the method's row in its
place. The run must be the board's (the same profile and seed), or the trials would not be the
same; a score refuses another.
"""
from __future__ import annotations

import dataclasses
import json
from pathlib import Path
from typing import Any

import pandas as pd

from cnvae_suite.bench.engine.manifest import load_manifest_meta
from cnvae_suite.bench.engine.methods import Method, resolve_method
from cnvae_suite.bench.experiments.evaluate import MethodTrialsOptions, evaluate_method
from cnvae_suite.bench.experiments.options import PUBLISHED_RESULTS, RunOptions, ScoreOptions, compute_fields, results_folder
from cnvae_suite.bench.experiments.stress import StressOptions, run_stress
from cnvae_suite.bench.report.leaderboard import (
    BOARD_FILES,
    RANK_RULE,
    TEST_SUITE_FOLDER,
    calibration_factors,
    is_image_side,
    leaderboard_table,
    ranked,
    read_table_csv,
    stress_text,
    write_board,
)
from cnvae_suite.bench.report.provenance import run_metadata
from cnvae_suite.bench.report.summary import command_summary
from cnvae_suite.envs.heldout_suite import FACTOR_NAMES as HELDOUT_NAMES
from cnvae_suite.envs.perturbations import FACTOR_NAMES
from cnvae_suite.errors import CnvaeError
from cnvae_suite.io_utils import guard_results




def run_score(options: ScoreOptions) -> dict[str, Path]:
    """Run the method's missing trials, write its tables, stress outputs and the ranked board; returns the board's paths."""
    run_dir = Path(options.run)
    board_dir = Path(options.board) if options.board is not None else PUBLISHED_RESULTS
    method = resolve_method(options.method, options.name)
    stress_meta = board_stress(board_dir)
    check_same_run(run_dir, board_dir)
    out = results_folder(options, run_dir, published=False, subfolder=f"score/{method.name}")
    guard_results(out, BOARD_FILES, options.overwrite)
    evaluate_method(MethodTrialsOptions(
        **_shared(options), manifest=str(run_dir / "manifest.json"), method=options.method, name=method.name,
        checkpoint=options.checkpoint, trials_file=str(out / "trials.jsonl"), results_dir=str(out)))
    factors = tuple(f for f in stress_meta["factors"] if is_image_side(f))
    test_meta = board_stress(board_dir, TEST_SUITE_FOLDER) if (board_dir / TEST_SUITE_FOLDER).exists() else None
    for folder, meta, suite_factors in (("stress", stress_meta, factors),
                                        (TEST_SUITE_FOLDER, test_meta, tuple(test_meta["factors"]) if test_meta else ())):
        if meta is None:
            continue
        run_stress(StressOptions(
            **_shared(options), run=str(run_dir), methods=(options.method,), names={options.method: method.name},
            checkpoints={method.name: options.checkpoint} if options.checkpoint else {}, factors=suite_factors,
            levels=tuple(meta["levels"]), trials_per_object=int(meta["trials_per_object"]),
            objects=tuple(meta["objects"]), seed=int(meta["seed"]), results_dir=str(out / folder)))
    board, sources = leaderboard_table(board_dir)
    calibration = calibration_factors(read_table_csv(board_dir / "stress" / "stress_long.csv"))  # the board's, for its row too
    if test_meta is not None:
        calibration += calibration_factors(read_table_csv(board_dir / TEST_SUITE_FOLDER / "stress_long.csv"))
    mine, _ = leaderboard_table(out, titles={method.name: title_of(method)}, privileged=[method.name] if method.privileged else [],
                                calibration=calibration)
    if mine.empty:
        raise CnvaeError(f"method {method.name!r} has no complete Table II column in {out}; rerun to finish its trials")
    combined = ranked(pd.concat([board[board["method"] != method.name], mine], ignore_index=True))
    sidecar = run_metadata(list(options.command), {**compute_fields(options), "method": method.name, "method_ref": options.method,
                                                   "checkpoint": options.checkpoint, "run": str(run_dir),
                                                   "board": str(board_dir), "board_sources": sources,
                                                   "stress": {k: stress_meta[k] for k in ("seed", "levels", "trials_per_object")},
                                                   "factors": list(factors),
                                                   "test_factors": list(test_meta["factors"]) if test_meta else []})
    paths = write_board(combined, out, sidecar)
    row = combined[combined["method"] == method.name].iloc[0]
    tier = combined[combined["tier"] == row["tier"]]
    print(command_summary(f"cnvae-suite score: {method.name} on {run_dir} ranks {int(row['rank'])} of the {len(tier)} "
                          f"{row['tier']} methods ({len(combined)} rows: its own and the {len(combined) - 1} of {board_dir})",
                          [RANK_RULE, *score_lines(combined, method.name)], paths.values()))
    return paths


def title_of(method: Method) -> str:
    """The column title `evaluate trials` gives the method (tables.positioning_table's method_titles)."""
    return method.title or method.name


def board_stress(board_dir: Path, folder: str = "stress") -> dict[str, Any]:
    """The sidecar of the board's stress run in `folder` (seed, factors, levels, trials per object, objects);
    CnvaeError if it has none."""
    path = board_dir / folder / "stress.json"
    try:
        meta = json.loads(path.read_text())
    except (OSError, ValueError):
        raise CnvaeError(f"the board {board_dir} has no readable stress sidecar {path}; run `cnvae-suite stress` and "
                         "`cnvae-suite leaderboard` there first, or pass --board") from None
    missing = [k for k in ("seed", "factors", "levels", "trials_per_object", "objects") if k not in meta]
    if missing or meta.get("status") != "complete":
        raise CnvaeError(f"{path} is not a finished stress run's sidecar (missing {missing or 'status: complete'})")
    unknown = [f for f in meta["factors"] if f not in FACTOR_NAMES + HELDOUT_NAMES and ":" not in str(f)]
    levels = meta["levels"] if isinstance(meta["levels"], list) else []
    if unknown or 0 not in levels or not any(isinstance(v, int) and 0 < v <= 4 for v in levels):
        raise CnvaeError(f"the board's stress run {path} cannot be reproduced here (factors {unknown or 'known'}, levels "
                         f"{meta['levels']}; a board needs known factors and level 0 with at least one of 1-4); remake it "
                         "with `cnvae-suite stress`")
    return meta


def check_same_run(run_dir: Path, board_dir: Path) -> None:
    """CnvaeError unless the run froze its manifest with the board's profile and seed."""
    manifest = run_dir / "manifest.json"
    if not manifest.exists():
        raise CnvaeError(f"{manifest} does not exist; run `cnvae-suite benchmark` for the board's profile first")
    meta = load_manifest_meta(manifest)
    try:
        table2 = json.loads((board_dir / "table2_positioning.json").read_text())
    except (OSError, ValueError):
        raise CnvaeError(f"the board {board_dir} has no readable table2_positioning.json") from None
    board = {"profile": (table2.get("profile") or {}).get("name"), "seed": table2.get("seed")}
    mine = {"profile": meta.get("profile"), "seed": meta.get("seed")}
    if board != mine:
        raise CnvaeError(f"run {run_dir} froze its trials with profile {mine['profile']!r}, seed {mine['seed']}; the board "
                         f"{board_dir} was made with profile {board['profile']!r}, seed {board['seed']}: the trials would differ")


def score_lines(board: pd.DataFrame, name: str) -> list[str]:
    """The ranked board, one short line per method, the scored one marked."""
    header = (f"{'':2}{'rank':>4} {'tier':<10} {'method':<24} {'clean <10mm':>12} {'test L1-2%':>10} {'dev L1-2%':>9} "
              f"{'unseen%':>7} {'dev L3-4%':>9}  worst dev L1-2")
    lines = [header]
    for _, row in board.iterrows():
        mark = "->" if row["method"] == name else ""
        lines.append(f"{mark:2}{row['rank']:>4} {row['tier']:<10} {str(row['method'])[:24]:<24} {row['clean_below_10_mm']:>12} "
                     f"{stress_text(float(row.get('test_L1_2_pct', float('nan')))):>10} "
                     f"{stress_text(row['stress_all_L1_2_pct']):>9} {stress_text(row['stress_heldout_L1_2_pct']):>7} "
                     f"{stress_text(row['stress_L3_4_pct']):>9}  {row['worst_factor_L1_2']}"
                     + (f"  ({row['standing']})" if row.get("standing") else ""))
    return lines


def _shared(options: ScoreOptions) -> dict[str, Any]:
    """The shared RunOptions fields of `options`, but the results folder and the seed: each stage gets its own
    (the stress run the board's seed; the clean trials are fixed by the run's manifest)."""
    return {item.name: getattr(options, item.name) for item in dataclasses.fields(RunOptions)
            if item.name not in ("results_dir", "seed")}
