"""The grasp-vs-error curve: how often the scripted grasp succeeds, under the strict rule, when the
gripper stands a known distance off the object.

The oracle's positioning ends with the grip site within 0.5 mm of the object; here it ends exactly
there and the object is then moved by an injected pre-grasp error of length e in a seeded random
direction (so the curve reads success against |error| whatever the direction). For each gripper
(the 2F-140 on every known and unseen object of the catalog, the 2F-85 on the objects the benchmark
grasps with it), each e and each object, `trials` grasps. One row per grasp, resumable
(runs/grasp_curve/<size>/trials.jsonl); the table gives successes, the Wilson 95% CI and each part
of the rule per gripper and e, and the largest e with at least 95% success.
"""
from __future__ import annotations

import math
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from cnvae_suite.bench.engine.manifest import TrialSpec, stable_words
from cnvae_suite.bench.engine.runner import WorkerRecipe, run_trials
from cnvae_suite.bench.engine.store import TrialStore
from cnvae_suite.bench.engine.trial import task_gripper_kwargs
from cnvae_suite.bench.experiments.benchmark import GRASPING_2F85_OBJECTS
from cnvae_suite.bench.experiments.options import GraspCurveOptions, choose_profile, compute_fields, results_folder
from cnvae_suite.bench.experiments.stages import workers_of
from cnvae_suite.bench.report.grasp_curve_report import RESULT_FILES, grasp_curve_table, write_grasp_curve
from cnvae_suite.bench.report.provenance import fresh_run, run_metadata, wall_time_record
from cnvae_suite.envs.factory import default_env_meta, make_env
from cnvae_suite.errors import CnvaeError
from cnvae_suite.io_utils import guard_results
from cnvae_suite.objects.specs import load_object_specs

METHOD = "oracle.offset"  # the rows' method: the oracle's end state plus the injected error


@dataclass(frozen=True)
class CurveSize:
    """Sizes of one curve run."""

    name: str
    offsets_mm: tuple[float, ...]
    trials: int  # per object, gripper task and offset
    objects_140: tuple[str, ...] | None  # None: every known and unseen object of the catalog
    objects_2f85: tuple[str, ...]


SIZES = {
    "default": CurveSize("default", (0, 5, 10, 15, 20, 25, 30, 40), 8, None, GRASPING_2F85_OBJECTS),
    "smoke": CurveSize("smoke", (0, 40), 1, ("tomato_soup_can",), ("pudding_box",)),
}
PUBLISHED_SIZE = "default"




def curve_specs(size: CurveSize, objects_140: tuple[str, ...], seed: int) -> list[TrialSpec]:
    """Every grasp of the curve: (gripper task, object, offset index, trial) with its injected offset."""
    groups = [("grasping", name) for name in objects_140] + [("grasping_2f85", name) for name in size.objects_2f85]
    specs = []
    for task, name in groups:
        key = f"{task}/known/{name}"
        for j, offset_mm in enumerate(size.offsets_mm):
            for k in range(size.trials):
                rng = np.random.default_rng(np.random.SeedSequence([*stable_words(key), j, k, seed]))
                angle = rng.uniform(0.0, 2.0 * math.pi)
                offset = (offset_mm / 1000.0 * math.cos(angle), offset_mm / 1000.0 * math.sin(angle))
                specs.append(TrialSpec(trial_id=f"{key}/{j:02d}_{k:03d}", task=task, object_name=name, object_set="known",
                                       condition=name, start_offset_xy_m=offset, seed=int(rng.integers(2**31))))
    return specs


class CurveWorker:
    """One worker's grasps (runner.WorkerRecipe): where objects come from, and an env per (gripper task, object)
    built on first use."""

    def __init__(self) -> None:
        self.objects_file: tuple[str, ...] = ()
        self.ycb_root: str | None = None
        self._envs: dict[tuple[str, str], Any] = {}

    def configure(self, objects_file: tuple[str, ...], ycb_root: str | None) -> None:
        """Remember where objects come from; the envs built before are closed."""
        self.close()
        self.objects_file, self.ycb_root = tuple(objects_file), ycb_root

    def env(self, task: str, object_name: str):
        """The grasping env of `task`'s gripper and this object (built on first use)."""
        key = (task, object_name)
        if key not in self._envs:
            meta = default_env_meta("PreGraspGrasping")
            self._envs[key] = make_env(meta, object=object_name, objects_file=list(self.objects_file) or None,
                                       ycb_root=self.ycb_root, use_camera_obs=False, has_offscreen_renderer=False,
                                       ignore_done=True, **task_gripper_kwargs(meta, task))
        return self._envs[key]

    def run(self, spec: TrialSpec) -> dict:
        """One grasp: run_curve_trial in this worker's env."""
        return run_curve_trial(self.env(spec.task, spec.object_name), spec)

    def close(self) -> None:
        """Close every env it keeps."""
        envs, self._envs = self._envs, {}
        for env in envs.values():
            env.close()


def run_curve_trial(env, spec: TrialSpec) -> dict:
    """One grasp with the object `spec.start_offset_xy_m` off the grip site (the gripper at its home pose)."""
    env.rng = np.random.default_rng(spec.seed)
    env.reset(start_offset_xy_m=spec.start_offset_xy_m)
    grasp = env.grasp()
    return {**grasp, "injected_error_mm": round(1000.0 * float(np.hypot(*spec.start_offset_xy_m)), 6),
            "gripper": env.robots[0].gripper_type["right"], "success": bool(grasp["grasp_success"])}


def run_grasp_curve(options: GraspCurveOptions) -> dict:
    """Run (or resume) the curve and write grasp_curve.{csv,md,json,png}; returns the sidecar."""
    size = choose_profile(SIZES, options.profile, "profile")
    catalog = load_object_specs(options.objects_file)
    objects_140 = tuple(size.objects_140 or (*catalog.known, *catalog.unseen))
    for name in (*objects_140, *size.objects_2f85):
        catalog.get(name)
    run_dir = Path(options.runs_dir) / "grasp_curve" / size.name
    results_dir = results_folder(options, run_dir, size.name == PUBLISHED_SIZE, "grasp_curve")
    fresh = fresh_run(run_dir)  # before guard_results claims files in a results folder inside it
    guard_results(results_dir, RESULT_FILES, options.overwrite)
    run_dir.mkdir(parents=True, exist_ok=True)
    started = time.perf_counter()
    specs = curve_specs(size, objects_140, options.seed)
    recipe = WorkerRecipe(CurveWorker, (tuple(options.objects_file), options.ycb_root))
    rows = run_trials(METHOD, specs, recipe, TrialStore(run_dir / "trials.jsonl"), workers=workers_of(options),
                      progress=options.progress, executor=options.executor, ray_address=options.ray_address)
    if not rows:
        raise CnvaeError("the grasp curve has no trials; check the size's objects")
    table = grasp_curve_table(rows)
    sidecar = run_metadata(list(options.command), {**compute_fields(options),
        "seed": options.seed, "size": size.name, "offsets_mm": list(size.offsets_mm), "trials": size.trials,
        "objects": {"grasping": list(objects_140), "grasping_2f85": list(size.objects_2f85)},
        **wall_time_record({"total_s": time.perf_counter() - started}, fresh)})
    paths = write_grasp_curve(table, rows, results_dir, sidecar)
    print(f"[grasp curve] {len(rows)} grasps; wrote {', '.join(str(p) for p in paths)}")
    return sidecar
