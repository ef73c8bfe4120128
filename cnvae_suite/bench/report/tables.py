"""The paper's result tables (II: positioning, III: grasping) built from trial rows, and their files.

Input rows are those of `trials.run_trials` / `TrialStore.rows()`: each has at least method,
trial_id, task, object_name, object_set, condition, success (bool) and final_error_m (metres).
Cells are strings laid out as in the paper ("50/50", "1.30 ± 0.00"); Wilson 95% intervals of the
success rates follow the paper's columns. Optional columns follow those, so the paper's columns keep
their names and places: success at tighter thresholds (`thresholds_mm`; Table III: positioned
before the grasp), the mean and spread over training seeds (rows with a `train_seed` field, when a
method has several; counts and CIs then pool every seed's trials), the same over data seeds (rows
with a `data_seed` field: each data seed's own data set and manifest), and the paper's own numbers
(`paper=True`, from bench/report/paper_numbers.py). With both, the training-seed spread is that of the
first data seed alone and the data-seed spread takes each data seed's first training seed, so
neither mixes in the other.
"""
from __future__ import annotations

import math
import numbers
import os
from collections import defaultdict
from pathlib import Path
from typing import Any, Callable, Iterable, Mapping, Sequence

import numpy as np
import pandas as pd

from cnvae_suite.bench.engine.manifest import TASKS
from cnvae_suite.bench.engine.methods import registered_title
from cnvae_suite.bench.report import paper_numbers
from cnvae_suite.bench.report.provenance import utc_now
from cnvae_suite.bench.report.seed_groups import by_seed, first_data_seed, per_data_seed, seed_error, seed_spread
from cnvae_suite.bench.report.stats import wilson_interval
from cnvae_suite.errors import CnvaeError
from cnvae_suite.io_utils import atomic_path, write_json_atomic, write_text_atomic

REQUIRED_ROW_FIELDS = ("method", "trial_id", "task", "object_name", "object_set", "condition", "success", "final_error_m")
SUCCESSES = "Successes"
ERROR_MM = "Error (x10^-3 m)"
CI95 = "Success 95% CI"
SEED_SPREAD = "Success over seeds"
SEED_ERROR = "Error over seeds (x10^-3 m)"
DATA_SEED_SPREAD = "Success over data seeds"
DATA_SEED_ERROR = "Error over data seeds (x10^-3 m)"
# Tighter success thresholds beside the paper's 70 mm: the methods' errors differ far inside it
# (shared/docs/findings.md).
TIGHT_THRESHOLDS_MM = (5.0, 10.0, 20.0)
Rows = Iterable[Mapping[str, Any]]
Cell = list[Mapping[str, Any]]


def positioning_table(
    rows: Rows,
    methods: Sequence[str],
    display_names: Mapping[str, str],
    object_order: Sequence[str],
    method_titles: Mapping[str, str] | None = None,
    *,
    thresholds_mm: Sequence[float] = (),
    paper: bool = False,
) -> pd.DataFrame:
    """Table II: one row per object, then "Total".

    Per method, "<title>: Successes" ("#/50") and "<title>: Error (x10^-3 m)" (mean ± std in mm over
    successful trials, population std, "-" without successes); then "<title>: Success 95% CI"; then
    the optional columns of the module docstring ("<title>: Successes < 5 mm", "<title>: Success over
    seeds", "Paper NewtonianVAE: Successes", ...).
    """
    rows = _valid(rows)
    titles = _titles(methods, method_titles)
    cells = _cells(rows, "positioning", methods, None, object_order, "object_order")
    table: list[dict[str, str]] = []
    for name in object_order:
        line = {"Object": _display(name, display_names)}
        for method in methods:
            line[f"{titles[method]}: {SUCCESSES}"] = count_cell(cells[method, name])
            line[f"{titles[method]}: {ERROR_MM}"] = _error_mm(cells[method, name])
        table.append(line)
    total = {"Object": "Total"}
    for method in methods:
        pooled = [row for name in object_order for row in cells[method, name]]
        total[f"{titles[method]}: {SUCCESSES}"] = count_cell(pooled)
        total[f"{titles[method]}: {ERROR_MM}"] = _error_mm(pooled)
    table.append(total)
    groups = [[n] for n in object_order] + [list(object_order)]
    for line, names in zip(table, groups):
        for method in methods:
            line[f"{titles[method]}: {CI95}"] = _ci([r for n in names for r in cells[method, n]])
    _add_optional_columns(table, groups, cells, methods, titles, thresholds_mm, "Successes")
    if paper:
        for line in table:
            line.update(_paper_positioning(line["Object"]))
    return pd.DataFrame(table)


def grasping_table(
    rows: Rows,
    display_names: Mapping[str, str],
    object_order_known: Sequence[str],
    object_order_unseen: Sequence[str],
    methods: Sequence[str] = ("nvae", "cnvae", "oracle"),
    methods_on_unseen: Sequence[str] | None = None,
    method_titles: Mapping[str, str] | None = None,
    *,
    thresholds_mm: Sequence[float] = (),
    paper: bool = False,
    task: str = "grasping",
) -> pd.DataFrame:
    """Table III (of `task`'s rows: "grasping", or "grasping_2f85" for the 2F-85's): known objects, "Known total", unseen objects, "Unseen total", "Total".

    Columns: Object, "<title>: Successes" per method ("#/20"; totals "166/200 (83.0%)"), with
    "Condition" (display name of the object given as condition) just before the cnvae column (after
    Object if cnvae is not shown), then "<title>: Success 95% CI" per method.
    methods_on_unseen: the methods run on unseen objects (default: all). The paper ran NewtonianVAE
    on known objects only; its unseen cells are then "-" and its Total counts the known trials.
    After those, the optional columns of the module docstring ("<title>: Positioned < 5 mm": the
    positioning error before the grasp; "Paper ...": the paper's real-robot numbers).
    """
    rows = _valid(rows)
    titles = _titles(methods, method_titles)
    on_unseen = tuple(methods) if methods_on_unseen is None else tuple(methods_on_unseen)
    stray = [m for m in on_unseen if m not in methods]
    if stray:
        raise CnvaeError(f"methods_on_unseen names {stray}, which are not among the table's methods {list(methods)}")
    cells = _cells(rows, task, methods, "known", object_order_known, "object_order_known")
    cells.update(_cells(rows, task, on_unseen, "unseen", object_order_unseen, "object_order_unseen"))
    unexpected = sorted({(r["method"], r["object_name"]) for r in rows if r["task"] == task
                         and r["object_set"] == "unseen" and r["method"] in methods and r["method"] not in on_unseen})
    if unexpected:
        raise CnvaeError(f"grasping rows of unseen objects for {_names(unexpected)} exist, but those methods are "
                         f"not in methods_on_unseen {list(on_unseen)}; add them or drop the rows")

    def line(label: str, names: Sequence[str], total: bool) -> dict[str, str]:
        out = {"Object": label}
        for method in methods:
            group = [r for n in names for r in cells.get((method, n), [])]
            out[f"{titles[method]}: {SUCCESSES}"] = count_cell(group, with_percent=total) if group else "-"
        return out

    table = []
    for name in object_order_known:
        table.append(line(_display(name, display_names), [name], total=False) | {"Condition": _condition(cells, methods, name, display_names)})
    table.append(line("Known total", object_order_known, total=True) | {"Condition": ""})
    for name in object_order_unseen:
        table.append(line(_display(name, display_names), [name], total=False) | {"Condition": _condition(cells, on_unseen, name, display_names)})
    if object_order_unseen:
        table.append(line("Unseen total", object_order_unseen, total=True) | {"Condition": ""})
    table.append(line("Total", [*object_order_known, *object_order_unseen], total=True) | {"Condition": ""})
    groups = _row_objects(object_order_known, object_order_unseen)
    for out, names in zip(table, groups):
        for method in methods:
            group = [r for n in names for r in cells.get((method, n), [])]
            out[f"{titles[method]}: {CI95}"] = _ci(group) if group else "-"
    extra = _add_optional_columns(table, groups, cells, methods, titles, thresholds_mm, "Positioned")
    if paper:
        for out in table:
            out.update(_paper_grasping(out["Object"]))
        extra += list(_paper_grasping(""))

    columns = ["Object", *[f"{titles[m]}: {SUCCESSES}" for m in methods], *[f"{titles[m]}: {CI95}" for m in methods]]
    columns.insert(1 + (list(methods).index("cnvae") if "cnvae" in methods else 0), "Condition")
    return pd.DataFrame(table, columns=columns + extra)


def write_table(df: pd.DataFrame, out_dir: str | os.PathLike, stem: str, sidecar: Mapping[str, Any], *,
                markdown: str | None = None, plot: Callable[[Path], Any] | None = None, with_rows: bool = False) -> dict[str, Path]:
    """Write `stem`.csv, `stem`.md (`markdown`, else the table as Markdown), `stem`.png when `plot`
    (called with the path) is given, and the `stem`.json sidecar (caller's dict + generation time,
    and the table's rows with `with_rows`), each atomically.

    Returns {"csv": path, "md": path, ["png": path,] "json": path}. The sidecar is written last, so its
    presence means the files beside it are complete.
    """
    if not isinstance(stem, str) or not stem or "/" in stem or os.sep in stem or stem.startswith("."):
        raise CnvaeError(f"table stem is {stem!r}; expected a plain file name without folders, e.g. 'table2_positioning'")
    out_dir = Path(out_dir)
    paths = {kind: out_dir / f"{stem}.{kind}" for kind in ("csv", "md", *(("png",) if plot else ()), "json")}
    with atomic_path(paths["csv"]) as tmp:
        df.to_csv(tmp, index=False)
    write_text_atomic(paths["md"], markdown if markdown is not None else df.to_markdown(index=False) + "\n")
    if plot is not None:
        plot(paths["png"])
    rows = {"rows": df.astype(object).where(df.notna(), None).to_dict("records")} if with_rows else {}
    write_json_atomic(paths["json"], {**dict(sidecar), **rows, "table": stem, "table_generated_utc": utc_now()})
    return paths


def positioning_summary(rows: Rows, threshold_mm: float = 70.0) -> dict[str, Any]:
    """Table II of some trials in one row: success below `threshold_mm` (the paper's 70 mm) with its
    Wilson CI, successes below the tighter thresholds, error over successes and median error (mm)."""
    errors_mm = np.array([1000.0 * float(r["final_error_m"]) for r in rows])
    success = errors_mm < threshold_mm
    low, high = wilson_interval(int(success.sum()), len(rows))
    return {
        "trials": len(rows), "successes": int(success.sum()), "success_low": low, "success_high": high,
        **{f"below_{t:g}_mm": int((errors_mm < t).sum()) for t in TIGHT_THRESHOLDS_MM},
        "error_mm_mean": float(errors_mm[success].mean()) if success.any() else float("nan"),
        "error_mm_std": float(errors_mm[success].std()) if success.any() else float("nan"),
        "error_mm_median": float(np.median(errors_mm)),
    }


# ----------------------------------------------------------------------------------------------
# Grouping and checking rows


def _valid(rows: Rows) -> list[Mapping[str, Any]]:
    """The rows, each checked for the fields the tables need; no (method, trial_id) twice."""
    checked = []
    seen: set[tuple[Any, Any]] = set()
    for row in rows:
        missing = [f for f in REQUIRED_ROW_FIELDS if f not in row]
        if missing:
            raise CnvaeError(f"trial row {row.get('trial_id', '?')!r} lacks the fields {missing}; tables need {list(REQUIRED_ROW_FIELDS)}")
        key = (row["method"], row["trial_id"])
        if (*key, row.get("train_seed"), row.get("data_seed")) in seen:
            raise CnvaeError(f"trial {key[1]!r} of method {key[0]!r} appears twice in the rows; each trial counts once")
        seen.add((*key, row.get("train_seed"), row.get("data_seed")))
        if not isinstance(row["success"], (bool, np.bool_)):
            raise CnvaeError(f"trial {key[1]!r} of method {key[0]!r} has success={row['success']!r}; expected true or false")
        error_m = row["final_error_m"]
        if row["success"] and (not isinstance(error_m, numbers.Real) or isinstance(error_m, bool) or not math.isfinite(error_m)):
            raise CnvaeError(f"successful trial {key[1]!r} of method {key[0]!r} has final_error_m={error_m!r}; expected a finite number of metres")
        checked.append(row)
    return checked


def _cells(
    rows: list[Mapping[str, Any]], task: str, methods: Sequence[str], object_set: str | None,
    order: Sequence[str], order_arg: str,
) -> dict[tuple[str, str], Cell]:
    """Checked rows of `task` grouped by (method, object), for one object set (None: any).

    CnvaeError if a method lacks an object, if rows exist for objects not in the order, or if the
    methods ran different trials of an object (every method runs the identical manifest).
    """
    if not order and not any(r["task"] == task and r["object_set"] == object_set and r["method"] in methods for r in rows):
        return {}  # e.g. a profile without unseen objects
    if not methods:
        raise CnvaeError("no methods requested; name at least one, e.g. ('nvae', 'cnvae')")
    if len(set(order)) != len(order):
        raise CnvaeError(f"{order_arg} lists an object twice: {list(order)}")
    cells: dict[tuple[str, str], Cell] = defaultdict(list)
    for row in rows:
        if row["task"] == task and object_set in (None, row["object_set"]) and row["method"] in methods:
            cells[row["method"], row["object_name"]].append(row)
    missing = [(m, n) for m in methods for n in order if not cells.get((m, n))]
    if missing:
        raise CnvaeError(f"no {task} rows for {_names(missing)}; run those trials first (a table never shows made-up zeros)")
    extra = sorted({n for (_, n) in cells if n not in order})
    if extra:
        raise CnvaeError(f"{task} rows of {object_set or 'any'} objects {extra} are not in {order_arg} {list(order)}; add them or drop the rows")
    for name in order:
        trial_sets = {m: {r["trial_id"] for r in cells[m, name]} for m in methods}
        reference = trial_sets[methods[0]]
        for method, ids in trial_sets.items():
            if ids != reference:
                raise CnvaeError(
                    f"methods ran different {task} trials of {name!r}: {methods[0]!r} has {len(reference)}, "
                    f"{method!r} has {len(ids)} ({len(ids ^ reference)} differ); finish or rerun the unfinished method"
                )
            for data_seed, data_rows in by_seed(cells[method, name], "data_seed").items():
                wanted = {r["trial_id"] for r in data_rows}
                for seed, seed_rows in by_seed(data_rows).items():
                    if len(seed_rows) != len(wanted):
                        where = "" if data_seed is None else f" on data seed {data_seed}"
                        raise CnvaeError(f"training seed {seed} of {method!r} ran {len(seed_rows)} of the {len(wanted)} {task} "
                                         f"trials of {name!r}{where}; finish or rerun that seed")
    return dict(cells)


def _condition(cells: Mapping[tuple[str, str], Cell], methods: Sequence[str], name: str, display_names: Mapping[str, str]) -> str:
    conditions = {r["condition"] for m in methods for r in cells.get((m, name), [])}
    if len(conditions) != 1:
        raise CnvaeError(f"grasping trials of {name!r} were run under several conditions {sorted(conditions)}; expected one")
    return _display(conditions.pop(), display_names)


def _row_objects(known: Sequence[str], unseen: Sequence[str]) -> list[list[str]]:
    """The objects behind each row of Table III, in row order."""
    groups = [[n] for n in known] + [list(known)] + [[n] for n in unseen]
    if unseen:
        groups.append(list(unseen))
    return groups + [[*known, *unseen]]


# ----------------------------------------------------------------------------------------------
# Optional columns: tighter thresholds, spread over training seeds, the paper's numbers


def _add_optional_columns(table: list[dict[str, str]], groups: Sequence[Sequence[str]], cells: Mapping[tuple[str, str], Cell],
                          methods: Sequence[str], titles: Mapping[str, str], thresholds_mm: Sequence[float], word: str) -> list[str]:
    """Add the threshold and seed-spread columns to each line (line i covers objects groups[i]); return their names."""
    seeded = [m for m in methods if any(len(by_seed(first_data_seed(rows))) > 1 for (method, _), rows in cells.items() if method == m)]
    data_seeded = [m for m in methods if any(len(by_seed(rows, "data_seed")) > 1 for (method, _), rows in cells.items() if method == m)]
    names: list[str] = []
    for line, objects in zip(table, groups):
        for method in methods:
            group = [r for n in objects for r in cells.get((method, n), [])]
            for threshold in thresholds_mm:
                column = f"{titles[method]}: {word} < {threshold:g} mm"
                line[column] = _count_below(group, threshold) if group else "-"
                names.append(column)
            spreads = []
            if method in seeded:
                first = first_data_seed(group)
                spreads += [(SEED_SPREAD, seed_spread(list(by_seed(first).values()), "seeds")),
                            (SEED_ERROR, seed_error(list(by_seed(first).values()), "seeds"))]
            if method in data_seeded:
                spreads += [(DATA_SEED_SPREAD, seed_spread(per_data_seed(group), "data seeds")),
                            (DATA_SEED_ERROR, seed_error(per_data_seed(group), "data seeds"))]
            for column, value in spreads:
                line[f"{titles[method]}: {column}"] = value if group else "-"
                names.append(f"{titles[method]}: {column}")
    return list(dict.fromkeys(names))


def _below(rows: Cell, threshold_mm: float) -> int:
    return sum(_finite(r["final_error_m"]) and 1000.0 * float(r["final_error_m"]) < threshold_mm for r in rows)


def _finite(value: Any) -> bool:
    return isinstance(value, numbers.Real) and not isinstance(value, bool) and math.isfinite(value)


def _count_below(rows: Cell, threshold_mm: float) -> str:
    return f"{_below(rows, threshold_mm)}/{len(rows)}"


def seed_summary(rows: Rows, methods: Sequence[str], thresholds_mm: Sequence[float] = TIGHT_THRESHOLDS_MM) -> dict[str, Any]:
    """Per method and training seed, per task: trials, successes, success rate, mean error (mm) and
    counts below each threshold; for the JSON sidecars (keys are strings: JSON has no int keys).
    Rows with a data seed are keyed "data<d>/<training seed>"."""
    summary: dict[str, Any] = {}
    for method in methods:
        for task in TASKS:
            own = [r for r in rows if r["method"] == method and r["task"] == task]
            for data_seed, data_rows in by_seed(own, "data_seed").items():
                for seed, group in by_seed(data_rows).items():
                    errors = [1000.0 * float(r["final_error_m"]) for r in group if r["success"]]
                    key = str(seed) if data_seed is None else f"data{data_seed}/{seed}"
                    summary.setdefault(method, {}).setdefault(task, {})[key] = {
                        "trials": len(group),
                        "successes": sum(bool(r["success"]) for r in group),
                        "success_rate": sum(bool(r["success"]) for r in group) / len(group),
                        "mean_error_mm": float(np.mean(errors)) if errors else None,
                        **{f"below_{t:g}_mm": _below(group, t) for t in thresholds_mm},
                    }
    return summary


def _paper_count(cell: paper_numbers.PaperCell | None, with_percent: bool = False) -> str:
    if cell is None:
        return "-"
    text = f"{cell.successes}/{cell.trials}"
    return text + f" ({100 * cell.successes / cell.trials:.1f}%)" if with_percent else text


def _paper_error(cell: paper_numbers.PaperCell | None) -> str:
    if cell is None or cell.error_mm is None:
        return "-"
    return f"{cell.error_mm:.2f} ± {cell.error_std_mm:.2f}"


def _paper_positioning(label: str) -> dict[str, str]:
    """The paper's Table II cells (simulation) for one of our rows."""
    out = {}
    for model, title in paper_numbers.PAPER_TITLES.items():
        cell = paper_numbers.table2_cell(label, model)
        out[f"{title}: {SUCCESSES}"] = _paper_count(cell)
        out[f"{title}: {ERROR_MM}"] = _paper_error(cell)
    return out


def _paper_grasping(label: str) -> dict[str, str]:
    """The paper's Table III cells (real robot) for one of our rows."""
    total = label in paper_numbers.TABLE3_TOTALS
    nvae, cnvae = (paper_numbers.PAPER_TITLES[m] for m in ("nvae", "cnvae"))
    return {
        f"{nvae}: {SUCCESSES}": _paper_count(paper_numbers.table3_cell(label, "nvae"), total),
        "Paper Condition": paper_numbers.table3_condition(label) or ("" if total else "-"),
        f"{cnvae}: {SUCCESSES}": _paper_count(paper_numbers.table3_cell(label, "cnvae"), total),
    }


# ----------------------------------------------------------------------------------------------
# Cell formatting


def count_cell(rows: Cell, with_percent: bool = False) -> str:
    """The cell's successes/n, with the percentage if asked."""
    successes, n = sum(bool(r["success"]) for r in rows), len(rows)
    return f"{successes}/{n} ({100 * successes / n:.1f}%)" if with_percent else f"{successes}/{n}"


def _error_mm(rows: Cell) -> str:
    errors_mm = np.array([1000.0 * float(r["final_error_m"]) for r in rows if r["success"]])
    if errors_mm.size == 0:
        return "-"
    return f"{errors_mm.mean():.2f} ± {errors_mm.std():.2f}"  # population std, as for a whole set of trials


def _ci(rows: Cell) -> str:
    low, high = wilson_interval(sum(bool(r["success"]) for r in rows), len(rows))
    return f"[{100 * low:.1f}%, {100 * high:.1f}%]"


def _titles(methods: Sequence[str], method_titles: Mapping[str, str] | None) -> dict[str, str]:
    if isinstance(methods, str):
        raise CnvaeError(f"methods is the string {methods!r}; expected a list of method keys such as ['nvae', 'cnvae']")
    if len(set(methods)) != len(methods):
        raise CnvaeError(f"methods lists a method twice: {list(methods)}")
    given = dict(method_titles or {})
    return {m: given.get(m) or registered_title(m) or m for m in methods}


def _display(name: str, display_names: Mapping[str, str]) -> str:
    """The paper's name of an object; unnamed ones read "tomato_soup_can" -> "Tomato soup can"."""
    return display_names.get(name) or name.replace("_", " ").capitalize()


def _names(pairs: Sequence[tuple[str, str]]) -> str:
    shown = ", ".join(f"{m}/{n}" for m, n in pairs[:8])
    return shown + (f" and {len(pairs) - 8} more" if len(pairs) > 8 else "")


