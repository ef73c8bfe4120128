"""Why methods fail: per stress factor, one trial that a failing method misses and a succeeding one makes.

`cnvae-suite rollouts --stress results/stress_test` reads a stress run's folder (stress.json, its
manifest.json and stress_long.csv), and for every factor picks a level (2 first, then 3, 4, 1)
where some image method succeeds (within 10 mm; in a grasping cell, the grasp) less often than
another: the weakest image method there fails, the strongest succeeds. Where they all fail alike,
the first one's failing rollout is shown alone. It runs the weakest on the cell's trials in manifest order
until one fails, then the strongest on that same trial, recording what the camera saw at every
step; it writes rollouts.jpg (one row per factor: the failing rollout's start, middle and end,
then the succeeding one's, each frame with the gripper's error in mm) and rollouts.json (which
trial, methods and errors) into the same folder. Rerunning a trial gives the row the stress run
stored: a trial depends on its spec alone.
"""
from __future__ import annotations

import dataclasses
import json
import time
from pathlib import Path
from typing import Any, Sequence

import numpy as np
import pandas as pd
from tqdm import tqdm

from cnvae_suite.bench.engine.manifest import TrialSpec, load_manifest
from cnvae_suite.bench.engine.methods import Method, registered_privileged, resolve_method
from cnvae_suite.bench.engine.trial import TrialSettings
from cnvae_suite.bench.engine.worker import TrialWorker
from cnvae_suite.bench.experiments.options import RolloutOptions, compute_fields
from cnvae_suite.bench.experiments.stress import BASELINE, CellPerturbation, cell_specs, method_artifact, read_run
from cnvae_suite.bench.report.provenance import run_metadata
from cnvae_suite.bench.report.rollout_sheet import SUCCESS_M, Rollout, rollout_sheet, succeeded
from cnvae_suite.envs.pregrasp_positioning import EYE_IN_HAND_CAMERA, eye_in_hand_image
from cnvae_suite.errors import CnvaeError
from cnvae_suite.io_utils import guard_results, write_json_atomic
from cnvae_suite.world_model.compute import resolve_device

LEVEL_ORDER = (2, 3, 4, 1)  # the headline's harder level first
OUTPUTS = ("rollouts.jpg", "rollouts.json")


def differing_cells(long: pd.DataFrame, factor: str, image_methods: Sequence[str]) -> list[tuple[int, str, str | None]]:
    """(level, failing method, succeeding method) for `factor`, in the order to try them: each level of LEVEL_ORDER
    where the image methods' success differs (within 10 mm; a grasping cell: the grasp), its weakest and strongest
    method there (ties go to the board's order); then each level where they all fail alike, its first method
    and None."""
    differ, alike = [], []
    for level in LEVEL_ORDER:
        cell = long[(long["factor"] == factor) & (long["level"] == level) & long["method"].isin(image_methods)]
        column = "rate_grasp" if (cell["task"] == "grasping").all() and len(cell) else "rate_10mm"
        rates = cell.set_index("method")[column].dropna()
        rates = rates.reindex([m for m in image_methods if m in rates.index])
        if len(rates) >= 2 and rates.min() < rates.max():
            differ.append((level, str(rates.idxmin()), str(rates.idxmax())))
        elif len(rates) and rates.max() < 1.0:
            alike.append((level, str(rates.index[0]), None))
    return differ + alike


class RecordingMethod:
    """A method's factory wrapped so that every observation its policy sees is kept (the camera image)."""

    def __init__(self, method: Method) -> None:
        self.frames: list[np.ndarray] = []
        self.method = dataclasses.replace(method, factory=self._factory)
        self._inner = method.factory

    def _factory(self, context) -> Any:
        policy, frames = self._inner(context), self.frames
        frames.clear()

        class Recorder:
            def reset(self) -> None:
                policy.reset()

            def __call__(self, obs: dict) -> np.ndarray:
                if not frames:
                    frames.append(camera_view(obs))  # the start view
                return policy(obs)

            def done(self, obs: dict) -> bool:
                frames.append(camera_view(obs))  # the view after each step
                return policy.done(obs)

            def __getattr__(self, name: str) -> Any:
                return getattr(policy, name)

        return Recorder()


def camera_view(obs: dict) -> np.ndarray:
    """The eye-in-hand image, top row first; mid grey for a method that renders none (uses_camera=False)."""
    if f"{EYE_IN_HAND_CAMERA}_image" not in obs:
        return np.full((64, 64, 3), 128, np.uint8)
    return eye_in_hand_image(obs)


class RecordingWorker:
    """A TrialWorker that keeps the frames of every trial it runs; configured again only when the method changes."""

    def __init__(self, worker: TrialWorker) -> None:
        self.worker = worker
        self._settings: TrialSettings | None = None
        self._recorder: RecordingMethod | None = None

    def record(self, settings: TrialSettings, spec: TrialSpec) -> tuple[dict, list[np.ndarray]]:
        """One trial of `settings`' method with the frames its policy saw; (row, frames)."""
        if settings is not self._settings:
            self.worker.configure(settings, self.worker.perturbation_for)
            self._recorder = RecordingMethod(self.worker.method)
            self.worker.method = self._recorder.method
            self._settings = settings
        row = self.worker.run(spec)
        return row, list(self._recorder.frames)


def run_rollouts(options: RolloutOptions) -> dict[str, Path]:
    """Pick, rerun and draw one failing and one succeeding rollout per factor; returns the output paths."""
    folder = Path(options.stress)
    sidecar_path, long_path = folder / "stress.json", folder / "stress_long.csv"
    for path in (sidecar_path, long_path, folder / "manifest.json"):
        if not path.is_file():
            raise CnvaeError(f"{path} does not exist; --stress names a folder a `cnvae-suite stress` run wrote")
    stress = json.loads(sidecar_path.read_text())
    run_dir = Path(options.run or stress["run"])
    env_meta, _, _ = read_run(run_dir)
    guard_results(folder, OUTPUTS, options.overwrite)
    long = pd.read_csv(long_path)
    base = load_manifest(folder / "manifest.json")
    image_methods = [m for m in stress["methods"] if not registered_privileged(m)]
    worker = RecordingWorker(TrialWorker(perturbation_for=CellPerturbation(int(stress["seed"]))))
    device = resolve_device(options.device)
    settings = {name: TrialSettings(method=name, method_ref=name, env_meta=env_meta, max_steps=int(stress["max_steps"]),
                                    checkpoint=method_artifact(resolve_method(name), run_dir, {}), device=device,
                                    objects_file=tuple(options.objects_file), ycb_root=options.ycb_root)
                for name in image_methods}
    started = time.perf_counter()
    rollouts, picks = [], []
    for factor in tqdm([f for f in stress["factors"] if f != BASELINE], desc="rollouts", disable=not options.progress):
        pick, shown, level = {"trial_id": None, "why": "every image method succeeded at every level"}, [], None
        for level, failing, succeeding in differing_cells(long, factor, image_methods):
            pick, shown = _search(worker, settings, cell_specs(base, factor, level), failing, succeeding)
            if shown:
                break
        picks.append({"factor": factor, "level": level, **pick})
        rollouts.append(Rollout(factor=factor, level=level, shown=shown, note=pick.get("why", "")))
    worker.worker.close()
    sheet = rollout_sheet(rollouts, folder / OUTPUTS[0])
    sidecar = run_metadata(list(options.command), {**compute_fields(options), "stress": str(folder), "run": str(run_dir),
                                                   "seed": stress["seed"], "success_m": SUCCESS_M, "rollouts": picks,
                                                   "wall_time_s": round(time.perf_counter() - started, 1)})
    write_json_atomic(folder / OUTPUTS[1], sidecar)
    print(f"wrote {sheet} and {folder / OUTPUTS[1]} ({sum(bool(r.shown) for r in rollouts)} of {len(rollouts)} factors "
          "with a rollout)")
    return {"sheet": sheet, "sidecar": folder / OUTPUTS[1]}


def _search(worker: RecordingWorker, settings: dict[str, TrialSettings], specs: list[TrialSpec], failing: str,
            succeeding: str | None) -> tuple[dict, list[tuple[str, dict, list[np.ndarray]]]]:
    """The first trial (manifest order) `failing` misses that `succeeding` makes, with both rollouts; else the last one
    both miss, with `failing`'s alone; else no rollout."""
    last = None
    for spec in specs:
        row, frames = worker.record(settings[failing], spec)
        if succeeded(row):
            continue
        last = (spec, row, frames)
        if succeeding is None:
            return ({**_pick(spec, {failing: row}), "why": "every image method fails this cell alike"},
                    [(failing, row, frames)])
        other, other_frames = worker.record(settings[succeeding], spec)
        if succeeded(other):
            return (_pick(spec, {failing: row, succeeding: other}),
                    [(failing, row, frames), (succeeding, other, other_frames)])
    if last is None:
        return {"trial_id": None, "why": f"{failing} missed none of the cell's trials"}, []
    spec, row, frames = last
    return {**_pick(spec, {failing: row}), "why": f"{succeeding} missed these too"}, [(failing, row, frames)]


def _pick(spec: TrialSpec, rows: dict[str, dict]) -> dict:
    return {"trial_id": spec.trial_id, "object": spec.object_name,
            "methods": {name: {"final_error_mm": round(1000.0 * float(row["final_error_m"]), 2),
                               "steps": int(row["steps"]), "success": succeeded(row)} for name, row in rows.items()}}
