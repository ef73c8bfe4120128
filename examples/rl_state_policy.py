"""Train Stable-Baselines3 SAC on the state observation of PreGraspPositioning, evaluate it, score it.

    pip install -e ".[rl]"
    python examples/rl_state_policy.py train --out runs/rl/sac_state.zip          # minutes (docs/rl.md)
    python examples/rl_state_policy.py evaluate --model runs/rl/sac_state.zip --starts 50
    PYTHONPATH=examples cnvae-suite score --run runs/quick --board runs/quick/results \
        --method rl_state_policy:sac_state --checkpoint runs/rl/sac_state.zip --name sac.state

The policy sees ``object_rel_xy`` alone (the object's xy from the pre-grasp point, m: the
privileged state, not the camera image) and is trained with the task's dense reward
(``reward_shaping=True``: 1 - tanh(error / 50 mm)) on episodes of ``EPISODE_STEPS`` control steps
from random starts, one object at a time drawn from ``TRAIN_OBJECTS``. ``evaluate`` runs it
deterministically from ``--starts`` seeded starts and prints the share ending within 10 mm.
``sac_state`` is a method factory (cnvae-suite's method interface), so ``evaluate trials`` and
``score`` run it as an outside method like any other; its artifact is the saved model.
"""
from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import gymnasium
import numpy as np

import cnvae_suite  # noqa: F401  (registers the tasks and gymnasium ids)

ENV_ID = "cnvae_suite/PreGraspPositioning-v0"
STATE_KEY = "object_rel_xy"
EPISODE_STEPS = 20
TRAIN_OBJECTS = ("mustard_bottle", "tomato_soup_can", "cracker_box")
SCALE_M = 0.1  # the observation in units of 10 cm: the starts lie 7-12 cm away


class StateObservation(gymnasium.ObservationWrapper):
    """The task's ``object_rel_xy`` (scaled by 1 / SCALE_M) as the whole observation."""

    def __init__(self, env: gymnasium.Env) -> None:
        super().__init__(env)
        self.observation_space = gymnasium.spaces.Box(-np.inf, np.inf, (2,), dtype=np.float32)

    def observation(self, observation: dict) -> np.ndarray:
        return (np.asarray(observation[STATE_KEY], dtype=np.float32) / SCALE_M).astype(np.float32)


class RandomObject(gymnasium.Env):
    """One env per training object; each reset continues in the next, round robin."""

    def __init__(self, seed: int) -> None:
        self.envs = [make_state_env(name, seed + i) for i, name in enumerate(TRAIN_OBJECTS)]
        self.observation_space, self.action_space = self.envs[0].observation_space, self.envs[0].action_space
        self.current = -1

    def reset(self, *, seed=None, options=None):
        self.current = (self.current + 1) % len(self.envs)
        return self.envs[self.current].reset(seed=seed, options=options)

    def step(self, action):
        return self.envs[self.current].step(action)

    def close(self) -> None:
        for env in self.envs:
            env.close()


def make_state_env(object_name: str, seed: int) -> gymnasium.Env:
    """The positioning task without a camera, dense reward, EPISODE_STEPS steps, state observation."""
    env = gymnasium.make(ENV_ID, object=object_name, seed=seed, reward_shaping=True, use_camera_obs=False,
                         has_offscreen_renderer=False, max_episode_steps=EPISODE_STEPS)
    return StateObservation(env)


def train(out: Path, steps: int, seed: int) -> None:
    from stable_baselines3 import SAC
    from stable_baselines3.common.logger import Logger

    env = RandomObject(seed)
    model = SAC("MlpPolicy", env, seed=seed, learning_starts=500, gamma=0.9, verbose=0, device="cpu")
    model.set_logger(Logger(folder=None, output_formats=[]))  # SB3's default logger makes a folder in /tmp per run
    model.learn(total_timesteps=steps, progress_bar=False)
    out.parent.mkdir(parents=True, exist_ok=True)
    model.save(out)
    env.close()
    print(f"saved {out} after {steps} steps")


def evaluate(model_path: Path, starts: int, seed: int, objects: tuple[str, ...]) -> dict:
    """Final planar error (m) from `starts` seeded starts per object, the policy run deterministically."""
    from stable_baselines3 import SAC

    model = SAC.load(model_path, device="cpu")
    errors: dict[str, list[float]] = {}
    for index, name in enumerate(objects):
        env = make_state_env(name, seed)
        errors[name] = []
        for start in range(starts):
            observation, info = env.reset(seed=seed + 1000 * index + start)
            for _ in range(EPISODE_STEPS):
                action, _ = model.predict(observation, deterministic=True)
                observation, _, terminated, truncated, info = env.step(action)
                if terminated or truncated:
                    break
            errors[name].append(float(info["pregrasp_error_m"]))
        env.close()
    flat = np.concatenate([np.asarray(v) for v in errors.values()])
    return {"starts": int(flat.size), "within_10mm": int((flat < 0.010).sum()), "median_error_mm": float(1000 * np.median(flat)),
            "per_object_within_10mm": {k: int((np.asarray(v) < 0.010).sum()) for k, v in errors.items()}}


def sac_state(context):
    """cnvae-suite method factory: the saved SAC policy (``--checkpoint``) on ``object_rel_xy``."""
    if context.artifact is None:
        from cnvae_suite.errors import CnvaeError

        raise CnvaeError("sac_state needs its trained model; pass --checkpoint runs/rl/sac_state.zip")
    model = _load(str(context.artifact))

    class Policy:
        def reset(self) -> None:
            self.steps = 0

        def __call__(self, obs: dict) -> np.ndarray:
            self.steps += 1
            state = (np.asarray(obs[STATE_KEY], dtype=np.float32) / SCALE_M).astype(np.float32)
            return np.asarray(model.predict(state, deterministic=True)[0], dtype=float)

        def done(self, obs: dict) -> bool:
            return self.steps >= EPISODE_STEPS

    return Policy()


sac_state.privileged = True  # it reads object_rel_xy, the true state: scored in the oracle's tier


_MODELS: dict = {}


def _load(path: str):
    from stable_baselines3 import SAC

    if path not in _MODELS:
        _MODELS[path] = SAC.load(path, device="cpu")
    return _MODELS[path]


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    commands = parser.add_subparsers(dest="command", required=True)
    learn = commands.add_parser("train")
    learn.add_argument("--out", type=Path, default=Path("runs/rl/sac_state.zip"))
    learn.add_argument("--steps", type=int, default=6000)
    learn.add_argument("--seed", type=int, default=0)
    check = commands.add_parser("evaluate")
    check.add_argument("--model", type=Path, default=Path("runs/rl/sac_state.zip"))
    check.add_argument("--starts", type=int, default=50, help="starts per object")
    check.add_argument("--seed", type=int, default=100)
    check.add_argument("--objects", default="mustard_bottle", help="comma-separated objects")
    args = parser.parse_args()
    if args.command == "train":
        train(args.out, args.steps, args.seed)
    else:
        print(json.dumps(evaluate(args.model, args.starts, args.seed, tuple(args.objects.split(","))), indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
