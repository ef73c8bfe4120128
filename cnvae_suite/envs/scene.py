"""The pre-grasp scene: a matte green table in a bare room, set up for cheap 64x64 renders.

Rendering dominates every stage of the benchmark (shared/docs/robosuite_notes.md): the floor's
planar reflection and MSAA (in ``mjr_readPixels``) are the costliest parts of a render. This module
builds the table arena without either, and without the walls, legs and skybox that a downward
eye-in-hand camera never sees.
"""
from __future__ import annotations

import numpy as np
from robosuite.models.arenas import TableArena
from robosuite.models.base import MujocoXML

TABLE_GREEN_RGBA = (0.18, 0.55, 0.22, 1.0)
FLOOR_GREY_RGBA = (0.45, 0.45, 0.45, 1.0)
# Half-extent (m) of the table top's green visual, beyond the 0.4 m collision top: the camera sees
# about 0.3 m around the gripper, and the gripper goes 0.13 m from the centre plus the camera's
# 6 cm offset. A visible table edge tells where the gripper is on the table, not where the object
# is relative to it; the random walks never move the object, so the encoder learnt the edge as a
# position cue and misread every trial whose object started elsewhere (spurious stops off the goal).
TABLE_VISUAL_HALF_EXTENT_M = 0.8


class GreenTableArena(TableArena):
    """robosuite's TableArena with a matte plain green top, a matte floor and nothing else."""

    def __init__(
        self,
        table_full_size: tuple[float, float, float] = (0.8, 0.8, 0.05),
        table_friction: tuple[float, float, float] = (1.0, 5e-3, 1e-4),
        table_offset: tuple[float, float, float] = (0.0, 0.0, 0.8),
    ) -> None:
        super().__init__(
            table_full_size=table_full_size,
            table_friction=table_friction,
            table_offset=np.array(table_offset),
            has_legs=False,
        )
        self._strip_for_fast_rendering()

    def _strip_for_fast_rendering(self) -> None:
        asset = self.root.find("asset")
        for element in list(asset):
            if element.tag in ("texture", "material"):
                asset.remove(element)
        asset.append(_element("material", name="table_green", rgba=_fmt(TABLE_GREEN_RGBA),
                              reflectance="0", specular="0", shininess="0"))
        asset.append(_element("material", name="floor_matte", rgba=_fmt(FLOOR_GREY_RGBA),
                              reflectance="0", specular="0", shininess="0"))
        for geom in list(self.worldbody.iter("geom")):
            name = geom.get("name", "")
            if name.startswith("wall_"):
                self.worldbody.remove(geom)
            elif name == "floor":
                geom.set("material", "floor_matte")
            elif name == "table_visual":
                geom.set("material", "table_green")
                half = [float(v) for v in geom.get("size").split()]
                geom.set("size", _fmt([max(half[0], TABLE_VISUAL_HALF_EXTENT_M), max(half[1], TABLE_VISUAL_HALF_EXTENT_M), half[2]]))
        for leg in list(self.table_legs_visual):
            parent = self.table_body
            if leg in list(parent):
                parent.remove(leg)
        self.table_legs_visual = []


# Visual geoms of the arm, its mount and the gripper (about 150k mesh faces) sit behind or above the downward
# eye-in-hand camera. They move to this geom group, which the eye-in-hand render switches off;
# other cameras (front view, videos) still show them.
HIDDEN_FROM_EYE_IN_HAND_GROUP = 2


def hide_from_eye_in_hand(robot_model: MujocoXML, gripper_model: MujocoXML) -> None:
    """Move the visual geoms (group 1) of the arm, its mount and the gripper to the hidden group.

    The fingertips reach into the image corners, and the 2F-140's passive finger joints swing as
    the arm accelerates and settle for seconds after a reset: a cue about time and acceleration,
    not position, that the encoder would otherwise learn (it made the start view special).
    """
    for model in (robot_model, gripper_model):
        for geom in model.worldbody.iter("geom"):
            if geom.get("group") == "1":
                geom.set("group", str(HIDDEN_FROM_EYE_IN_HAND_GROUP))


def use_low_poly_gripper_visuals(gripper_model: MujocoXML) -> None:
    """Draw the gripper with its collision meshes: a tenth of the faces, the same silhouette at 64x64."""
    mesh_names = {mesh.get("name") for mesh in gripper_model.asset.iter("mesh")}
    for geom in gripper_model.worldbody.iter("geom"):
        mesh = geom.get("mesh")
        if mesh and mesh.endswith("_vis") and mesh[: -len("_vis")] in mesh_names:
            geom.set("mesh", mesh[: -len("_vis")])


def configure_fast_rendering(model: MujocoXML) -> None:
    """Turn off MSAA and keep the offscreen buffer small in a merged task model."""
    visual = _child(model.root, "visual")
    quality = _child(visual, "quality")
    quality.set("offsamples", "0")
    quality.set("shadowsize", "0")
    global_ = _child(visual, "global")
    global_.set("offwidth", "640")
    global_.set("offheight", "480")


def _child(parent, tag: str):
    """The first ``tag`` child of ``parent``, appended empty if it has none (to set attributes on)."""
    child = parent.find(tag)
    if child is None:
        child = _element(tag)
        parent.append(child)
    return child


def _element(tag: str, **attrib: str):
    import xml.etree.ElementTree as ET

    return ET.Element(tag, attrib=attrib)


def _fmt(values) -> str:
    return " ".join(f"{v:g}" for v in values)
