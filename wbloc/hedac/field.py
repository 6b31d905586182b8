"""The HEDAC potential field (paper §III-A and eqs. 7-9, 20).

Each equation is one function below, in plain numpy: the reference path.
:class:`HeatField` holds the state of one exploration (coverage, temperature)
and runs the same equations either through these functions
(``backend="numpy"``) or through their compiled twins in
:mod:`wbloc.hedac._fast.field` (``backend="numba"``); a test checks that both agree.
"""

from __future__ import annotations

import math
from typing import Literal

import numpy as np
import scipy.fft

from wbloc.hedac._fast.field import FastField
from wbloc.hedac.grid import Grid, sample_multilinear

Backend = Literal["numba", "numpy"]
Solver = Literal["explicit", "dct"]

#: The RBF footprint is truncated to the cells whose centres lie within +- this
#: many standard deviations of the agent along each axis (a box holding 99.2 %
#: of a continuous footprint's mass in 3-D, 99.5 % in 2-D).
FOOTPRINT_CUTOFF = 3.0


def rbf_footprint(sq_dist: np.ndarray, eps: float) -> np.ndarray:
    """Eq. 8: phi(x) = exp(-(eps |x|)^2), given |x|^2."""
    return np.exp(-(eps**2) * sq_dist)


def eps_from_sigma(sigma: float) -> float:
    """Shape parameter of eq. 8 for a footprint of standard deviation sigma [m]."""
    return 1.0 / (math.sqrt(2.0) * sigma)


def footprint_reach_cells(grid: Grid, eps: float) -> float:
    """FOOTPRINT_CUTOFF standard deviations of the footprint, in cells."""
    return FOOTPRINT_CUTOFF / (math.sqrt(2.0) * eps) / grid.cell


def footprint_radius_cells(grid: Grid, eps: float) -> int:
    """Bound on how many cells a footprint's box reaches beyond the agent's own cell."""
    return max(1, math.ceil(footprint_reach_cells(grid, eps)))


def footprint_span(t: float, reach: float, n: int) -> tuple[int, int]:
    """[lo, hi): the cells of an axis of ``n`` whose centres lie within ``reach`` of ``t``.

    Positions in cells, cell i's centre at i: t = (x - lower) / cell - 0.5.
    (0, 0) if there are none on the grid.
    """
    lo, hi = max(0, math.ceil(t - reach)), min(n, math.floor(t + reach) + 1)
    return (lo, hi) if lo < hi else (0, 0)


def stamp_coverage(grid: Grid, coverage: np.ndarray, points: np.ndarray, eps: float, dt: float) -> float:
    """Eq. 7 over one tick: c_i += phi(x - x_i) dt for each agent, summed into ``coverage``.

    Plain per-agent loop over each footprint's truncated box. Returns the
    integral of what was added.
    """
    reach = footprint_reach_cells(grid, eps)
    axes = grid.axes()
    lower = np.array(grid.lower)
    added = 0.0
    for x in np.atleast_2d(points):
        t = (x - lower) / grid.cell - 0.5
        box = [slice(*footprint_span(float(t[k]), reach, grid.shape[k])) for k in range(grid.dim)]
        local = np.meshgrid(*[axes[k][box[k]] - x[k] for k in range(grid.dim)], indexing="ij")
        phi = rbf_footprint(sum(a**2 for a in local), eps) * dt
        coverage[tuple(box)] += phi
        added += float(phi.sum())
    return added * grid.cell_volume


def coverage_density(grid: Grid, coverage: np.ndarray) -> np.ndarray:
    """Eq. 9 normalised with eq. 3: the coverage of all agents as a density (0 before any)."""
    total = grid.integral(coverage)
    return coverage / total if total > 0 else np.zeros_like(coverage)


def residual(target: np.ndarray, coverage: np.ndarray) -> np.ndarray:
    """Eq. 2: e = p - c."""
    return target - coverage


def heat_source(grid: Grid, e: np.ndarray) -> np.ndarray:
    """Eqs. 1 and 3: s = max(e, 0)^2 normalised to unit integral (0 if e <= 0 everywhere)."""
    s = np.maximum(e, 0.0) ** 2
    total = grid.integral(s)
    return s / total if total > 0 else s


def laplacian_neumann(u: np.ndarray, cell: float) -> np.ndarray:
    """Second-order Laplacian with insulated borders (eq. 5): ghost cells copy the edge."""
    padded = np.pad(u, 1, mode="edge")
    lap = -2.0 * u.ndim * u
    for k in range(u.ndim):
        lap = lap + np.take(padded, range(2, u.shape[k] + 2), axis=k)[_inner(u.ndim, k)]
        lap = lap + np.take(padded, range(0, u.shape[k]), axis=k)[_inner(u.ndim, k)]
    return lap / cell**2


def laplacian_walled(u: np.ndarray, cell: float, walls: np.ndarray) -> np.ndarray:
    """Eq. 5's Laplacian with insulated walls inside the domain as well as on its border: a neighbour in a
    wall cell (``walls``, bool) or beyond the border is a ghost copying the cell, so no heat flows through
    (Ivic et al. treat obstacles as such borders); 0 in the wall cells themselves."""
    free = ~walls
    padded = np.pad(u, 1, mode="edge")
    padded_free = np.pad(free, 1, mode="constant", constant_values=False)
    lap = np.zeros_like(u)
    for k in range(u.ndim):
        for shift in (0, 2):
            index = _inner(u.ndim, k)
            neighbour = np.take(padded, range(shift, u.shape[k] + shift), axis=k)[index]
            open_ = np.take(padded_free, range(shift, u.shape[k] + shift), axis=k)[index]
            lap = lap + np.where(open_, neighbour - u, 0.0)
    return np.where(free, lap, 0.0) / cell**2


def fill_walls(u: np.ndarray, walls: np.ndarray) -> np.ndarray:
    """``u`` with each wall cell holding the mean of its free face neighbours (0 with none): the ghost
    values an insulated wall implies, so that a field sampled next to a wall has no gradient across it.
    The heat step never reads them (:func:`laplacian_walled`)."""
    free = ~walls
    padded = np.pad(u, 1, mode="constant")
    padded_free = np.pad(free, 1, mode="constant", constant_values=False)
    total, count = np.zeros_like(u), np.zeros_like(u)
    for k in range(u.ndim):
        for shift in (0, 2):
            index = _inner(u.ndim, k)
            open_ = np.take(padded_free, range(shift, u.shape[k] + shift), axis=k)[index]
            total = total + np.where(open_, np.take(padded, range(shift, u.shape[k] + shift), axis=k)[index], 0.0)
            count = count + open_
    return np.where(walls, np.where(count > 0, total / np.maximum(count, 1), 0.0), u)


def _inner(ndim: int, skip: int) -> tuple[slice, ...]:
    return tuple(slice(None) if k == skip else slice(1, -1) for k in range(ndim))


def explicit_substeps(grid: Grid, alpha: float, dt: float) -> int:
    """Substeps that keep forward Euler stable: alpha h / dx^2 <= 1 / (2 d)."""
    limit = 1.0 / (2 * sum(n > 1 for n in grid.shape))
    return max(1, math.ceil(alpha * dt / grid.cell**2 / limit - 1e-12))


def heat_step_explicit(grid: Grid, u: np.ndarray, s: np.ndarray, alpha: float, beta: float, dt: float,
                       walls: np.ndarray | None = None) -> np.ndarray:
    """Eq. 4 over one tick, forward Euler on the 2d+1-point stencil, source held fixed; with ``walls``
    (bool cells) insulated walls inside the domain (:func:`laplacian_walled`), their cells filled after
    the tick (:func:`fill_walls`)."""
    n = explicit_substeps(grid, alpha, dt)
    h = dt / n
    for _ in range(n):
        lap = laplacian_neumann(u, grid.cell) if walls is None else laplacian_walled(u, grid.cell, walls)
        u = u + h * (alpha * lap + beta * s)
    return u if walls is None else fill_walls(u, walls)


class DctHeatSolver:
    """Eq. 4 solved exactly over a tick in the DCT-II basis.

    The Neumann (ghost-copy) Laplacian is diagonal in the orthonormal DCT-II
    basis with eigenvalues -(4 / dx^2) sum_k sin^2(pi m_k / (2 n_k)); with the
    source constant over the tick each mode obeys
    u_m(t + dt) = exp(a_m dt) u_m + dt phi1(a_m dt) beta s_m.
    Exact for any tick length, equal to the explicit stencil as dt -> 0.
    """

    def __init__(self, grid: Grid, alpha: float, beta: float, dt: float):
        lam = np.zeros(grid.shape)
        for k, n in enumerate(grid.shape):
            shape = [1] * grid.dim
            shape[k] = n
            lam = lam - (4.0 / grid.cell**2) * np.sin(np.pi * np.arange(n) / (2 * n)).reshape(shape) ** 2
        z = alpha * lam * dt
        self.decay = np.exp(z)
        phi1 = np.ones_like(z)
        nz = z != 0
        phi1[nz] = np.expm1(z[nz]) / z[nz]
        self.gain = dt * beta * phi1
        self.dt = dt

    def step(self, u: np.ndarray, s: np.ndarray) -> np.ndarray:
        u_hat = scipy.fft.dctn(u, type=2, norm="ortho")
        s_hat = scipy.fft.dctn(s, type=2, norm="ortho")
        return scipy.fft.idctn(self.decay * u_hat + self.gain * s_hat, type=2, norm="ortho")


def normalized_without(grid: Grid, target: np.ndarray, cells: np.ndarray) -> np.ndarray:
    """``target`` zero in ``cells`` (bool) and normalised again (itself when it is zero there already)."""
    if not np.any(target[cells]):
        return target
    kept = np.where(cells, 0.0, target)
    total = grid.integral(kept)
    if not total > 0:
        raise ValueError("the target lies entirely where it may not be (inside walls)")
    return kept / total


def ergodic_metric(grid: Grid, target: np.ndarray, e: np.ndarray) -> float:
    """Eq. 20: ||max(e, 0)||_2 / integral(p), norms as integrals over Omega."""
    return math.sqrt(grid.integral(np.maximum(e, 0.0) ** 2)) / grid.integral(target)


class HeatField:
    """State of one HEDAC exploration on a grid: coverage and temperature.

    One :meth:`step` per control tick does eq. 7 (coverage of the agents'
    positions over the tick), eqs. 9, 2, 1, 3 (coverage density, residual,
    source), then eqs. 4-5 (diffusion over the tick; ``walls``, bool cells: insulated walls inside
    the domain, the known obstacles, whose cells hold the ghost values the walls imply; ``no_target``, bool
    cells: where the target is 0, the walls at least). :meth:`sample` reads
    temperature and gradient at points; :attr:`ergodicity` is eq. 20 divided
    by its value before any coverage (1 at the start, 0 for full coverage);
    :attr:`retargets` counts the calls of :meth:`set_target`.
    """

    def __init__(
        self,
        grid: Grid,
        target: np.ndarray,
        *,
        alpha: float,
        beta: float,
        sigma: float,
        dt: float,
        solver: Solver = "explicit",
        backend: Backend = "numba",
        walls: np.ndarray | None = None,
        no_target: np.ndarray | None = None,
    ):
        if target.shape != grid.shape:
            raise ValueError(f"target shape {target.shape} != grid shape {grid.shape}")
        if walls is not None and (walls.shape != grid.shape or solver != "explicit"):
            raise ValueError("walls need the grid's shape and the explicit solver")
        self.grid, self.alpha, self.beta, self.dt = grid, alpha, beta, dt
        self.walls = None if walls is None or not walls.any() else np.asarray(walls, dtype=bool)
        if no_target is not None and self.walls is not None:
            no_target = np.asarray(no_target, dtype=bool) | self.walls
        #: The cells where the target is 0 whatever is set (the walls at least), None where it may be anywhere.
        self.no_target = self.walls if no_target is None else np.asarray(no_target, dtype=bool)
        if self.no_target is not None:
            target = normalized_without(grid, target, self.no_target)
        self.eps = eps_from_sigma(sigma)
        self.backend: Backend = backend
        self.solver: Solver = solver
        self.target = np.ascontiguousarray(target, dtype=float)
        self.retargets = 0
        self.coverage = np.zeros(grid.shape)
        self.u = np.zeros(grid.shape)
        self._source = np.zeros(grid.shape)  # s, or max(e, 0)^2 times _source_scale
        self._source_scale = 1.0
        self.coverage_integral = 0.0
        self._target_integral = grid.integral(self.target)
        self.metric_initial = ergodic_metric(grid, self.target, self.target)
        self.ergodicity = 1.0
        self._dct = DctHeatSolver(grid, alpha, beta, dt) if solver == "dct" else None
        self._n_sub = explicit_substeps(grid, alpha, dt) if solver == "explicit" else 1
        h = dt / self._n_sub
        self._coef, self._beta_h = alpha * h / grid.cell**2, beta * h  # per explicit substep
        self._fast = FastField(grid, self.coverage, self.target, self._source, self.u, eps=self.eps,
                               radius=footprint_radius_cells(grid, self.eps),
                               reach=footprint_reach_cells(grid, self.eps), coef=self._coef, beta_h=self._beta_h,
                               n_sub=self._n_sub, explicit=self._dct is None,
                               walls=self.walls) if backend == "numba" else None

    def set_target(self, density: np.ndarray) -> None:
        """Make ``density`` (non-negative, the grid's shape; normalised here) the target p of eq. 2 from
        now on: a target that changes as the exploration learns. The ergodicity keeps its scale: eq. 20
        over its value before any coverage, for the target then (one set before the first step is
        the scale's: a belief's first target, with less support than the scenario's box, started the
        metric at 1.2-1.3 on the box's scale)."""
        density = np.asarray(density, dtype=float)
        if density.shape != self.grid.shape:
            raise ValueError(f"target shape {density.shape} != grid shape {self.grid.shape}")
        if self.no_target is not None:
            density = np.where(self.no_target, 0.0, density)
        total = self.grid.integral(density)
        if not total > 0 or not np.all(density >= 0):
            raise ValueError("a target must be non-negative with a positive integral")
        self.target[...] = density / total
        self.retargets += 1
        self._target_integral = self.grid.integral(self.target)
        if self.coverage_integral == 0.0:
            self.metric_initial = ergodic_metric(self.grid, self.target, self.target)
        if self._fast is not None:
            self._fast.retarget()

    def step(self, points: np.ndarray) -> float:
        """Advance one tick with agents at ``points`` (N, d); returns the ergodicity."""
        if self._fast is not None:
            self.step_padded(self._fast.padding.points3(points))
        else:
            self._step_reference(points)
        return self.ergodicity

    def _step_reference(self, points: np.ndarray) -> None:
        g = self.grid
        self.coverage_integral += stamp_coverage(g, self.coverage, points, self.eps, self.dt)
        e = residual(self.target, coverage_density(g, self.coverage))
        self._source = heat_source(g, e)
        self.ergodicity = ergodic_metric(g, self.target, e) / self.metric_initial
        if self._dct is not None:
            self.u = self._dct.step(self.u, self._source)
        else:
            self.u = heat_step_explicit(g, self.u, self._source, self.alpha, self.beta, self.dt, self.walls)

    def step_padded(self, points3: np.ndarray) -> float:
        """The compiled path's :meth:`step`, given points as contiguous (N, 3) (2-D points padded)."""
        self.coverage_integral, integral_sq = self._fast.step(points3, self.dt, self.coverage_integral)
        self.ergodicity = math.sqrt(integral_sq) / self._target_integral / self.metric_initial
        self._source_scale = scale = 1.0 / integral_sq if integral_sq > 0 else 0.0
        if self._dct is not None:
            self.u[...] = self._dct.step(self.u, self._source * scale)
        return self.ergodicity

    @property
    def source(self) -> np.ndarray:
        """The normalised heat source s of the last tick (eq. 3)."""
        if self._fast is not None and self._dct is None:  # the fused explicit step does not store it
            self._fast.fill_source(self.coverage_integral)
        return self._source * self._source_scale

    def sample(self, points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Temperature u(x_i) and gradient grad u(x_i) at the points."""
        if self._fast is not None:
            return self._fast.padding.sample(self.u, points)
        return sample_multilinear(self.grid, self.u, points)
