"""Pictures of a run: a GIF of one trial per model and the error-over-steps plot."""
from __future__ import annotations

from pathlib import Path
from typing import Sequence

import numpy as np

from cnvae_suite.envs.factory import make_env
from cnvae_suite.envs.pregrasp_positioning import camera_image, eye_in_hand_image
from cnvae_suite.io_utils import atomic_path, write_png_atomic
from cnvae_suite.policies.latent_p import CNVAEPolicy, ControllerSettings, LatentPController
from cnvae_suite.world_model.checkpoint import load_world_model

TILE_PX = 128


PLOT_COLUMNS = 5  # panels per row of the error-over-steps plot: small multiples, each readable


def error_plot(rows: Sequence[dict], path: str | Path, max_trials_per_method: int = 30) -> Path:
    """Planar error over control steps for a sample of positioning trials, one panel per method, PLOT_COLUMNS a row."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    methods = sorted({r["method"] for r in rows if r["task"] == "positioning"})
    columns = min(len(methods), PLOT_COLUMNS)
    rows_of_panels = -(-len(methods) // columns)
    fig, axes = plt.subplots(rows_of_panels, columns, figsize=(3.2 * columns, 2.6 * rows_of_panels), sharey=True,
                             squeeze=False)
    for ax in axes.flat[len(methods):]:
        ax.set_visible(False)
    for ax, method in zip(axes.flat, methods):
        sample = [r for r in rows if r["method"] == method and r["task"] == "positioning"][:max_trials_per_method]
        for row in sample:
            ax.plot(np.asarray(row["error_trace_m"]) * 1000, lw=0.8, alpha=0.7)
        ax.axhline(70, color="k", ls="--", lw=0.8)
        ax.set_title(method)
        ax.set_xlabel("control step")
        ax.set_yscale("symlog", linthresh=1)
    for row_axes in axes:
        row_axes[0].set_ylabel("pre-grasp error (mm)")
    fig.tight_layout()
    write_png_atomic(fig, path, dpi=100)
    return Path(path)


def _tile(image: np.ndarray):
    from PIL import Image

    return Image.fromarray(np.asarray(image, dtype=np.uint8)).resize((TILE_PX, TILE_PX), Image.NEAREST)


def trial_video(method: str, checkpoint: str | Path, object_name: str, path: str | Path, env_meta: dict,
                seed: int = 0, objects_file: Sequence[str] = (), ycb_root: str | None = None, max_steps: int = 40) -> Path:
    """GIF of one positioning trial: camera view | reconstruction | top view, per control step."""
    from PIL import Image

    world_model = load_world_model(checkpoint)
    # The trial env, plus a bird's-eye camera for the third tile.
    kwargs = env_meta["env_kwargs"]
    env = make_env(env_meta, object=object_name, objects_file=list(objects_file) or None, ycb_root=ycb_root, seed=seed,
                   camera_names=[*kwargs["camera_names"], "birdview"], camera_heights=[*kwargs["camera_heights"], 128],
                   camera_widths=[*kwargs["camera_widths"], 128], ignore_done=True)
    core = LatentPController(world_model, object_name, ControllerSettings.kp, ControllerSettings.stop_tolerance)
    policy = CNVAEPolicy(core, name=method)
    obs = env.reset()
    frames = []
    for _ in range(max_steps):
        action = policy(obs)
        image = eye_in_hand_image(obs)
        reconstruction = world_model.decode(policy.last_info["latent"][None], [object_name])[0]
        top = camera_image(obs, "birdview")
        frame = Image.new("RGB", (3 * TILE_PX, TILE_PX))
        for i, tile in enumerate((image, reconstruction, top)):
            frame.paste(_tile(tile), (i * TILE_PX, 0))
        frames.append(frame)
        if policy.done(obs):
            break
        obs, _, _, _ = env.step(action)
    env.close()
    with atomic_path(path) as tmp:
        frames[0].save(tmp, format="GIF", save_all=True, append_images=frames[1:], duration=100, loop=0)
    return Path(path)
