"""Trial rows grouped by training seed and by data seed, and the spread of success and error over the groups.

A row's `train_seed` names the training seed of its model (absent for methods that learn nothing) and
its `data_seed` the data set and manifest it ran on (absent in a single-data-seed run). Training
seeds are compared on the first data seed's rows alone, data seeds on each one's first training
seed, so neither spread mixes in the other.
"""
from __future__ import annotations

from typing import Any, Mapping, Sequence

import numpy as np

Cell = list[Mapping[str, Any]]


def by_seed(rows: Cell, field: str = "train_seed") -> dict[Any, Cell]:
    """Rows grouped by their `field` (`train_seed` or `data_seed`; None for rows without one), in first-seen order."""
    groups: dict[Any, Cell] = {}
    for row in rows:
        groups.setdefault(row.get(field), []).append(row)
    return groups


def first_data_seed(rows: Cell) -> Cell:
    """The rows of the first data seed (all rows where none has a data seed): where training seeds are compared."""
    return next(iter(by_seed(rows, "data_seed").values()), [])


def per_data_seed(rows: Cell) -> list[Cell]:
    """Each data seed's rows of its first training seed: what data seeds are compared on."""
    return [next(iter(by_seed(group).values())) for group in by_seed(rows, "data_seed").values()]


def seed_spread(groups: Sequence[Cell], word: str = "seeds") -> str:
    """Success rate over seed groups (training or data seeds): "mean ± sample std% (k seeds)"."""
    rates = [100.0 * sum(bool(r["success"]) for r in group) / len(group) for group in groups]
    spread = float(np.std(rates, ddof=1)) if len(rates) > 1 else 0.0
    return f"{np.mean(rates):.1f} ± {spread:.1f}% ({len(rates)} {word})"


def seed_error(groups: Sequence[Cell], word: str = "seeds") -> str:
    """Mean error over successes per seed group, then "mean ± sample std (k seeds)" over the groups
    with a success (mm)."""
    means = [1000.0 * np.mean([float(r["final_error_m"]) for r in group if r["success"]])
             for group in groups if any(r["success"] for r in group)]
    if not means:
        return "-"
    spread = float(np.std(means, ddof=1)) if len(means) > 1 else 0.0
    return f"{np.mean(means):.2f} ± {spread:.2f} ({len(means)} {word if len(means) > 1 else word[:-1]})"
