"""Procedural objects: seeded families of printed boxes and cylinders, beyond the 10 YCB meshes.

Object `index` of family `seed` is fixed by (seed, index) alone, so the first 10 objects of a
40-object set are the 10 objects of a 10-object set. Each is a box or a cylinder (alternating) of
a graspable size within the YCB objects' range (SIZE_LIMITS_M: the narrow side along x, at most
90 mm, what the 2F-140 closes on; at most 120 mm high, so that most of the start annulus keeps
it fully in the 64x64 eye-in-hand view), with a distinct base colour and a printed texture: a pattern (stripes, checks, dots,
rings or diagonals) in a second colour and a label band carrying the object's number. Colours
are picked by farthest-point sampling in CIELAB from a grid of saturated colours that excludes
the table's greens, so every prefix of the sequence is as spread out as the grid allows and no
object is close to the table in colour. Everything is computed here (numpy, no fonts, no
downloads); the images and meshes are this module's own drawings, free of any licence.

`write_procedural_set(folder, count, seed)` writes an ordinary object spec file (TOML, kind
"mesh": an .obj box or cylinder with texture coordinates and its PNG texture, collision from
the primitive) that every consumer reads through `objects_file`, like a user's own objects;
`procedural_set_file(count, seed)` keeps one in the cache, and `procedural_specs(count, seed)`
returns its ObjectSpecs.
"""
from __future__ import annotations

import colorsys
import math
import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from cnvae_suite.errors import CnvaeError
from cnvae_suite.io_utils import atomic_path, write_text_atomic
from cnvae_suite.objects.assets import cache_root
from cnvae_suite.objects.specs import ObjectSpec, load_object_specs

GENERATOR_VERSION = 1  # bump when an object of a given (seed, index) changes
SPEC_FILE_NAME = "objects.toml"
SHAPES = ("box", "cylinder")
PATTERNS = ("stripes", "checks", "dots", "rings", "diagonals")
TEXTURE_SIZE_PX = 256
CYLINDER_SEGMENTS = 32
MAX_COUNT = 200
# Full sizes (m), within the YCB objects' range: x is the side the gripper closes on. The height
# bounds the view most (the top comes closer to the camera): the largest box, 90 x 120 x 120 mm, is
# fully in view over more of the start annulus than the mustard bottle, sugar box or cracker box
# (docs/history.md; the start sampler keeps only starts in view).
SIZE_LIMITS_M = {
    "box_x": (0.045, 0.09), "box_y": (0.06, 0.12), "box_z": (0.03, 0.12),
    "cylinder_diameter": (0.05, 0.09), "cylinder_height": (0.04, 0.12),
}
DENSITY_KG_M3 = (250.0, 700.0)  # cereal box to full can
TABLE_RGB = (0.18, 0.55, 0.22)  # envs/scene.py TABLE_GREEN_RGBA (objects must not import envs)
GREEN_HUES_DEG = (70.0, 175.0)  # hues left out of the palette: the table is green
MIN_TABLE_DELTA_E = 40.0  # no colour closer than this (CIELAB) to the table
_PALETTE_HUE_STEP_DEG = 6.0
_PALETTE_SATURATIONS = (0.55, 0.8, 1.0)
_PALETTE_VALUES = (0.5, 0.72, 0.95)
# 3x5 bitmap digits for the label (rows top to bottom)
_DIGITS = {
    "0": ("111", "101", "101", "101", "111"), "1": ("010", "110", "010", "010", "111"),
    "2": ("111", "001", "111", "100", "111"), "3": ("111", "001", "111", "001", "111"),
    "4": ("101", "101", "111", "001", "001"), "5": ("111", "100", "111", "001", "111"),
    "6": ("111", "100", "111", "101", "111"), "7": ("111", "001", "010", "010", "010"),
    "8": ("111", "101", "111", "101", "111"), "9": ("111", "101", "111", "001", "111"),
}


@dataclass(frozen=True)
class ProceduralObject:
    """One generated object: half sizes (MuJoCo's: box [hx, hy, hz], cylinder [radius, half height]),
    colours as RGB in [0, 1], mass in kg."""

    name: str
    seed: int
    index: int
    shape: str  # box | cylinder
    size_m: tuple[float, ...]
    base_rgb: tuple[float, float, float]
    pattern: str
    pattern_rgb: tuple[float, float, float]
    label_rgb: tuple[float, float, float]
    mass_kg: float

    @property
    def display_name(self) -> str:
        return f"Procedural {self.shape} {self.index} (seed {self.seed})"

    @property
    def height_m(self) -> float:
        return 2.0 * self.size_m[-1]


def object_name(seed: int, index: int) -> str:
    """The spec name of object `index` of family `seed`, e.g. proc0_007."""
    return f"proc{seed}_{index:03d}"


def procedural_objects(count: int, seed: int) -> list[ProceduralObject]:
    """The first `count` objects of family `seed` (object i does not depend on `count`)."""
    count, seed = _check_count(count), _check_seed(seed)
    colours = palette(count, seed)
    return [_make_object(seed, index, colours[index]) for index in range(count)]


def _make_object(seed: int, index: int, base_rgb: tuple[float, float, float]) -> ProceduralObject:
    rng = np.random.default_rng([GENERATOR_VERSION, seed, index])
    shape = SHAPES[(index + seed) % 2]  # both families in every set of two or more
    lim = SIZE_LIMITS_M
    if shape == "box":
        x = rng.uniform(*lim["box_x"])
        y = rng.uniform(max(x, lim["box_y"][0]), lim["box_y"][1])  # the narrow side along x
        size = (x / 2, y / 2, rng.uniform(*lim["box_z"]) / 2)
        volume = x * y * 2 * size[2]
    else:
        size = (rng.uniform(*lim["cylinder_diameter"]) / 2, rng.uniform(*lim["cylinder_height"]) / 2)
        volume = math.pi * size[0] ** 2 * 2 * size[1]
    pattern = PATTERNS[int(rng.integers(len(PATTERNS)))]
    h, s, v = colorsys.rgb_to_hsv(*base_rgb)
    # the print: darker on light bases, lighter on dark ones, so it shows at 64x64
    pattern_rgb = colorsys.hsv_to_rgb((h + rng.uniform(-0.08, 0.08)) % 1.0, s * 0.6, 0.25 if v > 0.6 else 0.95)
    label_rgb = (0.95, 0.94, 0.9) if rng.random() < 0.5 else (0.1, 0.1, 0.12)
    return ProceduralObject(
        name=object_name(seed, index), seed=seed, index=index, shape=shape,
        size_m=tuple(round(float(s_), 4) for s_ in size), base_rgb=_rounded(base_rgb), pattern=pattern,
        pattern_rgb=_rounded(pattern_rgb), label_rgb=label_rgb,
        mass_kg=round(float(volume * rng.uniform(*DENSITY_KG_M3)), 3),
    )


def _rounded(rgb) -> tuple[float, float, float]:
    return tuple(round(float(c), 4) for c in rgb)


# ---- colours


def palette(count: int, seed: int) -> list[tuple[float, float, float]]:
    """`count` distinct RGB colours: farthest-point sampling (CIELAB) over the non-green grid.

    The table's colour counts as already taken, so colours keep away from it. The first colour
    and the grid's hue offset come from the seed; every prefix of the list is the shorter list.
    """
    rng = np.random.default_rng([GENERATOR_VERSION, seed, 10**6])
    candidates = _palette_grid(hue_offset_deg=rng.uniform(0.0, _PALETTE_HUE_STEP_DEG))
    if count > len(candidates):
        raise CnvaeError(f"a procedural set holds at most {len(candidates)} distinct colours, asked for {count}")
    lab = rgb_to_lab(candidates)
    nearest = np.linalg.norm(lab - rgb_to_lab(np.array([TABLE_RGB]))[0], axis=1)
    keep = nearest >= MIN_TABLE_DELTA_E
    candidates, lab, nearest = candidates[keep], lab[keep], nearest[keep]
    chosen = [int(rng.integers(len(candidates)))]
    nearest = np.minimum(nearest, np.linalg.norm(lab - lab[chosen[0]], axis=1))
    while len(chosen) < count:
        pick = int(np.argmax(nearest))  # first of equals: deterministic
        chosen.append(pick)
        nearest = np.minimum(nearest, np.linalg.norm(lab - lab[pick], axis=1))
    return [tuple(float(c) for c in candidates[i]) for i in chosen]


def _palette_grid(hue_offset_deg: float) -> np.ndarray:
    """(n, 3) RGB candidates: every hue outside GREEN_HUES_DEG, three saturations, three values."""
    rows = []
    for hue in np.arange(hue_offset_deg, 360.0, _PALETTE_HUE_STEP_DEG):
        if GREEN_HUES_DEG[0] <= hue <= GREEN_HUES_DEG[1]:
            continue
        for s in _PALETTE_SATURATIONS:
            for v in _PALETTE_VALUES:
                rows.append(colorsys.hsv_to_rgb(hue / 360.0, s, v))
    return np.array(rows)


def rgb_to_lab(rgb: np.ndarray) -> np.ndarray:
    """sRGB in [0, 1] (..., 3) -> CIELAB (D65), where a distance of about 2.3 is just noticeable."""
    rgb = np.asarray(rgb, dtype=np.float64)
    linear = np.where(rgb <= 0.04045, rgb / 12.92, ((rgb + 0.055) / 1.055) ** 2.4)
    xyz = linear @ np.array([[0.4124, 0.3576, 0.1805], [0.2126, 0.7152, 0.0722], [0.0193, 0.1192, 0.9505]]).T
    xyz = xyz / np.array([0.95047, 1.0, 1.08883])
    f = np.where(xyz > (6 / 29) ** 3, np.cbrt(xyz), xyz / (3 * (6 / 29) ** 2) + 4 / 29)
    return np.stack([116 * f[..., 1] - 16, 500 * (f[..., 0] - f[..., 1]), 200 * (f[..., 1] - f[..., 2])], axis=-1)


# ---- textures


def texture_image(obj: ProceduralObject, size_px: int = TEXTURE_SIZE_PX) -> np.ndarray:
    """The printed surface, (size, size, 3) uint8: the base colour, the pattern, a numbered label band."""
    rng = np.random.default_rng([GENERATOR_VERSION, obj.seed, obj.index, 1])
    v, u = np.mgrid[0:size_px, 0:size_px] / size_px  # rows, columns in [0, 1)
    periods = float(rng.integers(3, 7))
    if obj.pattern == "stripes":
        mask = (np.floor((u if rng.random() < 0.5 else v) * periods * 2) % 2) == 1
    elif obj.pattern == "checks":
        mask = (np.floor(u * periods) + np.floor(v * periods)) % 2 == 1
    elif obj.pattern == "dots":
        cu, cv = (u * periods) % 1.0 - 0.5, (v * periods) % 1.0 - 0.5
        mask = np.hypot(cu, cv) < rng.uniform(0.2, 0.35)
    elif obj.pattern == "rings":
        mask = np.floor(np.hypot(u - 0.5, v - 0.5) * periods * 4) % 2 == 1
    else:  # diagonals
        mask = np.floor((u + v) * periods * 2) % 2 == 1
    image = np.where(mask[..., None], np.array(obj.pattern_rgb), np.array(obj.base_rgb))
    band_low, band_high = 0.38, 0.62  # the label: a band across the middle with the number
    image[(v >= band_low) & (v < band_high)] = obj.label_rgb
    text = str(obj.index)
    glyph = np.concatenate([np.array([[c == "1" for c in row] for row in _DIGITS[d]]) for d in text], axis=1)
    glyph = np.insert(glyph, [3 * (i + 1) for i in range(len(text) - 1)], False, axis=1)  # one-column gaps
    cell = max(1, int((band_high - band_low) * size_px * 0.7) // 5)
    big = np.kron(glyph, np.ones((cell, cell), dtype=bool))
    top = int((band_low + band_high) / 2 * size_px) - big.shape[0] // 2
    left = size_px // 2 - big.shape[1] // 2
    ink = (0.1, 0.1, 0.12) if sum(obj.label_rgb) > 1.5 else (0.95, 0.94, 0.9)
    region = image[top:top + big.shape[0], left:left + big.shape[1]]
    region[big[:region.shape[0], :region.shape[1]]] = ink
    return np.clip(np.round(image * 255.0), 0, 255).astype(np.uint8)


# ---- meshes


def mesh_obj_text(obj: ProceduralObject) -> str:
    """A Wavefront .obj of the object, bottom centre at the origin, each face mapping the texture.

    Faces have their own vertices, so shading stays flat across edges; the top (what the camera
    sees) shows the whole texture upright.
    """
    lines = [f"# {obj.display_name}: cnvae-suite procedural object, generator version {GENERATOR_VERSION}"]
    vertex_count = 0

    def face(corners, uvs):
        nonlocal vertex_count
        for (x, y, z), (s, t) in zip(corners, uvs):
            lines.append(f"v {x:.6f} {y:.6f} {z:.6f}")
            lines.append(f"vt {s:.6f} {t:.6f}")
        ids = [vertex_count + i + 1 for i in range(len(corners))]
        lines.append("f " + " ".join(f"{i}/{i}" for i in ids))
        vertex_count += len(corners)

    if obj.shape == "box":
        hx, hy, hz = obj.size_m
        z0, z1 = 0.0, 2 * hz
        quad = [(0, 0), (1, 0), (1, 1), (0, 1)]
        face([(-hx, -hy, z1), (hx, -hy, z1), (hx, hy, z1), (-hx, hy, z1)], quad)  # top
        face([(-hx, hy, z0), (hx, hy, z0), (hx, -hy, z0), (-hx, -hy, z0)], quad)  # bottom
        face([(-hx, -hy, z0), (hx, -hy, z0), (hx, -hy, z1), (-hx, -hy, z1)], quad)  # -y
        face([(hx, hy, z0), (-hx, hy, z0), (-hx, hy, z1), (hx, hy, z1)], quad)  # +y
        face([(hx, -hy, z0), (hx, hy, z0), (hx, hy, z1), (hx, -hy, z1)], quad)  # +x
        face([(-hx, hy, z0), (-hx, -hy, z0), (-hx, -hy, z1), (-hx, hy, z1)], quad)  # -x
    else:
        radius, half_height = obj.size_m
        z1 = 2 * half_height
        angles = np.linspace(0.0, 2 * math.pi, CYLINDER_SEGMENTS + 1)
        ring = [(radius * math.cos(a), radius * math.sin(a)) for a in angles]
        for j in range(CYLINDER_SEGMENTS):  # the side: the texture wraps once around
            (xa, ya), (xb, yb) = ring[j], ring[j + 1]
            sa, sb = j / CYLINDER_SEGMENTS, (j + 1) / CYLINDER_SEGMENTS
            face([(xa, ya, 0.0), (xb, yb, 0.0), (xb, yb, z1), (xa, ya, z1)], [(sa, 0), (sb, 0), (sb, 1), (sa, 1)])
        disc = [(0.5 + 0.5 * x / radius, 0.5 + 0.5 * y / radius) for x, y in ring[:-1]]
        face([(x, y, z1) for x, y in ring[:-1]], disc)  # top, fanned into triangles by the reader
        face([(x, y, 0.0) for x, y in ring[:-1]][::-1], disc[::-1])  # bottom
    return "\n".join(lines) + "\n"


# ---- the spec file


def spec_toml_text(objects: list[ProceduralObject], seed: int) -> str:
    """The object spec file of `objects` (asset files beside it, named after each object)."""
    lines = [
        f"# Procedural object set: seed {seed}, {len(objects)} objects, generator version {GENERATOR_VERSION}.",
        "# Written by cnvae_suite.objects.procedural (regenerate it from the seed; do not edit). Boxes and",
        "# cylinders with printed textures; each mesh and texture is this module's own drawing.",
        "",
    ]
    for obj in objects:
        centre_z = obj.size_m[-1]
        lines += [
            f"[objects.{obj.name}]",
            f'display_name = "{obj.display_name}"',
            'kind = "mesh"',
            f'mesh = "{obj.name}.obj"',
            f'texture = "{obj.name}.png"',
            f"mass_kg = {obj.mass_kg}",
            f'collision = [{{ shape = "{obj.shape}", size_m = {list(obj.size_m)}, pos_m = [0.0, 0.0, {centre_z}] }}]',
            f"# pattern {obj.pattern}, base rgb {list(obj.base_rgb)}",
            "",
        ]
    return "\n".join(lines)


def write_procedural_set(folder: str | os.PathLike, count: int, seed: int) -> Path:
    """Write the spec file (objects.toml) of `count` objects of family `seed` with their meshes and
    textures into `folder`; returns the spec file. Files already as they should be are kept, so
    the object cache (keyed on the files' times) stays valid across reruns."""
    return write_objects(folder, procedural_objects(count, seed), seed)


def write_objects(folder: str | os.PathLike, objects: list[ProceduralObject], seed: int) -> Path:
    """Write `objects` (meshes, textures and their spec file) into `folder`; returns the spec file."""
    from PIL import Image

    folder = Path(folder)
    spec_path = folder / SPEC_FILE_NAME
    text = spec_toml_text(objects, seed)
    if spec_path.is_file() and spec_path.read_text() == text and all(
            (folder / f"{o.name}.{ext}").is_file() for o in objects for ext in ("obj", "png")):
        return spec_path
    try:
        folder.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise CnvaeError(f"cannot write the procedural objects into {folder} ({exc.strerror}); pick a writable folder") from exc
    for obj in objects:
        mesh_path, texture_path = folder / f"{obj.name}.obj", folder / f"{obj.name}.png"
        mesh = mesh_obj_text(obj)
        if not mesh_path.is_file() or mesh_path.read_text() != mesh:
            write_text_atomic(mesh_path, mesh)
        image = texture_image(obj)
        if not texture_path.is_file() or not _same_image(texture_path, image):
            with atomic_path(texture_path) as tmp:
                Image.fromarray(image).save(tmp, format="PNG")
    write_text_atomic(spec_path, text)  # last: its presence means the assets are whole
    return spec_path


def _same_image(path: Path, image: np.ndarray) -> bool:
    from PIL import Image

    try:
        with Image.open(path) as stored:
            return np.array_equal(np.asarray(stored.convert("RGB")), image)
    except OSError:
        return False


def procedural_set_file(count: int, seed: int) -> Path:
    """The spec file of `count` objects of family `seed` in the user cache (written if missing)."""
    folder = cache_root() / "procedural" / f"v{GENERATOR_VERSION}-seed{_check_seed(seed)}-n{_check_count(count)}"
    return write_procedural_set(folder, count, seed)


def procedural_specs(count: int, seed: int) -> list[ObjectSpec]:
    """The ObjectSpecs of the first `count` objects of family `seed` (their files in the cache)."""
    catalog = load_object_specs([procedural_set_file(count, seed)])
    return [catalog[object_name(seed, index)] for index in range(count)]


def _check_count(count) -> int:
    if isinstance(count, bool) or not isinstance(count, (int, np.integer)) or not 1 <= count <= MAX_COUNT:
        raise CnvaeError(f"procedural object count must be a whole number in [1, {MAX_COUNT}], got {count!r}")
    return int(count)


def _check_seed(seed) -> int:
    if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)) or seed < 0:
        raise CnvaeError(f"procedural object seed must be a whole number >= 0, got {seed!r}")
    return int(seed)
