"""Small-matrix linear algebra whose results do not depend on numpy's BLAS kernels.

numpy sends ``@``, ``np.dot``, ``np.linalg.norm`` (no axis), ``solve``, ``lstsq`` and ``pinv`` to
OpenBLAS/LAPACK, whose kernel is picked per processor (``OPENBLAS_CORETYPE``: Haswell, SkylakeX,
Zen, ...). Kernels sum in other orders and fuse other products, so the same call gives results a
few ulps apart on another machine; through the home-pose IK and the object's yaw at reset those
ulps reach the physics and, at edges, the rendered pixels. The routines here use only elementwise
products and numpy's reductions (a fixed summation order for a given shape) and MuJoCo's Cholesky
(compiled once, no dispatch), so they give the same bits on every x86 processor and core type.

They are meant for the small systems of the controller, the IK and the fits (a few to a few
thousand rows, a handful of columns); large products belong in torch.
"""
from __future__ import annotations

import mujoco
import numpy as np


def matmul(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """``a @ b`` for ``a`` of any rank (its last axis is summed) and ``b`` 1-D or 2-D, without BLAS."""
    a, b = np.asarray(a), np.asarray(b)
    if a.ndim < 1 or b.ndim not in (1, 2) or a.shape[-1] != b.shape[0]:
        raise ValueError(f"matmul: shapes {a.shape} and {b.shape} do not align (b must be 1-D or 2-D)")
    if b.ndim == 1:
        return np.sum(a * b, axis=-1)
    return np.sum(a[..., :, None] * b, axis=-2)


def dot(a: np.ndarray, b: np.ndarray) -> float:
    """The inner product of two vectors, without BLAS."""
    return float(np.sum(np.asarray(a) * np.asarray(b)))


def norm(v: np.ndarray, axis: int | None = None) -> np.ndarray | float:
    """Euclidean norm of a vector (``axis=None``: of all entries) or along ``axis``, without BLAS."""
    v = np.asarray(v)
    squares = np.sum(v * v, axis=axis)
    return float(np.sqrt(squares)) if axis is None else np.sqrt(squares)


def solve_spd(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """x with ``a x = b`` for a symmetric positive-definite ``a`` (n, n); ``b`` is (n,) or (n, k).

    MuJoCo's Cholesky factorisation and substitution; a matrix that is not positive definite
    raises ValueError.
    """
    factor = np.array(a, dtype=np.float64, order="C")
    n = factor.shape[0]
    if factor.shape != (n, n):
        raise ValueError(f"solve_spd needs a square matrix, got shape {factor.shape}")
    rank = mujoco.mju_cholFactor(factor, 0.0)
    if rank != n:
        raise ValueError(f"solve_spd: the matrix is not positive definite (rank {rank} of {n})")
    rhs = np.array(b, dtype=np.float64)
    columns = rhs.reshape(n, -1)
    solution = np.empty_like(columns)
    for k in range(columns.shape[1]):
        column = np.ascontiguousarray(columns[:, k])
        out = np.empty(n)
        mujoco.mju_cholSolve(out, factor, column)
        solution[:, k] = out
    return solution.reshape(rhs.shape)


def lstsq(x: np.ndarray, y: np.ndarray) -> np.ndarray:
    """The least-squares w of ``x w ~ y`` for ``x`` (n, d) of full column rank, by the normal equations."""
    x = np.asarray(x, dtype=np.float64)
    xt = x.T
    return solve_spd(matmul(xt, x), matmul(xt, np.asarray(y, dtype=np.float64)))


def left_inverse(a: np.ndarray) -> np.ndarray:
    """``(a^T a)^-1 a^T``: the pseudo-inverse of a matrix of full column rank."""
    a = np.asarray(a, dtype=np.float64)
    return solve_spd(matmul(a.T, a), a.T.copy())
