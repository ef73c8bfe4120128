"""Time env.step with the 64x64 eye-in-hand camera: PreGraspPositioning vs stock robosuite Lift (UR5e).

Usage: python benchmarks/env_step_speed.py [--steps 200] [--repeats 5] [--object mustard_bottle]
           [--whole-process] [--no-breakdown] [--no-collection] [--supersample 1|2|3|4]
Prints, for both envs, what a user pays per step (wall and CPU ms), their ratio, first-step and
reset costs, a per-part breakdown (physics, control, render, observables, task, Python), and the
random-walk collection rate in frames/s. Takes minutes (more with --whole-process).
With --vector [--num-envs 2]: only the gymnasium AsyncVectorEnv throughput in frames/s.

What a user pays per step: each env runs in fresh processes, as a user's script or a worker runs
it; processes alternate (stock, ours, ours, stock, ...) and each figure is the median over
``--repeats`` processes, the ratio also per adjacent stock/ours pair. Both envs are seeded (the
stock Lift used to start unseeded, a different start in every process) and get the same uniform
random actions; those move stock's camera off its start view, which costs more to render than the
views it moves to, so stock's steps get cheaper, not dearer: the ratio is not flattered. The first step (numba, GL set-up) and resets are timed apart. ``--whole-process`` follows
every timed process with one that makes, resets and closes the same env without stepping, and
prints (T(steps) - T(0)) / steps from those pairs.

Why fresh, alternating processes: nothing outside env.step scales with the steps, but on a machine
shared with other jobs the same code's wall time per step differs between processes a minute apart,
so one stock and one ours run in one process, set against medians taken at another time, says
little. The whole-process difference is also coarse for a fast env: start-up (imports, model
compile, GL context) varies between processes by a share of a step's cost over the run; it prints
that spread. What an earlier version of this script got wrong, with its figures: docs/history.md.
"""
from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import time
from typing import Any, Callable

os.environ.setdefault("MUJOCO_GL", "egl")

import numpy as np

KINDS = ("stock", "ours")
PARTS = ("physics", "control", "render", "observables", "task", "python")


def vector_frames_per_s(object_name: str, num_envs: int, steps: int, seed: int) -> float:
    """Frames/s (images from all envs per wall second) of a gymnasium AsyncVectorEnv of
    cnvae_suite/PreGraspPositioning-v0 with spawned workers, after a 10-step warm-up; like the
    single-env timing, ignore_done=True, so no resets are timed."""
    import gymnasium

    from cnvae_suite.envs.gymnasium_env import make_env_fns

    env_fns = make_env_fns("cnvae_suite/PreGraspPositioning-v0", num_envs, object=object_name, seed=seed,
                           ignore_done=True)
    vector = gymnasium.vector.AsyncVectorEnv(env_fns, context="spawn")
    try:
        vector.action_space.seed(seed)
        vector.reset()
        for _ in range(10):
            vector.step(vector.action_space.sample())
        start = time.perf_counter()
        for _ in range(steps):
            vector.step(vector.action_space.sample())
        return num_envs * steps / (time.perf_counter() - start)
    finally:
        vector.close()


# --- one env, in its own process ------------------------------------------------------------------
def make_env(kind: str, object_name: str, seed: int, supersample: int | None = None):
    """Stock Lift (UR5e) or PreGraspPositioning, both with the 64x64 eye-in-hand camera, seeded;
    ``supersample`` replaces ours' camera_supersample (None: the env's default, 4)."""
    import robosuite

    import cnvae_suite  # noqa: F401  (registers the task)

    camera = dict(has_renderer=False, has_offscreen_renderer=True, use_camera_obs=True,
                  camera_names="robot0_eye_in_hand", camera_heights=64, camera_widths=64)
    if kind == "stock":
        return robosuite.make("Lift", robots="UR5e", ignore_done=True, seed=seed, **camera)
    ours = {} if supersample is None else {"camera_supersample": supersample}
    return robosuite.make("PreGraspPositioning", robots="UR5e", object=object_name, seed=seed, ignore_done=True,
                          **camera, **ours)


class PartTimers:
    """Wall and CPU seconds spent in wrapped bound methods, per part (wrapping shadows them on the
    instance). CPU is ``time.process_time``: all threads, so llvmpipe's render threads count."""

    def __init__(self) -> None:
        self.seconds: dict[str, float] = {}
        self.cpu_seconds: dict[str, float] = {}

    def wrap(self, owner: Any, method: str, part: str) -> None:
        inner: Callable = getattr(owner, method)
        self.seconds.setdefault(part, 0.0)
        self.cpu_seconds.setdefault(part, 0.0)

        def timed(*args, **kwargs):
            wall, cpu = time.perf_counter(), time.process_time()
            try:
                return inner(*args, **kwargs)
            finally:
                self.seconds[part] += time.perf_counter() - wall
                self.cpu_seconds[part] += time.process_time() - cpu

        setattr(owner, method, timed)


def install_part_timers(env, kind: str) -> PartTimers:
    """Time physics (mj_step1/2, forward), control (per-substep robot control), render, observables
    (sampling and collecting, render excluded) and the task's own bookkeeping (reward, info).
    ``render`` is nested in ``observables`` and ``observables`` in ``post_action``; see breakdown_ms."""
    timers = PartTimers()
    for method in ("step1", "step2", "forward", "step"):
        timers.wrap(env.sim, method, "physics")
    timers.wrap(env, "_pre_action", "control")
    timers.wrap(env, "_get_observations", "collect")
    timers.wrap(env, "_post_action", "post_action")
    if kind == "stock":
        timers.wrap(env.sim, "render", "render")
        timers.wrap(env, "_update_observables", "sample")
    else:
        timers.wrap(env, "render_eye_in_hand", "render")
        timers.wrap(env, "_sample_observables", "sample")
    return timers


def breakdown_ms(seconds: dict[str, float], total_s: float, steps: int, kind: str) -> dict[str, float]:
    """Per-step ms of each part in PARTS from a PartTimers table; ``python`` is what is left of env.step."""
    s = {k: v / steps * 1000 for k, v in seconds.items()}
    render, sample, post = s["render"], s["sample"], s["post_action"]
    inside_post = sample if kind == "ours" else 0.0  # ours samples in _post_action, stock at substeps
    parts = {
        "physics": s["physics"],
        "control": s["control"],
        "render": render,
        "observables": sample + s["collect"] - render,
        "task": post - inside_post,
    }
    parts["python"] = total_s / steps * 1000 - sum(parts.values())
    return parts


def run_steps(env, rng: np.random.Generator, steps: int) -> tuple[float, float]:
    """Wall and CPU seconds of ``steps`` env.step calls with uniform random actions."""
    low, high = env.action_spec
    actions = rng.uniform(low, high, size=(steps, len(low)))
    wall, cpu = time.perf_counter(), time.process_time()
    for action in actions:
        env.step(action)
    return time.perf_counter() - wall, time.process_time() - cpu


def measure(kind: str, object_name: str, seed: int, steps: int, breakdown_steps: int,
            supersample: int | None = None) -> dict[str, Any]:
    """Everything one process of ``kind`` pays: make, first reset, first step, per step, per reset."""
    start = time.perf_counter()
    env = make_env(kind, object_name, seed, supersample)
    out: dict[str, Any] = {"kind": kind, "make_s": time.perf_counter() - start}
    rng = np.random.default_rng(seed)
    t = time.perf_counter()
    env.reset()
    out["first_reset_ms"] = (time.perf_counter() - t) * 1000
    out["first_step_ms"] = run_steps(env, rng, 1)[0] * 1000
    if steps:
        wall, cpu = run_steps(env, rng, steps)
        out.update(step_ms=wall / steps * 1000, step_cpu_ms=cpu / steps * 1000)
    t = time.perf_counter()
    for _ in range(3):
        env.reset()
    out["reset_ms"] = (time.perf_counter() - t) / 3 * 1000
    out["horizon"] = int(env.horizon)
    if breakdown_steps:
        env.reset()
        run_steps(env, rng, 1)
        timers = install_part_timers(env, kind)
        wall, cpu = run_steps(env, rng, breakdown_steps)
        out["breakdown_ms"] = breakdown_ms(timers.seconds, wall, breakdown_steps, kind)
        out["breakdown_cpu_ms"] = breakdown_ms(timers.cpu_seconds, cpu, breakdown_steps, kind)
    env.close()
    return out


def collection_frames_per_s(object_name: str, seed: int, episodes: int = 10) -> float:
    """Frames/s of the data collection's random walks in one process (after one warm-up episode)."""
    from cnvae_suite.data.collection import CollectionConfig, make_collection_env, random_walk_episode

    config = CollectionConfig(objects=(object_name,), seed=seed)
    env = make_collection_env(object_name, config)
    random_walk_episode(env, np.random.default_rng(0), config)
    start = time.perf_counter()
    for i in range(episodes):
        random_walk_episode(env, np.random.default_rng(i), config)
    fps = episodes * config.steps_per_episode / (time.perf_counter() - start)
    env.close()
    return fps


# --- the driver: fresh processes, interleaved ----------------------------------------------------
def run_worker(args: argparse.Namespace, kind: str, steps: int, breakdown_steps: int) -> dict[str, Any]:
    """Run ``measure`` in a fresh Python process; adds ``process_s``, the process's whole wall time."""
    command = [sys.executable, os.path.abspath(__file__), "--worker", kind, "--steps", str(steps),
               "--breakdown-steps", str(breakdown_steps), "--object", args.object, "--seed", str(args.seed)]
    if args.supersample is not None:
        command += ["--supersample", str(args.supersample)]
    start = time.perf_counter()
    done = subprocess.run(command, capture_output=True, text=True)
    process_s = time.perf_counter() - start
    lines = [line for line in done.stdout.splitlines() if line.startswith("{")]
    if done.returncode != 0 or not lines:
        sys.exit(f"{kind} worker failed (exit {done.returncode}): {done.stderr.strip().splitlines()[-1:]}")
    return {**json.loads(lines[-1]), "process_s": process_s}


def interleaved(args: argparse.Namespace) -> dict[str, list[dict[str, Any]]]:
    """``repeats`` processes of each kind, alternating (stock, ours, ours, stock, ...); with
    ``--whole-process`` each is followed by a process of the same kind that runs no steps."""
    runs: dict[str, list[dict[str, Any]]] = {kind: [] for kind in KINDS}
    for repeat in range(args.repeats):
        for kind in (KINDS if repeat % 2 == 0 else KINDS[::-1]):
            run = run_worker(args, kind, args.steps, 0)
            if args.whole_process:
                run["empty_process_s"] = run_worker(args, kind, 0, 0)["process_s"]
            runs[kind].append(run)
    return runs


def report(args: argparse.Namespace, runs: dict[str, list[dict[str, Any]]]) -> None:
    """Print medians, ratios (of the medians and of each adjacent stock/ours pair) and one-off costs."""
    keys = ("step_ms", "step_cpu_ms", "first_step_ms", "reset_ms", "first_reset_ms", "make_s")
    med = {kind: {key: float(np.median([r[key] for r in runs[kind]])) for key in keys} for kind in KINDS}
    rendered = "" if args.supersample is None else f", camera_supersample={args.supersample}"
    names = {"stock": "stock Lift UR5e, 64x64 eye-in-hand", "ours": f"PreGraspPositioning ({args.object}{rendered})"}
    for kind in KINDS:
        m = med[kind]
        per_run = ", ".join(f"{r['step_ms']:.1f}" for r in runs[kind])
        print(f"{names[kind]}: {m['step_ms']:.1f} ms/step wall ({per_run}), {m['step_cpu_ms']:.1f} ms CPU")
    pairs = [s["step_ms"] / o["step_ms"] for s, o in zip(runs["stock"], runs["ours"])]
    print(f"speed-up: {med['stock']['step_ms'] / med['ours']['step_ms']:.1f}x wall, "
          f"{med['stock']['step_cpu_ms'] / med['ours']['step_cpu_ms']:.1f}x CPU (medians of {args.repeats} fresh "
          f"processes each, alternating; adjacent pairs: {', '.join(f'{r:.1f}x' for r in pairs)})")
    for kind in KINDS:
        m, horizon = med[kind], runs[kind][0]["horizon"]
        print(f"  {kind}: make {m['make_s']:.1f} s, first reset {m['first_reset_ms']:.0f} ms, first step "
              f"{m['first_step_ms']:.0f} ms, reset {m['reset_ms']:.0f} ms (per step with a reset every "
              f"{horizon} steps: {m['step_ms'] + m['reset_ms'] / horizon:.1f} ms)")
    if args.whole_process:
        diffs = {kind: [(r["process_s"] - r["empty_process_s"]) / args.steps * 1000 for r in runs[kind]] for kind in KINDS}
        whole = {kind: float(np.median(d)) for kind, d in diffs.items()}
        print("whole-process timing, (T(steps) - T(0)) / steps, same processes: "
              + ", ".join(f"{kind} {whole[kind]:.1f} ms (pairs {min(d):.1f}-{max(d):.1f})" for kind, d in diffs.items())
              + f", {whole['stock'] / whole['ours']:.1f}x; start-up varies by "
              + ", ".join(f"{kind} {np.ptp([r['empty_process_s'] for r in runs[kind]]):.2f} s" for kind in KINDS)
              + f" between processes, i.e. {1000 / args.steps:.0f} ms/step per second of start-up spread")


def report_breakdown(args: argparse.Namespace) -> None:
    """One more process of each kind that times the parts of env.step (its timers add a little to each step)."""
    print(f"per step, ms ({args.breakdown_steps} steps, one process each):"
          + " " * 6 + " ".join(f"{p:>11s}" for p in PARTS) + "        total")
    for kind in KINDS:
        run = run_worker(args, kind, 0, args.breakdown_steps)
        for clock, key in (("wall", "breakdown_ms"), ("CPU", "breakdown_cpu_ms")):
            parts = run[key]
            print(f"  {kind:>5s} {clock:>4s}" + " " * 38 + " ".join(f"{parts[p]:11.2f}" for p in PARTS)
                  + f"  {sum(parts.values()):11.2f}")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--steps", type=int, default=200)
    parser.add_argument("--repeats", type=int, default=5, help="fresh processes per env (medians)")
    parser.add_argument("--object", default="mustard_bottle")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--breakdown-steps", type=int, default=100)
    parser.add_argument("--no-breakdown", dest="breakdown", action="store_false")
    parser.add_argument("--no-collection", dest="collection", action="store_false")
    parser.add_argument("--whole-process", action="store_true", help="also check against whole-process timing")
    parser.add_argument("--worker", choices=KINDS, help=argparse.SUPPRESS)
    parser.add_argument("--vector", action="store_true", help="time gymnasium AsyncVectorEnv instead (--steps each env)")
    parser.add_argument("--num-envs", type=int, default=2, help="workers for --vector")
    parser.add_argument("--supersample", type=int, choices=(1, 2, 3, 4), help="ours' camera_supersample (default: "
                        "the env's, 4): a cheaper render gives other images (the trade: envs/pregrasp_positioning.py)")
    args = parser.parse_args()
    if args.worker:
        print(json.dumps(measure(args.worker, args.object, args.seed, args.steps, args.breakdown_steps, args.supersample)))
        return
    if args.vector:
        fps = vector_frames_per_s(args.object, args.num_envs, args.steps, args.seed)
        print(f"AsyncVectorEnv, {args.num_envs} spawned envs ({args.object}): {fps:.0f} frames/s over {args.steps} steps")
        return
    report(args, interleaved(args))
    if args.breakdown:
        report_breakdown(args)
    if args.collection:
        print(f"collection: {collection_frames_per_s(args.object, args.seed):.0f} frames/s (random walks, one process)")


if __name__ == "__main__":
    main()
