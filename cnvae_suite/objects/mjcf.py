"""robosuite object models built from ObjectSpecs, with their preprocessing cached on disk.

`build_object_model` turns one spec into a free-joint `MujocoXMLObject` whose origin is the bottom
centre of its collision geometry (the YCB scans' own origins are off-centre), so a task places it by
setting z to the table top and aims the pre-grasp at its xy. The first build of a spec writes, into
`<cache root>/objects/<name>-<hash>/`: the mesh re-expressed in that frame (`visual.msh`), the texture
downscaled from 4096 px (decoding those at every compile is slow), the object XML and the geometry.
Later builds, in this or any other process, only read `object.xml` and `geometry.json`.
"""
from __future__ import annotations

import dataclasses
import errno
import hashlib
import json
import math
import os
import secrets
import shutil
import xml.etree.ElementTree as ET
from dataclasses import dataclass
from pathlib import Path

import mujoco
import numpy as np
from robosuite.models.objects import MujocoXMLObject

from cnvae_suite.errors import CnvaeError
from cnvae_suite.objects.assets import FETCH_HINT, cache_root
from cnvae_suite.objects.specs import YCB_PREFIX, CollisionShape, ObjectPart, ObjectSpec

BUILDER_VERSION = 1  # bump when the generated files change, so old cache entries are not reused
TEXTURE_SIZE_PX = 256  # plenty for 64x64 camera images
MAX_VISUAL_FACES = 100_000  # one YCB scan has 16k; the whole stock robosuite scene about 172k
COLLISION_FRICTION = (1.2, 0.005, 0.0001)  # sliding, torsional, rolling; sliding above robosuite's 1.0 for a firm pinch
COLLISION_CONDIM = 4  # adds torsional friction, so a pinched object does not spin between the pads
MATERIAL_SPECULAR = 0.05  # matte: no highlights, and reflectance 0 means no reflection pass
FREE_JOINT_DAMPING = "0.0005"
SEAM_SEGMENTS = 32  # straight pieces along a ball's seam curve
SEAM_THICKNESS_M = 0.001  # a seam band stands half of this proud of the ball
SEAM_LOBE = 0.28  # b of the seam curve (a = 1 - b): larger b, deeper lobes (a tennis ball is about 0.25-0.3)


@dataclass(frozen=True)
class ObjectGeometry:
    """Where the object's collision geometry lies in its own frame (origin at the bottom centre, metres).

    Fingers of a top-down grasp close along the object's x axis: `grasp_width_x_m` is the width they
    span on the line y = 0 through the origin.
    """

    height_m: float  # top of the collision geometry above the bottom
    half_extents_xy_m: tuple[float, float]  # largest |x| and |y| of the collision geometry
    horizontal_radius_m: float  # largest horizontal distance from the origin
    grasp_width_x_m: float
    bounds_min_m: tuple[float, float, float]
    bounds_max_m: tuple[float, float, float]
    visual_face_count: int
    bottom_offset_m: float = 0.0  # z of the bottom relative to the origin: always 0 by construction

    @property
    def top_offset_m(self) -> float:
        """z of the top relative to the origin (= height_m)."""
        return self.bottom_offset_m + self.height_m


class SpecObject(MujocoXMLObject):
    """A free-joint robosuite object generated from an ObjectSpec; `.spec` and `.geometry` describe it."""

    def __init__(self, fname: str, name: str, spec: ObjectSpec, geometry: ObjectGeometry):
        super().__init__(
            fname,
            name=name,
            joints=[dict(type="free", damping=FREE_JOINT_DAMPING)],
            obj_type="all",
            duplicate_collision_geoms=False,  # the XML has its own visual geom(s)
        )
        self.spec = spec
        self.geometry = geometry


def build_object_model(spec: ObjectSpec, ycb_root: str | os.PathLike | None, name: str = "object") -> SpecObject:
    """A robosuite `MujocoXMLObject` for `spec`, with `.spec` and `.geometry` (ObjectGeometry) attached.

    `ycb_root` is needed for specs whose files are "ycb:" paths (see `assets.resolve_ycb_root`).
    `name` prefixes every element, so two objects of one spec can share a scene.
    """
    folder = ensure_object_files(spec, ycb_root)
    geometry = _read_geometry(folder / "geometry.json")
    return SpecObject(str(folder / "object.xml"), name=name, spec=spec, geometry=geometry)


def object_geometry(spec: ObjectSpec, ycb_root: str | os.PathLike | None) -> ObjectGeometry:
    """The ObjectGeometry of `spec` (built into the cache first if needed)."""
    return _read_geometry(ensure_object_files(spec, ycb_root) / "geometry.json")


# ---- the cache


def ensure_object_files(spec: ObjectSpec, ycb_root: str | os.PathLike | None) -> Path:
    """The cache folder holding `object.xml`, `geometry.json` and assets for `spec`, built if missing.

    A folder is built under a temporary name and renamed into place, so a reader never sees half of
    one; when two processes race, the first rename wins and the other discards its copy.
    """
    sources = _source_files(spec, ycb_root)
    folder = cache_root() / "objects" / f"{spec.name}-{_cache_key(spec, sources)}"
    if (folder / "object.xml").is_file():
        return folder
    staging = folder.parent / f".{folder.name}.{os.getpid()}.{secrets.token_hex(4)}.tmp"
    try:
        staging.mkdir(parents=True)
    except OSError as exc:
        raise CnvaeError(
            f"cannot write the object cache in {folder.parent} ({exc.strerror}); set CNVAE_CACHE_DIR to a writable folder"
        ) from exc
    try:
        _write_object_files(spec, sources, staging)
        try:
            os.rename(staging, folder)
        except OSError as exc:
            if exc.errno not in (errno.EEXIST, errno.ENOTEMPTY) or not (folder / "object.xml").is_file():
                raise
    finally:
        shutil.rmtree(staging, ignore_errors=True)
    return folder


def _source_files(spec: ObjectSpec, ycb_root: str | os.PathLike | None) -> dict[str, Path]:
    """The spec's mesh and texture files, checked to exist, with the fix in the error."""
    if spec.kind != "mesh":
        return {}
    files = {}
    for field in ("mesh", "texture"):
        path = spec.asset_path(field, ycb_root)
        if not path.is_file():
            fix = FETCH_HINT if getattr(spec, field).startswith(YCB_PREFIX) else f"fix the path in {spec.spec_file}"
            raise CnvaeError(f"object '{spec.name}', field '{field}': {path} does not exist; {fix}")
        files[field] = path.resolve()
    return files


def _cache_key(spec: ObjectSpec, sources: dict[str, Path]) -> str:
    """Hash of everything the generated files depend on: builder settings, spec fields, source files."""
    fields = dataclasses.asdict(spec)
    for unused in ("display_name", "similar_to", "ycb_id", "spec_file", "spec_dir", "mesh", "texture", "yaw_symmetric"):
        fields.pop(unused)
    files = {key: [str(path), path.stat().st_size, path.stat().st_mtime_ns] for key, path in sources.items()}
    settings = [BUILDER_VERSION, TEXTURE_SIZE_PX, MATERIAL_SPECULAR, COLLISION_FRICTION, COLLISION_CONDIM]
    if spec.kind == "composite":  # only composites depend on these (other kinds keep their cache keys)
        settings += [SEAM_SEGMENTS, SEAM_LOBE, SEAM_THICKNESS_M]
    payload = json.dumps([*settings, fields, files], sort_keys=True)
    return hashlib.sha256(payload.encode()).hexdigest()[:16]


def _read_geometry(path: Path) -> ObjectGeometry:
    data = json.loads(path.read_text())
    for key, value in data.items():
        if isinstance(value, list):
            data[key] = tuple(value)
    return ObjectGeometry(**data)


# ---- building one object


@dataclass(frozen=True)
class _Geom:
    """A geom in the object frame, turned by the object's yaw after its own `euler_rad` (composite parts)."""

    shape: str
    size_m: tuple[float, ...]
    pos_m: np.ndarray
    yaw_rad: float
    euler_rad: tuple[float, float, float] = (0.0, 0.0, 0.0)

    @property
    def upright(self) -> bool:
        """Only yawed: its axis (cylinder, capsule) stays vertical."""
        return not any(self.euler_rad)

    @property
    def rotation(self) -> np.ndarray:
        """Object-frame orientation of the geom (3x3)."""
        return _yaw_matrix(self.yaw_rad) @ _rotation_from_euler_xyz(self.euler_rad)


def _write_object_files(spec: ObjectSpec, sources: dict[str, Path], folder: Path) -> None:
    """Preprocess mesh and texture, then write object.xml and geometry.json into `folder`."""
    mesh = None
    if spec.kind == "mesh":
        mesh = read_mesh(sources["mesh"])
        if len(mesh.faces) > MAX_VISUAL_FACES:
            raise CnvaeError(
                f"object '{spec.name}': mesh {sources['mesh']} has {len(mesh.faces)} faces; rendering wants at most "
                f"{MAX_VISUAL_FACES}: decimate it (e.g. quadric edge collapse in MeshLab)"
            )
        source_vertices = _mesh_in_source_frame(spec, mesh.vertices)
        collision = spec.collision
    elif spec.kind == "composite":
        _write_composite_files(spec, folder)
        return
    else:
        source_vertices = None
        # the primitive stands on the origin: its centre is half its height up
        collision = (CollisionShape(spec.shape, spec.size_m, (0.0, 0.0, spec.size_m[-1])),)
    hull = collision[0].shape == "mesh_hull"  # the spec loader allows it only as the sole entry
    origin = _origin_in_source_frame(spec, collision, source_vertices)
    vertices = _source_to_object(spec, origin)(source_vertices) if mesh is not None else None
    geoms = [] if hull else [_collision_geom(spec, shape, origin) for shape in collision]
    geometry = _geometry(geoms, vertices, hull=hull, face_count=len(mesh.faces) if mesh else 0)
    if mesh is not None:
        write_msh(folder / "visual.msh", MeshData(vertices, mesh.texcoords, mesh.faces))
        _prepare_texture(sources["texture"], folder / "texture.png", spec.hue_shift_deg)
    xml_text = _object_xml(spec, geoms, geometry, has_mesh=mesh is not None, hull=hull)
    (folder / "object.xml").write_text(xml_text)
    (folder / "geometry.json").write_text(json.dumps(dataclasses.asdict(geometry), indent=2) + "\n")
    _check_compiles(spec, folder)


def _write_composite_files(spec: ObjectSpec, folder: Path) -> None:
    """object.xml and geometry.json of a composite: its parts, origin at the bottom centre of the colliding ones."""
    colliding = [part for part in spec.parts if part.collides]
    lows, highs = zip(*(_part_bounds(part) for part in colliding))
    low, high = np.min(lows, axis=0), np.max(highs, axis=0)
    xy = np.asarray(spec.origin_xy_m) if spec.origin_xy_m is not None else (low[:2] + high[:2]) / 2
    origin = np.array([xy[0], xy[1], low[2]])
    geoms = [_part_geom(spec, part, origin) for part in spec.parts]
    geometry = _geometry([g for g, part in zip(geoms, spec.parts) if part.collides], None, hull=False, face_count=0)
    (folder / "object.xml").write_text(_composite_xml(spec, geoms, geometry))
    (folder / "geometry.json").write_text(json.dumps(dataclasses.asdict(geometry), indent=2) + "\n")
    _check_compiles(spec, folder)


def _part_bounds(part: ObjectPart) -> tuple[np.ndarray, np.ndarray]:
    """Axis-aligned bounds (source frame, m) of a turned part."""
    half = _half_extents(part.shape, part.size_m, _rotation_from_euler_xyz(part.euler_rad))
    pos = np.asarray(part.pos_m, dtype=float)
    return pos - half, pos + half


def _part_geom(spec: ObjectSpec, part: ObjectPart, origin: np.ndarray) -> _Geom:
    """A part in the object frame: moved to the origin, scaled (uniformly), yawed."""
    scale = spec.scale[0]
    pos = _source_to_object(spec, origin)(np.asarray(part.pos_m, dtype=float))[0]
    return _Geom(part.shape, tuple(s * scale for s in part.size_m), pos, spec.yaw_rad, part.euler_rad)


def _half_extents(shape: str, size_m: tuple[float, ...], rotation: np.ndarray) -> np.ndarray:
    """Half extents (m) along the frame's axes of a geom with this orientation (its axis is rotation[:, 2])."""
    if shape == "box":
        return np.abs(rotation) @ np.asarray(size_m, dtype=float)
    if shape == "sphere":
        return np.full(3, float(size_m[0]))
    radius, half_length = size_m
    axis = rotation[:, 2]
    if shape == "cylinder":
        return radius * np.sqrt(np.clip(1.0 - axis**2, 0.0, None)) + half_length * np.abs(axis)
    return radius + half_length * np.abs(axis)  # capsule


def _rotation_from_euler_xyz(euler_rad: tuple[float, float, float]) -> np.ndarray:
    """MuJoCo's default euler convention ("xyz", intrinsic): R = Rx(a) Ry(b) Rz(c)."""
    a, b, c = euler_rad
    rx = np.array([[1, 0, 0], [0, math.cos(a), -math.sin(a)], [0, math.sin(a), math.cos(a)]])
    ry = np.array([[math.cos(b), 0, math.sin(b)], [0, 1, 0], [-math.sin(b), 0, math.cos(b)]])
    rz = np.array([[math.cos(c), -math.sin(c), 0], [math.sin(c), math.cos(c), 0], [0, 0, 1]])
    return rx @ ry @ rz


def _mesh_in_source_frame(spec: ObjectSpec, vertices: np.ndarray) -> np.ndarray:
    """Vertices placed by the spec's mesh pose (for YCB: the frame of includes/body_*.xml)."""
    rotation = _rotation_from_euler_xyz(spec.mesh_euler_rad)
    return vertices @ rotation.T + np.asarray(spec.mesh_pos_m)


def _shape_bounds(shape: CollisionShape) -> tuple[np.ndarray, np.ndarray]:
    pos = np.asarray(shape.pos_m, dtype=float)
    if shape.shape == "box":
        half = np.asarray(shape.size_m)
    elif shape.shape == "cylinder":
        half = np.array([shape.size_m[0], shape.size_m[0], shape.size_m[1]])
    else:
        half = np.full(3, shape.size_m[0])
    return pos - half, pos + half


def _origin_in_source_frame(spec: ObjectSpec, collision, source_vertices) -> np.ndarray:
    """Bottom centre of the collision geometry (or the spec's origin_xy_m at that bottom)."""
    lows, highs = [], []
    for shape in collision:
        if shape.shape == "mesh_hull":
            lows.append(source_vertices.min(axis=0))
            highs.append(source_vertices.max(axis=0))
        else:
            low, high = _shape_bounds(shape)
            lows.append(low)
            highs.append(high)
    low, high = np.min(lows, axis=0), np.max(highs, axis=0)
    xy = np.asarray(spec.origin_xy_m) if spec.origin_xy_m is not None else (low[:2] + high[:2]) / 2
    return np.array([xy[0], xy[1], low[2]])


def _yaw_matrix(yaw_rad: float) -> np.ndarray:
    c, s = math.cos(yaw_rad), math.sin(yaw_rad)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def _source_to_object(spec: ObjectSpec, origin: np.ndarray):
    """Source frame -> object frame: shift the origin to the bottom centre, scale, then yaw."""
    scale = np.asarray(spec.scale)
    yaw = _yaw_matrix(spec.yaw_rad)
    return lambda points: ((np.atleast_2d(points) - origin) * scale) @ yaw.T


def _collision_geom(spec: ObjectSpec, shape: CollisionShape, origin: np.ndarray) -> _Geom:
    scale = spec.scale
    if shape.shape == "box":
        size = tuple(s * k for s, k in zip(shape.size_m, scale))
    elif shape.shape == "cylinder":
        size = (shape.size_m[0] * scale[0], shape.size_m[1] * scale[2])
    else:
        size = (shape.size_m[0] * scale[0],)
    pos = _source_to_object(spec, origin)(np.asarray(shape.pos_m, dtype=float))[0]
    return _Geom(shape.shape, size, pos, spec.yaw_rad)


def _geom_outline_xy(geom: _Geom) -> np.ndarray:
    """Points on the horizontal outline of a geom (box corners, or a circle for round shapes)."""
    if not geom.upright:
        return _turned_outline_xy(geom)
    if geom.shape == "box":
        hx, hy = geom.size_m[0], geom.size_m[1]
        corners = np.array([[hx, hy, 0], [hx, -hy, 0], [-hx, hy, 0], [-hx, -hy, 0]])
        return (corners @ _yaw_matrix(geom.yaw_rad).T)[:, :2] + geom.pos_m[:2]
    angles = np.linspace(0, 2 * math.pi, 73)
    radius = geom.size_m[0]
    return np.stack([np.cos(angles), np.sin(angles)], axis=1) * radius + geom.pos_m[:2]


def _turned_outline_xy(geom: _Geom) -> np.ndarray:
    """Points whose convex hull is the horizontal projection of a turned geom."""
    rotation = geom.rotation
    angles = np.linspace(0, 2 * math.pi, 73)
    circle = np.stack([np.cos(angles), np.sin(angles), np.zeros_like(angles)], axis=1)
    if geom.shape == "box":
        corners = np.array([[sx, sy, sz] for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)]) * geom.size_m
        points = corners @ rotation.T
    elif geom.shape == "sphere":
        points = circle * geom.size_m[0]
    else:
        radius, half_length = geom.size_m
        ends = np.array([[0.0, 0.0, -half_length], [0.0, 0.0, half_length]]) @ rotation.T
        # a cylinder's end circles turn with it; a capsule's end spheres project to flat circles
        ring = circle * radius @ rotation.T if geom.shape == "cylinder" else circle * radius
        points = np.concatenate([ring + end for end in ends])
    return points[:, :2] + geom.pos_m[:2]


def _geom_z_range(geom: _Geom) -> tuple[float, float]:
    half = _half_extents(geom.shape, geom.size_m, geom.rotation)[2]
    return geom.pos_m[2] - half, geom.pos_m[2] + half


def _x_interval_on_axis(geom: _Geom) -> tuple[float, float] | None:
    """Where the line y = 0 crosses the geom's horizontal outline, or None."""
    if geom.shape == "box" or (not geom.upright and geom.shape != "sphere"):
        return _hull_x_interval_on_axis(_geom_outline_xy(geom))
    radius, dy = geom.size_m[0], geom.pos_m[1]
    if abs(dy) > radius:
        return None
    half = math.sqrt(radius**2 - dy**2)
    return geom.pos_m[0] - half, geom.pos_m[0] + half


def _turn(a: np.ndarray, b: np.ndarray, c: np.ndarray) -> float:
    """z of (b - a) x (c - a): > 0 when a -> b -> c turns counter-clockwise."""
    return float((b[0] - a[0]) * (c[1] - a[1]) - (b[1] - a[1]) * (c[0] - a[0]))


def _convex_hull_2d(points: np.ndarray) -> np.ndarray:
    """Counter-clockwise convex hull of 2-D points (Andrew's monotone chain)."""
    unique = np.unique(np.round(points, 6), axis=0)
    if len(unique) < 3:
        return unique

    def half(sequence):
        chain: list[np.ndarray] = []
        for point in sequence:
            while len(chain) >= 2 and _turn(chain[-2], chain[-1], point) <= 0:
                chain.pop()
            chain.append(point)
        return chain[:-1]

    return np.array(half(unique) + half(unique[::-1]))


def _hull_x_interval_on_axis(points_xy: np.ndarray) -> tuple[float, float] | None:
    """Where the line y = 0 crosses the convex hull of `points_xy`, or None."""
    hull = _convex_hull_2d(points_xy)
    crossings = []
    for start, end in zip(hull, np.roll(hull, -1, axis=0)):
        if (start[1] <= 0 <= end[1]) or (end[1] <= 0 <= start[1]):
            if start[1] == end[1]:
                crossings += [start[0], end[0]]
            else:
                crossings.append(start[0] + (end[0] - start[0]) * (0 - start[1]) / (end[1] - start[1]))
    return (float(min(crossings)), float(max(crossings))) if crossings else None


def _geometry(geoms: list[_Geom], vertices, *, hull: bool, face_count: int) -> ObjectGeometry:
    if hull:
        low, high = vertices.min(axis=0), vertices.max(axis=0)
        radius = float(np.max(np.linalg.norm(vertices[:, :2], axis=1)))
        interval = _hull_x_interval_on_axis(vertices[:, :2])
        grasp_width = interval[1] - interval[0] if interval else 0.0
    else:
        outline = np.concatenate([_geom_outline_xy(g) for g in geoms])
        z_ranges = np.array([_geom_z_range(g) for g in geoms])
        low = np.array([*outline.min(axis=0), z_ranges[:, 0].min()])
        high = np.array([*outline.max(axis=0), z_ranges[:, 1].max()])
        radius = float(np.max(np.linalg.norm(outline, axis=1)))
        intervals = [iv for iv in map(_x_interval_on_axis, geoms) if iv is not None]
        grasp_width = max(iv[1] for iv in intervals) - min(iv[0] for iv in intervals) if intervals else 0.0
    low[2] = 0.0 if abs(low[2]) < 1e-9 else low[2]
    return ObjectGeometry(
        height_m=float(high[2] - low[2]),
        half_extents_xy_m=(float(max(-low[0], high[0])), float(max(-low[1], high[1]))),
        horizontal_radius_m=radius,
        grasp_width_x_m=float(grasp_width),
        bounds_min_m=tuple(float(v) for v in low),
        bounds_max_m=tuple(float(v) for v in high),
        visual_face_count=int(face_count),
        bottom_offset_m=float(low[2]),
    )


def _fmt(values) -> str:
    return " ".join(f"{float(v):.6g}" for v in np.atleast_1d(values))


def _yaw_quat(yaw_rad: float) -> str:
    return _fmt([math.cos(yaw_rad / 2), 0.0, 0.0, math.sin(yaw_rad / 2)])


def _object_xml(spec: ObjectSpec, geoms: list[_Geom], geometry: ObjectGeometry, *, has_mesh: bool, hull: bool) -> str:
    """A robosuite-style object file: geoms in worldbody/body/body[@name='object'], sites beside it."""
    root = ET.Element("mujoco", model=spec.name)
    asset = ET.SubElement(root, "asset")
    material = {"name": "material", "rgba": _fmt(spec.rgba), "specular": _fmt(MATERIAL_SPECULAR),
                "shininess": "0.05", "reflectance": "0"}
    if has_mesh:
        # inertia from the convex hull: valid even for open scans (their own volume may not be)
        ET.SubElement(asset, "mesh", name="mesh", file="visual.msh", inertia="convex")
        ET.SubElement(asset, "texture", name="texture", type="2d", file="texture.png")
        material["texture"] = "texture"
    ET.SubElement(asset, "material", material)
    worldbody = ET.SubElement(root, "worldbody")
    outer = ET.SubElement(worldbody, "body")
    body = ET.SubElement(outer, "body", name="object")
    contact = {"group": "0", "friction": _fmt(COLLISION_FRICTION), "condim": str(COLLISION_CONDIM),
               "rgba": "0.5 0 0 0.5"}
    if hull:
        ET.SubElement(body, "geom", name="collision0", type="mesh", mesh="mesh", mass=_fmt(spec.mass_kg), **contact)
    volumes = [_volume(g) for g in geoms]
    for index, (geom, volume) in enumerate(zip(geoms, volumes)):
        # the mass is split by volume, so the centre of mass sits where the material is
        ET.SubElement(body, "geom", name=f"collision{index}", type=geom.shape, size=_fmt(geom.size_m),
                      pos=_fmt(geom.pos_m), quat=_yaw_quat(geom.yaw_rad),
                      mass=_fmt(spec.mass_kg * volume / sum(volumes)), **contact)
    visual = {"group": "1", "contype": "0", "conaffinity": "0", "mass": "0", "material": "material"}
    if has_mesh:
        ET.SubElement(body, "geom", name="visual", type="mesh", mesh="mesh", **visual)
    else:
        for index, geom in enumerate(geoms):
            ET.SubElement(body, "geom", name=f"visual{index}", type=geom.shape, size=_fmt(geom.size_m),
                          pos=_fmt(geom.pos_m), quat=_yaw_quat(geom.yaw_rad), **visual)
    _add_sites(outer, geometry)
    ET.indent(root)
    return ET.tostring(root, encoding="unicode") + "\n"


def _volume(geom: _Geom) -> float:
    size = geom.size_m
    if geom.shape == "box":
        return 8 * size[0] * size[1] * size[2]
    if geom.shape == "cylinder":
        return 2 * math.pi * size[0] ** 2 * size[1]
    if geom.shape == "capsule":
        return 2 * math.pi * size[0] ** 2 * size[1] + 4 / 3 * math.pi * size[0] ** 3
    return 4 / 3 * math.pi * size[0] ** 3


# ---- composites: parts with their own colours, balls with a seam

_VISUAL = {"group": "1", "contype": "0", "conaffinity": "0", "mass": "0"}


def _geom_quat(geom: _Geom) -> str:
    """MuJoCo quat (w x y z) of a geom's orientation."""
    if geom.upright:
        return _yaw_quat(geom.yaw_rad)
    quat = np.zeros(4)
    mujoco.mju_mat2Quat(quat, geom.rotation.flatten())
    return _fmt(quat)


def _composite_xml(spec: ObjectSpec, geoms: list[_Geom], geometry: ObjectGeometry) -> str:
    """Like `_object_xml`, with one material per visible part and the seams of patterned spheres."""
    root = ET.Element("mujoco", model=spec.name)
    asset = ET.SubElement(root, "asset")
    worldbody = ET.SubElement(root, "worldbody")
    outer = ET.SubElement(worldbody, "body")
    body = ET.SubElement(outer, "body", name="object")
    contact = {"group": "0", "friction": _fmt(COLLISION_FRICTION), "condim": str(COLLISION_CONDIM),
               "rgba": "0.5 0 0 0.5"}
    total_volume = sum(_volume(g) for g, part in zip(geoms, spec.parts) if part.collides)
    for index, (geom, part) in enumerate(zip(geoms, spec.parts)):
        placement = {"type": geom.shape, "size": _fmt(geom.size_m), "pos": _fmt(geom.pos_m), "quat": _geom_quat(geom)}
        if part.collides:  # the mass is split by volume, so the centre of mass sits where the material is
            mass = spec.mass_kg * _volume(geom) / total_volume
            ET.SubElement(body, "geom", name=f"collision{index}", mass=_fmt(mass), **placement, **contact)
        if part.visible:
            ET.SubElement(body, "geom", name=f"visual{index}", material=_material(asset, f"material{index}", part.rgba),
                          **placement, **_VISUAL)
        if part.visible and part.seam_rgba is not None:
            _add_seam(body, _material(asset, f"seam{index}", part.seam_rgba), geom, part.seam_width_m * spec.scale[0],
                      f"seam{index}_")
    _add_sites(outer, geometry)
    ET.indent(root)
    return ET.tostring(root, encoding="unicode") + "\n"


def _material(asset: ET.Element, name: str, rgba) -> str:
    """Add a matte material of colour `rgba`; returns its name."""
    ET.SubElement(asset, "material", name=name, rgba=_fmt(rgba), specular=_fmt(MATERIAL_SPECULAR),
                  shininess="0.05", reflectance="0")
    return name


def _seam_curve(n_points: int, lobe: float = SEAM_LOBE) -> np.ndarray:
    """(n, 3) points on the unit sphere along the closed curve that splits a tennis ball or baseball cover.

    x = a cos t + b cos 3t, y = a sin t - b sin 3t, z = 2 sqrt(ab) sin 2t with a + b = 1 has |p| = 1.
    """
    t = np.linspace(0.0, 2 * math.pi, n_points, endpoint=False)
    a, b = 1.0 - lobe, lobe
    return np.stack([a * np.cos(t) + b * np.cos(3 * t), a * np.sin(t) - b * np.sin(3 * t),
                     2 * math.sqrt(a * b) * np.sin(2 * t)], axis=1)


def _add_seam(body: ET.Element, material: str, sphere: _Geom, width_m: float, prefix: str) -> None:
    """A band along the seam curve on the sphere's surface, turned with the sphere: thin boxes tangent
    to the surface, half sunk into it. Boxes have 12 triangles; a chain of capsules (about 900 each)
    made the ball's eye-in-hand render about 1.5 times as slow as a plain proxy's."""
    radius, centre = sphere.size_m[0], sphere.pos_m
    points = _seam_curve(SEAM_SEGMENTS) @ sphere.rotation.T  # on the unit sphere
    for index, (start, end) in enumerate(zip(points, np.roll(points, -1, axis=0))):
        normal = (start + end) / np.linalg.norm(start + end)
        along = (end - start) - np.dot(end - start, normal) * normal
        along /= np.linalg.norm(along)
        quat = np.zeros(4)
        mujoco.mju_mat2Quat(quat, np.column_stack([along, np.cross(normal, along), normal]).flatten())
        half_length = 0.55 * radius * np.linalg.norm(end - start)  # 10 % overlap closes the joints
        ET.SubElement(body, "geom", name=f"{prefix}{index}", type="box", material=material,
                      size=_fmt([half_length, width_m / 2, SEAM_THICKNESS_M / 2]), pos=_fmt(centre + radius * normal),
                      quat=_fmt(quat), **_VISUAL)


def _add_sites(outer: ET.Element, geometry: ObjectGeometry) -> None:
    """robosuite's bottom, top and horizontal-radius sites."""
    site = {"size": "0.002", "rgba": "0 0 0 0"}
    ET.SubElement(outer, "site", name="bottom_site", pos=_fmt([0, 0, geometry.bottom_offset_m]), **site)
    ET.SubElement(outer, "site", name="top_site", pos=_fmt([0, 0, geometry.top_offset_m]), **site)
    radius = geometry.horizontal_radius_m
    # robosuite reads the radius from x, and the bounding-box half size from the whole position
    ET.SubElement(outer, "site", name="horizontal_radius_site", pos=_fmt([radius, radius, geometry.height_m / 2]), **site)


def _check_compiles(spec: ObjectSpec, folder: Path) -> None:
    """Compile the new object alone once, so a bad mesh fails here, naming the object."""
    try:
        mujoco.MjModel.from_xml_string(standalone_object_xml(folder / "object.xml"))
    except ValueError as exc:
        raise CnvaeError(f"object '{spec.name}' ({spec.spec_file}) does not compile in MuJoCo: {exc}") from exc


def standalone_object_xml(object_xml: Path, floor: bool = False, pos_m=(0.0, 0.0, 0.0)) -> str:
    """A MuJoCo world holding only the object of `object_xml` on a free joint (and a floor plane)."""
    source = ET.parse(object_xml).getroot()
    world = ET.Element("mujoco", model=source.get("model", "object"))
    asset = ET.SubElement(world, "asset")
    for element in source.find("asset"):
        if element.get("file"):
            element.set("file", str(Path(object_xml).parent / element.get("file")))
        asset.append(element)
    worldbody = ET.SubElement(world, "worldbody")
    if floor:
        ET.SubElement(worldbody, "geom", name="floor", type="plane", size="1 1 0.1")
    body = ET.SubElement(worldbody, "body", name="object", pos=_fmt(pos_m))
    ET.SubElement(body, "freejoint")
    body.extend(source.find("./worldbody/body/body[@name='object']"))
    return ET.tostring(world, encoding="unicode")


# ---- textures


def _prepare_texture(source: Path, target: Path, hue_shift_deg: float) -> None:
    """Downscale to TEXTURE_SIZE_PX and rotate the hue (a new look without a new image file)."""
    from PIL import Image

    try:
        with Image.open(source) as image:
            image.draft("RGB", (TEXTURE_SIZE_PX, TEXTURE_SIZE_PX))  # lets JPEG decode at reduced size
            small = image.convert("RGB").resize((TEXTURE_SIZE_PX, TEXTURE_SIZE_PX), Image.Resampling.BOX)
    except OSError as exc:
        raise CnvaeError(f"texture {source} cannot be read as an image ({exc}); use a PNG or JPEG file") from exc
    if hue_shift_deg % 360:
        hsv = np.asarray(small.convert("HSV")).copy()
        hsv[..., 0] = (hsv[..., 0].astype(np.int32) + round(hue_shift_deg / 360 * 256)) % 256
        small = Image.fromarray(hsv, mode="HSV").convert("RGB")
    small.save(target, format="PNG")


# ---- meshes: MuJoCo's legacy binary .msh and Wavefront .obj


@dataclass(frozen=True)
class MeshData:
    """Triangle mesh: vertices (N, 3) metres, per-vertex texcoords (N, 2) or (0, 2), faces (F, 3)."""

    vertices: np.ndarray
    texcoords: np.ndarray
    faces: np.ndarray


def read_mesh(path: Path) -> MeshData:
    """Read a .msh or .obj file."""
    return read_obj(path) if path.suffix.lower() == ".obj" else read_msh(path)


def read_msh(path: Path) -> MeshData:
    """Legacy MuJoCo .msh: int32 nvertex, nnormal, ntexcoord, nface; float32 data; int32 faces."""
    raw = Path(path).read_bytes()
    if len(raw) < 16:
        raise CnvaeError(f"mesh {path} is too short to be a .msh file ({len(raw)} bytes)")
    nvert, nnormal, ntexcoord, nface = (int(n) for n in np.frombuffer(raw, np.int32, 4))
    expected = 16 + 4 * (3 * nvert + 3 * nnormal + 2 * ntexcoord + 3 * nface)
    if min(nvert, nnormal, ntexcoord, nface) < 0 or len(raw) != expected or nvert < 4:
        raise CnvaeError(f"mesh {path} is not a valid .msh file (header counts do not match its {len(raw)} bytes)")
    if ntexcoord not in (0, nvert) or nnormal not in (0, nvert):
        raise CnvaeError(f"mesh {path}: normals and texcoords must be per vertex (or absent) in a .msh file")
    offset = 16
    vertices = np.frombuffer(raw, np.float32, 3 * nvert, offset).reshape(-1, 3).astype(np.float64)
    offset += 4 * 3 * (nvert + nnormal)  # normals are dropped: they change under scaling; MuJoCo recomputes them
    texcoords = np.frombuffer(raw, np.float32, 2 * ntexcoord, offset).reshape(-1, 2).astype(np.float64)
    offset += 4 * 2 * ntexcoord
    faces = np.frombuffer(raw, np.int32, 3 * nface, offset).reshape(-1, 3).copy()
    if nface and (faces.min() < 0 or faces.max() >= nvert):
        raise CnvaeError(f"mesh {path}: a face refers to a vertex that does not exist")
    return MeshData(vertices, texcoords, faces)


def write_msh(path: Path, mesh: MeshData) -> None:
    """Write a legacy .msh file (no normals)."""
    header = np.array([len(mesh.vertices), 0, len(mesh.texcoords), len(mesh.faces)], dtype=np.int32)
    with open(path, "wb") as out:
        out.write(header.tobytes())
        out.write(np.ascontiguousarray(mesh.vertices, dtype=np.float32).tobytes())
        out.write(np.ascontiguousarray(mesh.texcoords, dtype=np.float32).tobytes())
        out.write(np.ascontiguousarray(mesh.faces, dtype=np.int32).tobytes())


def read_obj(path: Path) -> MeshData:
    """A Wavefront .obj (v, vt, f; polygons fanned into triangles), re-indexed per (vertex, texcoord)."""
    positions, uvs, corners_by_face = [], [], []
    for line_number, line in enumerate(Path(path).read_text(errors="replace").splitlines(), start=1):
        parts = line.split()
        if not parts:
            continue
        try:
            if parts[0] == "v":
                positions.append([float(p) for p in parts[1:4]])
            elif parts[0] == "vt":
                uvs.append([float(p) for p in parts[1:3]])
            elif parts[0] == "f":
                corners = []
                for token in parts[1:]:
                    fields = token.split("/")
                    v = int(fields[0])
                    t = int(fields[1]) if len(fields) > 1 and fields[1] else 0
                    corners.append((v - 1 if v > 0 else len(positions) + v, t - 1 if t > 0 else len(uvs) + t if t else -1))
                corners_by_face.append(corners)
        except (ValueError, IndexError) as exc:
            raise CnvaeError(f"mesh {path}, line {line_number}: cannot parse {line.strip()!r}") from exc
    if len(positions) < 4 or not corners_by_face:
        raise CnvaeError(f"mesh {path} has fewer than 4 vertices or no faces")
    index_of: dict[tuple[int, int], int] = {}
    faces = []
    for corners in corners_by_face:
        ids = [index_of.setdefault(corner, len(index_of)) for corner in corners]
        faces.extend([ids[0], ids[i], ids[i + 1]] for i in range(1, len(ids) - 1))
    keys = list(index_of)
    try:
        vertices = np.array([positions[v] for v, _ in keys], dtype=np.float64)
        has_uv = all(t >= 0 for _, t in keys) and uvs
        texcoords = np.array([uvs[t] for _, t in keys], dtype=np.float64) if has_uv else np.zeros((0, 2))
    except IndexError as exc:
        raise CnvaeError(f"mesh {path}: a face refers to a vertex or texcoord that does not exist") from exc
    if has_uv:
        texcoords[:, 1] = 1.0 - texcoords[:, 1]  # OBJ's v runs upward; MuJoCo's .msh texcoords downward
    return MeshData(vertices, texcoords, np.array(faces, dtype=np.int32))
