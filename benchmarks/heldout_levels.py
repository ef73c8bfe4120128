"""Set and show the held-out test suite's levels by image distance (envs/heldout_suite.py).

Image distance: the larger of two mean absolute differences between the clean and the perturbed start
frame (64x64 eye-in-hand, every channel, grey levels of 255): over the whole frame, and over the
object's neighbourhood (the clean frame's object pixels, those far from the table's colour, dilated by
DILATE_PX), so a change confined to the object counts as much as one over the table; averaged over a
fixed set of starts (objects x start offsets, perturbation seed 0).

    python benchmarks/heldout_levels.py --calibrate          # the magnitudes that reach TARGET_DISTANCE
    python benchmarks/heldout_levels.py --out results/heldout_levels.json   # distance per level, as shipped
    python benchmarks/heldout_levels.py --frames results/stress_test/frames.png [--suite dev]  # what the camera sees

``--calibrate`` measures each factor's distance over a grid of its strength (heldout_suite.S_RANGE),
interpolates the strength for each level's target and prints the MAGNITUDES table to paste into the module. Without it, the shipped magnitudes are
measured and written (JSON and a markdown table beside it).
"""
from __future__ import annotations

import argparse
import dataclasses
import sys
from pathlib import Path

import numpy as np
from tqdm import tqdm

from cnvae_suite.bench.report.provenance import run_metadata
from cnvae_suite.envs import heldout_suite as hs
from cnvae_suite.envs.factory import default_env_meta, make_env
from cnvae_suite.bench.report.leaderboard import IMAGE_SIDE_GROUPS
from cnvae_suite.envs.perturbations import factor_of, model_key, set_perturbation
from cnvae_suite.envs.pregrasp_positioning import eye_in_hand_image
from cnvae_suite.io_utils import atomic_path, write_json_atomic, write_text_atomic

OBJECTS = ("mustard_bottle", "cracker_box", "tomato_soup_can", "power_drill")
OFFSETS_M = ((0.08, 0.02), (-0.05, -0.07))
GRID = 9
DILATE_PX = 4
OBJECT_THRESHOLD = 40.0  # grey levels (sum over channels) from the table's colour: an object pixel


def neighbourhood(clean: np.ndarray) -> np.ndarray:
    """Boolean (H, W): the object's pixels in a clean frame (far from its median, the table), dilated."""
    table = np.median(clean.reshape(-1, 3), axis=0)
    mask = np.abs(clean - table).sum(axis=2) > OBJECT_THRESHOLD
    for _ in range(DILATE_PX):
        grown = mask.copy()
        grown[1:] |= mask[:-1]
        grown[:-1] |= mask[1:]
        grown[:, 1:] |= mask[:, :-1]
        grown[:, :-1] |= mask[:, 1:]
        mask = grown
    return mask


def image_distance(clean: np.ndarray, perturbed: np.ndarray, region: np.ndarray) -> float:
    """max(mean |difference| over the frame, over `region`), in grey levels."""
    diff = np.abs(perturbed - clean)
    return float(max(diff.mean(), diff[region].mean() if region.any() else 0.0))


def level_magnitudes(grid: np.ndarray, curve: np.ndarray, targets) -> list[float]:
    """Strength per level: interpolated where the target lies within the curve's reach; levels beyond it are
    spread evenly toward the range's end (above) or start (below), so levels stay ordered and apart."""
    low, high = float(grid[0]), float(grid[-1])
    values: list[float | None] = [float(np.interp(t, curve, grid)) if curve[0] < t < curve[-1] else None for t in targets]
    above = [i for i, t in enumerate(targets) if t >= curve[-1]]
    below = [i for i, t in enumerate(targets) if t <= curve[0]]
    reached = [v for v in values if v is not None]
    top_start = max(reached) if reached else low
    for k, i in enumerate(above):
        values[i] = top_start + (high - top_start) * (k + 1) / len(above)
    bottom_end = min(reached) if reached else (values[above[0]] if above else high)
    for k, i in enumerate(below):
        values[i] = low + (bottom_end - low) * k / len(below)
    return [float(v) for v in values]


class Frames:
    """Start frames of every (object, offset) start, clean or under a perturbation; envs built once per model."""

    def __init__(self) -> None:
        self.envs: dict[tuple[str, str], object] = {}
        self.clean = [self.frame(obj, offset, i, None) for i, (obj, offset) in enumerate(self.starts())]
        self.regions = [neighbourhood(frame) for frame in self.clean]

    @staticmethod
    def starts():
        return [(obj, offset) for obj in OBJECTS for offset in OFFSETS_M]

    def frame(self, obj: str, offset, index: int, perturbation: dict | None) -> np.ndarray:
        key = (obj, model_key(perturbation))
        if key not in self.envs:
            self.envs[key] = make_env(default_env_meta(), object=obj, ignore_done=True, seed=3,
                                      perturbation=perturbation)
        env = self.envs[key]
        set_perturbation(env, perturbation)
        env.rng = np.random.default_rng(1000 + index)
        return eye_in_hand_image(env.reset(start_offset_xy_m=offset)).astype(np.float32)

    def distance(self, factor: str, strength: float) -> float:
        """Mean image distance at this strength (the factor's magnitude swapped for it at level 1)."""
        original = hs.FACTORS[factor]
        hs.FACTORS[factor] = dataclasses.replace(original, magnitudes=(0.0, strength, strength, strength, strength))
        try:
            spec = {"factor": factor, "level": 1, "seed": 0}
            return float(np.mean([image_distance(self.clean[i], self.frame(obj, offset, i, spec), self.regions[i])
                                  for i, (obj, offset) in enumerate(self.starts())]))
        finally:
            hs.FACTORS[factor] = original

    def close(self) -> None:
        for env in self.envs.values():
            env.close()


def calibrate(frames: Frames, factors) -> dict[str, list[float]]:
    table = {}
    for factor in tqdm(factors, desc="calibrate"):
        low, high = hs.S_RANGE[factor]
        grid = np.linspace(low, high, GRID)
        curve = np.maximum.accumulate([frames.distance(factor, s) for s in grid])  # treat as monotone
        levels = level_magnitudes(grid, curve, hs.TARGET_DISTANCE[1:])
        table[factor] = [0.0, *[round(v, 3 if high <= 1.0 else 2) for v in levels]]
        print(f"{factor}: grid {np.round(grid, 3).tolist()} distance {np.round(curve, 2).tolist()} -> {table[factor]}",
              flush=True)
    return table


def measure(frames: Frames, factors) -> dict[str, list[float]]:
    return {f: [0.0, *[round(frames.distance(f, m), 2) for m in hs.FACTORS[f].magnitudes[1:]]]
            for f in tqdm(factors, desc="measure")}


def frames_sheet(frames: Frames, factors, path: Path, start: int = 0) -> Path:
    """A labelled contact sheet: one row per factor, the clean start frame then levels 1-4 (one start, seed 0)."""
    from PIL import Image, ImageDraw

    obj, offset = frames.starts()[start]
    tile, label_w, head = 128, 170, 18
    sheet = Image.new("RGB", (label_w + 5 * tile, head + tile * len(factors)), "white")
    draw = ImageDraw.Draw(sheet)
    for column, text in enumerate(["clean", "level 1", "level 2", "level 3", "level 4"]):
        draw.text((label_w + column * tile + 4, 3), text, fill="black")
    for row, factor in enumerate(tqdm(factors, desc="frames")):
        top = head + row * tile
        draw.text((4, top + tile // 2 - 6), factor, fill="black")
        for level in range(5):
            spec = None if level == 0 else {"factor": factor, "level": level, "seed": 0}
            image = frames.clean[start] if level == 0 else frames.frame(obj, offset, start, spec)
            picture = Image.fromarray(np.clip(image, 0, 255).astype(np.uint8)).resize((tile, tile), Image.NEAREST)
            sheet.paste(picture, (label_w + level * tile, top))
    path.parent.mkdir(parents=True, exist_ok=True)
    with atomic_path(path) as tmp:
        sheet.save(tmp, format="PNG")
    return path


def markdown(distances: dict[str, list[float]]) -> str:
    lines = ["| factor | unit | magnitude L1-L4 | image distance L1-L4 (grey levels) |", "|---|---|---|---|",
             f"| target | | | {' / '.join(f'{t:g}' for t in hs.TARGET_DISTANCE[1:])} |"]
    for factor, values in distances.items():
        f = hs.FACTORS[factor]
        lines.append(f"| {factor} | {f.unit} | {' / '.join(f'{m:g}' for m in f.magnitudes[1:])} | "
                     f"{' / '.join(f'{v:.1f}' for v in values[1:])} |")
    return "\n".join(lines) + "\n"


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--calibrate", action="store_true", help="find the magnitudes instead of measuring them")
    parser.add_argument("--factors", default=",".join(hs.FACTOR_NAMES), help="comma-separated test-suite factors")
    parser.add_argument("--out", type=Path, help="JSON of the measured distances (a .md table beside it)")
    parser.add_argument("--frames", type=Path, help="write a contact sheet of every factor's levels (PNG) instead")
    parser.add_argument("--suite", choices=("dev", "test"), default="test", help="the suite --frames shows")
    args = parser.parse_args(argv)
    if args.frames is not None:
        from cnvae_suite.envs.perturbations import FACTOR_NAMES

        frames = Frames()
        try:
            shown = [f for f in (FACTOR_NAMES if args.suite == "dev" else hs.FACTOR_NAMES)
                     if factor_of(f).group in IMAGE_SIDE_GROUPS]
            print(frames_sheet(frames, shown, args.frames))
        finally:
            frames.close()
        return 0
    factors = [f for f in args.factors.split(",") if f]
    unknown = [f for f in factors if f not in hs.FACTORS]
    if unknown:
        parser.error(f"unknown test-suite factors {unknown}; allowed: {', '.join(hs.FACTOR_NAMES)}")
    frames = Frames()
    try:
        if args.calibrate:
            table = calibrate(frames, factors)
            print("MAGNITUDES = {\n" + "".join(f'    "{k}": {tuple(v)},\n' for k, v in table.items()) + "}")
            return 0
        distances = measure(frames, factors)
    finally:
        frames.close()
    print(markdown(distances))
    if args.out is not None:
        meta = {"measure": "max of the mean absolute difference over the frame and over the object's neighbourhood, "
                           "clean vs perturbed start frame (64x64, grey levels)",
                "objects": list(OBJECTS), "offsets_m": [list(o) for o in OFFSETS_M], "seed": 0,
                "target": list(hs.TARGET_DISTANCE), "magnitudes": {f: list(hs.FACTORS[f].magnitudes) for f in factors},
                "distance": distances}
        write_json_atomic(args.out, run_metadata(sys.argv, meta))
        write_text_atomic(args.out.with_suffix(".md"), markdown(distances))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
