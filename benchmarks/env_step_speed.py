"""Time env.step with the 64x64 eye-in-hand camera: PreGraspPositioning vs stock robosuite Lift (UR5e).

Usage: python benchmarks/env_step_speed.py [--steps 200] [--object mustard_bottle]
Prints ms per step for both, their ratio, and the random-walk collection rate in frames/s.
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


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--steps", type=int, default=200)
    parser.add_argument("--object", default="mustard_bottle")
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args()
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
