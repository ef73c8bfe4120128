"""How well the condition is inferred from the image (issue 11): `cnvae-suite evaluate auto-condition`.

Two scorers pick a known condition per image (policies/auto_condition.py):
- ``likelihood`` (the default, what ``"condition": "auto"`` runs): the condition under which the
  CNVAE reconstructs the image best;
- ``feature_classifier``: logistic regression on the encoder's conv features, fitted here on the
  checkpoint's training episodes (a post-hoc head; nothing is stored in the checkpoint).
Both are scored on every frame of the checkpoint's held-out episodes (the object anywhere in the
walk, not only the target view), giving a confusion matrix, the accuracy per object and per start
offset band, and the step flip rate: the share of consecutive frames of one walk whose pick
differs, i.e. how often re-picking every step would change the condition (and move the goal).
With an unseen-object data set, each unseen object's picks are counted against its ``similar_to``.

The likelihood is the default: on the frames measured (docs/history.md) it is as good overall,
better far from the target view where trials start, steadier from step to step, and it needs
nothing beyond the checkpoint. Adding the KL term to its score did not help, so the default scores
reconstruction only.
"""
from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
import pandas as pd

from cnvae_suite.bench.report.provenance import path_from
from cnvae_suite.errors import CnvaeError
from cnvae_suite.io_utils import write_json_atomic, write_text_atomic
from cnvae_suite.objects.specs import load_object_specs
from cnvae_suite.policies.auto_condition import (
    condition_scores,
    encoder_features,
    fit_feature_classifier,
    require_conditional,
)

if TYPE_CHECKING:
    from cnvae_suite.data.dataset import SequenceDataset
    from cnvae_suite.world_model.checkpoint import WorldModel

SCORERS = ("likelihood", "feature_classifier")
DEFAULT_SCORER = "likelihood"
# Offset bands (mm, object from the target view) for accuracy by distance; trials start 70-120 mm out.
OFFSET_BANDS_MM = ((0.0, 35.0), (35.0, 70.0), (70.0, float("inf")))
RESULT_STEM = "auto_condition"


@dataclass
class Picks:
    """Per-frame picks (episodes, T) as indices into the model's object_names, with the walk's offsets."""

    episode_objects: list[str]  # (episodes,) the object each episode shows
    picks: dict[str, np.ndarray]  # scorer -> (episodes, T) int
    offsets_mm: np.ndarray  # (episodes, T) distance of the object from the target view, mm


def _flat(images: np.ndarray) -> np.ndarray:
    return images.reshape(-1, *images.shape[2:])


def training_classifier(world_model: "WorldModel", dataset: "SequenceDataset"):
    """The feature classifier fitted on every frame of the checkpoint's training episodes."""
    index = dataset.episode_indices(world_model.train_keys)
    names = world_model.object_names
    labels = np.repeat([names.index(dataset.object_names[dataset.object_ids[i]]) for i in index], dataset.steps)
    return fit_feature_classifier(encoder_features(world_model, _flat(dataset.images[index])), labels, names)


def pick_conditions(world_model: "WorldModel", dataset: "SequenceDataset", index: np.ndarray, classifier) -> Picks:
    """Picks of both scorers for every frame of episodes `index` of `dataset`."""
    images = dataset.images[index]
    shape = images.shape[:2]
    flat = _flat(images)
    picks = {
        "likelihood": condition_scores(world_model, flat).argmin(1).reshape(shape),
        "feature_classifier": classifier.scores(encoder_features(world_model, flat)).argmin(1).reshape(shape),
    }
    objects = [dataset.object_names[dataset.object_ids[i]] for i in index]
    offsets = np.linalg.norm(dataset.object_rel_xy[index].astype(np.float64), axis=-1) * 1000.0
    return Picks(objects, picks, offsets)


def step_flip_rate(picks: np.ndarray) -> float:
    """Share of consecutive frame pairs (episodes, T) whose pick differs."""
    return float((picks[:, 1:] != picks[:, :-1]).mean()) if picks.shape[1] > 1 else 0.0


def object_rows(picks: Picks, names: list[str], image_set: str, expected: dict[str, str | None]) -> list[dict[str, Any]]:
    """One row per scorer and object: counts per picked condition, majority, accuracy, flip rate.

    `expected[object]` is the condition it should get (itself when known, its similar_to when
    unseen, None if it has none): accuracy is the share of its frames given that condition.
    """
    rows = []
    for scorer, chosen in picks.picks.items():
        for name in dict.fromkeys(picks.episode_objects):
            own = chosen[[i for i, o in enumerate(picks.episode_objects) if o == name]]
            counts = np.bincount(own.ravel(), minlength=len(names))
            target = expected.get(name)
            rows.append({
                "scorer": scorer, "set": image_set, "object": name, "expected": target or "",
                "images": int(own.size), "majority": names[int(counts.argmax())],
                "majority_share": round(float(counts.max() / own.size), 4),
                "accuracy": round(float(counts[names.index(target)] / own.size), 4) if target in names else float("nan"),
                "step_flip_rate": round(step_flip_rate(own), 4),
                **{f"picked {n}": int(c) for n, c in zip(names, counts)},
            })
    return rows


def scorer_summary(picks: Picks, names: list[str]) -> list[dict[str, Any]]:
    """Per scorer: accuracy over all held-out frames, per offset band, and the step flip rate."""
    truth = np.array([[names.index(o)] for o in picks.episode_objects])
    rows = []
    for scorer, chosen in picks.picks.items():
        correct = chosen == truth
        row = {"scorer": scorer, "images": int(correct.size), "accuracy": round(float(correct.mean()), 4),
               "step_flip_rate": round(step_flip_rate(chosen), 4)}
        for low, high in OFFSET_BANDS_MM:
            band = (picks.offsets_mm >= low) & (picks.offsets_mm < high)
            label = f"accuracy {low:.0f}-{high:.0f} mm" if np.isfinite(high) else f"accuracy >= {low:.0f} mm"
            row[label] = round(float(correct[band].mean()), 4) if band.any() else float("nan")
            row[f"images {label[9:]}"] = int(band.sum())
        rows.append(row)
    return rows


def heldout_index(world_model: "WorldModel", dataset: "SequenceDataset") -> np.ndarray:
    """The checkpoint's held-out episodes; CnvaeError unless `dataset` is its training data with some."""
    world_model.check_dataset(dataset)
    if dataset.fingerprint != world_model.dataset_fingerprint:
        raise CnvaeError(f"--data {dataset.path} is not the data set checkpoint {world_model.path} was trained on; "
                         "give that one (its held-out episodes and training episodes are needed)")
    if not world_model.heldout_keys:
        raise CnvaeError(f"checkpoint {world_model.path} holds out no episodes (holdout_fraction 0)")
    return dataset.episode_indices(world_model.heldout_keys)


def similar_to_of(names: list[str]) -> dict[str, str | None]:
    """Each unseen object's similar_to from the object catalog (None where the catalog lacks it)."""
    catalog = load_object_specs()
    return {name: (catalog[name].similar_to if name in catalog else None) for name in names}


def auto_condition_report(world_model: "WorldModel", dataset: "SequenceDataset",
                          unseen: "SequenceDataset | None" = None) -> dict[str, Any]:
    """Rows of the CSV (`objects`), the per-scorer `summary`, and the `confusion` of each scorer."""
    require_conditional(world_model)
    names = world_model.object_names
    classifier = training_classifier(world_model, dataset)
    known = pick_conditions(world_model, dataset, heldout_index(world_model, dataset), classifier)
    rows = object_rows(known, names, "known held-out", {n: n for n in names})
    if unseen is not None:
        if unseen.image_size != world_model.image_size:
            raise CnvaeError(f"--unseen-data {unseen.path} has {unseen.image_size} images, checkpoint {world_model.path} takes {world_model.image_size}")
        unseen_picks = pick_conditions(world_model, unseen, np.arange(unseen.num_episodes), classifier)
        rows += object_rows(unseen_picks, names, "unseen", similar_to_of(unseen.object_names))
    table = pd.DataFrame(rows)
    confusion = {scorer: table[(table["scorer"] == scorer) & (table["set"] == "known held-out")]
                 .set_index("object")[[f"picked {n}" for n in names]] for scorer in SCORERS}
    return {"objects": table, "summary": pd.DataFrame(scorer_summary(known, names)), "confusion": confusion}


# -- files ----------------------------------------------------------------------------------------
def _markdown_table(frame: pd.DataFrame) -> str:
    header = "| " + " | ".join(str(c) for c in frame.columns) + " |"
    rule = "|" + "|".join("---" for _ in frame.columns) + "|"
    lines = ["| " + " | ".join("n/a" if pd.isna(v) else str(v) for v in row) + " |" for row in frame.itertuples(index=False)]
    return "\n".join([header, rule, *lines])


def auto_condition_markdown(report: dict[str, Any], world_model: "WorldModel", out_dir: str | Path | None = None) -> str:
    """The report as Markdown: summary, a confusion matrix per scorer, unseen objects.

    The checkpoint is named by its path from `out_dir` (the results folder the file goes to), never its
    absolute path: the same run in another folder writes the same file (provenance.path_from)."""
    names = world_model.object_names
    parts = [
        f"# Automatic condition: {path_from(world_model.path, out_dir)} (epoch {world_model.epoch}, {len(names)} objects)",
        f"Default scorer: `{DEFAULT_SCORER}` (what `\"condition\": \"auto\"` runs). Every frame of the "
        "held-out episodes; step flip rate: share of consecutive frames whose pick differs.",
        "## Held-out known-object images", _markdown_table(report["summary"]),
    ]
    for scorer, matrix in report["confusion"].items():
        shown = matrix.rename(columns=lambda c: c.removeprefix("picked ")).reset_index()
        accuracy = report["objects"].query("scorer == @scorer and set == 'known held-out'")["accuracy"].to_numpy()
        shown.insert(len(shown.columns), "accuracy", accuracy)
        parts += [f"## Confusion matrix, `{scorer}` (rows: true object, columns: condition picked)", _markdown_table(shown)]
    unseen = report["objects"].query("set == 'unseen'")
    if len(unseen):
        picked = [c for c in unseen.columns if c.startswith("picked ")]
        shown = unseen[["object", "expected", "scorer", "majority", "majority_share", "accuracy", "step_flip_rate"]].copy()
        shown["distribution"] = [", ".join(f"{c.removeprefix('picked ')} {row[c]}" for c in picked if row[c])
                                 for _, row in unseen.iterrows()]
        shown = shown.rename(columns={"expected": "similar_to", "accuracy": "share given similar_to"})
        parts += ["## Unseen objects: condition picked against similar_to", _markdown_table(shown)]
    return "\n\n".join(parts) + "\n"


def write_auto_condition(report: dict[str, Any], world_model: "WorldModel", out_dir: str | Path) -> tuple[Path, Path]:
    """OUT/auto_condition.csv (one row per scorer, image set and object) and OUT/auto_condition.md."""
    out_dir = Path(out_dir)
    csv_path, md_path = out_dir / f"{RESULT_STEM}.csv", out_dir / f"{RESULT_STEM}.md"
    write_text_atomic(csv_path, report["objects"].to_csv(index=False))
    write_text_atomic(md_path, auto_condition_markdown(report, world_model, out_dir))
    return csv_path, md_path


# -- in the benchmark -----------------------------------------------------------------------------
def trial_pick_rows(rows: list[dict], auto: str = "cnvae.auto", hand: str = "cnvae") -> list[dict[str, Any]]:
    """Per task and object: the conditions `auto` picked in its trials (rows carry `condition_used`)
    against the hand-picked one (the object, or an unseen object's similar_to), and the success of
    `auto` beside `hand` on the same trials."""
    out = []
    keys = sorted({(r["task"], r["object_name"], r["object_set"]) for r in rows if r["method"] == auto})
    for task, name, group in keys:
        mine = [r for r in rows if r["method"] == auto and (r["task"], r["object_name"]) == (task, name)]
        theirs = [r for r in rows if r["method"] == hand and (r["task"], r["object_name"]) == (task, name)]
        expected = mine[0]["condition"]  # the hand-picked condition of the trial spec
        counts: dict[str, int] = {}
        for r in mine:
            counts[r.get("condition_used", "?")] = counts.get(r.get("condition_used", "?"), 0) + 1
        majority = max(counts, key=lambda k: (counts[k], k == expected))
        out.append({
            "set": f"trials {group}", "task": task, "object": name, "expected": expected, "trials": len(mine),
            "share given expected": round(counts.get(expected, 0) / len(mine), 4), "majority": majority,
            "distribution": ", ".join(f"{k} {v}" for k, v in sorted(counts.items(), key=lambda kv: -kv[1])),
            f"{auto} successes": sum(bool(r["success"]) for r in mine),
            f"{hand} successes": sum(bool(r["success"]) for r in theirs),
            f"{auto} mean error mm": round(1000 * float(np.mean([r["final_error_m"] for r in mine])), 2),
            f"{hand} mean error mm": round(1000 * float(np.mean([r["final_error_m"] for r in theirs])), 2) if theirs else None,
        })
    return out


def write_benchmark_auto_condition(world_model: "WorldModel", dataset: "SequenceDataset", rows: list[dict],
                                   out_dir: str | Path, sidecar: dict) -> list[Path]:
    """OUT/auto_condition.{csv,md,json} of a benchmark run: the held-out confusion matrices and the
    conditions picked in the run's `cnvae.auto` trials (known and unseen objects)."""
    report = auto_condition_report(world_model, dataset)
    trials = pd.DataFrame(trial_pick_rows(rows))
    out_dir = Path(out_dir)
    paths = [out_dir / f"{RESULT_STEM}.{ext}" for ext in ("csv", "md", "json")]
    write_text_atomic(paths[0], pd.concat([report["objects"], trials], ignore_index=True).to_csv(index=False))
    markdown = auto_condition_markdown(report, world_model, out_dir)
    if len(trials):
        markdown += ("\n## Trials with the automatic condition (`cnvae.auto`, picked once from the first image of each trial)\n\n"
                     + _markdown_table(trials) + "\n")
    write_text_atomic(paths[1], markdown)
    write_json_atomic(paths[2], {**sidecar, "summary": report["summary"].to_dict(orient="records"),
                                 "trials": trials.to_dict(orient="records")})
    return paths
