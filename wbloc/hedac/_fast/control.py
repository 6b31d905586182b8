"""Compiled twin of :mod:`wbloc.hedac.control` (paper eqs. 10-19), from the field at the agents to q_dot.

:func:`agent_command` samples the field at the active agents, weighs them
(eqs. 11-12), sums their forces into each active body's twist (eqs. 10, 13-14),
weighs the bodies (eqs. 15-16) and solves the damped consensus (eqs. 17-19)
within the joint limits, in one call. Its arguments are named structures:
:class:`CommandLayout` (which agents and bodies drive), :class:`CommandGains`
(the scalars) and :class:`RateLimits`.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numba
import numpy as np

from wbloc.hedac._fast.grid import sample_trilinear
from wbloc.robots.base import clamp_rates

_jit = numba.njit(cache=True, fastmath=False, nogil=True)


class CommandLayout(NamedTuple):
    """Which agents and bodies drive the consensus (arrays, fixed for an explorer).

    act_index (A,): the active agents among all; act_owner (A,): each one's row among the active
    bodies; body_index (B,): the active bodies among the explorer's; rows (B,): task rows per
    active body (d for a single agent, else 3 in 2-D and 6 in 3-D); volumes (B,) [m^3] (eq. 15);
    twist_cols (d or 6,): the twist components of a 6-vector [F, M] that the task rows use.
    """

    act_index: np.ndarray
    act_owner: np.ndarray
    body_index: np.ndarray
    rows: np.ndarray
    volumes: np.ndarray
    twist_cols: np.ndarray


#: The agent weightings by name, as the compiled kernel's codes (see wbloc.hedac.control).
WEIGHTING = {"uniform": 0, "local": 1, "relative": 2}


class CommandGains(NamedTuple):
    """The scalars of :func:`agent_command`.

    cell [m] of the field's grid; weighting: one of the WEIGHTING codes (eq. 11, uniform, eq. 11 on
    u minus the body's minimum); moment_scale [1/m] of eq. 14; dim 2 or 3; damping lambda [m] of
    the consensus; speed [m/s] of the fastest body; dt [s].
    """

    cell: float
    weighting: int
    moment_scale: float
    dim: int
    damping: float
    speed: float
    dt: float


class RateLimits(NamedTuple):
    """Joint position limits [rad] and velocity limits [rad/s], (n,) each."""

    lower: np.ndarray
    upper: np.ndarray
    velocity: np.ndarray


def agent_command(u: np.ndarray, grid_lower: np.ndarray, pts: np.ndarray, coms: np.ndarray, jac_all: np.ndarray,
                  q: np.ndarray, wrench: np.ndarray, layout: CommandLayout, gains: CommandGains,
                  limits: RateLimits) -> np.ndarray:
    """Eqs. 10-19 for the active agents, then the speed and position limits; returns q_dot.

    u: the field as 3-D cells with its lower corner ``grid_lower`` (3,); pts (N, 3): all agents (2-D
    padded); coms (B_all, d) and jac_all (B_all, k, n): every body's centre of mass and Jacobian;
    q (n,) [rad]; ``wrench`` (B, 6) receives [F, s M] per active body. Mirrors wbloc.hedac.control,
    the reference. The structures are passed field by field: numba unboxes a named tuple about
    6 us slower than its fields (measured), and rebuilds them inside.
    """
    return _agent_command(u, grid_lower, pts, coms, jac_all, q, wrench, *layout, *gains, *limits)


@_jit
def _agent_command(u, grid_lower, pts, coms, jac_all, q, wrench, act_index, act_owner, body_index, rows, volumes,
                   twist_cols, cell, weighting, moment_scale, dim, damping, speed, dt, lower, upper, velocity):
    layout = CommandLayout(act_index, act_owner, body_index, rows, volumes, twist_cols)
    gains = CommandGains(cell, weighting, moment_scale, dim, damping, speed, dt)
    limits = RateLimits(lower, upper, velocity)
    n_act, n_bodies = act_index.size, body_index.size
    apts = np.empty((n_act, 3))
    for a in range(n_act):
        for k in range(3):
            apts[a, k] = pts[act_index[a], k]
    val = np.empty(n_act)
    grad = np.empty((n_act, 3))
    sample_trilinear(u, grid_lower, cell, apts, val, grad)
    weights = _agent_weights(val, act_owner, n_bodies, weighting)
    c3 = np.full((n_bodies, 3), apts[0, 2] if dim == 2 else 0.0)
    for b in range(n_bodies):
        for r in range(dim):
            c3[b, r] = coms[body_index[b], r]
    wrench[:] = 0.0
    for a in range(n_act):
        b = act_owner[a]
        w = weights[a]
        fx, fy, fz = w * grad[a, 0], w * grad[a, 1], w * grad[a, 2]
        rx, ry, rz = apts[a, 0] - c3[b, 0], apts[a, 1] - c3[b, 1], apts[a, 2] - c3[b, 2]
        wrench[b, 0] += fx
        wrench[b, 1] += fy
        wrench[b, 2] += fz
        wrench[b, 3] += moment_scale * (ry * fz - rz * fy)
        wrench[b, 4] += moment_scale * (rz * fx - rx * fz)
        wrench[b, 5] += moment_scale * (rx * fy - ry * fx)
    return _consensus(jac_all, layout, wrench, gains, limits, q)


@_jit
def _agent_weights(val, owner, n_bodies, weighting):
    """Eqs. 11-12 (code 1), uniform (0), or eq. 11 on u minus the body's coolest agent (2), per agent."""
    n = val.size
    total = np.zeros(n_bodies)
    count = np.zeros(n_bodies)
    low = np.full(n_bodies, np.inf)
    for a in range(n):
        count[owner[a]] += 1.0
        low[owner[a]] = min(low[owner[a]], val[a])
    for a in range(n):
        total[owner[a]] += val[a] - low[owner[a]] if weighting == 2 else max(val[a], 0.0)
    w = np.empty(n)
    for a in range(n):
        b = owner[a]
        if weighting == 1:
            w[a] = max(val[a], 0.0) / total[b] if total[b] > 0 else 0.0
        elif weighting == 2:
            w[a] = (val[a] - low[b]) / total[b] if total[b] > 0 else 1.0 / count[b]
        else:
            w[a] = 1.0 / count[b]
    return w


@_jit
def _gram_det(J, rows):
    """det(J J^T) of the first ``rows`` rows of J, by Gaussian elimination with partial pivoting."""
    G = np.empty((rows, rows))
    for r in range(rows):  # plain loops: a BLAS call costs more than this 6 x 7 product
        for c in range(r + 1):
            acc = 0.0
            for k in range(J.shape[1]):
                acc += J[r, k] * J[c, k]
            G[r, c] = G[c, r] = acc
    det = 1.0
    for c in range(rows):
        pivot = c
        for r in range(c + 1, rows):
            if abs(G[r, c]) > abs(G[pivot, c]):
                pivot = r
        if G[pivot, c] == 0.0:
            return 0.0
        if pivot != c:
            for k in range(rows):
                G[c, k], G[pivot, k] = G[pivot, k], G[c, k]
            det = -det
        det *= G[c, c]
        for r in range(c + 1, rows):
            f = G[r, c] / G[c, c]
            for k in range(c, rows):
                G[r, k] -= f * G[c, k]
    return det


@_jit
def _damped_least_squares(A, rhs, free, damping, out):
    """out = (B^T B + damping^2 I)^-1 B^T rhs with B = A * free (columns masked).

    With damping > 0 the n x n normal matrix is positive definite and is
    solved by Cholesky: the same solution as the reference's SVD form
    (wbloc.control.consensus_velocity), whose gain s / (s^2 + lambda^2) it
    equals mode by mode; squaring A costs a relative error of about
    1e-16 (|A| / lambda)^2 (1e-13 at lambda = 0.05 m). Without damping it
    falls back to the SVD pseudo-inverse.
    """
    m, n = A.shape
    if damping <= 0.0:
        U, sv, Vt = np.linalg.svd(A * free, full_matrices=False)
        proj = U.T @ rhs
        out[:] = 0.0
        for j in range(sv.size):
            if sv[0] > 0 and sv[j] > sv[0] * 1e-12:
                out += Vt[j] * (proj[j] / sv[j])
        out *= free  # frozen columns are zero: only round-off lands there
        return
    L = np.zeros((n, n))
    for i in range(n):
        out[i] = 0.0
        for r in range(m):
            out[i] += A[r, i] * rhs[r]
        out[i] *= free[i]
        for j in range(i + 1):
            acc = 0.0
            for r in range(m):
                acc += A[r, i] * A[r, j]
            L[i, j] = acc * free[i] * free[j]
        L[i, i] += damping * damping
    for j in range(n):  # Cholesky in place, lower triangle
        d = L[j, j]
        for k in range(j):
            d -= L[j, k] * L[j, k]
        d = math.sqrt(d)
        L[j, j] = d
        for i in range(j + 1, n):
            acc = L[i, j]
            for k in range(j):
                acc -= L[i, k] * L[j, k]
            L[i, j] = acc / d
    for i in range(n):  # L y = A^T rhs
        acc = out[i]
        for k in range(i):
            acc -= L[i, k] * out[k]
        out[i] = acc / L[i, i]
    for i in range(n - 1, -1, -1):  # L^T x = y
        acc = out[i]
        for k in range(i + 1, n):
            acc -= L[k, i] * out[k]
        out[i] = acc / L[i, i]


@_jit
def _consensus(jac_all, layout, wrench, gains, limits, q):
    """Eqs. 14-19 from the active bodies' wrenches: scaled twists, body weights, the damped
    consensus with joints that would cross a position limit frozen, then the limits."""
    body_index, rows, volumes, twist_cols = layout.body_index, layout.rows, layout.volumes, layout.twist_cols
    dim, damping, speed, dt = gains.dim, gains.damping, gains.speed, gains.dt
    n_bodies, n = body_index.size, q.size
    top = 0.0
    for b in range(n_bodies):
        s = 0.0
        for r in range(dim):
            s += wrench[b, twist_cols[r]] ** 2
        top = max(top, math.sqrt(s))
    scale = speed / top if top > 0 else 1.0
    weights = np.empty(n_bodies)
    for b in range(n_bodies):
        weights[b] = volumes[b] * math.sqrt(max(_gram_det(jac_all[body_index[b]], rows[b]), 0.0))
    wsum = weights.sum()
    q_dot = np.zeros(n)
    if not wsum > 0:
        return q_dot
    m = 0
    for b in range(n_bodies):
        m += rows[b]
    A = np.empty((m, n))
    rhs = np.empty(m)
    i = 0
    for b in range(n_bodies):
        rw = math.sqrt(weights[b] / wsum)
        for r in range(rows[b]):
            for c in range(n):  # a loop, not a broadcast assignment: no shape check to compile (seconds); the
                # Jacobians are (B_all, k, n), n = q.size
                A[i, c] = rw * jac_all[body_index[b], r, c]
            rhs[i] = rw * scale * wrench[b, twist_cols[r]]
            i += 1
    free = np.ones(n)
    for _ in range(n):  # limited_consensus: freeze joints that would cross a limit, solve again
        _damped_least_squares(A, rhs, free, damping, q_dot)
        ratio = 0.0
        for j in range(n):
            ratio = max(ratio, abs(q_dot[j]) / limits.velocity[j])
        if ratio > 1.0:
            q_dot /= ratio
        blocked = False
        for j in range(n):
            step = q[j] + q_dot[j] * dt
            if step < limits.lower[j] or step > limits.upper[j]:
                free[j] = 0.0
                blocked = True
        if not blocked:
            break
    return clamp_rates(q, q_dot, dt, limits.lower, limits.upper, limits.velocity, q_dot)


#: With several threads and one explicit substep, the stamp and the stencil run side by side when
#: the stamp adds at least this many cells per grid cell (800 agents on the localization grid: 1.1);
