"""Table factors from a TOML file: a table colour or a table texture per level, no Python needed.

A factor in a file is named ``path/to/factors.toml:name`` (on ``stress --factors`` and in a
perturbation), the path as given (relative to the working directory). Each table of the file is one
factor, in one of two forms::

    [grey_table]                       # the plain table's colour at levels 1-4 (RGB in [0, 1])
    table_rgb = [[0.40, 0.50, 0.42], [0.45, 0.48, 0.45], [0.45, 0.45, 0.45], [0.60, 0.60, 0.60]]

    [oak]                              # an image on the table, blended over the green by contrast
    table_texture = "oak.png"          # relative to the TOML file; resized to 256 x 256 (one tile per 0.5 m)
    contrast = [0.25, 0.5, 0.75, 1.0]  # levels 1-4, each in [0, 1]

An optional ``description`` says what it is. Both forms change what the camera sees only (group "table").
"""
from __future__ import annotations

import tomllib
from pathlib import Path
from typing import Any

import numpy as np

from cnvae_suite.envs.factor_base import POSITIONING, TABLE_TEXTURE_PX, Factor, Scene
from cnvae_suite.envs.scene import TABLE_GREEN_RGBA
from cnvae_suite.errors import CnvaeError

KEYS = {"table_rgb", "table_texture", "contrast", "description"}


def load_factor(path_text: str, name: str) -> Factor:
    """The factor ``name`` of the TOML file at ``path_text``; a one-line CnvaeError naming what is wrong."""
    path = Path(path_text)
    try:
        tables = tomllib.loads(path.read_text())
    except OSError as exc:
        raise CnvaeError(f"factor file {path} cannot be read ({exc.strerror or exc})") from None
    except tomllib.TOMLDecodeError as exc:
        raise CnvaeError(f"factor file {path} is not valid TOML ({exc})") from None
    if name not in tables or not isinstance(tables[name], dict):
        raise CnvaeError(f"factor file {path} has no table [{name}]; it has: {', '.join(tables) or 'none'}")
    spec = tables[name]
    where = f"factor {path}:{name}"
    unknown = sorted(set(spec) - KEYS)
    if unknown:
        raise CnvaeError(f"{where}: unknown keys {unknown}; allowed: {', '.join(sorted(KEYS))}")
    if ("table_rgb" in spec) == ("table_texture" in spec):
        raise CnvaeError(f"{where} needs exactly one of table_rgb (four colours) or table_texture (an image file)")
    description = str(spec.get("description", ""))
    full_name = f"{path_text}:{name}"
    if "table_rgb" in spec:
        colours = _four(spec["table_rgb"], where, "table_rgb", shape=(3,))
        return Factor(full_name, "table", (0.0, 1.0, 2.0, 3.0, 4.0), "level", description or "table colour per level",
                      tasks=(POSITIONING,), on_reset=_colour_hook(colours))
    contrast = _four(spec.get("contrast", [0.25, 0.5, 0.75, 1.0]), where, "contrast", shape=())
    image = _texture_pixels(path.parent / str(spec["table_texture"]), where)
    return Factor(full_name, "table", (0.0, *[float(c) for c in contrast]), "contrast",
                  description or f"table texture {spec['table_texture']} blended over the green",
                  tasks=(POSITIONING,), model="table_texture", on_reset=_texture_hook(image))


def _four(value: Any, where: str, key: str, shape: tuple[int, ...]) -> np.ndarray:
    """Four values in [0, 1] (levels 1-4), each of `shape`."""
    try:
        array = np.asarray(value, dtype=float)
    except (TypeError, ValueError):
        array = None
    if array is None or array.shape != (4, *shape) or not np.all((array >= 0.0) & (array <= 1.0)):
        what = "four [r, g, b] colours" if shape else "four numbers"
        raise CnvaeError(f"{where}: {key} = {value!r} must be {what} in [0, 1] (levels 1-4)")
    return array


def _texture_pixels(path: Path, where: str) -> np.ndarray:
    from PIL import Image, UnidentifiedImageError

    try:
        with Image.open(path) as image:
            resized = image.convert("RGB").resize((TABLE_TEXTURE_PX, TABLE_TEXTURE_PX), Image.BILINEAR)
    except (OSError, UnidentifiedImageError) as exc:
        raise CnvaeError(f"{where}: table_texture {path} is not a readable image ({exc})") from None
    return np.asarray(resized, dtype=float) / 255.0


def _colour_hook(colours: np.ndarray):
    def on_reset(scene: Scene, level: float, rng: np.random.Generator) -> None:
        scene.set_table_rgb(colours[int(level) - 1])

    return on_reset


def _texture_hook(image: np.ndarray):
    green = np.asarray(TABLE_GREEN_RGBA[:3], float)

    def on_reset(scene: Scene, contrast: float, rng: np.random.Generator) -> None:
        rgb = (1.0 - contrast) * green + contrast * image
        scene.set_table_texture(np.clip(np.rint(rgb * 255), 0, 255).astype(np.uint8))

    return on_reset
