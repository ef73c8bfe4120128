"""rollouts.jpg: per stress factor, what the camera saw in a failing and a succeeding rollout of one trial.

One row per factor: its name and level, then for each rollout its first, middle and last frame,
each labelled with the gripper's distance to the pre-grasp pose in mm at that frame, the method's
name on its first frame and its outcome on the last. JPEG: a page of 30-odd rows stays small.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from cnvae_suite.io_utils import atomic_path

TILE = 96  # pixels per frame on the sheet (the camera's 64, scaled)
LABEL_WIDTH = 150
HEADER = 18
GAP = 8  # between the failing and the succeeding rollout
QUALITY = 72  # JPEG quality


@dataclass(frozen=True)
class Rollout:
    """One factor's rollouts: (method, its row, the frames its policy saw), failing first."""

    factor: str
    level: int | None
    shown: list = field(default_factory=list)
    note: str = ""  # why there is no rollout to show (every image method reached, or none did)


def key_frames(frames: list, errors_m: list[float]) -> list[tuple[np.ndarray, float]]:
    """The first, middle and last frame with the error at each (frames and errors share their index)."""
    count = min(len(frames), len(errors_m))
    picks = sorted({0, count // 2, count - 1}) if count else []
    return [(frames[i], float(errors_m[i])) for i in picks]


def rollout_sheet(rollouts: list[Rollout], path: Path) -> Path:
    """Draw every factor's rollouts into one labelled JPEG at `path` (written atomically)."""
    from PIL import Image, ImageDraw

    width = LABEL_WIDTH + 2 * (3 * TILE) + GAP
    sheet = Image.new("RGB", (width, HEADER + max(len(rollouts), 1) * (TILE + 4)), "white")
    draw = ImageDraw.Draw(sheet)
    draw.text((LABEL_WIDTH + 4, 3), "failing method: start, middle, end", fill="black")
    draw.text((LABEL_WIDTH + 3 * TILE + GAP + 4, 3), "succeeding method, same trial", fill="black")
    for row, rollout in enumerate(rollouts):
        top = HEADER + row * (TILE + 4)
        draw.text((4, top + TILE // 2 - 12), rollout.factor, fill="black")
        if rollout.level is not None:
            draw.text((4, top + TILE // 2 + 2), f"level {rollout.level}", fill="#555555")
        if not rollout.shown:
            draw.text((LABEL_WIDTH + 4, top + TILE // 2 - 6), rollout.note, fill="#555555")
        for slot, (method, result, frames) in enumerate(rollout.shown):
            left = LABEL_WIDTH + slot * (3 * TILE + GAP)
            shots = key_frames(frames, result.get("error_trace_m", []))
            for column, (frame, error_m) in enumerate(shots):
                picture = Image.fromarray(np.asarray(frame, dtype=np.uint8)).resize((TILE, TILE), Image.BILINEAR)
                x = left + column * TILE
                sheet.paste(picture, (x, top))
                _label(draw, (x + 2, top + TILE - 13), f"{1000.0 * error_m:.0f} mm")
                if column == 0:
                    _label(draw, (x + 2, top + 1), method[:15])
                if column == len(shots) - 1:
                    _label(draw, (x + 2, top + 13), _outcome(result))
    path.parent.mkdir(parents=True, exist_ok=True)
    with atomic_path(path) as tmp:
        sheet.save(tmp, format="JPEG", quality=QUALITY)
    return Path(path)


SUCCESS_M = 0.01  # the board's precision: within 10 mm


def succeeded(result: dict) -> bool:
    """Within 10 mm for a positioning trial; the grasp's own outcome for a grasping one."""
    return bool(result["success"]) if "grasp_success" in result else float(result["final_error_m"]) < SUCCESS_M


def _outcome(result: dict) -> str:
    """How the rollout ended, by :func:`succeeded`'s rule."""
    if "grasp_success" in result:
        return "grasp held" if succeeded(result) else "grasp failed"
    return "reached" if succeeded(result) else "missed"


def _label(draw, xy: tuple[int, int], text: str) -> None:
    """White text on a dark box, readable on any frame."""
    x, y = xy
    draw.rectangle((x - 1, y - 1, x + 6 * len(text) + 1, y + 11), fill="black")
    draw.text((x, y), text, fill="white")
