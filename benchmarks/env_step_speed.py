"""Time env.step with the 64x64 eye-in-hand camera: PreGraspPositioning vs stock robosuite Lift (UR5e).

Usage: python benchmarks/env_step_speed.py [--steps 200] [--object mustard_bottle]
Prints ms per step for both, their ratio, and the random-walk collection rate in frames/s.
With --vector [--num-envs 2]: only the gymnasium AsyncVectorEnv throughput in frames/s.
"""
from __future__ import annotations

import argparse
import os
import time

os.environ.setdefault("MUJOCO_GL", "egl")

import numpy as np


def time_steps(env, steps: int, rng: np.random.Generator) -> float:
    """Mean wall time of env.step in ms, after a warm-up."""
    env.reset()
    low, high = env.action_spec
    for _ in range(10):
        env.step(rng.uniform(low, high))
    start = time.perf_counter()
    for _ in range(steps):
        env.step(rng.uniform(low, high))
    return (time.perf_counter() - start) / steps * 1000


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


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--steps", type=int, default=200)
    parser.add_argument("--object", default="mustard_bottle")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--vector", action="store_true", help="time gymnasium AsyncVectorEnv instead (--steps each env)")
    parser.add_argument("--num-envs", type=int, default=2, help="workers for --vector")
    args = parser.parse_args()
    if args.vector:
        fps = vector_frames_per_s(args.object, args.num_envs, args.steps, args.seed)
        print(f"AsyncVectorEnv, {args.num_envs} spawned envs ({args.object}): {fps:.0f} frames/s over {args.steps} steps")
        return
    import robosuite

    import cnvae_suite  # noqa: F401
    from cnvae_suite.data.collection import (
        CollectionConfig,
        make_collection_env,
        random_walk_episode,
    )

    camera = dict(has_renderer=False, has_offscreen_renderer=True, use_camera_obs=True,
                  camera_names="robot0_eye_in_hand", camera_heights=64, camera_widths=64)
    rng = np.random.default_rng(args.seed)
    stock = robosuite.make("Lift", robots="UR5e", ignore_done=True, **camera)
    stock_ms = time_steps(stock, args.steps, rng)
    stock.close()
    ours = robosuite.make("PreGraspPositioning", robots="UR5e", object=args.object, seed=args.seed, ignore_done=True, **camera)
    ours_ms = time_steps(ours, args.steps, rng)
    ours.close()
    config = CollectionConfig(objects=(args.object,), seed=args.seed)
    env = make_collection_env(args.object, config)
    random_walk_episode(env, np.random.default_rng(0), config)
    start = time.perf_counter()
    episodes = 10
    for i in range(episodes):
        random_walk_episode(env, np.random.default_rng(i), config)
    fps = episodes * config.steps_per_episode / (time.perf_counter() - start)
    env.close()
    print(f"stock Lift UR5e, 64x64 eye-in-hand: {stock_ms:.1f} ms/step")
    print(f"PreGraspPositioning ({args.object}):  {ours_ms:.1f} ms/step")
    print(f"speed-up: {stock_ms / ours_ms:.1f}x")
    print(f"collection: {fps:.0f} frames/s (random walks, one process)")


if __name__ == "__main__":
    main()
