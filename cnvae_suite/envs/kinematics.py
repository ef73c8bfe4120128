"""Inverse kinematics for the home pose: the gripper straight down at the working height."""
from __future__ import annotations

import mujoco
import numpy as np

from cnvae_suite import portable_linalg as pl
from cnvae_suite.errors import CnvaeError


def straight_down_rotation(rotation: np.ndarray) -> np.ndarray:
    """The rotation nearest to ``rotation`` whose most downward-pointing axis points exactly down.

    The default UR5e joint configuration leaves the approach axis a few degrees off vertical; the
    eye-in-hand camera looks along it, so straightening it makes the camera look straight down.
    """
    rotation = np.asarray(rotation, dtype=float).reshape(3, 3)
    axis_index = int(np.argmin(rotation[2, :]))
    approach = rotation[:, axis_index]
    down = np.array([0.0, 0.0, -1.0])
    cross = np.cross(approach, down)
    sin_angle = pl.norm(cross)
    cos_angle = pl.dot(approach, down)
    if sin_angle < 1e-12:
        return rotation.copy()
    k = cross / sin_angle
    skew = np.array([[0, -k[2], k[1]], [k[2], 0, -k[0]], [-k[1], k[0], 0]])
    align = np.eye(3) + sin_angle * skew + (1 - cos_angle) * pl.matmul(skew, skew)
    return pl.matmul(align, rotation)


def orientation_error(target: np.ndarray, current: np.ndarray) -> np.ndarray:
    """Axis-angle-like error (3,) that rotates ``current`` towards ``target`` (both 3x3)."""
    return 0.5 * sum(np.cross(current[:, i], target[:, i]) for i in range(3))


def solve_site_pose(
    model: mujoco.MjModel,
    data: mujoco.MjData,
    site_id: int,
    qpos_indexes: np.ndarray,
    dof_indexes: np.ndarray,
    target_pos: np.ndarray,
    target_rot: np.ndarray,
    iterations: int = 300,
    damping: float = 1e-4,
    tolerance: float = 1e-7,
) -> np.ndarray:
    """Damped least-squares IK on the given joints; returns their qpos and leaves it in ``data``."""
    jacp = np.zeros((3, model.nv))
    jacr = np.zeros((3, model.nv))
    for _ in range(iterations):
        mujoco.mj_kinematics(model, data)
        mujoco.mj_comPos(model, data)
        pos = data.site_xpos[site_id]
        rot = data.site_xmat[site_id].reshape(3, 3)
        error = np.concatenate([target_pos - pos, orientation_error(target_rot, rot)])
        if pl.dot(error, error) < tolerance**2:
            break
        mujoco.mj_jacSite(model, data, jacp, jacr, site_id)
        jac = np.vstack([jacp[:, dof_indexes], jacr[:, dof_indexes]])
        step = pl.matmul(jac.T, pl.solve_spd(pl.matmul(jac, jac.T) + damping * np.eye(6), error))
        data.qpos[qpos_indexes] += step
    else:
        residual = pl.norm(error)
        if residual > 1e-4:
            raise CnvaeError(
                f"home pose {np.round(target_pos, 3).tolist()} is out of the arm's reach "
                f"(IK residual {residual:.4f}); choose a lower working height"
            )
    return data.qpos[qpos_indexes].copy()
