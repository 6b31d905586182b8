"""Forward kinematics and geometric Jacobians of a serial chain of revolute joints, compiled.

The chain is what a URDF says about it: for joint i, the pose of its frame
in its parent link's frame (``<origin>``) and its unit axis in that frame
(``<axis>``). Link i's frame is joint i's frame rotated by q_i about the
axis, as in PyBullet, whose kinematics this reproduces in float64 (tested
against ``getLinkState`` and ``calculateJacobian``) without calling it.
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


class SerialChain:
    """A fixed-base chain of revolute joints.

    origins: (n, 4, 4) pose of joint i's frame in link i-1's frame (link -1: the base).
    axes:    (n, 3) unit rotation axis of joint i in its frame.
    base:    (3,) world position of the base frame (not rotated) [m].
    """

    def __init__(self, origins: np.ndarray, axes: np.ndarray, base: np.ndarray) -> None:
        self.origins = np.ascontiguousarray(origins, dtype=float)
        self.axes = np.ascontiguousarray(axes, dtype=float)
        self.axes /= np.linalg.norm(self.axes, axis=1, keepdims=True)
        self.base = np.ascontiguousarray(base, dtype=float)
        self.n = len(self.axes)
        if self.origins.shape != (self.n, 4, 4) or self.base.shape != (3,):
            raise ValueError("need origins (n, 4, 4), axes (n, 3) and base (3,)")

    def states(self, q: np.ndarray, links: np.ndarray, points: np.ndarray) -> LinkStates:
        """Frames of 0-based ``links`` (L,) int64 at ``q`` (n,), and Jacobians at ``points`` (L, 3)."""
        L = len(links)
        out = LinkStates(np.empty((L, 3, 3)), np.empty((L, 3)), np.empty((L, 3)), np.empty((L, 6, self.n)))
        chain_states(q, self.base, self.origins, self.axes, links, points, *out)
        return out
