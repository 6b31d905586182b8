"""Kinematics, Jacobians and inverse dynamics of a serial chain of revolute joints, compiled.

The chain is what a URDF says about it: for joint i, the pose of its frame
in its parent link's frame (``<origin>``) and its unit axis in that frame
(``<axis>``). Link i's frame is joint i's frame rotated by q_i about the
axis, as in PyBullet, whose kinematics this reproduces in float64 (tested
against ``getLinkState`` and ``calculateJacobian``) without calling it.
Given each link's mass, centre of mass and inertia, :func:`chain_torques` is
recursive Newton-Euler inverse dynamics (tested against PyBullet's
``calculateInverseDynamics``).
"""

from __future__ import annotations

import numba
import numpy as np

from wbloc.robots.base import LinkStates


@numba.njit(cache=True, nogil=True)
def chain_states(q, base, origins, axes, links, points, rot, origin, point, jac):
    """Fill the frames of chain links ``links``, world ``points`` and Jacobians at them.

    q (n,) [rad]; base (3,) world position of the fixed, unrotated root frame;
    origins (n, 4, 4) and axes (n, 3) as in :class:`SerialChain`; links (L,)
    0-based link indices; points (L, 3) one point per link in its frame.
    Out: rot (L, 3, 3), origin (L, 3), point (L, 3), jac (L, 6, n) with
    column j = [z_j x (p - o_j); z_j] for the joints j <= link, zero after.
    """
    n, n_links = q.size, links.size
    last = 0
    for k in range(n_links):
        last = max(last, links[k])
    R, M, A = np.eye(3), np.empty((3, 3)), np.empty((3, 3))
    p, z = base.copy(), np.empty(3)
    for i in range(last + 1):
        o, a = origins[i], axes[i]
        for r in range(3):  # p += R t_i, M = R R_i  (3x3 loops: numba's @ would call BLAS)
            for c in range(3):
                p[r] += R[r, c] * o[c, 3]
        for r in range(3):
            for c in range(3):
                M[r, c] = R[r, 0] * o[0, c] + R[r, 1] * o[1, c] + R[r, 2] * o[2, c]
        cq, sq = np.cos(q[i]), np.sin(q[i])
        v = 1.0 - cq  # Rodrigues: A = c I + s [a]x + (1 - c) a a^T
        A[0, 0], A[0, 1], A[0, 2] = cq + v * a[0] * a[0], v * a[0] * a[1] - sq * a[2], v * a[0] * a[2] + sq * a[1]
        A[1, 0], A[1, 1], A[1, 2] = v * a[1] * a[0] + sq * a[2], cq + v * a[1] * a[1], v * a[1] * a[2] - sq * a[0]
        A[2, 0], A[2, 1], A[2, 2] = v * a[2] * a[0] - sq * a[1], v * a[2] * a[1] + sq * a[0], cq + v * a[2] * a[2]
        for r in range(3):
            z[r] = M[r, 0] * a[0] + M[r, 1] * a[1] + M[r, 2] * a[2]  # the joint's world axis
            for c in range(3):
                R[r, c] = M[r, 0] * A[0, c] + M[r, 1] * A[1, c] + M[r, 2] * A[2, c]
        for k in range(n_links):
            if links[k] < i:
                continue
            for r in range(3):
                jac[k, r, i] = p[r]  # the joint's origin for now, its lever arm below
                jac[k, 3 + r, i] = z[r]
            if links[k] == i:
                for r in range(3):
                    origin[k, r] = p[r]
                    point[k, r] = R[r, 0] * points[k, 0] + R[r, 1] * points[k, 1] + R[r, 2] * points[k, 2] + p[r]
                    for c in range(3):
                        rot[k, r, c] = R[r, c]
    for k in range(n_links):
        for j in range(n):
            if j > links[k]:
                jac[k, :, j] = 0.0
                continue
            dx, dy, dz = point[k, 0] - jac[k, 0, j], point[k, 1] - jac[k, 1, j], point[k, 2] - jac[k, 2, j]
            zx, zy, zz = jac[k, 3, j], jac[k, 4, j], jac[k, 5, j]
            jac[k, 0, j], jac[k, 1, j], jac[k, 2, j] = zy * dz - zz * dy, zz * dx - zx * dz, zx * dy - zy * dx


@numba.njit(inline="always")
def _cross(a0, a1, a2, b0, b1, b2):
    return a1 * b2 - a2 * b1, a2 * b0 - a0 * b2, a0 * b1 - a1 * b0


@numba.njit(cache=True, nogil=True)
def chain_torques(q, qd, qdd, base, origins, axes, gravity, masses, coms, inertias, out):
    """out = tau such that the chain at (q, qd) accelerates by qdd: M(q) qdd + C(q, qd) qd + g(q).

    Recursive Newton-Euler in the world frame, the base fixed and unrotated.
    q, qd, qdd (n,) arrays or tuples; gravity (3,) [m/s^2]; masses (n,) [kg],
    coms (n, 3) [m] and inertias (n, 3, 3) [kg m^2] (about the COM) per link in
    its link frame. Frames as chain_states builds them.
    """
    n = origins.shape[0]
    R, M, A = np.eye(3), np.empty((3, 3)), np.empty((3, 3))
    P = np.empty((n + 1, 3))  # link origins, the base first
    Z = np.empty((n, 3))      # joint axes
    F = np.empty((n, 3))      # net force on each link
    N = np.empty((n, 3))      # net moment about each link's COM
    C = np.empty((n, 3))      # COM offsets from the link origins
    for r in range(3):
        P[0, r] = base[r]
    w0, w1, w2 = 0.0, 0.0, 0.0      # angular velocity
    al0, al1, al2 = 0.0, 0.0, 0.0   # angular acceleration
    a0, a1, a2 = -gravity[0], -gravity[1], -gravity[2]  # link origin's acceleration, gravity as a base lift
    for i in range(n):
        o, ax = origins[i], axes[i]
        for r in range(3):
            P[i + 1, r] = P[i, r] + R[r, 0] * o[0, 3] + R[r, 1] * o[1, 3] + R[r, 2] * o[2, 3]
            for c in range(3):
                M[r, c] = R[r, 0] * o[0, c] + R[r, 1] * o[1, c] + R[r, 2] * o[2, c]
        cq, sq = np.cos(q[i]), np.sin(q[i])
        v = 1.0 - cq
        A[0, 0], A[0, 1], A[0, 2] = cq + v * ax[0] * ax[0], v * ax[0] * ax[1] - sq * ax[2], v * ax[0] * ax[2] + sq * ax[1]
        A[1, 0], A[1, 1], A[1, 2] = v * ax[1] * ax[0] + sq * ax[2], cq + v * ax[1] * ax[1], v * ax[1] * ax[2] - sq * ax[0]
        A[2, 0], A[2, 1], A[2, 2] = v * ax[2] * ax[0] - sq * ax[1], v * ax[2] * ax[1] + sq * ax[0], cq + v * ax[2] * ax[2]
        for r in range(3):
            Z[i, r] = M[r, 0] * ax[0] + M[r, 1] * ax[1] + M[r, 2] * ax[2]
            for c in range(3):
                R[r, c] = M[r, 0] * A[0, c] + M[r, 1] * A[1, c] + M[r, 2] * A[2, c]
        z0, z1, z2 = Z[i, 0], Z[i, 1], Z[i, 2]
        d0, d1, d2 = P[i + 1, 0] - P[i, 0], P[i + 1, 1] - P[i, 1], P[i + 1, 2] - P[i, 2]
        t0, t1, t2 = _cross(w0, w1, w2, d0, d1, d2)
        u0, u1, u2 = _cross(w0, w1, w2, t0, t1, t2)
        e0, e1, e2 = _cross(al0, al1, al2, d0, d1, d2)
        a0, a1, a2 = a0 + e0 + u0, a1 + e1 + u1, a2 + e2 + u2
        k0, k1, k2 = _cross(w0, w1, w2, z0 * qd[i], z1 * qd[i], z2 * qd[i])
        al0, al1, al2 = al0 + z0 * qdd[i] + k0, al1 + z1 * qdd[i] + k1, al2 + z2 * qdd[i] + k2
        w0, w1, w2 = w0 + z0 * qd[i], w1 + z1 * qd[i], w2 + z2 * qd[i]
        cl, I = coms[i], inertias[i]
        c0 = R[0, 0] * cl[0] + R[0, 1] * cl[1] + R[0, 2] * cl[2]
        c1 = R[1, 0] * cl[0] + R[1, 1] * cl[1] + R[1, 2] * cl[2]
        c2 = R[2, 0] * cl[0] + R[2, 1] * cl[1] + R[2, 2] * cl[2]
        C[i, 0], C[i, 1], C[i, 2] = c0, c1, c2
        t0, t1, t2 = _cross(w0, w1, w2, c0, c1, c2)
        u0, u1, u2 = _cross(w0, w1, w2, t0, t1, t2)
        e0, e1, e2 = _cross(al0, al1, al2, c0, c1, c2)
        m = masses[i]
        F[i, 0], F[i, 1], F[i, 2] = m * (a0 + e0 + u0), m * (a1 + e1 + u1), m * (a2 + e2 + u2)
        # world inertia Iw = R I R^T applied to alpha and to omega
        la0 = R[0, 0] * al0 + R[1, 0] * al1 + R[2, 0] * al2  # alpha and omega in the link frame
        la1 = R[0, 1] * al0 + R[1, 1] * al1 + R[2, 1] * al2
        la2 = R[0, 2] * al0 + R[1, 2] * al1 + R[2, 2] * al2
        lw0 = R[0, 0] * w0 + R[1, 0] * w1 + R[2, 0] * w2
        lw1 = R[0, 1] * w0 + R[1, 1] * w1 + R[2, 1] * w2
        lw2 = R[0, 2] * w0 + R[1, 2] * w1 + R[2, 2] * w2
        ia0 = I[0, 0] * la0 + I[0, 1] * la1 + I[0, 2] * la2
        ia1 = I[1, 0] * la0 + I[1, 1] * la1 + I[1, 2] * la2
        ia2 = I[2, 0] * la0 + I[2, 1] * la1 + I[2, 2] * la2
        iw0 = I[0, 0] * lw0 + I[0, 1] * lw1 + I[0, 2] * lw2
        iw1 = I[1, 0] * lw0 + I[1, 1] * lw1 + I[1, 2] * lw2
        iw2 = I[2, 0] * lw0 + I[2, 1] * lw1 + I[2, 2] * lw2
        g0, g1, g2 = _cross(lw0, lw1, lw2, iw0, iw1, iw2)
        l0, l1, l2 = ia0 + g0, ia1 + g1, ia2 + g2  # the moment in the link frame, then in the world
        N[i, 0] = R[0, 0] * l0 + R[0, 1] * l1 + R[0, 2] * l2
        N[i, 1] = R[1, 0] * l0 + R[1, 1] * l1 + R[1, 2] * l2
        N[i, 2] = R[2, 0] * l0 + R[2, 1] * l1 + R[2, 2] * l2
    f0, f1, f2 = 0.0, 0.0, 0.0  # force and moment (about link i's origin) from the links beyond i
    n0, n1, n2 = 0.0, 0.0, 0.0
    for i in range(n - 1, -1, -1):
        if i < n - 1:
            d0, d1, d2 = P[i + 2, 0] - P[i + 1, 0], P[i + 2, 1] - P[i + 1, 1], P[i + 2, 2] - P[i + 1, 2]
            t0, t1, t2 = _cross(d0, d1, d2, f0, f1, f2)
        else:
            t0, t1, t2 = 0.0, 0.0, 0.0
        e0, e1, e2 = _cross(C[i, 0], C[i, 1], C[i, 2], F[i, 0], F[i, 1], F[i, 2])
        n0, n1, n2 = N[i, 0] + e0 + n0 + t0, N[i, 1] + e1 + n1 + t1, N[i, 2] + e2 + n2 + t2
        f0, f1, f2 = F[i, 0] + f0, F[i, 1] + f1, F[i, 2] + f2
        out[i] = Z[i, 0] * n0 + Z[i, 1] * n1 + Z[i, 2] * n2


class SerialChain:
    """A fixed-base chain of revolute joints.

    origins: (n, 4, 4) pose of joint i's frame in link i-1's frame (link -1: the base).
    axes:    (n, 3) unit rotation axis of joint i in its frame.
    base:    (3,) world position of the base frame (not rotated) [m].
    inertia: optional (masses (n,) [kg], coms (n, 3) [m], inertias (n, 3, 3)
             [kg m^2] about the COM), each link's in its frame, for :meth:`torques`.
    """

    def __init__(self, origins: np.ndarray, axes: np.ndarray, base: np.ndarray,
                 inertia: tuple[np.ndarray, np.ndarray, np.ndarray] | None = None) -> None:
        self.origins = np.ascontiguousarray(origins, dtype=float)
        self.axes = np.ascontiguousarray(axes, dtype=float)
        self.axes /= np.linalg.norm(self.axes, axis=1, keepdims=True)
        self.base = np.ascontiguousarray(base, dtype=float)
        self.n = len(self.axes)
        if self.origins.shape != (self.n, 4, 4) or self.base.shape != (3,):
            raise ValueError("need origins (n, 4, 4), axes (n, 3) and base (3,)")
        self.inertia = None if inertia is None else tuple(np.ascontiguousarray(a, dtype=float) for a in inertia)
        if self.inertia is not None and [a.shape for a in self.inertia] != [(self.n,), (self.n, 3), (self.n, 3, 3)]:
            raise ValueError("need masses (n,), coms (n, 3) and inertias (n, 3, 3)")

    def states(self, q: np.ndarray, links: np.ndarray, points: np.ndarray) -> LinkStates:
        """Frames of 0-based ``links`` (L,) int64 at ``q`` (n,), and Jacobians at ``points`` (L, 3)."""
        L = len(links)
        out = LinkStates(np.empty((L, 3, 3)), np.empty((L, 3)), np.empty((L, 3)), np.empty((L, 6, self.n)))
        chain_states(q, self.base, self.origins, self.axes, links, points, *out)
        return out

    def dynamics(self, gravity: np.ndarray) -> tuple:
        """The arguments of chain_torques after q, qd, qdd, bar ``out``, for ``gravity`` (3,) [m/s^2]."""
        if self.inertia is None:
            raise ValueError("this chain was built without inertia")
        return (self.base, self.origins, self.axes, np.ascontiguousarray(gravity, dtype=float), *self.inertia)

    def torques(self, q: np.ndarray, qd: np.ndarray, qdd: np.ndarray, gravity: np.ndarray) -> np.ndarray:
        """Inverse dynamics: the joint torques [N m] giving acceleration ``qdd`` at (q, qd)."""
        out = np.empty(self.n)
        chain_torques(np.asarray(q, dtype=float), np.asarray(qd, dtype=float), np.asarray(qdd, dtype=float),
                      *self.dynamics(gravity), out)
        return out
