"""Fused numba kernels for the per-tick field work; :mod:`wbloc.field` holds the reference.

Every kernel works on 3-D arrays; a 2-D grid is viewed as (nx, ny, 1), whose
singleton axis adds nothing to the stencil, the footprint or the gradient.

Threads: results do not depend on their number. wbloc sets numba to one
thread when imported, unless NUMBA_NUM_THREADS is set: on a shared or busy
machine, spinning OpenMP threads of several processes slowed a tick 25-fold.
Ask for more with ``numba.set_num_threads`` (or ``wbloc run --threads``).
"""

from __future__ import annotations

import math
import os

import numba
import numpy as np

from wbloc.grid import Grid
from wbloc.stamp import add_footprints, add_footprints_serial


def set_threads(n: int) -> int:
    """Use n numba threads (at most the number available); returns the number set."""
    n = max(1, min(n, numba.config.NUMBA_NUM_THREADS))
    numba.set_num_threads(n)
    return n


if "NUMBA_NUM_THREADS" not in os.environ:
    set_threads(1)

_jit = numba.njit(cache=True, fastmath=False, nogil=True)


@numba.njit(inline="always")
def _residual_sq(p, c, inv_total):
    """max(e, 0)^2 of one cell, e = p - c / integral(c) (eqs. 9, 2, 3 before normalisation)."""
    e = p - c * inv_total
    return e * e if e > 0.0 else 0.0


@numba.njit(cache=True, nogil=True, parallel=True)
def _source(p, cov, inv_total, out):
    """out = max(p - cov * inv_total, 0)^2 (the DCT solver needs it as an array)."""
    nx = p.shape[0]
    for i in numba.prange(nx):
        ps, cs, os_ = p[i].ravel(), cov[i].ravel(), out[i].ravel()
        for m in range(ps.size):
            os_[m] = _residual_sq(ps[m], cs[m], inv_total)


@numba.njit(cache=True, nogil=True, fastmath={"reassoc"})
def _source_slab_sum(p, cov, inv_total, box, p_uniform, i):
    """Sum of max(p - cov * inv_total, 0)^2 over slab i's cells in ``box`` (see _source_sum).

    A call, not inlined: reassociated, the sum's rounding depends on how it is
    compiled, and every caller must get the same bits.
    """
    acc = 0.0
    for j in range(box[2], box[3]):
        cr = cov[i, j, box[4]:box[5]]  # loops over a sliced row from 0 vectorise; over k0..k1 they did not
        if p_uniform > 0.0:
            for k in range(cr.size):
                acc += _residual_sq(p_uniform, cr[k], inv_total)
        else:
            pr = p[i, j, box[4]:box[5]]
            for k in range(cr.size):
                acc += _residual_sq(pr[k], cr[k], inv_total)
    return acc


@numba.njit(cache=True, nogil=True)
def _sum_in_order(values):
    """values[0] + values[1] + ... strictly in order (not reassociated: the same bits for every caller)."""
    total = 0.0
    for v in values:
        total += v
    return total


@numba.njit(cache=True, nogil=True, parallel=True)
def _source_sum(p, cov, inv_total, box, p_uniform):
    """Sum over cells of max(p - cov * inv_total, 0)^2.

    Only the cells of ``box`` = [i0, i1, j0, j1, k0, k1), which holds every
    cell where p > 0 (see support_box), are visited: elsewhere the term is 0.
    ``p_uniform`` > 0: p has this one value on the whole box (a uniform
    target) and the array is not read. Threads share the slabs along x and
    slab sums are added in order, so the result does not depend on their
    number; within a slab the sum may be vectorised (reassociated), a
    round-off difference from the reference.
    """
    partial = np.zeros(p.shape[0])
    for i in numba.prange(box[0], box[1]):
        partial[i] = _source_slab_sum(p, cov, inv_total, box, p_uniform, i)
    return _sum_in_order(partial)


@numba.njit(cache=True, nogil=True)
def _source_sum_serial(p, cov, inv_total, box, p_uniform):
    """:func:`_source_sum` on the calling thread alone (the same slab sums, added in the same order)."""
    partial = np.zeros(p.shape[0])
    for i in range(box[0], box[1]):
        partial[i] = _source_slab_sum(p, cov, inv_total, box, p_uniform, i)
    return _sum_in_order(partial)


def support_box(p: np.ndarray) -> np.ndarray:
    """[i0, i1, j0, j1, k0, k1): the smallest box of cells holding every cell where p > 0 (3-D p)."""
    box = []
    for axis in range(3):
        others = tuple(a for a in range(3) if a != axis)
        inside = np.flatnonzero(np.any(p > 0, axis=others))
        box += [inside[0], inside[-1] + 1] if inside.size else [0, 0]
    return np.array(box, dtype=np.int64)


def uniform_value(p: np.ndarray, box: np.ndarray) -> float:
    """The value of p if it is one positive constant on ``box`` (a uniform target), else 0."""
    inside = p[box[0]:box[1], box[2]:box[3], box[4]:box[5]]
    first = inside.flat[0] if inside.size else 0.0
    return float(first) if first > 0 and np.all(inside == first) else 0.0


@numba.njit(cache=True, nogil=True)
def _stencil_slab(xm, c, xp, out, coef):
    """out = c + coef * lap(c) on one x-slab (ny, nz), given the slabs before and after it.

    A call, not inlined: inlined into _diffuse's parallel loop, numba 0.68
    miscompiled the last cell of each row.
    """
    ny, nz = c.shape
    centre = 1.0 - 6.0 * coef
    for j in range(ny):
        jm = j - 1 if j > 0 else 0
        jp = j + 1 if j < ny - 1 else ny - 1
        cj, xmj, xpj, ymj, ypj, o = c[j], xm[j], xp[j], c[jm], c[jp], out[j]
        if nz == 1:
            o[0] = centre * cj[0] + coef * (xmj[0] + xpj[0] + ymj[0] + ypj[0] + 2.0 * cj[0])
            continue
        o[0] = centre * cj[0] + coef * (xmj[0] + xpj[0] + ymj[0] + ypj[0] + cj[0] + cj[1])
        for k in range(1, nz - 1):
            o[k] = centre * cj[k] + coef * (xmj[k] + xpj[k] + ymj[k] + ypj[k] + cj[k - 1] + cj[k + 1])
        last = nz - 1
        o[last] = centre * cj[last] + coef * (xmj[last] + xpj[last] + ymj[last] + ypj[last] + cj[last - 1]
                                              + cj[last])


@numba.njit(inline="always")
def _copy_slab(src, dst):
    """dst[...] = src for one (ny, nz) slab (element loops: parallel=True mistranslates slice copies here)."""
    for j in range(src.shape[0]):
        for k in range(src.shape[1]):
            dst[j, k] = src[j, k]


@numba.njit(inline="always")
def _add_source_slab(i, p, cov, inv_total, gain, box, p_uniform, out):
    """out += gain * max(p - cov * inv_total, 0)^2 on x-slab i, inside ``box`` only (see _source_sum)."""
    if not box[0] <= i < box[1]:
        return
    k0, k1 = box[4], box[5]
    for j in range(box[2], box[3]):
        cr, o = cov[i, j, k0:k1], out[j, k0:k1]
        if p_uniform > 0.0:
            for k in range(cr.size):
                o[k] += gain * _residual_sq(p_uniform, cr[k], inv_total)
        else:
            pr = p[i, j, k0:k1]
            for k in range(cr.size):
                o[k] += gain * _residual_sq(pr[k], cr[k], inv_total)


@_jit
def _stencil_chunk(u, coef, lo, hi, halo, old):
    """u += coef * lap(u) (ghost-copy borders, no source) on slabs lo <= i < hi, in order and in place.

    ``halo`` (2, ny, nz): the old slabs lo - 1 and hi (the edge slab itself at
    the grid's border), saved before any chunk writes; ``old`` (2, ny, nz)
    holds the last two slabs' old values, each copied aside before its slab
    is overwritten.
    """
    for i in range(lo, hi):
        cur = old[i % 2]
        _copy_slab(u[i], cur)
        xm = halo[0] if i == lo else old[(i - 1) % 2]
        xp = halo[1] if i == hi - 1 else u[i + 1]
        _stencil_slab(xm, cur, xp, u[i], coef)


@_jit
def _save_halos(u, work):
    """work[ch, 0:2] = the old slabs just outside chunk ch of u's x-slabs (see _stencil_chunk)."""
    nx, chunks = u.shape[0], work.shape[0]
    for ch in range(chunks):
        lo, hi = ch * nx // chunks, (ch + 1) * nx // chunks
        _copy_slab(u[max(lo - 1, 0)], work[ch, 0])
        _copy_slab(u[min(hi, nx - 1)], work[ch, 1])


@numba.njit(cache=True, nogil=True, parallel=True)
def _diffuse(u, p, cov, inv_total, coef, gain, n_sub, box, p_uniform, work):
    """n_sub forward-Euler substeps of u += coef * lap(u) + gain * max(p - cov * inv_total, 0)^2, in place.

    Ghost-copy borders. The source is computed rather than read from an
    array, and only inside ``box`` (see _source_sum). No second grid: each
    chunk of x-slabs is updated in order by one thread (_stencil_chunk, with
    ``work`` (chunks, 4, ny, nz): its halo, then its two old slabs), then gets
    its source. Every cell is computed the same way whatever the number of chunks.
    """
    nx = u.shape[0]
    chunks = work.shape[0]
    for _ in range(n_sub):
        _save_halos(u, work)
        for ch in numba.prange(chunks):
            lo, hi = ch * nx // chunks, (ch + 1) * nx // chunks
            _stencil_chunk(u, coef, lo, hi, work[ch, :2], work[ch, 2:])
            for i in range(lo, hi):
                _add_source_slab(i, p, cov, inv_total, gain, box, p_uniform, u[i])


@_jit
def _add_source(u, p, cov, inv_total, gain, box, p_uniform):
    """u += gain * max(p - cov * inv_total, 0)^2 inside ``box`` (see _source_sum)."""
    for i in range(box[0], box[1]):
        _add_source_slab(i, p, cov, inv_total, gain, box, p_uniform, u[i])


@numba.njit(cache=True, nogil=True, parallel=True)
def _cover_while_diffusing(cov, p, u, lower, cell, pts, eps2, radius, reach, dt, cov_integral, cell_volume, coef,
                           box, p_uniform, work, out):
    """One explicit substep's work in two tasks, run side by side when there are two threads.

    Task 0: the stamp (eq. 7) into ``cov`` and the source's integral; task 1:
    the stencil of u, which does not depend on the new coverage. out =
    [coverage integral, integral of max(e, 0)^2]; the source is then added
    by _add_source. Each task runs on one thread as the one-chunk kernels do
    (``work``: one chunk's, as in _diffuse), so the result is theirs to the
    bit whatever the threads.
    """
    for task in numba.prange(2):
        if task == 0:
            total = cov_integral + add_footprints_serial(cov, lower, cell, pts, eps2, radius, reach, dt) * cell_volume
            out[0] = total
            out[1] = _source_sum_serial(p, cov, 1.0 / total if total > 0 else 0.0, box, p_uniform) * cell_volume
        else:
            _save_halos(u, work)
            _stencil_chunk(u, coef, 0, u.shape[0], work[0, :2], work[0, 2:])


@numba.njit(inline="always")
def _sample_axis(x, lower, cell, n):
    """Trilinear sampling along one axis: (lower index, upper index, fraction, flat).

    ``flat``: x lies beyond the outermost cell centre (or the axis is a
    singleton), where the field is extended constant and has no gradient.
    """
    g_raw = (x - lower) / cell - 0.5
    g = min(max(g_raw, 0.0), n - 1.0)
    base = min(int(math.floor(g)), max(n - 2, 0))
    return base, min(base + 1, n - 1), g - base, g != g_raw or n == 1


@_jit
def _sample(u, lower, cell, pts, val, grad):
    """Trilinear value and gradient; see wbloc.grid.sample_multilinear for the rules."""
    nx, ny, nz = u.shape
    for a in range(pts.shape[0]):
        x0, x1, tx, flat_x = _sample_axis(pts[a, 0], lower[0], cell, nx)
        y0, y1, ty, flat_y = _sample_axis(pts[a, 1], lower[1], cell, ny)
        z0, z1, tz, flat_z = _sample_axis(pts[a, 2], lower[2], cell, nz)
        c000, c001, c010, c011 = u[x0, y0, z0], u[x0, y0, z1], u[x0, y1, z0], u[x0, y1, z1]
        c100, c101, c110, c111 = u[x1, y0, z0], u[x1, y0, z1], u[x1, y1, z0], u[x1, y1, z1]
        c00, c01 = c000 + tz * (c001 - c000), c010 + tz * (c011 - c010)  # along z
        c10, c11 = c100 + tz * (c101 - c100), c110 + tz * (c111 - c110)
        c0, c1 = c00 + ty * (c01 - c00), c10 + ty * (c11 - c10)  # along y
        val[a] = c0 + tx * (c1 - c0)
        dy0, dy1 = c01 - c00, c11 - c10
        dz0 = (c001 - c000) + ty * ((c011 - c010) - (c001 - c000))
        dz1 = (c101 - c100) + ty * ((c111 - c110) - (c101 - c100))
        grad[a, 0] = 0.0 if flat_x else (c1 - c0) / cell
        grad[a, 1] = 0.0 if flat_y else (dy0 + tx * (dy1 - dy0)) / cell
        grad[a, 2] = 0.0 if flat_z else (dz0 + tx * (dz1 - dz0)) / cell


class FieldKernels:
    """The fast path's constants for one grid: the 3-D shape, padded points."""

    def __init__(self, grid: Grid, eps: float, radius: int, reach: float):
        self.dim = grid.dim
        self.shape3 = tuple(grid.shape) + (1,) * (3 - grid.dim)
        self.lower = np.array(tuple(grid.lower) + (0.0,) * (3 - grid.dim))
        self.cell = grid.cell
        self.eps2 = eps * eps
        self.radius = radius  # bound on a footprint box's half-width [cells]
        self.reach = reach  # footprint cut-off [cells] (see wbloc.field.footprint_span)
        self._pad = 0.5 * grid.cell  # z of 2-D points: the centre of the single layer

    def points3(self, points: np.ndarray) -> np.ndarray:
        """Points as contiguous (N, 3): 2-D points sit in the middle of the single layer."""
        pts = np.asarray(points, dtype=float)
        if self.dim == 3:
            return np.ascontiguousarray(pts)
        out = np.full((len(pts), 3), self._pad)
        out[:, :2] = pts
        return out

    def sample(self, u: np.ndarray, points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        pts = self.points3(points)
        val = np.empty(len(pts))
        grad = np.empty((len(pts), 3))
        _sample(u.reshape(self.shape3), self.lower, self.cell, pts, val, grad)
        return val, grad[:, : self.dim]


@_jit
def world_positions(rot, origin, owner, local, out):
    """Eq. 6 for every agent: out_i = R_owner(i) p_i + t_owner(i).

    Runs of agents with the same owner (each body's agents are contiguous)
    are done with the pose held in registers, a loop that vectorises; the
    sums are formed in the same order as the generic loop's.
    """
    n, d = local.shape
    a = 0
    while a < n:
        b, end = owner[a], a + 1
        while end < n and owner[end] == b:
            end += 1
        if d == 3:
            r00, r01, r02, t0 = rot[b, 0, 0], rot[b, 0, 1], rot[b, 0, 2], origin[b, 0]
            r10, r11, r12, t1 = rot[b, 1, 0], rot[b, 1, 1], rot[b, 1, 2], origin[b, 1]
            r20, r21, r22, t2 = rot[b, 2, 0], rot[b, 2, 1], rot[b, 2, 2], origin[b, 2]
            for i in range(a, end):
                x, y, z = local[i, 0], local[i, 1], local[i, 2]
                out[i, 0] = t0 + r00 * x + r01 * y + r02 * z
                out[i, 1] = t1 + r10 * x + r11 * y + r12 * z
                out[i, 2] = t2 + r20 * x + r21 * y + r22 * z
        else:
            for i in range(a, end):
                for r in range(d):
                    acc = origin[b, r]
                    for c in range(d):
                        acc += rot[b, r, c] * local[i, c]
                    out[i, r] = acc
        a = end


@_jit
def agent_command(u, grid_lower, pts, act_index, act_owner, coms, body_index, jac_all, rows, volumes, twist_cols,
                  params, limits, q, wrench):
    """Eqs. 10-19 for the active agents, then the speed and position limits; returns q_dot.

    pts: (N, 3) all agents (2-D padded); act_index/act_owner: the active agents
    and their active-body row; coms (B, d) and jac_all (B, k, n) per body of
    the explorer, body_index the active ones; params = [cell, local weighting,
    moment scale, dim, damping, speed, dt]; limits = [lower; upper; velocity].
    ``wrench`` (B_active, 6) receives [F, s M] per active body.
    Mirrors wbloc.control, the reference.
    """
    cell, local_weighting, moment_scale = params[0], params[1] > 0, params[2]
    dim, damping, speed, dt = int(params[3]), params[4], params[5], params[6]
    n_act, n_bodies = act_index.size, body_index.size
    apts = np.empty((n_act, 3))
    for a in range(n_act):
        for k in range(3):
            apts[a, k] = pts[act_index[a], k]
    val = np.empty(n_act)
    grad = np.empty((n_act, 3))
    _sample(u, grid_lower, cell, apts, val, grad)
    total = np.zeros(n_bodies)
    count = np.zeros(n_bodies)
    for a in range(n_act):
        total[act_owner[a]] += max(val[a], 0.0)
        count[act_owner[a]] += 1.0
    c3 = np.full((n_bodies, 3), apts[0, 2] if dim == 2 else 0.0)
    for b in range(n_bodies):
        for r in range(dim):
            c3[b, r] = coms[body_index[b], r]
    wrench[:] = 0.0
    for a in range(n_act):
        b = act_owner[a]
        if local_weighting:
            w = max(val[a], 0.0) / total[b] if total[b] > 0 else 0.0
        else:
            w = 1.0 / count[b]
        fx, fy, fz = w * grad[a, 0], w * grad[a, 1], w * grad[a, 2]
        rx, ry, rz = apts[a, 0] - c3[b, 0], apts[a, 1] - c3[b, 1], apts[a, 2] - c3[b, 2]
        wrench[b, 0] += fx
        wrench[b, 1] += fy
        wrench[b, 2] += fz
        wrench[b, 3] += moment_scale * (ry * fz - rz * fy)
        wrench[b, 4] += moment_scale * (rz * fx - rx * fz)
        wrench[b, 5] += moment_scale * (rx * fy - ry * fx)
    return _consensus(jac_all, body_index, wrench, twist_cols, rows, volumes, dim, damping, speed, limits, q, dt)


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
def _consensus(jac_all, body_index, wrench, twist_cols, rows, volumes, dim, damping, speed, limits, q, dt):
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
            A[i] = rw * jac_all[body_index[b], r]
            rhs[i] = rw * scale * wrench[b, twist_cols[r]]
            i += 1
    free = np.ones(n)
    for _ in range(n):  # limited_consensus: freeze joints that would cross a limit, solve again
        _damped_least_squares(A, rhs, free, damping, q_dot)
        ratio = 0.0
        for j in range(n):
            ratio = max(ratio, abs(q_dot[j]) / limits[2, j])
        if ratio > 1.0:
            q_dot /= ratio
        blocked = False
        for j in range(n):
            step = q[j] + q_dot[j] * dt
            if step < limits[0, j] or step > limits[1, j]:
                free[j] = 0.0
                blocked = True
        if not blocked:
            break
    for j in range(n):
        q_dot[j] = min(max(q_dot[j], (limits[0, j] - q[j]) / dt), (limits[1, j] - q[j]) / dt)
    return q_dot


#: With several threads and one explicit substep, the stamp and the stencil run side by side when
#: the stamp adds at least this many cells per grid cell (800 agents on the localization grid: 1.1);
#: else, as with one agent, sharing each between the threads is faster.
SIDE_BY_SIDE = 0.5


def field_step(cov, p, s, u, lower, cell, pts, eps2, radius, reach, dt, cov_integral, cell_volume, coef, beta_h,
               n_sub, explicit, chunks, box, p_uniform, work):
    """Eqs. 7, 9, 2, 1, 3 and (explicit) 4-5 over one tick.

    Plain Python calling the compiled kernels: compiled as one function, the
    same calls took 30 % longer (measured). With one explicit substep and a
    stamp large enough (SIDE_BY_SIDE), the stamp and the stencil run side by
    side (_cover_while_diffusing); else one after the other, each shared
    over ``chunks`` slabs. Both give the same bits.

    Returns the coverage integral after the tick and the integral of
    max(e, 0)^2. With ``explicit`` u is advanced in place (see _diffuse,
    whose ``work`` sets its chunks) and ``s`` is not touched; otherwise ``s``
    receives max(e, 0)^2 for the DCT solver. ``box``, ``p_uniform``: see
    _source_sum.
    """
    footprint = (2.0 * reach + 1.0) ** (3 if cov.shape[2] > 1 else 2)  # cells an agent covers, about
    if explicit and n_sub == 1 and chunks > 1 and pts.shape[0] * footprint >= SIDE_BY_SIDE * cov.size:
        out = np.empty(2)
        _cover_while_diffusing(cov, p, u, lower, cell, pts, eps2, radius, reach, dt, cov_integral, cell_volume,
                               coef, box, p_uniform, work[:1], out)
        cov_integral, integral_sq = out[0], out[1]
        scale = 1.0 / integral_sq if integral_sq > 0 else 0.0
        _add_source(u, p, cov, 1.0 / cov_integral if cov_integral > 0 else 0.0, beta_h * scale, box, p_uniform)
        return cov_integral, integral_sq
    cov_integral += add_footprints(cov, lower, cell, pts, eps2, radius, reach, dt, chunks) * cell_volume
    inv_total = 1.0 / cov_integral if cov_integral > 0 else 0.0
    integral_sq = _source_sum(p, cov, inv_total, box, p_uniform) * cell_volume
    if explicit:
        scale = 1.0 / integral_sq if integral_sq > 0 else 0.0
        _diffuse(u, p, cov, inv_total, coef, beta_h * scale, n_sub, box, p_uniform, work)
    else:
        _source(p, cov, inv_total, s)
    return cov_integral, integral_sq
