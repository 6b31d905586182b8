"""Small numba kernels against their numpy references in wbloc.control."""

import numpy as np
import pytest

from wbloc import control, kernels


@pytest.mark.parametrize("damping", [0.05, 1e-3, 0.0])
@pytest.mark.parametrize("rows", [3, 6, 12, 18])
def test_damped_least_squares_equals_svd_reference(damping, rows) -> None:
    """Cholesky of the normal equations (or the SVD without damping) gives the reference's solution,
    with frozen joints getting exactly 0."""
    rng = np.random.default_rng(rows)
    for trial in range(20):
        A = rng.normal(size=(rows, 7)) * rng.uniform(0.01, 1.0, size=7)
        b = rng.normal(size=rows)
        free = (rng.random(7) > 0.3).astype(float) if trial % 2 else np.ones(7)
        if damping == 0.0 and free.sum() > rows:
            continue  # underdetermined without damping: minimum norm, fine, but compare only well-posed ones
        expected = control.consensus_velocity([A], [b], np.ones(1), damping, free)
        out = np.empty(7)
        kernels._damped_least_squares(A, b, free, damping, out)
        # normal equations: round-off grows as (|A| / lambda)^2
        tol = 1e-14 * max(1.0, (np.linalg.norm(A, 2) / damping) ** 2) if damping else 1e-9
        np.testing.assert_allclose(out, expected, rtol=0, atol=tol * np.abs(expected).max())
        assert np.all(out[free == 0] == 0.0)


def test_gram_det_equals_numpy_and_vanishes_for_deficient_rank() -> None:
    rng = np.random.default_rng(0)
    for rows in (2, 3, 6):
        J = rng.normal(size=(rows, 7))
        assert kernels._gram_det(J, rows) == pytest.approx(np.linalg.det(J @ J.T), rel=1e-10)
    J = rng.normal(size=(6, 7))
    J[:, 4:] = 0.0  # moved by 4 joints only: rank 4 in 6-D
    assert abs(kernels._gram_det(J, 6)) <= 1e-12 * np.linalg.det(J[:4] @ J[:4].T)
    assert control.manipulability(J) <= 1e-6
