"""Fused numba kernels for the per-tick field work; :mod:`wbloc.field` holds the reference.

Every kernel works on 3-D arrays; a 2-D grid is viewed as (nx, ny, 1), whose
singleton axis adds nothing to the stencil, the footprint or the gradient.
"""

from __future__ import annotations

import math

import numba
import numpy as np

from wbloc.grid import Grid

_jit = numba.njit(cache=True, fastmath=False, nogil=True)


@_jit
def _axis_factors(x, lower, cell, n, radius, f):
    """exp(-eps2 d^2) factors of one axis into f[:hi-lo] (caller scales eps2 in); returns lo, hi."""
    c = int(math.floor((x - lower) / cell))
    lo = max(0, c - radius)
    hi = min(n, c + radius + 1)
    for i in range(lo, hi):
        f[i - lo] = lower + (i + 0.5) * cell - x
    return lo, hi


@_jit
def _stamp(cov, lower, cell, pts, eps2, radius, weight):
    nx, ny, nz = cov.shape
    fx = np.empty(2 * radius + 1)
    fy = np.empty(2 * radius + 1)
    fz = np.empty(2 * radius + 1)
    total = 0.0
    for a in range(pts.shape[0]):
        x0, x1 = _axis_factors(pts[a, 0], lower[0], cell, nx, radius, fx)
        y0, y1 = _axis_factors(pts[a, 1], lower[1], cell, ny, radius, fy)
        z0, z1 = _axis_factors(pts[a, 2], lower[2], cell, nz, radius, fz)
        if x0 >= x1 or y0 >= y1 or z0 >= z1:
            continue
        sx = sy = sz = 0.0
        for i in range(x1 - x0):
            fx[i] = weight * math.exp(-eps2 * fx[i] * fx[i])
            sx += fx[i]
        for j in range(y1 - y0):
            fy[j] = math.exp(-eps2 * fy[j] * fy[j])
            sy += fy[j]
        for k in range(z1 - z0):
            fz[k] = math.exp(-eps2 * fz[k] * fz[k])
            sz += fz[k]
        total += sx * sy * sz  # the footprint is separable, and so is its sum
        nk = z1 - z0
        for i in range(x0, x1):
            wi = fx[i - x0]
            for j in range(y0, y1):
                wij = wi * fy[j - y0]
                row = cov[i, j, z0:z1]
                for k in range(nk):
                    row[k] += wij * fz[k]
    return total


@numba.njit(cache=True, fastmath=True, nogil=True)
def _source(p, cov, inv_total, out):
    """out = max(p - cov * inv_total, 0)^2, returns its sum."""
    acc = 0.0
    pf, cf, of = p.ravel(), cov.ravel(), out.ravel()
    for i in range(pf.size):
        e = pf[i] - cf[i] * inv_total
        v = max(e, 0.0) ** 2
        of[i] = v
        acc += v
    return acc


@_jit
def _diffuse(u, s, coef, gain, n_sub, tmp):
    """n_sub forward-Euler substeps of u += coef * lap(u) + gain * s, ghost-copy borders.

    The result is in ``u`` for even n_sub, in ``tmp`` for odd.
    """
    nx, ny, nz = u.shape
    a, b = u, tmp
    centre = 1.0 - 6.0 * coef
    for _ in range(n_sub):
        for i in range(nx):
            im = i - 1 if i > 0 else 0
            ip = i + 1 if i < nx - 1 else nx - 1
            for j in range(ny):
                jm = j - 1 if j > 0 else 0
                jp = j + 1 if j < ny - 1 else ny - 1
                c, xm, xp, ym, yp = a[i, j], a[im, j], a[ip, j], a[i, jm], a[i, jp]
                sr, out = s[i, j], b[i, j]
                if nz == 1:
                    out[0] = centre * c[0] + coef * (xm[0] + xp[0] + ym[0] + yp[0] + 2.0 * c[0]) + gain * sr[0]
                    continue
                out[0] = centre * c[0] + coef * (xm[0] + xp[0] + ym[0] + yp[0] + c[0] + c[1]) + gain * sr[0]
                for k in range(1, nz - 1):
                    out[k] = (centre * c[k] + coef * (xm[k] + xp[k] + ym[k] + yp[k] + c[k - 1] + c[k + 1])
                              + gain * sr[k])
                e = nz - 1
                out[e] = centre * c[e] + coef * (xm[e] + xp[e] + ym[e] + yp[e] + c[e - 1] + c[e]) + gain * sr[e]
        a, b = b, a


@_jit
def _sample(u, lower, cell, pts, val, grad):
    """Trilinear value and gradient; see wbloc.grid.sample_multilinear for the rules."""
    shape = u.shape
    i0 = np.empty(3, dtype=np.int64)
    i1 = np.empty(3, dtype=np.int64)
    t = np.empty(3)
    flat = np.empty(3, dtype=np.bool_)
    for a in range(pts.shape[0]):
        outside = False
        for k in range(3):
            n = shape[k]
            x = pts[a, k]
            if n > 1 and (x < lower[k] or x > lower[k] + n * cell):
                outside = True
            g_raw = (x - lower[k]) / cell - 0.5
            g = min(max(g_raw, 0.0), n - 1.0)
            flat[k] = g != g_raw or n == 1
            base = min(int(math.floor(g)), max(n - 2, 0))
            i0[k] = base
            i1[k] = min(base + 1, n - 1)
            t[k] = g - base
        if outside:
            val[a] = 0.0
            grad[a, 0] = grad[a, 1] = grad[a, 2] = 0.0
            continue
        v = 0.0
        g0 = g1 = g2 = 0.0
        for cx in range(2):
            ix = i1[0] if cx else i0[0]
            wx = t[0] if cx else 1.0 - t[0]
            dx = 1.0 if cx else -1.0
            for cy in range(2):
                iy = i1[1] if cy else i0[1]
                wy = t[1] if cy else 1.0 - t[1]
                dy = 1.0 if cy else -1.0
                for cz in range(2):
                    iz = i1[2] if cz else i0[2]
                    wz = t[2] if cz else 1.0 - t[2]
                    dz = 1.0 if cz else -1.0
                    f = u[ix, iy, iz]
                    v += f * wx * wy * wz
                    g0 += f * dx * wy * wz
                    g1 += f * wx * dy * wz
                    g2 += f * wx * wy * dz
        val[a] = v
        grad[a, 0] = 0.0 if flat[0] else g0 / cell
        grad[a, 1] = 0.0 if flat[1] else g1 / cell
        grad[a, 2] = 0.0 if flat[2] else g2 / cell


class FieldKernels:
    """The fast path bound to one grid: 3-D views, padded points, scratch buffers."""

    def __init__(self, grid: Grid, eps: float, radius: int):
        self.dim = grid.dim
        self.shape3 = tuple(grid.shape) + (1,) * (3 - grid.dim)
        self.lower = np.array(tuple(grid.lower) + (0.0,) * (3 - grid.dim))
        self.cell = grid.cell
        self.eps2 = eps * eps
        self.radius = radius
        self._tmp = np.zeros(self.shape3)  # ping-pong buffer of the heat step
        self._pad = 0.5 * grid.cell  # z of 2-D points: the centre of the single layer

    def _points3(self, points: np.ndarray) -> np.ndarray:
        pts = np.asarray(points, dtype=float)
        if self.dim == 3:
            return np.ascontiguousarray(pts)
        out = np.full((len(pts), 3), self._pad)
        out[:, :2] = pts
        return out

    def stamp(self, coverage: np.ndarray, points: np.ndarray, dt: float) -> float:
        added = _stamp(coverage.reshape(self.shape3), self.lower, self.cell, self._points3(points),
                       self.eps2, self.radius, dt)
        return added * self.cell**self.dim

    def source(self, p: np.ndarray, coverage: np.ndarray, inv_total: float, out: np.ndarray) -> float:
        return _source(p, coverage, inv_total, out)

    def diffuse(self, u: np.ndarray, s: np.ndarray, coef: float, gain: float, n_sub: int) -> np.ndarray:
        """Returns the new temperature; ``u``'s buffer becomes scratch when they swap."""
        u3 = u.reshape(self.shape3)
        _diffuse(u3, s.reshape(self.shape3), coef, gain, n_sub, self._tmp)
        if n_sub % 2 == 0:
            return u
        new, self._tmp = self._tmp, u3
        return new.reshape(u.shape)

    def sample(self, u: np.ndarray, points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        pts = self._points3(points)
        val = np.empty(len(pts))
        grad = np.empty((len(pts), 3))
        _sample(u.reshape(self.shape3), self.lower, self.cell, pts, val, grad)
        return val, grad[:, : self.dim]
