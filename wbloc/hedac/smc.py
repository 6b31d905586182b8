"""Spectral multiscale coverage (SMC; Mathew and Mezić, Physica D 240, 2011): the classical ergodic-control baseline.

SMC compares the target p and the agents' time-averaged trajectory through their coefficients on a cosine
basis of the field's box (:class:`CosineBasis`), and moves every agent, at the set speed, down the gradient
of the Sobolev-weighted mismatch (:func:`smc_direction`). On a robot each active agent's SMC direction is
its force in the same consensus as HEDAC's (eqs. 13-19; the single end-effector agent: its desired
velocity). The agents also cover the HEDAC field (:meth:`Explorer.cover`), so that the ergodic metric of
eq. 20 compares with HEDAC's.

References are to Mathew and Mezić (M&M) by what each equation is (the stored copy of the paper
available here gives no equation numbers to check against). A tick costs O(N K^d) with N agents and K
coefficients per axis, through the basis' product structure: plain numpy for ``backend="numpy"``, the
compiled twin in :mod:`wbloc.hedac._fast.smc` for ``"numba"`` (a test checks that both agree).
"""

from __future__ import annotations

import math

import numpy as np

from wbloc.hedac import control
from wbloc.hedac._fast.smc import basis_gradient_sum, basis_sum
from wbloc.hedac.explorer import Explorer
from wbloc.hedac.field import Backend
from wbloc.hedac.grid import Grid
from wbloc.hedac.policy import PolicyContext, Tick
from wbloc.portable import cos, matmul

#: Coefficients per axis when none is chosen (the authors' SMC and HEDAC examples use 10).
DEFAULT_ORDER = 10


class CosineBasis:
    """The cosine basis of the box of ``grid`` up to ``order`` coefficients per axis (M&M's f_k).

    f_k(x) = prod_i cos(pi k_i (x_i - lower_i) / L_i) / h_k for k in {0, ..., K-1}^d, h_k making each
    f_k of unit norm in L2 over the box; modes are in C order of k. Sampled at the cell centres the
    basis is the DCT-II, orthogonal on the grid as well: :meth:`coefficients` then :meth:`reconstruct`
    return a density unchanged when K is the number of cells per axis.
    """

    def __init__(self, grid: Grid, order: int, backend: Backend = "numba"):
        if order < 1:
            raise ValueError(f"order must be >= 1, got {order}")
        self.grid, self.order, self.dim, self.backend = grid, order, grid.dim, backend
        self.lower = np.array(grid.lower, dtype=float)
        self.length = np.array(grid.shape, dtype=float) * grid.cell
        self.k = np.indices((order,) * self.dim).reshape(self.dim, -1).T  # (M, d)
        self.h = np.sqrt(np.prod(self.length) * np.prod(np.where(self.k > 0, 0.5, 1.0), axis=1))
        pad = 3 - self.dim  # the compiled kernels work in 3-D: one mode (k = 0) on a padded axis
        self._lower3 = np.concatenate([self.lower, np.zeros(pad)])
        self._length3 = np.concatenate([self.length, np.ones(pad)])
        self._order3 = np.array([order] * self.dim + [1] * pad)
        self._cosines = [cos(np.pi * np.outer((c - lo) / L, np.arange(order)))
                         for c, lo, L in zip(grid.axes(), self.lower, self.length)]  # (n_i, K) at the cell centres

    @property
    def size(self) -> int:
        """M = K^d, the number of modes."""
        return len(self.k)

    def sobolev_weights(self) -> np.ndarray:
        """Lambda_k = (1 + |k|^2)^(-(d + 1) / 2): M&M's weights, the Sobolev norm of index -(d + 1) / 2."""
        power = -(self.dim + 1) / 2  # math.pow: numpy's AVX-512 power rounds otherwise than its AVX2 one
        return np.array([math.pow(1.0 + float(v), power) for v in np.sum(self.k**2, axis=1)])

    def _phases(self, x: np.ndarray) -> np.ndarray:
        """(N, d, K): pi k (x - lower) / L for every axis and coefficient."""
        return (np.pi * (x - self.lower) / self.length)[:, :, None] * np.arange(self.order)

    def coefficients(self, density: np.ndarray) -> np.ndarray:
        """phi_k = integral of p f_k over the box (M&M's target coefficients), from p on the cells; (M,)."""
        coef = np.asarray(density, dtype=float)
        for c in self._cosines:  # contract one axis at a time: (n_0, ...) -> (..., K)
            coef = matmul(coef.reshape(len(c), -1).T, c).reshape(coef.shape[1:] + (self.order,))
        return coef.ravel() * self.grid.cell_volume / self.h

    def reconstruct(self, coefficients: np.ndarray) -> np.ndarray:
        """sum_k phi_k f_k on the grid's cell centres: the density the coefficients describe."""
        field = (np.asarray(coefficients, dtype=float) / self.h).reshape((self.order,) * self.dim)
        for c in self._cosines:
            field = np.tensordot(field, c, axes=([0], [1]))
        return field

    def _points3(self, points: np.ndarray) -> np.ndarray:
        x = np.zeros((len(points), 3))
        x[:, : self.dim] = points
        return x

    def sum_at(self, points: np.ndarray) -> np.ndarray:
        """sum_j f_k(x_j) over the points (N, d); (M,)."""
        if self.backend == "numba":
            out = np.zeros(tuple(self._order3))
            basis_sum(self._points3(points), self._lower3, self._length3, self._order3, out)
            return out.ravel() / self.h
        cosines = np.cos(self._phases(points))
        outer = cosines[:, 0]
        for i in range(1, self.dim - 1):
            outer = (outer[:, :, None] * cosines[:, i, None, :]).reshape(len(points), -1)
        return (outer.T @ cosines[:, -1]).ravel() / self.h

    def gradient_sum(self, weights: np.ndarray, points: np.ndarray) -> np.ndarray:
        """sum_k w_k grad f_k(x_j) at each of the points (N, d); (N, d)."""
        if self.backend == "numba":
            out = np.empty((len(points), 3))
            w3 = (np.asarray(weights, dtype=float) / self.h).reshape(tuple(self._order3))
            basis_gradient_sum(w3, self._points3(points), self._lower3, self._length3, self._order3, out)
            return out[:, : self.dim]
        phase = self._phases(points)
        cosines, sines = np.cos(phase), np.sin(phase)
        w = (np.asarray(weights, dtype=float) / self.h).reshape((self.order,) * self.dim)
        out = np.empty((len(points), self.dim))
        for axis in range(self.dim):
            factors = [cosines[:, i] for i in range(self.dim)]
            factors[axis] = -sines[:, axis] * (np.pi * np.arange(self.order) / self.length[axis])
            out[:, axis] = _contract(w, factors)
        return out


def _contract(w: np.ndarray, factors: list[np.ndarray]) -> np.ndarray:
    """sum over k of w[k_1, ..., k_d] prod_i factors[i][j, k_i], for every row j of the (N, K) factors."""
    n, k = factors[0].shape
    t = factors[0] @ w.reshape(k, -1)  # (N, K^(d-1))
    for f in factors[1:]:
        t = np.einsum("nk,nkr->nr", f, t.reshape(n, k, -1))
    return t[:, 0]


def smc_metric(sobolev: np.ndarray, mismatch: np.ndarray) -> float:
    """sum_k Lambda_k (c_k - phi_k)^2: M&M's ergodic metric, the squared Sobolev distance."""
    return float(np.sum(sobolev * mismatch**2))


def smc_direction(basis: CosineBasis, sobolev: np.ndarray, mismatch: np.ndarray, points: np.ndarray) -> np.ndarray:
    """-B_j with B_j = sum_k Lambda_k S_k grad f_k(x_j), S_k = c_k - phi_k (M&M's first-order feedback
    u_j = -u_max B_j / |B_j| before its normalisation): where each agent lowers the metric fastest, (N, d)."""
    return -basis.gradient_sum(sobolev * mismatch, points)


class SmcExplorer:
    """SMC on the robot: each active agent pushed along its SMC direction, agreed on through eqs. 13-19.

    The coverage coefficients c_k are the time average of f_k over every agent of the variant inside
    the box, tick by tick (an agent outside the box covers nothing; its direction is taken at the
    nearest point of the box). The target coefficients phi_k follow the HEDAC field's target: they are
    computed again at the first tick after :meth:`HeatField.set_target` (a belief that moves). The
    directions, weighted uniformly per body (eq. 12's normalisation), are the forces of
    :meth:`Explorer.drive`; its twist scaling sets the speed (``gains.speed``).
    """

    def __init__(self, explorer: Explorer, order: int = DEFAULT_ORDER):
        self.explorer = explorer
        self.robot, self.agents, self.field, self.dt = explorer.robot, explorer.agents, explorer.field, explorer.dt
        self.basis = CosineBasis(self.field.grid, order, self.field.backend)
        self.sobolev = self.basis.sobolev_weights()
        self.target = self._target_coefficients()
        self._retargets = self.field.retargets
        self._sum = np.zeros(self.basis.size)
        self._samples = 0
        active = explorer.active
        self._active = active
        bodies = self.agents.owner[active]
        rows = np.unique(bodies, return_inverse=True)[1]
        self._weights = control.uniform_weights(rows, rows.max() + 1)
        self.metric = smc_metric(self.sobolev, -self.target)

    @classmethod
    def from_context(cls, context: PolicyContext, order: int = DEFAULT_ORDER) -> SmcExplorer:
        """The SMC baseline of a trial with ``order`` coefficients per axis."""
        return cls(Explorer.from_context(context), order)

    def _target_coefficients(self) -> np.ndarray:
        """phi_k of the field's target, normalised to a density."""
        return self.basis.coefficients(self.field.target / self.field.grid.integral(self.field.target))

    def mismatch(self) -> np.ndarray:
        """S_k = c_k - phi_k, (M,); c is zero before any agent covered the box."""
        covered = self._sum / self._samples if self._samples else np.zeros_like(self._sum)
        return covered - self.target

    def tick(self, q: np.ndarray) -> Tick:
        """Cover (the HEDAC field for eq. 20, and c_k), then command from the SMC directions (phi_k of the
        field's target as it is now)."""
        if self.field.retargets != self._retargets:
            self.target, self._retargets = self._target_coefficients(), self.field.retargets
        ergodicity = self.explorer.cover(q)
        x = self.explorer.positions
        box = self.field.grid
        inside = np.all((x >= box.lower) & (x <= box.upper), axis=1)
        self._sum += self.basis.sum_at(x[inside])
        self._samples += int(inside.sum())
        s = self.mismatch()
        self.metric = smc_metric(self.sobolev, s)
        at = np.clip(x[self._active], box.lower, box.upper)
        forces = self._weights[:, None] * smc_direction(self.basis, self.sobolev, s, at)
        q_dot, twists = self.explorer.drive(q, forces)
        return Tick(self.explorer.back_off(q, q_dot), x, ergodicity, twists)


__all__ = ["DEFAULT_ORDER", "CosineBasis", "SmcExplorer", "smc_direction", "smc_metric"]
