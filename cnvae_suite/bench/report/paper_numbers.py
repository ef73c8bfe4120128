"""The paper's published numbers, for the table writers to print beside ours.

From /work/shared/paper/conditional_newtonian_vae.txt (Tables I-III). Table I and II are the
paper's simulation (MuJoCo, 64x64), Table III its real UR5e; every run there is a single training
run with no seed reported. Objects are keyed by the paper's display names, which our object specs
use as `display_name`, so a row of ours gets the paper's cell of the same object (or none).
"""
from __future__ import annotations

from dataclasses import dataclass

SOURCE = "Conditional NewtonianVAE to Generate Pre-Grasping Actions in Physical Latent Spaces"
PAPER_TITLES = {"nvae": "Paper NewtonianVAE", "cnvae": "Paper Conditional NewtonianVAE (Proposed)"}


@dataclass(frozen=True)
class PaperCell:
    """One published result: successes of trials, and the error over successes (mm) where given."""

    successes: int
    trials: int
    error_mm: float | None = None  # mean over successful trials
    error_std_mm: float | None = None


# -- Table I: |Pearson r| latent vs true position, simulation, two objects (mustard bottle, tomato soup can)
TABLE1_OBJECTS = ("Mustard bottle", "Tomato soup can")
TABLE1_ABS_CORR = {"nvae": (0.829, 0.500), "cnvae": (0.897, 0.722)}  # (x, y)

# -- Table II: positioning in simulation, 50 trials per object, success if error < 70 mm
TABLE2_THRESHOLD_MM = 70.0
TABLE2 = {
    "Mustard bottle": {"nvae": PaperCell(3, 50, 53.85, 12.76), "cnvae": PaperCell(50, 50, 1.30, 0.00)},
    "Tomato soup can": {"nvae": PaperCell(0, 50), "cnvae": PaperCell(50, 50, 2.19, 0.00)},
    "Cracker box": {"nvae": PaperCell(0, 50), "cnvae": PaperCell(50, 50, 0.25, 0.00)},
    "Master chef can": {"nvae": PaperCell(2, 50, 35.61, 7.35), "cnvae": PaperCell(50, 50, 0.95, 0.00)},
    "Gelatin box": {"nvae": PaperCell(0, 50), "cnvae": PaperCell(50, 50, 0.85, 0.00)},
    "Pudding box": {"nvae": PaperCell(0, 50), "cnvae": PaperCell(50, 50, 0.75, 0.01)},
    "Sugar box": {"nvae": PaperCell(0, 50), "cnvae": PaperCell(50, 50, 0.85, 0.00)},
    "Tuna fish can": {"nvae": PaperCell(0, 50), "cnvae": PaperCell(50, 50, 1.97, 0.00)},
    "Potted meat can": {"nvae": PaperCell(0, 50), "cnvae": PaperCell(45, 50, 2.18, 0.00)},
    "Power drill": {"nvae": PaperCell(0, 50), "cnvae": PaperCell(50, 50, 0.87, 0.00)},
}
TABLE2_TOTAL = {"nvae": PaperCell(5, 500), "cnvae": PaperCell(495, 500)}  # the paper prints no pooled error

# -- Table III: grasping on the real robot, 20 trials per object; NewtonianVAE ran on known objects only
TABLE3_KNOWN = {
    "Mustard bottle": (0, 18), "Chocolate box": (0, 16), "String": (0, 19), "Tomato soup can": (0, 17),
    "Baseball": (0, 6), "Sugar box": (0, 20), "Pringles": (0, 18), "Cracker box": (0, 19),
    "Screwdriver": (0, 16), "Lock": (0, 17),
}  # object: (NewtonianVAE successes, Conditional NewtonianVAE successes), of 20
TABLE3_UNSEEN = {
    "Tennis ball": ("Baseball", 1), "Chip star": ("Pringles", 20), "Pringles B": ("Pringles", 19),
    "Soup can": ("Tomato soup can", 20), "Cookie box": ("Tomato soup can", 18),
}  # object: (condition given, Conditional NewtonianVAE successes of 20)
TABLE3_TRIALS_PER_OBJECT = 20
TABLE3_TOTALS = {
    "Known total": {"nvae": PaperCell(0, 200), "cnvae": PaperCell(166, 200)},
    "Unseen total": {"cnvae": PaperCell(78, 100)},
    "Total": {"nvae": PaperCell(0, 200), "cnvae": PaperCell(244, 300)},
}


def table3_cell(row_label: str, model: str) -> PaperCell | None:
    """The paper's Table III cell of `model` for a row of ours (an object's display name or a total)."""
    if row_label in TABLE3_TOTALS:
        return TABLE3_TOTALS[row_label].get(model)
    n = TABLE3_TRIALS_PER_OBJECT
    if row_label in TABLE3_KNOWN:
        return PaperCell(TABLE3_KNOWN[row_label][0 if model == "nvae" else 1], n)
    if row_label in TABLE3_UNSEEN and model == "cnvae":
        return PaperCell(TABLE3_UNSEEN[row_label][1], n)
    return None


def table3_condition(row_label: str) -> str | None:
    """The condition the paper gave an object in Table III (itself if known), None if it has no such row."""
    if row_label in TABLE3_KNOWN:
        return row_label
    return TABLE3_UNSEEN[row_label][0] if row_label in TABLE3_UNSEEN else None


def table2_cell(row_label: str, model: str) -> PaperCell | None:
    """The paper's Table II cell of `model` for a row of ours (an object's display name or "Total")."""
    if row_label == "Total":
        return TABLE2_TOTAL.get(model)
    return TABLE2.get(row_label, {}).get(model)
