"""Table I (latent-position correlation) and Fig. 3 (latent traversal) of the paper.

Table I: per-axis Pearson correlation between the encoder-mean latent and the true object position
(`object_rel_xy`) on held-out episodes. The ELBO fixes neither the order nor the sign of latent
axes, so each true axis is matched to the latent axis with the largest |r| (the assignment that
maximises the summed |r|); the signed r of that match and its absolute value are reported, with a
bootstrap confidence interval that resamples whole episodes (frames of one walk are correlated).

Fig. 3: decode a grid over the latent range under each condition (and with none for the
NewtonianVAE), and colour each cell by which object the reconstruction shows: its pixels that
differ from the static background each vote for the object owning the nearest colour prototype
(prototypes fitted at training time from the model's reconstructions of each object's frames),
or "none" if too few pixels vote.
"""
from __future__ import annotations

import os
from pathlib import Path
from typing import TYPE_CHECKING, Sequence

import numpy as np
import pandas as pd

from cnvae_suite.bench.engine.manifest import stable_words
from cnvae_suite.bench.report import paper_numbers
from cnvae_suite.errors import CnvaeError
from cnvae_suite.io_utils import write_text_atomic
from cnvae_suite.world_model.metrics import bootstrap_correlation, matched_correlation

if TYPE_CHECKING:  # evaluation only reads a trained model; it never imports the training loop
    from cnvae_suite.data.dataset import SequenceDataset
    from cnvae_suite.world_model.checkpoint import WorldModel

TRUE_AXES = ("x", "y")
# Fig. 3's colours: object (1) red, object (2) yellow, no object black; more objects follow tab10.
OBJECT_COLOURS = ["#d62728", "#ffd700", "#1f77b4", "#2ca02c", "#9467bd", "#8c564b", "#e377c2", "#17becf", "#ff7f0e", "#bcbd22"]
NONE_COLOUR = "#000000"


# -- Table I ------------------------------------------------------------------------------------
def evaluation_episodes(model: "WorldModel", dataset: "SequenceDataset") -> tuple[np.ndarray, str]:
    """Episode indices to evaluate `model` on, and how they were chosen.

    The model's held-out episodes if `dataset` is its training data; otherwise (a separately
    collected data set) every episode of the model's objects, none of which it has seen.
    """
    model.check_dataset(dataset)
    if dataset.fingerprint == model.dataset_fingerprint:
        if not model.heldout_keys:
            raise CnvaeError(f"checkpoint {model.path} holds out no episodes (holdout_fraction 0); evaluate on another data set")
        return dataset.episode_indices(model.heldout_keys), "held-out"
    own = np.isin(dataset.object_ids, [dataset.object_id(name) for name in model.object_names])
    return np.flatnonzero(own), "unseen data set"


def encode_episodes_mean(model: "WorldModel", dataset: "SequenceDataset", index: np.ndarray) -> np.ndarray:
    """Encoder means (n, T, latent) of episodes `index`, each under its own object's condition."""
    steps = dataset.steps
    images = dataset.images[index].reshape(-1, *dataset.images.shape[2:])
    names = [dataset.object_names[dataset.object_ids[i]] for i in index for _ in range(steps)]
    return model.encode_mean(images, names).reshape(len(index), steps, -1)


def correlation_table(
    models: dict[str, "WorldModel"],
    dataset: "SequenceDataset",
    n_bootstrap: int = 1000,
    seed: int = 0,
    confidence: float = 0.95,
) -> pd.DataFrame:
    """Table I: one row per model with matched signed and absolute r per axis and bootstrap CIs."""
    if not models:
        raise CnvaeError("correlation_table needs at least one model")
    if not 0 < confidence < 1:
        raise CnvaeError(f"confidence must be in (0, 1), got {confidence}")
    low_q, high_q = 50 * (1 - confidence), 50 * (1 + confidence)
    rows = []
    for name, model in models.items():
        index, split = evaluation_episodes(model, dataset)
        latents = encode_episodes_mean(model, dataset, index)
        truth = dataset.object_rel_xy[index].astype(np.float64)
        axes, corr = matched_correlation(latents.reshape(-1, latents.shape[-1]), truth.reshape(-1, truth.shape[-1]))
        # one bootstrap stream per model, from its name: another model in the table changes no interval
        rng = np.random.default_rng([seed, *stable_words(name)])
        row = {
            "model": name,
            "condition_size": model.condition_size,
            "objects": len(model.object_names),
            "episodes": len(index),
            "frames": int(latents.shape[0] * latents.shape[1]),
            "split": split,
        }
        for j, axis in enumerate(TRUE_AXES[: truth.shape[-1]]):
            samples = bootstrap_correlation(latents[:, :, axes[j]].astype(np.float64), truth[:, :, j], n_bootstrap, rng)
            row[f"latent_axis_{axis}"] = axes[j]
            row[f"corr_{axis}"] = corr[j]
            row[f"corr_{axis}_low"], row[f"corr_{axis}_high"] = np.percentile(samples, [low_q, high_q])
            row[f"abs_corr_{axis}"] = abs(corr[j])
            row[f"abs_corr_{axis}_low"], row[f"abs_corr_{axis}_high"] = np.percentile(np.abs(samples), [low_q, high_q])
        rows.append(row)
    table = pd.DataFrame(rows)
    table.attrs["confidence"] = confidence
    table.attrs["n_bootstrap"] = n_bootstrap
    return table


def seed_summary_rows(table: pd.DataFrame) -> pd.DataFrame:
    """`table` (with a `train_seed` column) plus one "mean" row per model trained with several seeds:
    the mean of |r| per axis over the seeds and its sample std (`abs_corr_<axis>_seed_std`)."""
    if "train_seed" not in table:
        return table
    groups = [group for _, group in table.groupby("model", sort=False)]
    return _with_means(table, groups, lambda n: {"train_seed": f"mean of {n}"}, "seed_std")


def data_seed_summary_rows(table: pd.DataFrame) -> pd.DataFrame:
    """`table` (with `data_seed` and `train_seed` columns) plus one row per model over the data seeds:
    the mean and sample std (`abs_corr_<axis>_data_seed_std`) of each data seed's first training seed
    (each data seed trained on its own data set and scored on its own held-out episodes)."""
    if "data_seed" not in table or table["data_seed"].nunique() < 2:
        return table
    plain = table[~table["train_seed"].astype(str).str.startswith("mean")]
    groups = [group.groupby("data_seed", sort=False).head(1) for _, group in plain.groupby("model", sort=False)]
    return _with_means(table, groups, lambda n: {"data_seed": f"mean of {n}", "train_seed": "each data seed's first"},
                       "data_seed_std")


def _with_means(table: pd.DataFrame, groups: list[pd.DataFrame], labels, std_suffix: str) -> pd.DataFrame:
    """`table` plus, per group of two or more rows (one model's), the mean |r| per axis and its sample std
    (`abs_corr_<axis>_<std_suffix>`); `labels(n)` names the row's seed columns."""
    summaries = []
    for group in groups:
        if len(group) < 2:
            continue
        row = {key: group[key].iloc[0] for key in ("model", "condition_size", "objects", "episodes", "frames", "split")
               if key in group}
        row.update(labels(len(group)))
        for axis in TRUE_AXES:
            if f"abs_corr_{axis}" in group:
                row[f"abs_corr_{axis}"] = float(group[f"abs_corr_{axis}"].mean())
                row[f"abs_corr_{axis}_{std_suffix}"] = float(group[f"abs_corr_{axis}"].std(ddof=1))
        summaries.append(row)
    out = pd.concat([table, pd.DataFrame(summaries)], ignore_index=True) if summaries else table.copy()
    out.attrs = dict(table.attrs)
    return out


def paper_rows() -> pd.DataFrame:
    """The paper's Table I (simulation, two objects) as rows of our table: |r| per axis, no intervals."""
    rows = []
    for model, (x, y) in paper_numbers.TABLE1_ABS_CORR.items():
        rows.append({"model": paper_numbers.PAPER_TITLES[model], "objects": len(paper_numbers.TABLE1_OBJECTS),
                     "split": "paper (simulation: " + ", ".join(paper_numbers.TABLE1_OBJECTS) + ")",
                     "abs_corr_x": x, "abs_corr_y": y})
    return pd.DataFrame(rows)


def _interval_cell(row: pd.Series, prefix: str, axis: str) -> str:
    """"v [low, high]"; a seed summary "mean ± std (k seeds)"; a bare value where no interval exists."""
    value = row.get(f"{prefix}_{axis}")
    if value is None or pd.isna(value):
        return "-"
    spread = row.get(f"{prefix}_{axis}_seed_std")
    if spread is not None and not pd.isna(spread):
        return f"{value:.3f} ± {spread:.3f} ({row['train_seed']} seeds)"
    spread = row.get(f"{prefix}_{axis}_data_seed_std")
    if spread is not None and not pd.isna(spread):
        return f"{value:.3f} ± {spread:.3f} ({row['data_seed']} data seeds)"
    low, high = row.get(f"{prefix}_{axis}_low"), row.get(f"{prefix}_{axis}_high")
    if low is None or pd.isna(low):
        return f"{value:.3f}"
    return f"{value:.3f} [{low:.3f}, {high:.3f}]"


def correlation_markdown(table: pd.DataFrame) -> str:
    """Table I in the paper's layout (X, Y), signed and absolute, with the CI in brackets."""
    confidence = int(round(100 * table.attrs.get("confidence", 0.95)))
    view = pd.DataFrame({"Model": table["model"]})
    if "data_seed" in table:
        view["Data seed"] = ["" if pd.isna(v) else str(v) for v in table["data_seed"]]
    if "train_seed" in table:
        view["Training seed"] = ["" if pd.isna(v) else str(v) for v in table["train_seed"]]
    for axis in TRUE_AXES:
        if f"corr_{axis}" not in table:
            continue
        # "|X|" would break the Markdown table's columns
        for prefix, label in (("corr", axis.upper()), ("abs_corr", f"abs {axis.upper()}")):
            view[label] = [_interval_cell(r, prefix, axis) for _, r in table.iterrows()]
    view["Episodes"] = [r["split"] if pd.isna(r.get("episodes")) else f"{int(r['episodes'])} ({r['split']})"
                        for _, r in table.iterrows()]
    note = (
        f"\n\nPearson r between the encoder-mean latent and the true object position per axis, latent axes "
        f"matched to true axes by maximum |r|; [{confidence}% bootstrap CI over episodes].\n"
    )
    if "train_seed" in table:
        note += "Rows \"mean of k\": mean ± sample std of |r| over k training seeds (each seed's CI in its own row).\n"
    if "data_seed" in table:
        note += ("Data seeds: each collects its own data set, trains on it and scores on its own held-out episodes; "
                 "the training-seed means are of the first data seed, the data-seed means take each data seed's "
                 "first training seed.\n")
    if table["model"].isin(paper_numbers.PAPER_TITLES.values()).any():
        note += "Paper rows: the published Table I (single run, no interval reported).\n"
    return view.to_markdown(index=False) + note


def write_correlation_table(table: pd.DataFrame, out_dir: str | os.PathLike, stem: str = "table1_correlation",
                            paper: bool = False) -> tuple[Path, Path]:
    """Write Table I as `stem`.csv and `stem`.md in `out_dir`, atomically; `paper` appends the paper's rows."""
    if paper:
        attrs = dict(table.attrs)
        table = pd.concat([table, paper_rows()], ignore_index=True)
        table.attrs = attrs
    out_dir = Path(out_dir)
    csv_path, md_path = out_dir / f"{stem}.csv", out_dir / f"{stem}.md"
    write_text_atomic(csv_path, table.to_csv(index=False))
    write_text_atomic(md_path, correlation_markdown(table))
    return csv_path, md_path


def parse_named_checkpoints(values: Sequence[str]) -> dict[str, str]:
    """`name=path` strings to {name: path}; CnvaeError on a malformed or repeated one."""
    named = {}
    for value in values:
        name, sep, path = value.partition("=")
        if not sep or not name or not path:
            raise CnvaeError(f"--checkpoint wants NAME=PATH (e.g. cnvae=runs/cnvae/checkpoint.pt), got {value!r}")
        if name in named:
            raise CnvaeError(f"--checkpoint name {name!r} is given twice")
        named[name] = path
    return named
