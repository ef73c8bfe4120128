"""The 4-DoF benchmark: pre-grasp in x, y, z and yaw (PreGrasp4DoF), collect -> train -> trials -> tables.

Beyond the paper (issue 11, part 2): the object stands at a random yaw, the gripper starts at a
random height, and a policy must reach the pre-grasp pose in x, y, z and yaw (mod 180 degrees).
Four methods run the same frozen trials:

- ``cnvae.4dof``: a CNVAE with a 4-D latent trained on 4-D random walks (POSE_4DOF actions), with
  latent P control u = Kp W (x_goal - x) on all four axes (W fitted on the achieved 4-D move);
- ``cnvae.xy_only``: the paper's CNVAE (2-D latent, trained on planar walks), positioning in xy
  while height and yaw stay where they started;
- ``oracle.4dof`` and ``oracle.xy_only``: the true pose error on four or two axes.

Outputs: ``table2_4dof`` (positioning: pose success, position error in mm, yaw error in degrees,
height error in mm) and ``table3_4dof`` (grasping at random yaw, with the elongated objects
flagged), each as .csv, .md and a .json sidecar with the command, seed and commit. Every stage
resumes (data shards, per-epoch checkpoints, one row per trial). A trial is fixed by its spec:
the start offset is the manifest's, in view from the lowest start height, and the start yaw and
height are drawn from the spec's seed.
"""
from __future__ import annotations

import time
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path
from typing import Any, Sequence

import numpy as np

from cnvae_suite.bench.provenance import fresh_run
from cnvae_suite.errors import CnvaeError
from cnvae_suite.io_utils import guard_results

METHODS = ("cnvae.4dof", "cnvae.xy_only", "oracle.4dof", "oracle.xy_only")  # run and tabled in this order
# The elongated objects: at a random yaw an xy-only gripper may close along their long side.
ELONGATED = ("power_drill", "cracker_box", "mustard_bottle")
RESULT_FILES = tuple(f"{stem}.{ext}" for stem in ("table2_4dof", "table3_4dof") for ext in ("csv", "md", "json"))
MODEL_DATA = {"cnvae_4dof": ("data_4dof.hdf5", 4), "cnvae_xy": ("data_xy.hdf5", 2)}  # model -> (data set, dof)
METHOD_MODEL = {"cnvae.4dof": "cnvae_4dof", "cnvae.xy_only": "cnvae_xy"}
AXES = ("x", "y", "z", "yaw")


@dataclass(frozen=True)
class FourDoFProfile:
    """Sizes of one 4-DoF run (the fields pipeline.train_job reads included)."""

    name: str
    objects: tuple[str, ...]
    episodes_per_object: int
    steps_per_episode: int
    epochs: int
    positioning_trials: int  # per object (Table II 4-DoF)
    grasping_trials: int  # per object (Table III 4-DoF)
    max_steps: int = 40
    table1_epochs: int | None = None
    early_stop_patience: int = 0
    eval_every: int = 1  # held-out |r| every epoch


PROFILES = {
    # 4-7 minutes on 2 CPU cores with one worker (239 s measured): three elongated objects and two others.
    "small": FourDoFProfile("small", ("power_drill", "cracker_box", "mustard_bottle", "tomato_soup_can", "sugar_box"),
                            30, 15, 20, 10, 10),
    # Every stage wired end to end in well under a minute (tests; numbers mean nothing).
    "smoke": FourDoFProfile("smoke", ("cracker_box", "tomato_soup_can"), 3, 5, 1, 1, 1, max_steps=4),
}


@dataclass
class FourDoFOptions:
    """Where and how to run."""

    profile: str = "small"
    seed: int = 0
    workers: int = 1
    executor: str = "process"
    ray_address: str | None = None
    runs_dir: str = "runs"
    results_dir: str | None = None  # default: results/ for the small profile, runs/fourdof_<profile>/results otherwise
    objects_file: tuple[str, ...] = ()
    ycb_root: str | None = None
    epochs: int | None = None
    progress: bool = True
    overwrite: bool = False
    command: Sequence[str] = field(default_factory=list)


def get_profile(name: str) -> FourDoFProfile:
    if name not in PROFILES:
        raise CnvaeError(f"4-DoF profile {name!r} is unknown; allowed: {', '.join(PROFILES)}")
    return PROFILES[name]


def run_fourdof(options: FourDoFOptions) -> dict:
    """Every stage of the 4-DoF benchmark; returns the sidecar metadata (also written beside each table)."""
    from cnvae_suite.bench.pipeline import train_job, train_models

    profile = get_profile(options.profile)
    if options.epochs is not None:
        profile = replace(profile, epochs=options.epochs)
    run_dir = Path(options.runs_dir) / f"fourdof_{profile.name}"
    results_dir = Path(options.results_dir or (Path("results") if profile.name == "small" else run_dir / "results"))
    guard_results(results_dir, RESULT_FILES, options.overwrite)
    fresh = fresh_run(run_dir)
    timings: dict[str, float] = {}
    started = time.perf_counter()
    for model, (data_name, dof) in MODEL_DATA.items():
        t0 = time.perf_counter()
        _collect(run_dir / data_name, dof, profile, options)
        timings[f"collect_{dof}dof_s"] = time.perf_counter() - t0
    t0 = time.perf_counter()
    jobs = {model: train_job(run_dir / "models" / model, run_dir / data_name, "cnvae", (), profile, options,
                             fields={"latent_size": dof})
            for model, (data_name, dof) in MODEL_DATA.items()}
    checkpoints = train_models(jobs, options)
    timings["train_s"] = time.perf_counter() - t0
    latent = latent_correlation(checkpoints["cnvae_4dof"], run_dir / MODEL_DATA["cnvae_4dof"][0])
    print("[4dof] held-out |r| of the 4-D latent: " + ", ".join(f"{a} {latent['abs_r'][a]:.3f}" for a in AXES)
          + f"; latent-to-action R^2 {latent['latent_to_action_r2']:.3f}")
    t0 = time.perf_counter()
    from cnvae_suite.data.dataset import load_dataset

    env_meta = load_dataset(run_dir / MODEL_DATA["cnvae_4dof"][0]).env_meta
    manifest, manifest_meta = trial_manifest(run_dir, profile, options, env_meta)
    rows = []
    for method in METHODS:
        model = METHOD_MODEL.get(method)
        rows += run_method_trials(method, None if model is None else checkpoints[model], manifest, run_dir / "trials.jsonl",
                                  profile, options, env_meta)
    timings["trials_s"] = time.perf_counter() - t0
    timings["total_s"] = time.perf_counter() - started
    from cnvae_suite.bench.provenance import run_metadata, wall_time_record

    sidecar = run_metadata(list(options.command), {
        "profile": asdict(profile),
        "seed": options.seed,
        "workers": options.workers,
        "checkpoints": {k: str(v) for k, v in checkpoints.items()},
        "manifest": str(run_dir / "manifest.json"),
        **wall_time_record(timings, fresh),
        "objects": list(profile.objects),
        "elongated": [n for n in profile.objects if n in ELONGATED],
        "latent_4dof": latent,
        "yaw": ("target defined mod 180 degrees (the 2F-140 is symmetric under a half turn); start yaw offset uniform in "
                f"[-{manifest_meta['yaw_range_deg']:g}, {manifest_meta['yaw_range_deg']:g}) degrees; the CNVAE latent is "
                "4-D, one axis per controlled coordinate (x, y, z, yaw), yaw as a plain angle: no wrap within +-90 degrees"),
        "success": {"position_m": env_meta["env_kwargs"]["success_threshold_m"],
                    "yaw_deg": env_meta["env_kwargs"]["success_yaw_deg"],
                    "height_m": env_meta["env_kwargs"]["success_height_m"]},
    })
    display = _display_names(options, profile.objects)
    table2 = positioning_table_4dof(rows, METHODS, display, profile.objects)
    table3 = grasping_table_4dof(rows, METHODS, display, profile.objects, footprints_mm(options, profile.objects))
    from cnvae_suite.bench.tables import write_table

    write_table(table2, results_dir, "table2_4dof", sidecar)
    write_table(table3, results_dir, "table3_4dof", sidecar)
    print(table2.to_markdown(index=False))
    print(table3.to_markdown(index=False))
    return sidecar


# -- stages -----------------------------------------------------------------------------------------
def _collect(path: Path, dof: int, profile: FourDoFProfile, options: FourDoFOptions) -> None:
    from cnvae_suite.data.collection import CollectionConfig, collect, existing_collection

    config = CollectionConfig(objects=tuple(profile.objects), episodes_per_object=profile.episodes_per_object,
                              steps_per_episode=profile.steps_per_episode, seed=options.seed, dof=dof,
                              objects_file=tuple(options.objects_file), ycb_root=options.ycb_root)
    if existing_collection(path, config):
        print(f"[collect] {path} exists: skipped")
        return
    print(f"[collect] {dof}-DoF: {len(profile.objects)} objects x {profile.episodes_per_object} episodes -> {path}")
    collect(path, config, progress=options.progress, workers=options.workers, executor=options.executor,
            ray_address=options.ray_address)


def latent_correlation(checkpoint: Path, data_path: Path) -> dict[str, Any]:
    """Held-out |Pearson r| of the 4-D latent with x, y, z and yaw of the pose error (matched axes), and the fit's R^2."""
    from cnvae_suite.data.dataset import load_dataset
    from cnvae_suite.world_model.checkpoint import load_world_model
    from cnvae_suite.world_model.metrics import matched_correlation

    world_model, dataset = load_world_model(checkpoint), load_dataset(data_path)
    if dataset.object_rel_pose is None:
        raise CnvaeError(f"data set {data_path} has no object_rel_pose: not a 4-DoF collection")
    index = dataset.episode_indices(world_model.heldout_keys or world_model.train_keys)
    names = [dataset.object_names[i] for i in dataset.object_ids[index] for _ in range(dataset.steps)]
    latents = world_model.encode_mean(dataset.images[index].reshape(-1, *dataset.images.shape[2:]), names)
    axes, r = matched_correlation(latents.astype(np.float64), dataset.object_rel_pose[index].reshape(-1, 4).astype(np.float64))
    return {"abs_r": {a: round(float(abs(v)), 4) for a, v in zip(AXES, r)}, "latent_axis": dict(zip(AXES, map(int, axes))),
            "frames": int(len(latents)), "latent_to_action_r2": round(float(world_model.fit_stats.get("latent_to_action_r2", float("nan"))), 4)}


def trial_manifest(run_dir: Path, profile: FourDoFProfile, options: FourDoFOptions, env_meta: dict) -> tuple[list, dict]:
    """The run's frozen 4-DoF manifest (made once from the seed, then read back) and its meta."""
    from cnvae_suite.bench.harness import check_manifest_meta, load_manifest, load_manifest_meta, make_manifest, save_manifest
    from cnvae_suite.envs.factory import make_env

    path = run_dir / "manifest.json"
    if path.exists():
        meta = load_manifest_meta(path)
        check_manifest_meta(path, meta, {"seed": options.seed, "max_steps": profile.max_steps, "env_meta": env_meta,
                                         "objects": list(profile.objects)})
        return load_manifest(path), meta
    manifest = []
    for name in profile.objects:
        env = make_env(env_meta, object=name, objects_file=list(options.objects_file) or None, ycb_root=options.ycb_root,
                            use_camera_obs=False, has_offscreen_renderer=False, ignore_done=True)

        def sample(rng, env=env):
            env.start_height_offset_m = env.start_height_range_m[0]  # in view from the lowest start: from every start
            return tuple(env.sample_start_offset(rng))

        groups = [("positioning", "known", name, name, profile.positioning_trials), ("grasping", "known", name, name, profile.grasping_trials)]
        manifest += make_manifest([g for g in groups if g[4] > 0], options.seed, sample)
        env.close()
    kwargs = env_meta["env_kwargs"]
    meta = {"seed": options.seed, "profile": profile.name, "env_meta": env_meta, "max_steps": profile.max_steps,
            "objects": list(profile.objects), "yaw_range_deg": kwargs["yaw_range_deg"],
            "start_height_range_m": kwargs["start_height_range_m"]}
    save_manifest(path, manifest, meta)
    return manifest, meta


def run_method_trials(method: str, checkpoint: Path | None, manifest: list, store_path: Path, profile: FourDoFProfile,
                      options: FourDoFOptions, env_meta: dict) -> list[dict]:
    """One method's 4-DoF trials of `manifest` (resuming from `store_path`); its rows in manifest order."""
    from cnvae_suite.bench.harness import TrialStore, run_trials

    settings = {"method": method, "env_meta": env_meta, "checkpoint": None if checkpoint is None else str(checkpoint),
                "max_steps": profile.max_steps, "objects_file": list(options.objects_file), "ycb_root": options.ycb_root}
    print(f"[trials] {method}: {len(manifest)} trials")
    return run_trials(method, manifest, run_4dof_trial, TrialStore(store_path), workers=options.workers,
                      executor=options.executor, ray_address=options.ray_address, worker_init=init_4dof_worker,
                      init_args=(settings,), progress=options.progress)


# -- one trial (worker side) -----------------------------------------------------------------------
_CACHE: dict[str, Any] = {}


def init_4dof_worker(settings: dict) -> None:
    """Remember the settings, resolve the method and check its checkpoint's env once per process."""
    import torch

    from cnvae_suite.runtime import configure_headless_rendering

    configure_headless_rendering()
    import cnvae_suite  # noqa: F401  (registers the tasks in this process)
    from cnvae_suite.bench.methods import resolve_method
    from cnvae_suite.envs.factory import check_same_rendering

    torch.set_num_threads(1)
    for env in _CACHE.get("envs", {}).values():
        env.close()
    _CACHE.clear()
    _CACHE.update(settings=dict(settings), method=resolve_method(settings["method"]), envs={})
    if _CACHE["method"].needs_artifact:
        if settings["checkpoint"] is None:
            raise CnvaeError(f"method {settings['method']!r} needs a checkpoint")
        from cnvae_suite.world_model.checkpoint import read_checkpoint

        check_same_rendering(read_checkpoint(settings["checkpoint"]).get("env_meta"), settings["env_meta"],
                             f"checkpoint {settings['checkpoint']}")


def _env(object_name: str):
    from cnvae_suite.envs.factory import make_env

    settings, envs = _CACHE["settings"], _CACHE["envs"]
    if object_name not in envs:
        uses_camera = _CACHE["method"].uses_camera
        envs[object_name] = make_env(settings["env_meta"], object=object_name, objects_file=settings["objects_file"] or None,
                                          ycb_root=settings["ycb_root"], use_camera_obs=uses_camera,
                                          has_offscreen_renderer=uses_camera, ignore_done=True)
    return envs[object_name]


def start_yaw_height(env, seed: int) -> tuple[float, float]:
    """The trial's start yaw offset (degrees) and height offset (m), from its seed alone."""
    return env.sample_start_yaw_height(np.random.default_rng([int(seed), 4]))


def run_4dof_trial(spec) -> dict:
    """One 4-DoF trial: position with the method from the spec's start pose, then grasp if the task says so."""
    from cnvae_suite.bench.methods import MethodContext
    from cnvae_suite.bench.trial import grasp_if_grasping

    settings = _CACHE["settings"]
    env = _env(spec.object_name)
    env.rng = np.random.default_rng(spec.seed)
    yaw_deg, height_m = start_yaw_height(env, spec.seed)
    context = MethodContext(object_name=spec.object_name, condition=spec.condition, artifact=settings["checkpoint"],
                            max_step_m=env.controller.max_step_m, action_scale=tuple(float(v) for v in env.controller.action_scale))
    policy = _CACHE["method"].factory(context)
    obs = env.reset(start_offset_xy_m=spec.start_offset_xy_m, start_yaw_deg=yaw_deg, start_height_m=height_m)
    policy.reset()
    steps = 0
    for steps in range(1, settings["max_steps"] + 1):
        obs, _, _, _ = env.step(policy(obs))
        if policy.done(obs):
            break
    result = {
        "start_yaw_deg": round(yaw_deg, 4), "start_height_m": round(height_m, 6), "steps": steps,
        "final_error_m": env.pregrasp_error_m(), "yaw_error_deg": float(np.rad2deg(env.yaw_error_rad())),
        "height_error_m": env.height_error_m(), "positioning_success": env.pose_success(),
        "planar_success": bool(env.pregrasp_error_m() < env.success_threshold_m),
    }
    return grasp_if_grasping(env, spec.task, result)


# -- tables ---------------------------------------------------------------------------------------------
def _display_names(options: FourDoFOptions, objects: Sequence[str]) -> dict[str, str]:
    from cnvae_suite.objects.specs import load_object_specs

    catalog = load_object_specs(options.objects_file)
    return {name: catalog[name].display_name for name in objects}


def footprints_mm(options: FourDoFOptions, objects: Sequence[str]) -> dict[str, list[int]]:
    """Each object's collision footprint (x across the fingers when aligned, y along them), mm."""
    from cnvae_suite.objects.assets import resolve_ycb_root
    from cnvae_suite.objects.mjcf import build_object_model
    from cnvae_suite.objects.specs import load_object_specs

    catalog, out = load_object_specs(options.objects_file), {}
    for name in objects:
        spec = catalog[name]
        needs_ycb = any(str(getattr(spec, f) or "").startswith("ycb:") for f in ("mesh", "texture"))
        geometry = build_object_model(spec, resolve_ycb_root(options.ycb_root) if needs_ycb else None, name="object").geometry
        out[name] = [round(1000 * (high - low)) for low, high in zip(geometry.bounds_min_m[:2], geometry.bounds_max_m[:2])]
    return out


def _titles(methods: Sequence[str]) -> dict[str, str]:
    from cnvae_suite.bench.methods import FOURDOF_METHODS

    return {m: FOURDOF_METHODS[m][2] if m in FOURDOF_METHODS else m for m in methods}


def _cells(rows: Sequence[dict], task: str, methods: Sequence[str], objects: Sequence[str]) -> dict[tuple[str, str], list]:
    cells: dict[tuple[str, str], list] = {(m, n): [] for m in methods for n in objects}
    for row in rows:
        if row["task"] == task and (row["method"], row["object_name"]) in cells:
            cells[row["method"], row["object_name"]].append(row)
    missing = [f"{m}/{n}" for (m, n), cell in cells.items() if not cell]
    if missing:
        raise CnvaeError(f"no 4-DoF {task} rows for {', '.join(missing[:4])}; run those trials first")
    return cells


def _count(cell: list) -> str:
    return f"{sum(bool(r['success']) for r in cell)}/{len(cell)}"


def _ci(cell: list) -> str:
    from cnvae_suite.bench.stats import wilson_interval

    low, high = wilson_interval(sum(bool(r["success"]) for r in cell), len(cell))
    return f"{100 * low:.0f}-{100 * high:.0f} %"


def _mean_std(values: Sequence[float], digits: int = 1) -> str:
    values = np.abs(np.asarray(values, dtype=float))
    return f"{values.mean():.{digits}f} ± {values.std():.{digits}f}"


def positioning_table_4dof(rows: Sequence[dict], methods: Sequence[str], display: dict[str, str], objects: Sequence[str]):
    """Table II (4-DoF): per object and in total, per method: pose successes, and the mean ± std over
    every trial (successful or not) of the planar position error (mm), |yaw error| (degrees, mod 180)
    and |height error| (mm) where the policy stopped; then the Wilson 95% CI of the success rate."""
    import pandas as pd

    titles, cells = _titles(methods), _cells(rows, "positioning", methods, objects)
    table = []
    for label, names in [*((display.get(n, n), [n]) for n in objects), ("Total", list(objects))]:
        line = {"Object": label}
        for m in methods:
            cell = [r for n in names for r in cells[m, n]]
            line[f"{titles[m]}: Successes"] = _count(cell)
            line[f"{titles[m]}: Position error (mm)"] = _mean_std([1000 * r["final_error_m"] for r in cell])
            line[f"{titles[m]}: Yaw error (deg)"] = _mean_std([r["yaw_error_deg"] for r in cell])
            line[f"{titles[m]}: Height error (mm)"] = _mean_std([1000 * r["height_error_m"] for r in cell])
        for m in methods:
            line[f"{titles[m]}: Success 95% CI"] = _ci([r for n in names for r in cells[m, n]])
        table.append(line)
    return pd.DataFrame(table)


def grasping_table_4dof(rows: Sequence[dict], methods: Sequence[str], display: dict[str, str], objects: Sequence[str],
                        footprint_mm: dict[str, Sequence[int]]):
    """Table III (4-DoF): grasp successes at random yaw per object, the elongated ones flagged, then
    the elongated objects pooled and every object pooled; per method the count and its Wilson 95% CI,
    and the mean |yaw error| at the grasp."""
    import pandas as pd

    titles, cells = _titles(methods), _cells(rows, "grasping", methods, objects)
    elongated = [n for n in objects if n in ELONGATED]
    groups = [(display.get(n, n), [n], n) for n in objects]
    groups += [("Elongated objects", elongated, None)] if elongated else []
    groups += [("Total", list(objects), None)]
    table = []
    for label, names, single in groups:
        line = {"Object": label,
                "Elongated": ("yes" if single in ELONGATED else "no") if single else "",
                "Footprint (mm)": " x ".join(map(str, footprint_mm.get(single, []))) if single else ""}
        for m in methods:
            cell = [r for n in names for r in cells[m, n]]
            line[f"{titles[m]}: Successes"] = _count(cell)
            line[f"{titles[m]}: Yaw error (deg)"] = _mean_std([r["yaw_error_deg"] for r in cell])
        for m in methods:
            line[f"{titles[m]}: Success 95% CI"] = _ci([r for n in names for r in cells[m, n]])
        table.append(line)
    return pd.DataFrame(table)
