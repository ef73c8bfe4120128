"""Several data seeds in one benchmark: each collects its own data set, trains on it and freezes its own manifest.

The first data seed is the run's `seed`: it keeps the profile's run folder and trains every training
seed; each other data seed d runs in `<run folder>_seed<d>` with one training seed, d, as
`cnvae-suite benchmark --seed d` would. Tables pool every data seed's trials (counts, Wilson CIs)
and add the spread over data seeds (each data seed's first training seed) beside the spread over
training seeds (the first data seed's): bench/report/tables.py.
"""
from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Sequence

import pandas as pd

from cnvae_suite.bench.report.table1 import data_seed_summary_rows
from cnvae_suite.errors import CnvaeError


@dataclass(frozen=True)
class DataSeedRun:
    """What one data seed's stages made: its data set, models, baselines' artifacts, rows and Table I."""

    seed: int
    run_dir: Path
    data_path: Path
    env_meta: dict
    models_by_seed: dict[int, dict[str, Path]]
    fixed: dict[str, Path]
    rows: list[dict]
    table1_df: pd.DataFrame


def data_seeds_of(data_seeds: Sequence[int], seed: int) -> tuple[int, ...]:
    """The run's data seeds: `data_seeds`, or `seed` alone; CnvaeError on a repeated or negative one."""
    seeds = tuple(int(value) for value in data_seeds) or (int(seed),)
    if len(set(seeds)) != len(seeds):
        raise CnvaeError(f"--data-seeds lists a seed twice: {','.join(map(str, seeds))}")
    if any(seed < 0 for seed in seeds):
        raise CnvaeError(f"--data-seeds {','.join(map(str, seeds))}: every seed must be >= 0")
    return seeds


def data_run_dir(run_dir: Path, seed: int, first_seed: int) -> Path:
    """Run folder of data seed `seed`: the profile's own for the first one, `<run>_seed<d>` beside it for the others."""
    return run_dir if seed == first_seed else run_dir.with_name(f"{run_dir.name}_seed{seed}")


def combined_rows(parts: list[DataSeedRun]) -> list[dict]:
    """Every data seed's rows; with several data seeds each row names its `data_seed` and its trial id
    starts with "seed<d>/" (the data seeds' manifests share trial ids, not trials)."""
    if len(parts) == 1:
        return list(parts[0].rows)
    return [{**row, "data_seed": part.seed, "trial_id": f"seed{part.seed}/{row['trial_id']}"}
            for part in parts for row in part.rows]


def combined_table1(parts: list[DataSeedRun]) -> pd.DataFrame:
    """Table I of every data seed (a `data_seed` column with several), then the means over data seeds."""
    if len(parts) == 1:
        return parts[0].table1_df
    tables = []
    for part in parts:
        table = part.table1_df.copy()
        table.insert(1, "data_seed", part.seed)
        if "train_seed" not in table:
            table.insert(2, "train_seed", next(iter(part.models_by_seed)))
        tables.append(table)
    combined = pd.concat(tables, ignore_index=True)
    combined.attrs = dict(parts[0].table1_df.attrs)
    return data_seed_summary_rows(combined)
