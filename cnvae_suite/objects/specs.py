"""Object specs: the task variants declared in `tasks/objects.toml` and users' own TOML files.

`load_object_specs` reads the packaged file, then each user file in order; a user entry adds an
object or replaces a packaged one of the same name as a whole. Every entry is validated here, at
the boundary, so a malformed one fails with a sentence naming the file, the entry and the field.
"""
from __future__ import annotations

import dataclasses
import importlib.resources
import math
import os
import re
import tomllib
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Iterator, Mapping, Sequence

from cnvae_suite.errors import CnvaeError

PACKAGED_SPEC_NAME = "objects.toml"
# Packaged object sets that replace the default one (`objects_file=object_set_file(name)`).
OBJECT_SET_FILES = {"paper_real": "paper_real.toml"}  # the paper's real-robot objects (Table III)
YCB_PREFIX = "ycb:"  # a path relative to the YCB_sim folder, resolved when the object is built
KINDS = ("mesh", "primitive", "composite")
PRIMITIVE_SHAPES = ("box", "cylinder", "sphere")
COLLISION_SHAPES = PRIMITIVE_SHAPES + ("mesh_hull",)
PART_SHAPES = PRIMITIVE_SHAPES + ("capsule",)
PART_ROLES = ("solid", "visual", "collision")  # solid: collides and is seen; the others only one of both
SIZE_LENGTHS = {"box": 3, "cylinder": 2, "sphere": 1, "capsule": 2}
DEFAULT_SEAM_WIDTH_M = 0.004
MESH_SUFFIXES = (".msh", ".obj")
TEXTURE_SUFFIXES = (".png", ".jpg", ".jpeg")
SET_NAMES = ("known", "unseen", "table1")
_NAME_PATTERN = re.compile(r"^[A-Za-z][A-Za-z0-9_]*$")

Vec2 = tuple[float, float]
Vec3 = tuple[float, float, float]
Vec4 = tuple[float, float, float, float]


@dataclass(frozen=True)
class CollisionShape:
    """One collision geom in the object's source frame; sizes are MuJoCo half sizes in metres."""

    shape: str  # box | cylinder | sphere | mesh_hull
    size_m: tuple[float, ...] = ()
    pos_m: Vec3 = (0.0, 0.0, 0.0)


@dataclass(frozen=True)
class ObjectPart:
    """One primitive of a composite object, in its source frame (metres, radians, MuJoCo half sizes).

    `euler_rad` is MuJoCo's default intrinsic x-y-z rotation of the primitive. A sphere may carry a
    seam: a band of width `seam_width_m` in colour `seam_rgba` along the curve that splits a tennis
    ball or baseball cover into its two halves, turned with the sphere by `euler_rad`.
    """

    shape: str  # box | cylinder | sphere | capsule
    size_m: tuple[float, ...]
    pos_m: Vec3 = (0.0, 0.0, 0.0)
    euler_rad: Vec3 = (0.0, 0.0, 0.0)
    rgba: Vec4 = (1.0, 1.0, 1.0, 1.0)
    role: str = "solid"  # solid | visual | collision
    seam_rgba: Vec4 | None = None
    seam_width_m: float = DEFAULT_SEAM_WIDTH_M

    @property
    def collides(self) -> bool:
        """Whether the part has a collision geom (and so a share of the mass)."""
        return self.role in ("solid", "collision")

    @property
    def visible(self) -> bool:
        """Whether the part has a visual geom."""
        return self.role in ("solid", "visual")


@dataclass(frozen=True)
class ObjectSpec:
    """One object variant. Lengths in metres, angles in radians; see tasks/objects.toml for fields
    (and tasks/paper_real.toml for kind = "composite")."""

    name: str
    display_name: str
    kind: str  # "mesh", "primitive" or "composite"
    mass_kg: float
    similar_to: str | None = None
    ycb_id: str | None = None
    rgba: Vec4 = (1.0, 1.0, 1.0, 1.0)
    scale: Vec3 = (1.0, 1.0, 1.0)
    yaw_rad: float = 0.0
    # Looks the same at every yaw from above (a can): its yaw cannot be seen, and any yaw grasps it,
    # so PreGrasp4DoF does not score it and the 4-D latent's yaw is not measured on it.
    yaw_symmetric: bool = False
    # kind = "mesh"
    mesh: str | None = None
    texture: str | None = None
    mesh_pos_m: Vec3 = (0.0, 0.0, 0.0)
    mesh_euler_rad: Vec3 = (0.0, 0.0, 0.0)
    collision: tuple[CollisionShape, ...] = ()
    origin_xy_m: Vec2 | None = None
    hue_shift_deg: float = 0.0
    # kind = "primitive"
    shape: str | None = None
    size_m: tuple[float, ...] = ()
    # kind = "composite" (origin_xy_m applies too)
    parts: tuple[ObjectPart, ...] = ()
    # where the entry came from: relative asset paths resolve against spec_dir
    spec_file: str = ""
    spec_dir: str = ""

    @property
    def is_unseen(self) -> bool:
        """Unseen objects borrow the condition of the known object they are `similar_to`."""
        return self.similar_to is not None

    def asset_path(self, field: str, ycb_root: str | os.PathLike | None) -> Path:
        """Absolute path of the `mesh` or `texture` file; "ycb:" paths need `ycb_root`."""
        value = getattr(self, field)
        if value is None:
            raise CnvaeError(f"object '{self.name}' ({self.spec_file}) has no '{field}'")
        if value.startswith(YCB_PREFIX):
            if ycb_root is None:
                raise CnvaeError(f"object '{self.name}' field '{field}' = {value!r} needs the YCB folder; pass ycb_root")
            return Path(ycb_root) / value[len(YCB_PREFIX):]
        path = Path(value).expanduser()
        return path if path.is_absolute() else Path(self.spec_dir) / path


class ObjectCatalog(Mapping[str, ObjectSpec]):
    """All loaded objects by name, plus the named sets (`known` order = condition index order)."""

    def __init__(self, specs: dict[str, ObjectSpec], sets: dict[str, tuple[str, ...]]):
        self._specs = dict(specs)
        self.known: tuple[str, ...] = sets["known"]
        self.unseen: tuple[str, ...] = sets["unseen"]
        self.table1: tuple[str, ...] = sets["table1"]

    def __getitem__(self, name: str) -> ObjectSpec:
        return self.get(name)

    def __contains__(self, name: object) -> bool:
        return name in self._specs

    def __iter__(self) -> Iterator[str]:
        return iter(self._specs)

    def __len__(self) -> int:
        return len(self._specs)

    def get(self, name: str) -> ObjectSpec:  # type: ignore[override]
        """The spec called `name`; unlike Mapping.get, an unknown name raises CnvaeError listing the valid ones."""
        if name in self._specs:
            return self._specs[name]
        raise CnvaeError(f"unknown object {name!r}; valid objects: {', '.join(self._specs)}")

    def condition_index(self, name: str, known_set: Sequence[str] | None = None) -> int:
        """Index of the one-hot condition for `name` (an unseen object uses its `similar_to`)."""
        spec = self.get(name)
        conditioned_on = spec.similar_to or spec.name
        order = tuple(known_set) if known_set is not None else self.known
        if conditioned_on not in order:
            raise CnvaeError(
                f"object {name!r} is conditioned on {conditioned_on!r}, which is not in the known set "
                f"({', '.join(order)})"
            )
        return order.index(conditioned_on)


def object_set_file(name: str) -> Path:
    """The packaged spec file of object set `name` (e.g. "paper_real"), to pass as an extra spec file."""
    if name not in OBJECT_SET_FILES:
        raise CnvaeError(f"unknown object set {name!r}; allowed: {', '.join(OBJECT_SET_FILES)}")
    resource = importlib.resources.files("cnvae_suite.task_specs").joinpath(OBJECT_SET_FILES[name])
    if not resource.is_file():
        raise CnvaeError(f"object set {name!r}: packaged file {resource} is missing; reinstall cnvae-suite")
    return Path(str(resource))


def load_object_specs(extra_paths: Sequence[str | os.PathLike] = ()) -> ObjectCatalog:
    """Load the packaged object set, then each user spec file in `extra_paths` (later ones win)."""
    if isinstance(extra_paths, (str, os.PathLike)):
        extra_paths = [extra_paths]  # one file given on its own
    packaged = importlib.resources.files("cnvae_suite.task_specs").joinpath(PACKAGED_SPEC_NAME)
    with importlib.resources.as_file(packaged) as packaged_path:
        specs, sets = _read_spec_file(Path(packaged_path), packaged=True)
        if any(set_name not in sets for set_name in SET_NAMES):
            raise CnvaeError(f"{packaged_path}: the packaged spec must define [sets] {', '.join(SET_NAMES)}")
        _check_catalog(specs, sets, Path(packaged_path))
    for extra in extra_paths:
        path = Path(extra).expanduser()
        if not path.is_file():
            raise CnvaeError(f"object spec file {path} does not exist; pass an existing .toml file")
        user_specs, user_sets = _read_spec_file(path.resolve(), packaged=False)
        new_names = [name for name in user_specs if name not in specs]
        specs.update(user_specs)
        for set_name in SET_NAMES:
            if set_name in user_sets:
                sets[set_name] = user_sets[set_name]
        # New entries join a set the file leaves untouched, at its end, so existing indices stay.
        if "known" not in user_sets:
            sets["known"] += tuple(n for n in new_names if not specs[n].is_unseen)
        if "unseen" not in user_sets:
            sets["unseen"] += tuple(n for n in new_names if specs[n].is_unseen)
        _check_catalog(specs, sets, path)
    return ObjectCatalog(specs, sets)


def _read_spec_file(path: Path, *, packaged: bool) -> tuple[dict[str, ObjectSpec], dict[str, tuple[str, ...]]]:
    """Parse and validate one TOML spec file into specs and (optional) sets."""
    try:
        data = tomllib.loads(path.read_text())
    except tomllib.TOMLDecodeError as exc:
        raise CnvaeError(f"{path}: not valid TOML ({exc})") from exc
    except OSError as exc:
        raise CnvaeError(f"{path}: cannot read the object spec file ({exc.strerror})") from exc
    unknown = sorted(set(data) - {"objects", "sets"})
    if unknown:
        raise CnvaeError(f"{path}: unknown top-level table '{unknown[0]}'; allowed: [objects.<name>], [sets]")
    objects = data.get("objects", {})
    if not isinstance(objects, dict):
        raise CnvaeError(f"{path}: 'objects' must be a table of [objects.<name>] entries")
    specs = {}
    for name, entry in objects.items():
        specs[name] = _parse_entry(name, entry, path, packaged=packaged)
    sets = _parse_sets(data.get("sets", {}), path)
    return specs, sets


def _parse_sets(raw: Any, path: Path) -> dict[str, tuple[str, ...]]:
    if not isinstance(raw, dict):
        raise CnvaeError(f"{path}: 'sets' must be a table with {', '.join(SET_NAMES)}")
    sets = {}
    for key, value in raw.items():
        if key not in SET_NAMES:
            raise CnvaeError(f"{path}: [sets] has unknown list '{key}'; allowed: {', '.join(SET_NAMES)}")
        if not isinstance(value, list) or not all(isinstance(item, str) for item in value):
            raise CnvaeError(f"{path}: [sets] '{key}' must be a list of object names, got {value!r}")
        if len(set(value)) != len(value):
            raise CnvaeError(f"{path}: [sets] '{key}' names an object twice: {value!r}")
        sets[key] = tuple(value)
    return sets


def _check_catalog(specs: dict[str, ObjectSpec], sets: dict[str, tuple[str, ...]], path: Path) -> None:
    """Cross-entry rules: similar_to names a known-role object, and each set holds the right objects.

    `table1` is the paper's separate two-object setting, so it need not be part of `known`.
    """
    if not sets["known"]:
        raise CnvaeError(f"{path}: [sets] 'known' is empty; list at least one known object")
    known_role = [name for name, spec in specs.items() if not spec.is_unseen]
    for spec in specs.values():
        if spec.similar_to is not None and spec.similar_to not in known_role:
            raise CnvaeError(
                f"{spec.spec_file}: object '{spec.name}', field 'similar_to': {spec.similar_to!r} is not a known "
                f"object (an entry without 'similar_to'); known: {', '.join(known_role)}"
            )
    for set_name, names in sets.items():
        for name in names:
            if name not in specs:
                raise CnvaeError(f"{path}: [sets] '{set_name}' names {name!r}, which no [objects.{name}] entry defines")
            unseen = specs[name].is_unseen
            if set_name == "unseen" and not unseen:
                raise CnvaeError(f"{path}: [sets] 'unseen' names {name!r}, which has no 'similar_to'; add one")
            if set_name != "unseen" and unseen:
                raise CnvaeError(
                    f"{path}: [sets] '{set_name}' names {name!r}, which is unseen (it has 'similar_to'); "
                    "known objects must not have 'similar_to'"
                )
    for name in sets["unseen"]:
        if specs[name].similar_to not in sets["known"]:
            raise CnvaeError(
                f"{path}: [sets] 'unseen' holds {name!r}, conditioned on {specs[name].similar_to!r}, which is not in "
                "'known'; list the unseen objects to use in [sets] 'unseen' as well"
            )


# ---- one entry


_COMMON_FIELDS = {"display_name", "kind", "mass_kg", "similar_to", "ycb_id", "rgba", "scale", "yaw_rad", "yaw_symmetric"}
_KIND_FIELDS = {
    "mesh": _COMMON_FIELDS
    | {"mesh", "texture", "mesh_pos_m", "mesh_euler_rad", "collision", "origin_xy_m", "hue_shift_deg"},
    "primitive": _COMMON_FIELDS | {"shape", "size_m"},
    "composite": _COMMON_FIELDS | {"parts", "origin_xy_m"},
}
_REQUIRED = {
    "mesh": ("display_name", "kind", "mass_kg", "mesh", "texture", "collision"),
    "primitive": ("display_name", "kind", "mass_kg", "shape", "size_m"),
    "composite": ("display_name", "kind", "mass_kg", "parts"),
}
_PART_FIELDS = {"shape", "size_m", "pos_m", "euler_rad", "rgba", "role", "seam_rgba", "seam_width_m"}


class _Entry:
    """Typed reads of one raw TOML entry, each failing with file, entry and field in the message."""

    def __init__(self, name: str, raw: dict, path: Path, field_prefix: str = ""):
        self.name, self.raw, self.path, self.field_prefix = name, raw, path, field_prefix

    def fail(self, field: str, problem: str) -> CnvaeError:
        return CnvaeError(f"{self.path}: object '{self.name}', field '{self.field_prefix}{field}': {problem}")

    def string(self, field: str, default: str | None = None) -> str | None:
        value = self.raw.get(field, default)
        if value is not None and (not isinstance(value, str) or not value.strip()):
            raise self.fail(field, f"must be a non-empty string, got {value!r}")
        return value

    def number(self, field: str, default: float | None = None, *, positive: bool = False) -> float:
        value = self.raw.get(field, default)
        return self._check_number(field, value, positive=positive)

    def _check_number(self, field: str, value: Any, *, positive: bool) -> float:
        if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
            raise self.fail(field, f"must be a number, got {value!r}")
        if positive and value <= 0:
            raise self.fail(field, f"must be > 0, got {value!r}")
        return float(value)

    def flag(self, field: str, default: bool = False) -> bool:
        value = self.raw.get(field, default)
        if not isinstance(value, bool):
            raise self.fail(field, f"must be true or false, got {value!r}")
        return value

    def vector(self, field: str, lengths: Sequence[int], default: Any = None, *, positive: bool = False) -> tuple:
        value = self.raw.get(field, default)
        if value is None:
            return None
        if isinstance(value, (int, float)) and not isinstance(value, bool) and 1 in lengths:
            value = [value]
        if not isinstance(value, list) or len(value) not in lengths:
            allowed = " or ".join(str(n) for n in lengths)
            raise self.fail(field, f"must be a list of {allowed} numbers, got {value!r}")
        return tuple(self._check_number(field, item, positive=positive) for item in value)


def _parse_entry(name: str, raw: Any, path: Path, *, packaged: bool) -> ObjectSpec:
    """Validate one [objects.<name>] table into an ObjectSpec."""
    if not _NAME_PATTERN.match(name):
        raise CnvaeError(f"{path}: object name {name!r} must start with a letter and use only letters, digits and _")
    if not isinstance(raw, dict):
        raise CnvaeError(f"{path}: object '{name}' must be a table ([objects.{name}]), got {raw!r}")
    entry = _Entry(name, raw, path)
    kind = raw.get("kind")
    if kind not in KINDS:
        raise entry.fail("kind", f"must be one of {', '.join(KINDS)}, got {kind!r}")
    unknown = sorted(set(raw) - _KIND_FIELDS[kind])
    if unknown:
        raise entry.fail(unknown[0], f"unknown field for kind '{kind}'; allowed: {', '.join(sorted(_KIND_FIELDS[kind]))}")
    for field in _REQUIRED[kind]:
        if field not in raw:
            raise entry.fail(field, f"missing (required for kind '{kind}')")

    scale = entry.vector("scale", (1, 3), [1.0], positive=True)
    scale = scale * 3 if len(scale) == 1 else scale
    rgba = _rgba(entry, "rgba", [1.0, 1.0, 1.0, 1.0])
    fields: dict[str, Any] = dict(
        name=name,
        display_name=entry.string("display_name"),
        kind=kind,
        mass_kg=entry.number("mass_kg", positive=True),
        similar_to=entry.string("similar_to"),
        ycb_id=entry.string("ycb_id"),
        rgba=rgba,
        scale=scale,
        yaw_rad=entry.number("yaw_rad", 0.0),
        yaw_symmetric=entry.flag("yaw_symmetric"),
        spec_file=str(path),
        spec_dir=str(path.parent),
    )
    if fields["similar_to"] == name:
        raise entry.fail("similar_to", "an object cannot be similar to itself; name a known object")
    if kind == "mesh":
        fields.update(_parse_mesh_fields(entry, scale))
    elif kind == "primitive":
        fields.update(_parse_primitive_fields(entry, scale))
    else:
        fields.update(_parse_composite_fields(entry, scale, rgba))
    spec = ObjectSpec(**fields)
    if kind == "mesh":
        _check_asset_files(entry, spec, packaged=packaged)
    return spec


def _parse_mesh_fields(entry: _Entry, scale: Vec3) -> dict[str, Any]:
    fields: dict[str, Any] = {}
    for field, suffixes in (("mesh", MESH_SUFFIXES), ("texture", TEXTURE_SUFFIXES)):
        value = entry.string(field)
        if not value.lower().endswith(suffixes):
            raise entry.fail(field, f"{value!r} must end in {' or '.join(suffixes)}")
        fields[field] = value
    fields["mesh_pos_m"] = entry.vector("mesh_pos_m", (3,), [0.0, 0.0, 0.0])
    fields["mesh_euler_rad"] = entry.vector("mesh_euler_rad", (3,), [0.0, 0.0, 0.0])
    fields["origin_xy_m"] = entry.vector("origin_xy_m", (2,))
    fields["hue_shift_deg"] = entry.number("hue_shift_deg", 0.0)
    fields["collision"] = _parse_collision(entry, scale)
    return fields


def _parse_collision(entry: _Entry, scale: Vec3) -> tuple[CollisionShape, ...]:
    raw = entry.raw["collision"]
    if not isinstance(raw, list) or not raw:
        raise entry.fail("collision", f"must be a non-empty list of {{shape, size_m, pos_m}} tables, got {raw!r}")
    shapes = []
    for index, item in enumerate(raw):
        field = f"collision[{index}]"
        if not isinstance(item, dict):
            raise entry.fail(field, f"must be a table like {{ shape = \"box\", size_m = [..], pos_m = [..] }}, got {item!r}")
        unknown = sorted(set(item) - {"shape", "size_m", "pos_m"})
        if unknown:
            raise entry.fail(f"{field}.{unknown[0]}", "unknown field; allowed: shape, size_m, pos_m")
        shape = item.get("shape")
        if shape not in COLLISION_SHAPES:
            raise entry.fail(f"{field}.shape", f"must be one of {', '.join(COLLISION_SHAPES)}, got {shape!r}")
        if shape == "mesh_hull":
            if len(raw) != 1 or set(item) != {"shape"}:
                raise entry.fail(field, "a 'mesh_hull' collision must be the only entry and take no size_m or pos_m")
            shapes.append(CollisionShape("mesh_hull"))
            continue
        sub = _Entry(entry.name, item, entry.path, field_prefix=f"{field}.")
        for key in ("size_m", "pos_m"):
            if key not in item:
                raise sub.fail(key, f"missing (required for shape '{shape}')")
        size = sub.vector("size_m", (SIZE_LENGTHS[shape],), positive=True)
        pos = sub.vector("pos_m", (3,))
        _check_scale_fits(entry, shape, scale)
        shapes.append(CollisionShape(shape, size, pos))
    return tuple(shapes)


def _parse_primitive_fields(entry: _Entry, scale: Vec3) -> dict[str, Any]:
    shape = entry.raw["shape"]
    if shape not in PRIMITIVE_SHAPES:
        raise entry.fail("shape", f"must be one of {', '.join(PRIMITIVE_SHAPES)}, got {shape!r}")
    size = entry.vector("size_m", (SIZE_LENGTHS[shape],), positive=True)
    _check_scale_fits(entry, shape, scale)
    return {"shape": shape, "size_m": size}


def _parse_composite_fields(entry: _Entry, scale: Vec3, default_rgba: Vec4) -> dict[str, Any]:
    """The parts of a composite: at least one that collides and one that is seen; scale is uniform."""
    if len(set(scale)) != 1:
        raise entry.fail("scale", f"a composite needs one uniform scale, got {list(scale)}")
    raw = entry.raw["parts"]
    if not isinstance(raw, list) or not raw:
        raise entry.fail("parts", f"must be a non-empty list of {{shape, size_m, pos_m, ..}} tables, got {raw!r}")
    parts = tuple(_parse_part(entry, index, item, default_rgba) for index, item in enumerate(raw))
    if not any(part.collides for part in parts):
        raise entry.fail("parts", "no part collides; give at least one part role 'solid' or 'collision'")
    if not any(part.visible for part in parts):
        raise entry.fail("parts", "no part is visible; give at least one part role 'solid' or 'visual'")
    return {"parts": parts, "origin_xy_m": entry.vector("origin_xy_m", (2,))}


def _parse_part(entry: _Entry, index: int, item: Any, default_rgba: Vec4) -> ObjectPart:
    """One [[parts]] table; its rgba defaults to the entry's."""
    field = f"parts[{index}]"
    if not isinstance(item, dict):
        example = '{ shape = "box", size_m = [..], pos_m = [..] }'
        raise entry.fail(field, f"must be a table like {example}, got {item!r}")
    sub = _Entry(entry.name, item, entry.path, field_prefix=f"{field}.")
    unknown = sorted(set(item) - _PART_FIELDS)
    if unknown:
        raise sub.fail(unknown[0], f"unknown field; allowed: {', '.join(sorted(_PART_FIELDS))}")
    shape = item.get("shape")
    if shape not in PART_SHAPES:
        raise sub.fail("shape", f"must be one of {', '.join(PART_SHAPES)}, got {shape!r}")
    for key in ("size_m", "pos_m"):
        if key not in item:
            raise sub.fail(key, f"missing (required for shape '{shape}')")
    role = item.get("role", "solid")
    if role not in PART_ROLES:
        raise sub.fail("role", f"must be one of {', '.join(PART_ROLES)}, got {role!r}")
    seam_rgba = _rgba(sub, "seam_rgba", None)
    if ("seam_rgba" in item or "seam_width_m" in item) and (shape != "sphere" or role == "collision"):
        raise sub.fail("seam_rgba" if "seam_rgba" in item else "seam_width_m", "a seam needs a visible sphere part")
    if "seam_width_m" in item and seam_rgba is None:
        raise sub.fail("seam_rgba", "missing (required with seam_width_m)")
    return ObjectPart(
        shape=shape,
        size_m=sub.vector("size_m", (SIZE_LENGTHS[shape],), positive=True),
        pos_m=sub.vector("pos_m", (3,)),
        euler_rad=sub.vector("euler_rad", (3,), [0.0, 0.0, 0.0]),
        rgba=_rgba(sub, "rgba", list(default_rgba)),
        role=role,
        seam_rgba=seam_rgba,
        seam_width_m=sub.number("seam_width_m", DEFAULT_SEAM_WIDTH_M, positive=True),
    )


def _rgba(entry: _Entry, field: str, default: list[float] | None) -> Vec4 | None:
    """An rgb or rgba colour with channels in [0, 1] (alpha defaults to 1), or None when absent."""
    rgba = entry.vector(field, (3, 4), default)
    if rgba is None:
        return None
    rgba = rgba + (1.0,) if len(rgba) == 3 else rgba
    if not all(0.0 <= channel <= 1.0 for channel in rgba):
        raise entry.fail(field, f"channels must lie in [0, 1], got {list(rgba)}")
    return rgba


def _check_scale_fits(entry: _Entry, shape: str, scale: Vec3) -> None:
    """A cylinder stays a cylinder only under equal x/y scale, a sphere only under uniform scale."""
    if shape == "cylinder" and scale[0] != scale[1]:
        raise entry.fail("scale", f"a cylinder needs equal x and y scale, got {list(scale)}")
    if shape == "sphere" and len(set(scale)) != 1:
        raise entry.fail("scale", f"a sphere needs one uniform scale, got {list(scale)}")


def _check_asset_files(entry: _Entry, spec: ObjectSpec, *, packaged: bool) -> None:
    """Files outside the YCB folder must exist now; "ycb:" files are checked when the object is built."""
    for field in ("mesh", "texture"):
        value = getattr(spec, field)
        if value.startswith(YCB_PREFIX):
            continue
        if packaged:
            raise entry.fail(field, f"packaged objects must use '{YCB_PREFIX}' paths, got {value!r}")
        path = spec.asset_path(field, None)
        if not path.is_file():
            raise entry.fail(field, f"file {path} does not exist (relative paths are relative to {spec.spec_dir})")


def spec_as_dict(spec: ObjectSpec) -> dict[str, Any]:
    """A plain-data view of a spec (e.g. for hashing or recording beside a run)."""
    return dataclasses.asdict(spec)
