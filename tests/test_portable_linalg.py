"""The BLAS-free small linear algebra agrees with numpy's and refuses what it cannot do."""
from __future__ import annotations

import numpy as np
import pytest

from cnvae_suite import portable_linalg as pl


@pytest.mark.parametrize("shapes", [((3, 3), (3, 3)), ((3, 3), (3,)), ((3,), (3, 2)), ((8, 3), (3, 3)),
                                    ((4, 5, 3), (3, 3)), ((6,), (6,))])
def test_matmul_matches_numpy(shapes):
    rng = np.random.default_rng(0)
    a, b = rng.normal(size=shapes[0]), rng.normal(size=shapes[1])
    np.testing.assert_allclose(pl.matmul(a, b), a @ b, rtol=1e-12, atol=1e-12)


def test_matmul_refuses_shapes_that_do_not_align():
    with pytest.raises(ValueError, match="do not align"):
        pl.matmul(np.ones((2, 3)), np.ones((2, 3)))


def test_norm_and_dot_match_numpy():
    v = np.array([3.0, -4.0, 12.0])
    assert pl.norm(v) == 13.0 and pl.dot(v, v) == 169.0
    np.testing.assert_allclose(pl.norm(np.ones((4, 2)), axis=1), np.sqrt(2.0) * np.ones(4))


def test_solve_spd_lstsq_and_left_inverse_match_lapack():
    rng = np.random.default_rng(1)
    x = rng.normal(size=(50, 3))
    a = x.T @ x + 0.1 * np.eye(3)
    b = rng.normal(size=(3, 2))
    np.testing.assert_allclose(pl.solve_spd(a, b), np.linalg.solve(a, b), rtol=1e-10)
    np.testing.assert_allclose(pl.solve_spd(a, b[:, 0]), np.linalg.solve(a, b[:, 0]), rtol=1e-10)
    y = rng.normal(size=(50, 2))
    np.testing.assert_allclose(pl.lstsq(x, y), np.linalg.lstsq(x, y, rcond=None)[0], rtol=1e-9, atol=1e-12)
    np.testing.assert_allclose(pl.left_inverse(x), np.linalg.pinv(x), rtol=1e-9, atol=1e-12)


def test_solve_spd_refuses_a_matrix_that_is_not_positive_definite():
    with pytest.raises(ValueError, match="not positive definite"):
        pl.solve_spd(np.array([[1.0, 2.0], [2.0, 1.0]]), np.ones(2))
