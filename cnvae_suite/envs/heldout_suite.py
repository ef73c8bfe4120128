"""The held-out test suite: 14 perturbation factors designed apart from every training recipe.

The development suite (envs/perturbations.py, ``FACTORS``) is what the robust recipes were built
and judged against; this suite is what the leaderboard's headline reports. Nothing in training
imports this module (tests/test_heldout_suite.py checks it), and where a factor shares a parameter
with a training augmentation (``SHARED_PARAMETERS``) its values lie outside that augmentation's range.

Every factor has one strength parameter ``s``; its magnitudes at levels 1-4 are set so that the image
distance between the clean and the perturbed start frame is about ``TARGET_DISTANCE`` at that level,
so a level means about the same strength across factors. Image distance: the larger of the mean
absolute difference (grey levels of 255, 64x64 eye-in-hand frame) over the whole frame and over the
object's neighbourhood, so a change confined to the object (camouflage, blur) counts like one over
the table. ``benchmarks/heldout_levels.py`` finds the magnitudes (the distance over a grid of ``s``
on a fixed set of starts, interpolated) and measures the distance each level reaches
(``results/heldout_levels.md``); where a target lies beyond a factor's ``s`` range (S_RANGE), its
levels are spread evenly toward the range's end, and the table shows the distance they reach.

The factors draw their directions, colours, patterns and placements from the episode's generator
(envs.perturbations.episode_rng), seeded by the stress run's own ``--seed``; the level only scales ``s``.
"""
from __future__ import annotations

import colorsys
from collections.abc import Mapping

import numpy as np

from cnvae_suite.envs import factor_base as fb
from cnvae_suite.envs.scene import TABLE_GREEN_RGBA

TARGET_DISTANCE = (0.0, 4.0, 10.0, 25.0, 60.0)  # grey levels at levels 0..4
TEXTURE_CONTRAST_FLOOR = 0.35  # above the cell recipe's blotch strengths (world_model.augment): no texture as faint
GREY_SATURATION = 0.25  # a table colour at most this saturated is grey, which no recipe draws from the green
GREEN = np.asarray(TABLE_GREEN_RGBA[:3], dtype=float)

# Table colours over the colour space (RGB in [0, 1]): greys, desaturated, dark and bright, and colours
# near the objects' (yellow mustard, red, blue, brown, white, orange, purple, cyan).
PALETTE = np.array([
    (0.45, 0.45, 0.45), (0.2, 0.2, 0.2), (0.75, 0.75, 0.75), (0.95, 0.95, 0.92), (0.5, 0.55, 0.5),
    (0.85, 0.7, 0.15), (0.7, 0.12, 0.1), (0.15, 0.25, 0.7), (0.45, 0.3, 0.18), (0.9, 0.5, 0.15),
    (0.45, 0.2, 0.55), (0.2, 0.65, 0.7), (0.08, 0.12, 0.08), (0.6, 0.75, 0.35),
])


def hue_turn_deg(rgb: np.ndarray, reference: np.ndarray = GREEN) -> float:
    """Hue difference (deg, 0-180) between two RGB colours."""
    a, b = colorsys.rgb_to_hsv(*reference)[0], colorsys.rgb_to_hsv(*rgb)[0]
    turn = abs(a - b) * 360.0
    return min(turn, 360.0 - turn)


def saturation(rgb: np.ndarray) -> float:
    return colorsys.rgb_to_hsv(*np.asarray(rgb, float))[1]


def outside_augmentation(rgb: np.ndarray, hue_deg: float, gain_range: tuple[float, float]) -> bool:
    """Whether no recipe that turns the hue by up to ``hue_deg`` and scales channels within ``gain_range``
    reaches this table colour from the green: another hue (beyond twice the turn), grey, or a channel out of reach."""
    ratios = np.asarray(rgb, float) / GREEN
    return (hue_turn_deg(rgb) >= 2 * hue_deg or saturation(rgb) <= GREY_SATURATION
            or bool(np.any((ratios < gain_range[0]) | (ratios > gain_range[1]))))


# ---- table -----------------------------------------------------------------------------------------------
def _table_grey(scene: fb.Scene, s: float, rng: np.random.Generator) -> None:
    grey = rng.uniform(0.25, 0.65)
    scene.set_table_rgb((1.0 - s) * GREEN + s * np.full(3, grey))


def _table_palette(scene: fb.Scene, s: float, rng: np.random.Generator) -> None:
    target = PALETTE[rng.integers(len(PALETTE))]
    scene.set_table_rgb((1.0 - s) * GREEN + s * target)


def _texture(weight: np.ndarray, second: np.ndarray, contrast: float) -> np.ndarray:
    """Table texture pixels: the green blended toward ``second`` (one RGB, or one per texel) by ``contrast * weight``
    (weight in [0, 1])."""
    w = (contrast * weight)[..., None]
    rgb = (1.0 - w) * GREEN + w * np.asarray(second, float)
    return np.clip(np.rint(rgb * 255), 0, 255).astype(np.uint8)


def _texel_grid() -> tuple[np.ndarray, np.ndarray]:
    axis = np.arange(fb.TABLE_TEXTURE_PX) / fb.TABLE_TEXTURE_PX
    return np.meshgrid(axis, axis, indexing="ij")


def _table_wood(scene: fb.Scene, s: float, rng: np.random.Generator) -> None:
    # Rings about a centre off the tile, their radius disturbed by smooth noise: grain lines a few mm apart.
    y, x = _texel_grid()
    centre = rng.uniform(-1.0, 2.0, 2)
    radius = np.sqrt((x - centre[0]) ** 2 + 0.15 * (y - centre[1]) ** 2)
    rings = rng.uniform(18.0, 30.0)
    wobble = fb.smooth_noise(rng, fb.TABLE_TEXTURE_PX, cells=8)
    grain = 0.5 + 0.5 * np.sin(2 * np.pi * (rings * radius + 1.5 * wobble))
    light, dark = np.array([0.72, 0.52, 0.32]), np.array([0.42, 0.26, 0.14])
    wood = light * (1 - grain[..., None]) + dark * grain[..., None]
    scene.set_table_texture(_texture(np.ones(grain.shape), wood, _floored(s)))


def _table_checker(scene: fb.Scene, s: float, rng: np.random.Generator) -> None:
    squares = int(rng.choice((4, 8, 16)))  # per tile of 0.5 m: 12.5, 6.3 or 3.1 cm squares
    y, x = _texel_grid()
    weight = ((np.floor(x * squares) + np.floor(y * squares)) % 2).astype(float)
    scene.set_table_texture(_texture(weight, rng.uniform(0.0, 1.0, 3), _floored(s)))


def _table_noise(scene: fb.Scene, s: float, rng: np.random.Generator) -> None:
    # Value noise at three scales (features of about 6 cm, 1.5 cm and 4 mm), equal weights.
    weight = sum(fb.smooth_noise(rng, fb.TABLE_TEXTURE_PX, cells=c) for c in (8, 32, 128)) / 3.0
    weight = (weight - weight.min()) / max(weight.max() - weight.min(), 1e-9)
    scene.set_table_texture(_texture(weight, rng.uniform(0.0, 1.0, 3), _floored(s)))


def _floored(s: float) -> float:
    """A texture's contrast: never below TEXTURE_CONTRAST_FLOOR (the recipes' blotches stay under it)."""
    return float(np.clip(s, TEXTURE_CONTRAST_FLOOR, 1.0))


def _glossy_table(scene: fb.Scene, s: float, rng: np.random.Generator) -> None:
    material = scene.material_id(fb.TABLE_MATERIAL)
    for array in (scene.model.mat_specular, scene.model.mat_shininess, scene.model.mat_reflectance):
        scene.remember(array, material)
    scene.model.mat_specular[material] = s
    scene.model.mat_shininess[material] = s
    scene.model.mat_reflectance[material] = 0.6 * s


# ---- object and distractor -------------------------------------------------------------------------------
def _camouflage(scene: fb.Scene, s: float, rng: np.random.Generator) -> None:
    table = np.asarray(scene.model.mat_rgba[scene.material_id(fb.TABLE_MATERIAL), :3], float)
    scene.recolour(scene.env.object_model.visual_geoms, lambda rgb: (1.0 - s) * rgb + s * table)


def _twin_colour_distractor(scene: fb.Scene, fraction: float, rng: np.random.Generator) -> None:
    distractor = scene.distractor
    target = scene.mean_colour(scene.env.object_model.visual_geoms)
    own = np.maximum(scene.mean_colour(distractor.visual_geoms), 1e-3)
    gains = target / own  # the distractor's texture keeps its pattern, its mean colour becomes the target's
    scene.recolour(distractor.visual_geoms, lambda rgb: rgb * gains)
    scene.place_distractor(fraction, rng)


# ---- light -----------------------------------------------------------------------------------------------
def _hard_shadows(scene: fb.Scene, s: float, rng: np.random.Generator) -> None:
    # The light swung low (up to 55 deg from overhead) toward a drawn side, the headlight's fill dimmed:
    # the object casts a sharp shadow across the table.
    model = scene.model
    azimuth = rng.uniform(0.0, 2 * np.pi)
    scene.remember(model.light_dir)
    tilt = np.deg2rad(55.0) * s
    for light in range(model.nlight):
        model.light_dir[light] = [np.sin(tilt) * np.cos(azimuth), np.sin(tilt) * np.sin(azimuth), -np.cos(tilt)]
    headlight = model.vis.headlight
    for array in (headlight.diffuse, headlight.ambient):
        scene.remember(array)
        array[...] = array * (1.0 - 0.7 * s)


# ---- image -----------------------------------------------------------------------------------------------
def _radius(shape: tuple[int, ...]) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Pixel offsets (dy, dx) from the image centre and their radius over the corner's."""
    h, w = shape[:2]
    dy, dx = np.meshgrid(np.arange(h) - (h - 1) / 2, np.arange(w) - (w - 1) / 2, indexing="ij")
    return dy, dx, np.sqrt(dy ** 2 + dx ** 2) / np.sqrt(((h - 1) / 2) ** 2 + ((w - 1) / 2) ** 2)


def _vignetting(image: np.ndarray, s: float, rng: np.random.Generator) -> np.ndarray:
    _, _, r = _radius(image.shape)
    gain = 1.0 - s * r ** 2
    return np.clip(np.rint(image * gain[..., None]), 0, 255).astype(np.uint8)


def _sample(channel: np.ndarray, y: np.ndarray, x: np.ndarray) -> np.ndarray:
    """Bilinear sample of one channel at float pixel coordinates, edges clamped."""
    h, w = channel.shape
    y, x = np.clip(y, 0, h - 1), np.clip(x, 0, w - 1)
    y0, x0 = np.floor(y).astype(int), np.floor(x).astype(int)
    y1, x1 = np.minimum(y0 + 1, h - 1), np.minimum(x0 + 1, w - 1)
    fy, fx = y - y0, x - x0
    top = channel[y0, x0] * (1 - fx) + channel[y0, x1] * fx
    bottom = channel[y1, x0] * (1 - fx) + channel[y1, x1] * fx
    return top * (1 - fy) + bottom * fy


def _chromatic_aberration(image: np.ndarray, shift_px: float, rng: np.random.Generator) -> np.ndarray:
    # Lateral colour: red magnified, blue shrunk about the centre, by shift_px at the corners.
    dy, dx, _ = _radius(image.shape)
    corner = np.sqrt(dy.max() ** 2 + dx.max() ** 2)
    h, w = image.shape[:2]
    out = image.astype(np.float32)
    for channel, sign in ((0, 1.0), (2, -1.0)):
        scale = 1.0 / (1.0 + sign * shift_px / corner)
        out[..., channel] = _sample(out[..., channel], (h - 1) / 2 + dy * scale, (w - 1) / 2 + dx * scale)
    return np.clip(np.rint(out), 0, 255).astype(np.uint8)


def _motion_blur(image: np.ndarray, length_px: float, rng: np.random.Generator) -> np.ndarray:
    # A straight streak of this length along a direction drawn once per episode.
    angle = episode_draws(rng).uniform(0.0, np.pi)
    taps = max(2, int(np.ceil(length_px)) + 1)
    offsets = np.linspace(-length_px / 2, length_px / 2, taps)
    h, w = image.shape[:2]
    y, x = np.meshgrid(np.arange(h, dtype=float), np.arange(w, dtype=float), indexing="ij")
    out = np.zeros(image.shape, np.float32)
    pixels = image.astype(np.float32)
    for t in offsets:
        sy, sx = y + t * np.sin(angle), x + t * np.cos(angle)
        for c in range(image.shape[2]):
            out[..., c] += _sample(pixels[..., c], sy, sx)
    return np.clip(np.rint(out / len(offsets)), 0, 255).astype(np.uint8)


def _occlusion(image: np.ndarray, fraction: float, rng: np.random.Generator) -> np.ndarray:
    # A dark band (a cable, a finger, dirt on the lens) over this share of the view from a drawn edge;
    # it never reaches the image centre, where the object sits at the goal.
    draws = episode_draws(rng)
    side, shade = int(draws.integers(4)), draws.uniform(0.05, 0.3, 3)
    h, w = image.shape[:2]
    depth = int(round(min(fraction, 0.45) * (h if side < 2 else w)))
    out = image.copy()
    if depth > 0:
        band = (slice(0, depth), slice(None)) if side == 0 else (slice(h - depth, h), slice(None)) if side == 1 \
            else (slice(None), slice(0, depth)) if side == 2 else (slice(None), slice(w - depth, w))
        out[band] = np.rint(shade * 255).astype(np.uint8)
    return out


def _jpeg_resize(image: np.ndarray, s: float, rng: np.random.Generator) -> np.ndarray:
    # A streaming camera's pipeline: downscaled, JPEG-coded, upscaled back (quality 90 -> 20, scale 1 -> 0.25).
    from PIL import Image

    h, w = image.shape[:2]
    scale = 1.0 - 0.75 * s
    small = Image.fromarray(image).resize((max(4, round(w * scale)), max(4, round(h * scale))), Image.BILINEAR)
    coded = fb.jpeg_roundtrip(np.asarray(small), int(round(90 - 70 * s)))
    return np.asarray(Image.fromarray(coded).resize((w, h), Image.BILINEAR), dtype=np.uint8)


def episode_draws(rng: np.random.Generator) -> np.random.Generator:
    """A generator that gives the same draws at every render of an episode: a child of the episode
    generator's seed (its own stream is left alone)."""
    seed = rng.bit_generator.seed_seq
    return np.random.default_rng(np.random.SeedSequence(seed.entropy, spawn_key=(*seed.spawn_key, 7919)))


# ---- the suite ---------------------------------------------------------------------------------------------
# Magnitudes at levels 0..4, from `python benchmarks/heldout_levels.py --calibrate` (levels 1-4 at about TARGET_DISTANCE).
MAGNITUDES: Mapping[str, tuple[float, float, float, float, float]] = {
    "table_grey": (0.0, 0.061, 0.153, 0.383, 0.916),
    "table_palette": (0.0, 0.045, 0.112, 0.28, 0.672),
    "table_wood": (0.0, 0.35, 0.369, 0.389, 1.0),
    "table_checker": (0.0, 0.35, 0.429, 0.508, 1.0),
    "table_noise": (0.0, 0.35, 0.499, 0.648, 1.0),
    "glossy_table": (0.0, 0.041, 0.103, 0.467, 1.0),
    "camouflage": (0.0, 0.138, 0.331, 0.59, 0.85),
    "twin_colour_distractor": (0.0, 0.77, 0.847, 0.923, 1.0),
    "hard_shadows": (0.0, 0.05, 0.26, 0.582, 1.0),
    "vignetting": (0.0, 0.124, 0.31, 0.774, 1.0),
    "chromatic_aberration": (0.0, 2.28, 7.95, 11.97, 16.0),
    "motion_blur": (0.0, 1.5, 4.75, 8.37, 12.0),
    "occlusion": (0.0, 0.067, 0.177, 0.404, 0.45),
    "jpeg_resize": (0.0, 0.05, 0.091, 0.445, 0.8),
}
S_RANGE: Mapping[str, tuple[float, float]] = {  # what the calibration may choose from, per factor
    "table_grey": (0.0, 1.0), "table_palette": (0.0, 1.0), "table_wood": (TEXTURE_CONTRAST_FLOOR, 1.0),
    "table_checker": (TEXTURE_CONTRAST_FLOOR, 1.0), "table_noise": (TEXTURE_CONTRAST_FLOOR, 1.0),
    "glossy_table": (0.0, 1.0), "camouflage": (0.0, 0.85), "twin_colour_distractor": (0.0, 1.0),
    "hard_shadows": (0.05, 1.0), "vignetting": (0.0, 1.0), "chromatic_aberration": (0.0, 16.0),
    "motion_blur": (0.0, 12.0), "occlusion": (0.0, 0.45), "jpeg_resize": (0.05, 0.8),
}


def _factor(name: str, group: str, unit: str, description: str, *, on_reset=None, on_image=None,
            model: str = "base") -> fb.Factor:
    return fb.Factor(name, group, MAGNITUDES[name], unit, description, tasks=(fb.POSITIONING,), model=model,
                     on_reset=on_reset, on_image=on_image)


FACTORS: dict[str, fb.Factor] = {f.name: f for f in (
    _factor("table_grey", "table", "fraction", "plain table blended toward a drawn grey (0.25-0.65)",
            on_reset=_table_grey),
    _factor("table_palette", "table", "fraction",
            "plain table blended toward a drawn colour of PALETTE (greys, dark, bright, the objects' colours)",
            on_reset=_table_palette),
    _factor("table_wood", "table", "contrast", "procedural wood grain on the table", on_reset=_table_wood,
            model="table_texture"),
    _factor("table_checker", "table", "contrast", "checker of drawn colour and square size (3-13 cm)",
            on_reset=_table_checker, model="table_texture"),
    _factor("table_noise", "table", "contrast", "value noise at three scales (4 mm to 6 cm) toward a drawn colour",
            on_reset=_table_noise, model="table_texture"),
    _factor("glossy_table", "table", "specular", "table specular, shiny and reflective (reflectance 0.6 x this)",
            on_reset=_glossy_table),
    _factor("camouflage", "object_appearance", "fraction", "target's colours blended toward the table's",
            on_reset=_camouflage),
    _factor("twin_colour_distractor", "distractor", "fraction in view",
            "a second object recoloured to the target's mean colour, this fraction of it in the start image",
            on_reset=_twin_colour_distractor, model="distractor"),
    _factor("hard_shadows", "lighting", "fraction",
            "light swung up to 55 deg from overhead (drawn side), shadows on, headlight fill dimmed by 70% x this",
            on_reset=_hard_shadows, model="shadows"),
    _factor("vignetting", "image", "corner loss", "brightness falling off as radius squared to 1 - this at the corners",
            on_image=_vignetting),
    _factor("chromatic_aberration", "image", "px", "red magnified and blue shrunk by this at the corners",
            on_image=_chromatic_aberration),
    _factor("motion_blur", "image", "px", "a streak of this length along a drawn direction", on_image=_motion_blur),
    _factor("occlusion", "image", "fraction", "a dark band over this share of the view from a drawn edge",
            on_image=_occlusion),
    _factor("jpeg_resize", "image", "fraction", "downscaled (to 1 - 0.75 x this), JPEG at 90 - 70 x this, upscaled",
            on_image=_jpeg_resize),
)}
FACTOR_NAMES = tuple(FACTORS)

# Where a test factor shares a parameter with a training augmentation (world_model.augment), its values:
# tests/test_heldout_suite.py checks each lies outside the augmentation's range.
SHARED_PARAMETERS = {
    "BLOTCH_STRENGTH": [_floored(m) for name in ("table_wood", "table_checker", "table_noise")
                        for m in MAGNITUDES[name][1:]],  # texture contrast vs the blotches' blend strength
    "HUE_DEG": PALETTE,  # table colours vs the hue turn (with BRIGHTNESS x CHANNEL_GAIN)
}
