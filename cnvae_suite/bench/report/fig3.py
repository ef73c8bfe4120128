"""Fig. 3 of the paper: decode a latent grid under each condition and colour each cell by object.

Decode a grid over the latent range under each condition (and with none for the NewtonianVAE), and
colour each cell by which object the reconstruction shows: its pixels that differ from the static
background each vote for the object owning the nearest colour prototype (prototypes fitted at
training time from the model's reconstructions of each object's frames), or "none" if too few
pixels vote.
"""
from __future__ import annotations

import os
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from cnvae_suite.errors import CnvaeError
from cnvae_suite.io_utils import write_png_atomic

if TYPE_CHECKING:
    from cnvae_suite.world_model.checkpoint import WorldModel

# Fig. 3's colours: object (1) red, object (2) yellow, no object black; more objects follow tab10.
OBJECT_COLOURS = ["#d62728", "#ffd700", "#1f77b4", "#2ca02c", "#9467bd", "#8c564b", "#e377c2", "#17becf", "#ff7f0e", "#bcbd22"]
NONE_COLOUR = "#000000"


def classify_objects(
    images: np.ndarray,
    background: np.ndarray,
    colours: dict[str, np.ndarray],
    object_areas: dict[str, float] | None = None,
    pixel_threshold: float = 30.0,
    min_area_fraction: float = 0.2,
) -> np.ndarray:
    """Index into `colours` of the object each (N, H, W, 3) uint8 image shows, -1 for none.

    `colours[name]` is one RGB colour (3,) or several prototypes (P, 3) of that object. A pixel
    votes for the object owning its nearest prototype if it differs from the background by more
    than `pixel_threshold` and is nearer to that prototype than to the background there (so
    blurred fingers or table shading vote for nothing). The object with most votes wins if it has
    at least `min_area_fraction` of its typical area (`object_areas`, pixels; default 0.25 % of
    the image).
    """
    prototypes, owners = [], []
    for k, name in enumerate(colours):
        values = np.atleast_2d(np.asarray(colours[name], dtype=np.float32))
        prototypes.append(values)
        owners += [k] * len(values)
    reference = np.nan_to_num(np.concatenate(prototypes), nan=1e6)
    owners = np.array(owners)
    pixels = images.astype(np.float32)
    to_background = np.linalg.norm(pixels - background.astype(np.float32)[None], axis=-1)
    flat = pixels.reshape(-1, 3)
    # squared distances as one matrix product: (N*H*W, P) without an (N, H, W, P, 3) temporary
    squared = (flat * flat).sum(1, keepdims=True) - 2.0 * flat @ reference.T + (reference * reference).sum(1)
    nearest_prototype = squared.argmin(1)
    to_nearest = np.sqrt(np.maximum(squared[np.arange(len(flat)), nearest_prototype], 0.0)).reshape(to_background.shape)
    nearest = owners[nearest_prototype].reshape(to_background.shape)
    votes = (to_background > pixel_threshold) & (to_nearest < to_background)
    counts = np.stack([(votes & (nearest == k)).sum((1, 2)) for k in range(len(colours))], axis=1)
    default_area = 0.0025 * images.shape[1] * images.shape[2]
    needed = np.array([min_area_fraction * (object_areas or {}).get(name, default_area / min_area_fraction) for name in colours])
    winner = counts.argmax(1)
    return np.where(counts[np.arange(len(images)), winner] >= np.maximum(needed[winner], 1.0), winner, -1)


def traversal_grid(model: "WorldModel", object_name: str | None, grid_size: int, margin: float = 0.05) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(latent axis-0 values (G,), axis-1 values (G,), decoded images (G, G, H, W, 3)) under one condition.

    The grid spans the 1-99 % range of the training encodings widened by `margin` per side (far
    outside it the decoder only extrapolates); latent axes beyond the first two stay at the middle
    of their range.
    """
    low, high = model.latent_range[:, 0], model.latent_range[:, 1]
    span = np.maximum(high - low, 1e-6)
    low, high = low - margin * span, high + margin * span
    axis0, axis1 = np.linspace(low[0], high[0], grid_size), np.linspace(low[1], high[1], grid_size)
    latents = np.tile((low + high) / 2, (grid_size * grid_size, 1)).astype(np.float32)
    grid1, grid0 = np.meshgrid(axis1, axis0, indexing="ij")  # rows: axis 1, columns: axis 0
    latents[:, 0], latents[:, 1] = grid0.ravel(), grid1.ravel()
    images = model.decode(latents, None if object_name is None else object_name)
    return axis0, axis1, images.reshape(grid_size, grid_size, *images.shape[1:])


def traversal_figure(
    model: "WorldModel", path: str | os.PathLike, title: str, grid_size: int = 25, thumbnails: int = 6, columns: int = 5
) -> dict[str, np.ndarray]:
    """Save Fig. 3 for one model as a PNG: a class map per condition side by side (at most
    `columns` per row), each above a mosaic of decoded images from a coarse sub-grid.

    Returns the label grid (G, G; -1 = none) per panel name.
    """
    import matplotlib

    matplotlib.use("Agg")
    from matplotlib import pyplot as plt
    from matplotlib.colors import ListedColormap
    from matplotlib.patches import Patch

    if model.latent_size < 2:
        raise CnvaeError(f"a traversal needs a latent of size >= 2, checkpoint {model.path} has {model.latent_size}")
    model._require_fit()
    panels = [(f"condition {name}", name) for name in model.object_names] if model.is_conditional else [("no condition", None)]
    colours = [OBJECT_COLOURS[i % len(OBJECT_COLOURS)] for i in range(len(model.object_names))]
    palette = ListedColormap([NONE_COLOUR] + colours)
    n_columns = min(len(panels), columns)
    n_rows = -(-len(panels) // n_columns)
    # at least two panels wide so that the title and legend fit a single-panel (NVAE) figure
    figure, axes = plt.subplots(2 * n_rows, n_columns, figsize=(3.2 * max(n_columns, 2), 6.4 * n_rows + 0.6), squeeze=False)
    for ax in axes.ravel():
        ax.set_axis_off()
    labels_by_panel = {}
    for number, (panel, object_name) in enumerate(panels):
        row, column = 2 * (number // n_columns), number % n_columns
        axis0, axis1, images = traversal_grid(model, object_name, grid_size)
        flat = images.reshape(-1, *images.shape[2:])
        labels = np.concatenate([
            classify_objects(flat[start:start + 256], model.background, model.reference_colours, model.object_areas)
            for start in range(0, len(flat), 256)
        ]).reshape(grid_size, grid_size)
        labels_by_panel[panel] = labels
        ax = axes[row, column]
        ax.set_axis_on()
        ax.imshow(labels + 1, cmap=palette, vmin=0, vmax=len(model.object_names), origin="lower",
                  extent=(axis0[0], axis0[-1], axis1[0], axis1[-1]), aspect="auto", interpolation="nearest")
        for name in ([object_name] if object_name else model.object_names):
            goal = model.goal_latents[name]
            ax.plot(goal[0], goal[1], marker="x", color="white", markersize=7)
        ax.set_title(panel, fontsize=9)
        ax.set_xlabel("latent x[0]")
        ax.set_ylabel("latent x[1]")
        # decoded images of a coarse sub-grid, oriented like the class map (top row = largest x[1])
        pick = np.linspace(0, grid_size - 1, thumbnails).round().astype(int)
        mosaic = np.concatenate([np.concatenate(list(images[r, pick]), axis=1) for r in pick[::-1]], axis=0)
        axes[row + 1, column].imshow(mosaic)
    handles = [Patch(color=colour, label=name) for colour, name in zip(colours, model.object_names)]
    handles.append(Patch(color=NONE_COLOUR, label="none"))
    legend_columns = max(1, min(len(handles), int(figure.get_figwidth() / 1.5)))
    figure.legend(handles=handles, loc="lower center", ncol=legend_columns, fontsize=8, frameon=False)
    figure.suptitle(title)
    legend_rows = -(-len(handles) // legend_columns)
    figure.tight_layout(rect=(0, (0.2 + 0.2 * legend_rows) / figure.get_figheight(), 1, 0.97))
    write_png_atomic(figure, path, dpi=110)
    return labels_by_panel


def traversal_figures(models: dict[str, "WorldModel"], out_dir: str | os.PathLike, grid_size: int = 25) -> list[Path]:
    """Fig. 3 for each model: `out_dir`/fig3_traversal_<name>.png."""
    paths = []
    for name, model in models.items():
        path = Path(out_dir) / f"fig3_traversal_{safe_name(name)}.png"
        traversal_figure(model, path, title=f"{name}: objects decoded across the latent space", grid_size=grid_size)
        paths.append(path)
    return paths


def safe_name(name: str) -> str:
    return "".join(c if c.isalnum() or c in "-_" else "_" for c in name)


