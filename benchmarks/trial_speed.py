"""Trials per core-second, where a trial's time goes, and its cost in stock-Lift steps measured in the same run.

Usage: python benchmarks/trial_speed.py --run-dir RUN [--methods oracle,cnvae,regressor] [--tasks positioning,grasping]
           [--trials 15] [--repeats 2] [--out FILE.json]
e.g.   python benchmarks/trial_speed.py --run-dir runs/quick

RUN is a finished `cnvae-suite benchmark` run folder (its manifest.json and models/). Each method runs
the first ``--trials`` trials of each task of that manifest in this one process, one torch thread, as
one trial worker runs them (engine.worker.TrialWorker, envs kept between trials), after
one untimed trial per object that builds its env (a worker builds each env once per run). A trial is
split into reset, the policy (its factory and every call), env.step (physics, control and the
image: the render is timed apart) and the scripted grasp. Trials per core-second is trials / CPU
seconds of this process (llvmpipe's render threads count). Stock robosuite Lift's step cost is
measured before and after (pipeline_speed.py's yardstick), so the trial cost is also given in
stock-Lift steps, which does not swing with the machine's hour.
"""
from __future__ import annotations

import argparse
import os
import sys
import time
from pathlib import Path
from typing import Any

os.environ.setdefault("MUJOCO_GL", "egl")

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from env_step_speed import PartTimers  # noqa: E402  (wall and CPU time of wrapped methods)
from pipeline_speed import yardstick  # noqa: E402

from cnvae_suite.bench.engine.manifest import load_manifest, load_manifest_meta  # noqa: E402
from cnvae_suite.bench.engine.methods import method_model, registered_methods  # noqa: E402
from cnvae_suite.bench.engine.trial import DEFAULT_MAX_STEPS, TrialSettings  # noqa: E402
from cnvae_suite.bench.engine.worker import TrialWorker  # noqa: E402
from cnvae_suite.bench.experiments.stages import artifact_dir, baseline_artifact  # noqa: E402
from cnvae_suite.bench.report.provenance import run_metadata  # noqa: E402
from cnvae_suite.io_utils import write_json_atomic  # noqa: E402
from cnvae_suite.world_model.checkpoint import CHECKPOINT_NAME  # noqa: E402

PARTS = ("reset", "policy", "step", "render", "grasp")  # render is part of step


def method_artifact(run_dir: Path, method: str) -> str | None:
    """The artifact a benchmark run trained for `method` (None for one that trains nothing)."""
    models = run_dir / "models"
    model = method_model(method)
    path = artifact_dir(models, model) / CHECKPOINT_NAME if model else baseline_artifact(models, method)
    if path is not None and not path.exists():
        sys.exit(f"trial_speed.py: method {method!r} has no artifact at {path}; is {run_dir} a finished benchmark run?")
    return None if path is None else str(path)


def time_method(run_dir: Path, method: str, tasks: list[str], trials: int) -> dict[str, Any]:
    """One method's timed trials: per task, trials per CPU second, ms per trial and per part."""
    manifest_path = run_dir / "manifest.json"
    specs, meta = load_manifest(manifest_path), load_manifest_meta(manifest_path)
    settings = TrialSettings(method=method, method_ref=method, env_meta=meta["env_meta"],
                             checkpoint=method_artifact(run_dir, method),
                             max_steps=meta.get("max_steps", DEFAULT_MAX_STEPS), ycb_root=os.environ.get("CNVAE_YCB_ROOT"))
    worker = TrialWorker(settings)
    try:
        return {task: time_task(worker, specs, task, trials) for task in tasks}
    finally:
        worker.close()


def time_task(worker: TrialWorker, specs: list, task: str, trials: int) -> dict[str, Any]:
    """One task's timed trials on `worker`: trials per CPU second, ms per trial and per part."""
    chosen = [spec for spec in specs if spec.task == task][:trials]
    if not chosen:
        sys.exit(f"trial_speed.py: the manifest has no {task!r} trials; it has {sorted({s.task for s in specs})}")
    for object_name in dict.fromkeys(spec.object_name for spec in chosen):  # build each env untimed
        worker.run(next(spec for spec in chosen if spec.object_name == object_name))
    timers = PartTimers()
    timers.seconds.update({part: 0.0 for part in PARTS})  # a part no env or policy has stays 0
    for env in worker.envs():
        for attribute, part in (("reset", "reset"), ("step", "step"), ("render_eye_in_hand", "render"),
                                ("grasp", "grasp")):
            if hasattr(env, attribute):
                timers.wrap(env, attribute, part)
    untimed = worker.method  # timed here, restored below
    worker.method = _TimedMethod(untimed, timers)
    try:
        wall0, cpu0 = time.perf_counter(), time.process_time()
        rows = [worker.run(spec) for spec in chosen]
        wall, cpu = time.perf_counter() - wall0, time.process_time() - cpu0
    finally:
        worker.method = untimed
        for env in worker.envs():  # drop the wrappers: the next task times afresh
            for attribute in ("reset", "step", "render_eye_in_hand", "grasp"):
                env.__dict__.pop(attribute, None)
    steps = sum(row.get("steps", 0) for row in rows)
    parts = {part: round(1000.0 * timers.seconds[part] / len(rows), 2) for part in PARTS}
    parts["other"] = round(1000.0 * wall / len(rows) - sum(v for k, v in parts.items() if k != "render"), 2)
    return {"trials": len(rows), "control_steps": steps, "wall_s": round(wall, 3), "cpu_s": round(cpu, 3),
            "trials_per_core_s": round(len(rows) / cpu, 3), "ms_per_trial": round(1000.0 * wall / len(rows), 1),
            "ms_per_control_step": round(1000.0 * timers.seconds["step"] / max(steps, 1), 2),
            "ms_per_trial_by_part": parts}


class _TimedMethod:
    """A method whose policies' calls are timed as 'policy' (the factory too); everything else is the method's."""

    def __init__(self, method: Any, timers: PartTimers) -> None:
        self.untimed, self._timers = method, timers

    def __getattr__(self, name: str) -> Any:
        return getattr(self.untimed, name)

    def factory(self, context: Any) -> Any:
        start = time.perf_counter()
        policy = self.untimed.factory(context)
        self._timers.seconds["policy"] += time.perf_counter() - start
        return _TimedPolicy(policy, self._timers)


class _TimedPolicy:
    def __init__(self, policy: Any, timers: PartTimers) -> None:
        self._policy, self._timers = policy, timers

    def __getattr__(self, name: str) -> Any:
        return getattr(self._policy, name)

    def __call__(self, obs: dict) -> np.ndarray:
        start = time.perf_counter()
        try:
            return self._policy(obs)
        finally:
            self._timers.seconds["policy"] += time.perf_counter() - start


def parse_args(argv: list[str]) -> argparse.Namespace:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--run-dir", type=Path, required=True, help="a finished `cnvae-suite benchmark` run folder")
    parser.add_argument("--methods", default="oracle,cnvae,regressor", help="comma-separated (default oracle,cnvae,regressor)")
    parser.add_argument("--tasks", default="positioning,grasping", help="comma-separated (default positioning,grasping)")
    parser.add_argument("--trials", type=int, default=15, help="timed trials per method and task (default 15)")
    parser.add_argument("--repeats", type=int, default=2, help="stock-Lift processes before and after (default 2)")
    parser.add_argument("--steps", type=int, default=200, help="steps per stock-Lift process (default 200)")
    parser.add_argument("--out", type=Path, help="also write the record to this JSON file")
    args = parser.parse_args(argv)
    for name in ("trials", "repeats", "steps"):
        if getattr(args, name) < 1:
            parser.error(f"--{name} must be at least 1, got {getattr(args, name)}")
    if not (args.run_dir / "manifest.json").is_file():
        parser.error(f"--run-dir {args.run_dir} has no manifest.json: give a finished `cnvae-suite benchmark` run folder")
    args.methods, args.tasks = args.methods.split(","), args.tasks.split(",")
    unknown = [m for m in args.methods if m not in registered_methods()]
    if unknown:
        parser.error(f"--methods: unknown {', '.join(unknown)}; allowed: {', '.join(registered_methods())}")
    return args


def main() -> None:
    args = parse_args(sys.argv[1:])
    before = yardstick(args.repeats, args.steps, 0)
    methods = {method: time_method(args.run_dir, method, args.tasks, args.trials) for method in args.methods}
    after = yardstick(args.repeats, args.steps, 0)
    stock_ms = float(np.median(before + after))
    for method, by_task in methods.items():
        for task, record in by_task.items():
            record["stock_lift_steps_per_trial"] = round(record["ms_per_trial"] / stock_ms, 2)
            parts = ", ".join(f"{k} {v:.1f}" for k, v in record["ms_per_trial_by_part"].items())
            print(f"{method:>10} {task:<12} {record['trials_per_core_s']:6.2f} trials/core-s, {record['ms_per_trial']:6.1f} ms "
                  f"= {record['stock_lift_steps_per_trial']:.2f} stock-Lift steps a trial, "
                  f"{record['control_steps'] / record['trials']:.1f} control steps ({record['ms_per_control_step']:.1f} ms each); "
                  f"ms a trial: {parts}")
    print(f"stock Lift {stock_ms:.1f} ms a step (before {[round(v, 1) for v in before]}, after {[round(v, 1) for v in after]})")
    if args.out:
        record = {"methods": methods, "stock_lift_step_ms": round(stock_ms, 2),
                  "stock_lift_step_ms_before": [round(v, 2) for v in before],
                  "stock_lift_step_ms_after": [round(v, 2) for v in after], "trials": args.trials, "run_dir": str(args.run_dir),
                  "provenance": run_metadata(["python", "benchmarks/trial_speed.py", *sys.argv[1:]])}
        write_json_atomic(args.out, record)


if __name__ == "__main__":
    main()
