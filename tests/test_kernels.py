"""Numba kernels against their numpy references in wbloc.control and wbloc.field."""

import math

import numpy as np
import pytest

from wbloc.hedac import control, set_threads
from wbloc.hedac._fast import control as fast_control
from wbloc.hedac._fast import field as kernels
from wbloc.hedac.field import (eps_from_sigma, footprint_radius_cells, footprint_reach_cells, laplacian_neumann,
                         stamp_coverage)
from wbloc.hedac.grid import Grid
from wbloc.hedac._fast.grid import Padding
from wbloc.hedac._fast.stamp import add_footprints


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
        fast_control._damped_least_squares(A, b, free, damping, out)
        # normal equations: round-off grows as (|A| / lambda)^2
        tol = 1e-14 * max(1.0, (np.linalg.norm(A, 2) / damping) ** 2) if damping else 1e-9
        np.testing.assert_allclose(out, expected, rtol=0, atol=tol * np.abs(expected).max())
        assert np.all(out[free == 0] == 0.0)


def test_gram_det_equals_numpy_and_vanishes_for_deficient_rank() -> None:
    rng = np.random.default_rng(0)
    for rows in (2, 3, 6):
        J = rng.normal(size=(rows, 7))
        assert fast_control._gram_det(J, rows) == pytest.approx(np.linalg.det(J @ J.T), rel=1e-10)
    J = rng.normal(size=(6, 7))
    J[:, 4:] = 0.0  # moved by 4 joints only: rank 4 in 6-D
    assert abs(fast_control._gram_det(J, 6)) <= 1e-12 * np.linalg.det(J[:4] @ J[:4].T)
    assert control.manipulability(J) <= 1e-6


STAMP_GRIDS = [Grid((0.0, 0.0), 0.01, (40, 30)), Grid((0.1, -0.2, 0.0), 0.02, (12, 10, 9)),
               Grid((0.25, -0.25, 0.1), 0.01, (30, 30, 30))]


@pytest.mark.parametrize("grid", STAMP_GRIDS, ids=["2d", "3d-small", "3d"])
@pytest.mark.parametrize("sigma_cells", [0.3, 0.6, 1.0, 1.3])  # footprint radius 1..4 cells
def test_stamp_equals_reference(grid: Grid, sigma_cells: float) -> None:
    """The compiled stamp adds what the per-agent reference adds, also for agents at and beyond the borders."""
    eps = eps_from_sigma(sigma_cells * grid.cell)
    radius = footprint_radius_cells(grid, eps)
    rng = np.random.default_rng(int(10 * sigma_cells))
    lo, hi = np.array(grid.lower), np.array(grid.upper)
    pts = rng.uniform(lo - 3 * grid.cell, hi + 3 * grid.cell, (300, grid.dim))
    expected = np.zeros(grid.shape)
    total_ref = stamp_coverage(grid, expected, pts, eps, 0.02) / grid.cell_volume
    fk, reach = Padding(grid), footprint_reach_cells(grid, eps)
    cov = np.zeros(fk.shape3)
    total = add_footprints(cov, fk.lower, fk.cell, fk.points3(pts), eps * eps, radius, reach, 0.02, 1)
    assert total == pytest.approx(total_ref, rel=1e-12)
    np.testing.assert_allclose(cov.reshape(grid.shape), expected, rtol=1e-12, atol=1e-15 * expected.max())


def test_stamp_does_not_depend_on_chunks_or_threads() -> None:
    grid = STAMP_GRIDS[2]
    eps = eps_from_sigma(grid.cell)
    fk, radius, reach = Padding(grid), footprint_radius_cells(grid, eps), footprint_reach_cells(grid, eps)
    pts = np.random.default_rng(1).normal(np.array(grid.lower) + 0.15, 0.05, (800, 3))  # clustered
    results = []
    for threads, chunks in [(1, 1), (2, 2), (2, 3), (1, 5)]:
        set_threads(threads)
        cov = np.full(fk.shape3, 0.5)
        total = add_footprints(cov, fk.lower, fk.cell, pts, eps * eps, radius, reach, 0.02, chunks)
        results.append((total, cov))
    set_threads(1)
    for total, cov in results[1:]:
        assert total == results[0][0]
        np.testing.assert_array_equal(cov, results[0][1])


def test_support_box_is_the_smallest_box_holding_every_positive_cell() -> None:
    p = np.zeros((6, 7, 8))
    p[1, 2, 3] = p[4, 5, 3] = p[2, 3, 6] = 0.5
    np.testing.assert_array_equal(kernels.support_box(p), [1, 5, 2, 6, 3, 7])
    assert kernels.support_box(np.ones((3, 4, 1))).tolist() == [0, 3, 0, 4, 0, 1]
    assert kernels.support_box(np.zeros((3, 4, 5))).tolist() == [0] * 6


@pytest.mark.parametrize("seed", range(20))
def test_compiled_support_box_equals_the_bounds_of_numpy_nonzero(seed: int) -> None:
    rng = np.random.default_rng(seed)
    shape = tuple(rng.integers(1, 9, 3))
    p = np.where(rng.random(shape) < rng.choice([0.01, 0.1, 0.5]), rng.random(shape), -rng.random(shape))
    where = np.nonzero(p > 0)
    expected = [v for w in where for v in (w.min(), w.max() + 1)] if where[0].size else [0] * 6
    assert kernels.support_box(p).tolist() == expected


@pytest.mark.parametrize("uniform", [False, True], ids=["any-target", "uniform-target"])
def test_in_place_heat_step_equals_stencil_for_any_chunks_or_threads(uniform: bool) -> None:
    """Two substeps of the in-place heat step: the Neumann stencil plus the source, the same to
    the bit for any number of chunks and threads."""
    rng = np.random.default_rng(3)
    shape = (13, 11, 9)
    u0, cov = rng.uniform(0, 1, shape), rng.uniform(0, 2, shape)
    p = np.zeros(shape)
    p[2:9, 3:11, 1:7] = 1.5 if uniform else rng.uniform(0.5, 2, (7, 8, 6))
    box = kernels.support_box(p)
    p_uniform = kernels.uniform_value(p, box)
    assert (p_uniform == 1.5) if uniform else (p_uniform == 0.0)
    coef, gain, inv_total = 0.12, 0.3, 0.8
    expected = u0.copy()
    for _ in range(2):
        expected = (expected + coef * laplacian_neumann(expected, 1.0)
                    + gain * np.maximum(p - cov * inv_total, 0.0) ** 2)
    results = []
    for threads, chunks in [(1, 1), (2, 2), (2, 3), (1, 13)]:
        set_threads(threads)
        u = u0.copy()
        kernels._diffuse(u, p, cov, inv_total, coef, gain, 2, box, p_uniform, np.zeros((chunks, 4) + shape[1:]))
        results.append(u)
    set_threads(1)
    np.testing.assert_allclose(results[0], expected, rtol=1e-13)
    for u in results[1:]:
        np.testing.assert_array_equal(u, results[0])


def test_vectorised_exp_is_within_one_ulp_of_math_exp() -> None:
    from wbloc.hedac._fast.stamp import _exp_into
    x = np.concatenate([np.linspace(-708, 708, 100_001), np.random.default_rng(5).uniform(-2, 2, 10_000), [0.0]])
    out, bits = np.empty_like(x), np.empty(x.size, dtype=np.int64)
    _exp_into(x, out, bits)
    expected = np.array([math.exp(v) for v in x])
    assert np.all(np.abs(out - expected) <= np.spacing(expected))
    assert out[-1] == 1.0


def test_the_fields_byte_count_is_the_hand_count_on_the_cube() -> None:
    """The cube's field (50^3 cells, a uniform target over all of them, one explicit substep, footprints of
    reach 3 cells): per step 16 B in each of an agent's 6^3 footprint cells, the source's integral reading the
    coverage (8 B a cell), the stencil reading and writing u (16 B) and the source's pass reading and writing u
    and reading the coverage (24 B)."""
    from wbloc.bench import field_bytes_per_step
    from wbloc.experiments.builders import make_policy, make_robot
    from wbloc.experiments.scenario import SCENARIO_DIR, load_scenario

    cube = load_scenario(SCENARIO_DIR / "cube_kinematic.toml")
    robot = make_robot(cube.robot)
    cells = 50 ** 3
    ee, body = (make_policy(cube, robot, v) for v in ("ee", "links5-7"))
    assert field_bytes_per_step(ee) == 16 * 6 ** 3 + 8 * cells + 16 * cells + 24 * cells
    assert field_bytes_per_step(body) - field_bytes_per_step(ee) == 16 * 6 ** 3 * (len(body.agents) - 1)


@pytest.mark.parametrize("shape", [(30, 24), (16, 18, 14)])
def test_the_benchs_vectorised_stamp_is_eq_7_as_the_reference_stamps_it(shape: tuple[int, ...]) -> None:
    """The bench's independent numpy step stamps what the reference does (to rounding), agents near the borders
    and outside the grid included, and returns the same integral."""
    from wbloc.bench import vectorised_stamp
    from wbloc.hedac.field import stamp_coverage

    grid = Grid(lower=(0.0,) * len(shape), cell=0.01, shape=shape)
    rng = np.random.default_rng(3)
    points = rng.uniform(-0.02, 0.01 * np.array(shape) + 0.02, size=(200, len(shape)))
    eps = eps_from_sigma(0.013)
    reference, vectorised = np.zeros(shape), np.zeros(shape)
    added = stamp_coverage(grid, reference, points, eps, 0.02), vectorised_stamp(grid, vectorised, points, eps, 0.02)
    np.testing.assert_allclose(vectorised, reference, rtol=1e-12, atol=1e-15)
    assert added[1] == pytest.approx(added[0], rel=1e-12)
