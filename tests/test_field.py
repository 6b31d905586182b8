"""The HEDAC field: conservation, agreement of the fast and reference paths, the metric."""

import math

import numpy as np
import pytest

from wbloc import load_scenario
from wbloc.experiments import SCENARIO_DIR
from wbloc.hedac import field as F
from wbloc.hedac import set_threads, targets
from wbloc.hedac._fast import field as kernels
from wbloc.hedac._fast.grid import Padding
from wbloc.hedac.grid import Grid, sample_multilinear

GRIDS = [Grid((0.0, 0.0), 0.01, (40, 30)), Grid((0.1, -0.2, 0.0), 0.02, (12, 10, 9))]


def _random_field(grid: Grid, seed: int = 0) -> np.ndarray:
    return np.random.default_rng(seed).uniform(0, 1, grid.shape)


@pytest.mark.parametrize("grid", GRIDS, ids=["2d", "3d"])
def test_heat_conserved_without_source(grid: Grid) -> None:
    u0 = _random_field(grid)
    zero = np.zeros(grid.shape)
    dt, alpha = 0.5, 2e-4
    explicit = F.heat_step_explicit(grid, u0, zero, alpha, 1.0, dt)
    exact = F.DctHeatSolver(grid, alpha, 1.0, dt).step(u0, zero)
    shape3 = Padding(grid).shape3
    fast, work = u0.copy().reshape(shape3), np.zeros((1, 4) + shape3[1:])
    z3 = zero.reshape(shape3)  # p = cov = 0: no source
    coef, box = alpha * dt / 8 / grid.cell**2, kernels.support_box(z3)
    kernels._diffuse(fast, z3, z3, 0.0, coef, 1.0, 8, box, 0.0, work)
    fast = fast.reshape(grid.shape)
    for u in (explicit, exact, fast):
        assert abs(u.sum() - u0.sum()) < 1e-12 * u0.size
        assert not np.allclose(u, u0)  # it did diffuse


@pytest.mark.parametrize("grid", GRIDS, ids=["2d", "3d"])
def test_uniform_field_stays_uniform(grid: Grid) -> None:
    u0 = np.full(grid.shape, 3.0)
    zero = np.zeros(grid.shape)
    for u in (F.heat_step_explicit(grid, u0, zero, 1e-3, 1.0, 0.2), F.DctHeatSolver(grid, 1e-3, 1.0, 0.2).step(u0, zero)):
        np.testing.assert_allclose(u, 3.0, rtol=0, atol=1e-12)


@pytest.mark.parametrize("grid", GRIDS, ids=["2d", "3d"])
def test_source_adds_beta_dt_per_tick(grid: Grid) -> None:
    s = F.heat_source(grid, _random_field(grid, 1) - 0.5)
    assert grid.integral(s) == pytest.approx(1.0)
    u = F.heat_step_explicit(grid, np.zeros(grid.shape), s, 1e-3, 2.0, 0.1)
    assert grid.integral(u) == pytest.approx(2.0 * 0.1)


@pytest.mark.parametrize("grid", GRIDS, ids=["2d", "3d"])
def test_dct_step_equals_fine_explicit_steps(grid: Grid) -> None:
    """Smooth fields: the exact step and many small explicit steps agree to the Euler error."""
    c = grid.centres()
    bump = np.exp(-np.sum((c - c.mean(0) - 0.02) ** 2, axis=1) / (2 * (4 * grid.cell) ** 2)).reshape(grid.shape)
    u0, s = bump, F.heat_source(grid, bump[::-1].copy())
    alpha, dt = 2 * grid.cell**2, 1.0  # 2 cells^2 of diffusion in the tick
    exact = F.DctHeatSolver(grid, alpha, 1.0, dt).step(u0, s)
    fine = u0
    for _ in range(200):
        fine = F.heat_step_explicit(grid, fine, s, alpha, 1.0, dt / 200)
    assert np.abs(exact - fine).max() < 1e-3 * np.abs(exact).max()
    assert np.abs(exact - u0).max() > 0.05 * np.abs(exact).max()  # it moved


def test_explicit_substeps_respect_stability_limit() -> None:
    g2, g3 = GRIDS
    for g, limit in ((g2, 0.25), (g3, 1 / 6)):
        n = F.explicit_substeps(g, 0.05, 0.02)
        assert 0.05 * 0.02 / n / g.cell**2 <= limit + 1e-12
        assert 0.05 * 0.02 / (n - 1) / g.cell**2 > limit if n > 1 else True


def _scenario_fields():
    for path in sorted(SCENARIO_DIR.glob("*.toml")):
        s = load_scenario(path)
        yield path.stem, s


@pytest.mark.parametrize("name,scenario", list(_scenario_fields()), ids=lambda v: v if isinstance(v, str) else "")
def test_heat_step_bounded_at_every_scenario_tick(name, scenario) -> None:
    """Maximum principle: no new extremes beyond what the source adds, at the scenario's tick."""
    grid, f = scenario.grid.grid(), scenario.field
    rng = np.random.default_rng(0)
    u = rng.uniform(-1, 1, grid.shape)
    s = F.heat_source(grid, rng.uniform(-1, 1, grid.shape))
    dt = scenario.run.dt * 10  # well beyond the tick: the step must stay stable
    if f.solver == "dct":
        new = F.DctHeatSolver(grid, f.alpha, f.beta, dt).step(u, s)
    else:
        new = F.heat_step_explicit(grid, u, s, f.alpha, f.beta, dt)
    assert new.min() >= u.min() - 1e-9
    assert new.max() <= u.max() + f.beta * dt * s.max() + 1e-9


@pytest.mark.parametrize("grid", GRIDS, ids=["2d", "3d"])
@pytest.mark.parametrize("solver", ["explicit", "dct"])
@pytest.mark.parametrize("alpha", [3e-4, 3e-3], ids=["one-substep", "substeps"])
@pytest.mark.parametrize("kind", ["gmm", "box"])
def test_fast_path_equals_reference(grid: Grid, solver: str, alpha: float, kind: str) -> None:
    """Also with a target that is zero outside a box: the fast path skips the source there."""
    if kind == "gmm":
        target = targets.gaussian_mixture(grid, [grid.centres().mean(0)], [[0.05] * grid.dim], [1.0])
    else:
        lo, size = np.array(grid.lower), np.array(grid.upper) - np.array(grid.lower)
        target = targets.uniform_box(grid, lo + 0.2 * size, lo + 0.7 * size)
    kw = dict(alpha=alpha, beta=1.0, sigma=1.5 * grid.cell, dt=0.05, solver=solver)
    fast = F.HeatField(grid, target, backend="numba", **kw)
    ref = F.HeatField(grid, target, backend="numpy", **kw)
    rng = np.random.default_rng(4)
    lo, hi = np.array(grid.lower), np.array(grid.upper)
    for _ in range(6):
        pts = rng.uniform(lo - 0.05, hi + 0.05, (25, grid.dim))  # some outside the domain
        assert fast.step(pts) == pytest.approx(ref.step(pts), rel=1e-12)
        np.testing.assert_allclose(fast.coverage, ref.coverage, rtol=1e-12, atol=1e-15)
        np.testing.assert_allclose(fast.u, ref.u, rtol=1e-10, atol=1e-12 * np.abs(ref.u).max())
        np.testing.assert_allclose(fast.source, ref.source, rtol=1e-10, atol=1e-12 * ref.source.max())
        (vf, gf), (vr, gr) = fast.sample(pts), ref.sample(pts)
        np.testing.assert_allclose(vf, vr, rtol=1e-10, atol=1e-12 * np.abs(vr).max())
        np.testing.assert_allclose(gf, gr, rtol=1e-10, atol=1e-12 * np.abs(gr).max())


@pytest.mark.parametrize("grid", GRIDS, ids=["2d", "3d"])
def test_metric_is_zero_when_coverage_equals_target(grid: Grid) -> None:
    target = targets.normalized(grid, _random_field(grid, 5))
    e = F.residual(target, F.coverage_density(grid, 7.0 * target))
    assert F.ergodic_metric(grid, target, e) == pytest.approx(0.0, abs=1e-12)
    assert F.ergodic_metric(grid, target, target) > 0  # no coverage: e = p


def test_ergodicity_starts_at_one_and_falls() -> None:
    grid = GRIDS[0]
    target = targets.uniform_box(grid, grid.lower, grid.upper)
    f = F.HeatField(grid, target, alpha=1e-3, beta=1.0, sigma=0.02, dt=0.02)
    first = f.step(np.array([[0.2, 0.15]]))
    later = [f.step(np.array([[0.05 + 0.01 * k, 0.15]])) for k in range(20)]
    assert first < 1.0 and later[-1] < first


@pytest.mark.parametrize("grid", GRIDS, ids=["2d", "3d"])
def test_footprint_covers_the_cells_within_the_cutoff(grid: Grid) -> None:
    """An agent covers exactly the cells whose centres lie within FOOTPRINT_CUTOFF sigma along every axis."""
    sigma = 1.3 * grid.cell
    rng = np.random.default_rng(8)
    centres = grid.centres().reshape(grid.shape + (grid.dim,))
    for x in rng.uniform(np.array(grid.lower) + 0.03, np.array(grid.upper) - 0.03, (5, grid.dim)):
        cov = np.zeros(grid.shape)
        F.stamp_coverage(grid, cov, x[None], F.eps_from_sigma(sigma), 1.0)
        within = np.all(np.abs(centres - x) <= F.FOOTPRINT_CUTOFF * sigma, axis=-1)
        np.testing.assert_array_equal(cov > 0, within)


def test_footprint_integral_is_gaussian_volume() -> None:
    """Eq. 7 over dt for one interior agent adds (2 pi sigma^2)^(d/2) dt, up to truncation."""
    for grid in GRIDS:
        sigma = 1.2 * grid.cell
        cov = np.zeros(grid.shape)
        centre = np.array(grid.lower) + np.array(grid.shape) * grid.cell / 2 + 0.003
        added = F.stamp_coverage(grid, cov, centre[None], F.eps_from_sigma(sigma), 0.1)
        expected = (2 * math.pi * sigma**2) ** (grid.dim / 2) * 0.1
        assert added == pytest.approx(expected, rel=0.03)
        assert grid.integral(cov) == pytest.approx(added)


@pytest.mark.parametrize("grid", GRIDS, ids=["2d", "3d"])
def test_multilinear_sampling_is_exact_for_linear_fields(grid: Grid) -> None:
    slope = np.array([2.0, -1.0, 0.5][: grid.dim])
    u = (grid.centres() @ slope).reshape(grid.shape)
    rng = np.random.default_rng(6)
    lo = np.array(grid.lower) + grid.cell  # away from the flat half-cell rims
    hi = np.array(grid.upper) - grid.cell
    pts = rng.uniform(lo, hi, (50, grid.dim))
    val, grad = sample_multilinear(grid, u, pts)
    np.testing.assert_allclose(val, pts @ slope, atol=1e-12)
    np.testing.assert_allclose(grad, np.broadcast_to(slope, grad.shape), atol=1e-9)
    # outside: the value at the nearest point of the box, no gradient along the clamped axes
    inside = pts[0]
    outside = inside.copy()
    outside[0] = grid.upper[0] + 0.1
    edge = inside.copy()
    edge[0] = grid.upper[0] - grid.cell / 2  # the outermost cell centre along x
    (v_out, v_edge), (g_out, g_edge) = sample_multilinear(grid, u, np.stack([outside, edge]))
    assert v_out == pytest.approx(v_edge)
    assert g_out[0] == 0 and g_out[1:] == pytest.approx(slope[1:])


@pytest.mark.parametrize("alpha", [3e-4, 3e-3], ids=["one-substep", "substeps"])
def test_fast_path_does_not_depend_on_threads(alpha: float) -> None:
    """One substep runs the stamp and the stencil side by side, several run them in turn: the same to the bit."""
    grid = GRIDS[1]
    target = targets.uniform_box(grid, np.array(grid.lower) + 0.04, np.array(grid.upper) - 0.04)
    rng = np.random.default_rng(9)
    paths = [rng.uniform(grid.lower, grid.upper, (40, grid.dim)) for _ in range(8)]
    runs = []
    for threads in (1, 2):
        set_threads(threads)
        f = F.HeatField(grid, target, alpha=alpha, beta=1.0, sigma=1.5 * grid.cell, dt=0.05)
        metrics = [f.step(x) for x in paths]
        runs.append((metrics, f.u.copy(), f.coverage.copy()))
    set_threads(1)
    assert runs[0][0] == runs[1][0]
    np.testing.assert_array_equal(runs[0][1], runs[1][1])
    np.testing.assert_array_equal(runs[0][2], runs[1][2])
    assert (F.explicit_substeps(grid, alpha, 0.05) == 1) == (alpha == 3e-4)


def test_one_thread_never_compiles_the_parallel_kernels(tmp_path) -> None:
    """A one-thread process steps the field with the serial kernels alone: the parallel twins are not compiled
    (nor loaded), which spares the first run after installing their compilation; kernels_cached(1) then says so
    from the serial step's cache."""
    import subprocess
    import sys

    probe = ("import numpy as np\n"
             "from wbloc.hedac import field as F, set_threads, targets\n"
             "from wbloc.hedac._fast import field as K, stamp as S\n"
             "from wbloc.hedac.grid import Grid\n"
             "set_threads(1)\n"
             "grid = Grid((0.0, 0.0, 0.0), 0.01, (20, 20, 20))\n"
             "f = F.HeatField(grid, targets.uniform_box(grid, (0.05,) * 3, (0.15,) * 3), alpha=3e-4, beta=1.0,"
             " sigma=0.015, dt=0.05, backend='numba')\n"
             "f.step(np.full((40, 3), 0.1))\n"
             "print(len(K._diffuse.signatures), len(S.add_footprints.signatures), len(K._source_sum.signatures),"
             " len(K._diffuse_serial.signatures) > 0, K.kernels_cached(1))\n")
    out = subprocess.run([sys.executable, "-c", probe], capture_output=True, text=True, check=True).stdout.split()
    assert out == ["0", "0", "0", "True", "True"]
