"""The robot keeps its links apart, and away from the known obstacles, by its own geometry, as it keeps its
joint limits.

A velocity damper on the commanded joint velocity (B. Faverjon and P. Tournassoud, "A local based
approach for path planning of manipulators with a high number of degrees of freedom", ICRA 1987):
for each pair of links that are not neighbours, d the distance between them by the robot's model (its
surface samples of one link looked up in the other's signed-distance grid), and for each link and known
obstacle (the samples' exact distance to the obstacle's solid, :mod:`wbloc.shapes`), the joint velocity is
corrected, least norm, so that d_dot = g^T q_dot >= -(d - d_s) / T: the pair may close in at most
at the rate that reaches the safety distance d_s in T, and never inside it.
"""

from __future__ import annotations

from typing import Protocol, Sequence

import numba
import numpy as np

from wbloc.portable import matmul
from wbloc.robots.panda import N_LINKS, Panda
from wbloc.sensing.belief import LinkDistances, signed_distance
from wbloc.sensing.isolation import SurfacePoints
from wbloc.shapes import Shape, packed, shape_distance

#: The safety distance d_s [m] kept between links that are not neighbours (the model's distance
#: overestimates the hulls' by a few mm: up to the grid's half diagonal, 4 mm, and less than the samples' spacing)
#: and the damper's time T [s]: a pair closes in at most at (d - d_s) / T.
SAFETY_M = 0.01
DAMPER_S = 0.1


@numba.njit(cache=True, nogil=True)
def _rotate(r, v):
    """r v for a 3 x 3 r and a 3-vector v, the products added in order (numba's @ calls the CPU's BLAS)."""
    out = np.empty(3)
    for i in range(3):
        out[i] = r[i, 0] * v[0] + r[i, 1] * v[1] + r[i, 2] * v[2]
    return out


@numba.njit(cache=True, nogil=True)
def sample_distances(a, b, starts, local, centres, radii, rot, origin, values, offset, shape, lower, spacing, reach,
                     out):
    """The signed distance to link b's hulls of each of link a's surface samples (``local[starts[a-1]:
    starts[a]]``, in a's frame; paper links, 1-based) into ``out`` at the same indices; ``reach`` [m] for
    the samples farther than reach from b's bounding sphere (centre, radius in its frame), not looked up.
    Returns the least and its sample's index (reach and -1 when none is within reach; ``out`` is left as
    it was when the links' bounding spheres are farther apart than reach)."""
    a, b = a - 1, b - 1
    # b's sphere centre in a's frame: R_a^T (R_b c_b + o_b - o_a)
    w = _rotate(rot[b], centres[b]) + origin[b] - origin[a]
    ca = _rotate(rot[a], centres[a])
    if np.sqrt((w[0] - ca[0]) ** 2 + (w[1] - ca[1]) ** 2 + (w[2] - ca[2]) ** 2) > radii[a] + radii[b] + reach:
        return reach, -1
    cx = rot[a, 0, 0] * w[0] + rot[a, 1, 0] * w[1] + rot[a, 2, 0] * w[2]
    cy = rot[a, 0, 1] * w[0] + rot[a, 1, 1] * w[1] + rot[a, 2, 1] * w[2]
    cz = rot[a, 0, 2] * w[0] + rot[a, 1, 2] * w[1] + rot[a, 2, 2] * w[2]
    near = (radii[b] + reach) ** 2
    # a's frame in b's: R = R_b^T R_a, t = R_b^T (o_a - o_b)
    r = np.empty((3, 3))
    for i in range(3):
        for j in range(3):
            r[i, j] = rot[b, 0, i] * rot[a, 0, j] + rot[b, 1, i] * rot[a, 1, j] + rot[b, 2, i] * rot[a, 2, j]
    t = _rotate(rot[b].T, origin[a] - origin[b])
    least, index = reach, -1
    for m in range(starts[a], starts[a + 1]):
        out[m] = reach
        x, y, z = local[m, 0], local[m, 1], local[m, 2]
        if (x - cx) ** 2 + (y - cy) ** 2 + (z - cz) ** 2 > near:
            continue
        bx = r[0, 0] * x + r[0, 1] * y + r[0, 2] * z + t[0]
        by = r[1, 0] * x + r[1, 1] * y + r[1, 2] * z + t[1]
        bz = r[2, 0] * x + r[2, 1] * y + r[2, 2] * z + t[2]
        out[m] = signed_distance(values, offset, shape, lower, spacing, reach, b, bx, by, bz)
        if out[m] < least:
            least, index = out[m], m
    return least, index


@numba.njit(cache=True, nogil=True)
def pair_distances(pairs, starts, local, centres, radii, rot, origin, values, offset, shape, lower, spacing,
                   reach, samples, out_distance, out_point):
    """For each pair (a, b) of paper links: :func:`sample_distances` (the least and its sample's index);
    ``samples`` (M,) is its scratch."""
    for k in range(pairs.shape[0]):
        out_distance[k], out_point[k] = sample_distances(pairs[k, 0], pairs[k, 1], starts, local, centres, radii,
                                                         rot, origin, values, offset, shape, lower, spacing, reach,
                                                         samples)


@numba.njit(cache=True, nogil=True)
def damped_velocity(q_dot, pairs, distance, index, local, normal, rot, origin, axes, reach, safety, damper):
    """The velocity damper on ``q_dot`` (7,) in place: for each pair within ``reach`` (both ways: a's
    samples against b and b's against a, whose normals differ at a corner; the closest first), the
    sample ``index`` of link a nearest b gives the point p
    and, a's outward normal facing b, the direction n from b towards a; d_dot = g . q_dot with
    g_j = +-z_j . ((p - o_j) x n) over the joints between the two links (z_j, o_j: joint j's world axis
    and origin; + when a is the distal link), and q_dot += max(0, -(d - safety) / damper - g . q_dot) g / |g|^2."""
    for k in np.argsort(distance):
        if distance[k] >= reach:
            break
        a, b = pairs[k, 0], pairs[k, 1]
        lo, hi = min(a, b), max(a, b)
        m = index[k]
        p = _rotate(rot[a - 1], local[m]) + origin[a - 1]
        n = -_rotate(rot[a - 1], normal[m])
        sign = 1.0 if a > b else -1.0
        g = np.zeros(q_dot.size)
        for j in range(lo, hi):  # joints lo + 1 .. hi (0-based j): what moves one link and not the other
            r = p - origin[j]
            g[j] = sign * (axes[j, 0] * (r[1] * n[2] - r[2] * n[1]) + axes[j, 1] * (r[2] * n[0] - r[0] * n[2])
                           + axes[j, 2] * (r[0] * n[1] - r[1] * n[0]))
        norm2, rate = 0.0, 0.0
        for j in range(g.size):  # in order: numba's @ calls the CPU's BLAS
            norm2 += g[j] * g[j]
            rate += g[j] * q_dot[j]
        shortfall = -(distance[k] - safety) / damper - rate
        if shortfall > 0.0 and norm2 > 1e-12:
            q_dot += (shortfall / norm2) * g


def link_spheres(points: SurfacePoints) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Where each link's samples start in ``points`` (sorted by link; N_LINKS + 1 bounds), and the sphere about
    their mean that holds them, in the link's frame: centres (7, 3) [m], radii (7,) [m]."""
    if np.any(np.diff(points.link) < 0):
        raise ValueError("surface samples must be sorted by link")
    starts = np.searchsorted(points.link, np.arange(1, N_LINKS + 2)).astype(np.int64)
    centres = np.array([points.local[points.link == k].mean(axis=0) for k in range(1, N_LINKS + 1)])
    radii = np.array([np.linalg.norm(points.local[points.link == k] - centres[k - 1], axis=1).max()
                      for k in range(1, N_LINKS + 1)])
    return starts, centres, radii


class SelfClearance:
    """The velocity damper of the module docstring on the robot's model (its kinematics and geometry).

    points: samples of the links' surfaces (sorted by link); distances: the links' signed-distance
    grids; safety_m [m], damper_s [s].
    """

    def __init__(self, model: Panda, points: SurfacePoints, distances: LinkDistances,
                 safety_m: float = SAFETY_M, damper_s: float = DAMPER_S) -> None:
        self.model, self.points, self.distances = model, points, distances
        self.safety_m, self.damper_s = safety_m, damper_s
        # each link's samples against the grid of every link more than one joint away (both ways: a corner
        # of one may reach between the other's samples)
        self._pairs = np.array([(a, b) for a in range(1, N_LINKS + 1) for b in range(1, N_LINKS + 1) if abs(a - b) > 1],
                               dtype=np.int64)
        self._starts, self._centres, self._radii = link_spheres(points)
        self._distance = np.empty(len(self._pairs))
        self._samples = np.empty(len(points.link))
        self._point = np.empty(len(self._pairs), dtype=np.int64)
        self._links = list(range(1, N_LINKS + 1))
        self._origins = np.zeros((N_LINKS, 3))

    def distances_at(self, q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(pairs (P, 2), distance (P,) [m], capped at the grids' reach) between links apart by more than one
        joint at ``q``."""
        self._measure(q)
        return self._pairs.copy(), self._distance.copy()

    def _measure(self, q: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """The links' frames at ``q`` (rotation (7, 3, 3), origin (7, 3): joint j's origin) and the joints'
        world axes (7, 3); the pairs' distances into place."""
        states = self.model.link_states(q, self._links, self._origins)
        g = self.distances
        pair_distances(self._pairs, self._starts, self.points.local, self._centres, self._radii, states.rotation,
                       states.origin, g.values, g.offset, g.shape, g.lower, g.spacing, g.reach, self._samples,
                       self._distance, self._point)
        return states.rotation, states.origin, np.ascontiguousarray(states.jacobian[-1, 3:].T)

    def near(self, q: np.ndarray, within_m: float) -> list[tuple[int, int, np.ndarray, np.ndarray]]:
        """The pairs (a, b) of links apart by more than one joint closer than ``within_m`` [m] at ``q``: each
        with a's samples that close to b (M, 3) [m] in the world, and (J_a - J_b) (M, 3, 7) of each sample
        moving with a and with b. An internal force f there, +f on a and -f on b, shows in the joint
        torques as (J_a - J_b)^T f: on the joints between a and b only."""
        rotation, origin, _ = self._measure(q)
        g, out = self.distances, []
        for k in np.flatnonzero(self._distance < within_m):
            a, b = (int(v) for v in self._pairs[k])
            sample_distances(a, b, self._starts, self.points.local, self._centres, self._radii, rotation, origin,
                             g.values, g.offset, g.shape, g.lower, g.spacing, g.reach, self._samples)
            close = self._starts[a - 1] + np.flatnonzero(self._samples[self._starts[a - 1]:self._starts[a]] < within_m)
            local_a = self.points.local[close]
            world = matmul(local_a, rotation[a - 1].T) + origin[a - 1]
            local_b = matmul(world - origin[b - 1], rotation[b - 1])
            on_a = self.model.link_states(q, [a] * len(close), local_a).jacobian[:, :3]
            on_b = self.model.link_states(q, [b] * len(close), local_b).jacobian[:, :3]
            out.append((a, b, world, on_a - on_b))
        return out

    def guard(self, q: np.ndarray, q_dot: np.ndarray) -> np.ndarray:
        """``q_dot`` [rad/s] at the measured ``q`` [rad], corrected so that no pair of links closes in faster
        than the damper allows (:func:`damped_velocity`); ``q_dot`` itself when no pair is within reach."""
        rotation, origin, axes = self._measure(q)
        if self._distance.min() >= self.distances.reach:
            return q_dot
        q_dot = np.array(q_dot, dtype=float)
        damped_velocity(q_dot, self._pairs, self._distance, self._point, self.points.local, self.points.normal,
                        rotation, origin, axes, self.distances.reach, self.safety_m, self.damper_s)
        return q_dot

#: The distance [m] the model keeps from the known obstacles: its surface samples lie up to 6 mm inside the
#: links' convex hulls where they meet a board (the hull's vertices fall between samples), and PyBullet
#: reports a contact a few mm early.
OBSTACLE_SAFETY_M = 0.02


@numba.njit(cache=True, nogil=True)
def obstacle_distances(starts, local, centres, radii, rot, origin, kinds, sizes, rotations, positions, field, reach,
                       out_distance, out_point):
    """For each link a (1-based) and packed shape k (:func:`wbloc.shapes.packed`): the least signed distance of
    a's surface samples to k, and its sample's index, into ``out_distance[a - 1, k]``, ``out_point[a - 1, k]``
    (reach and -1 when a's bounding sphere (``centres``, ``radii`` in its frame) is farther than reach from
    k: a distance moves by at most the distance moved, so no sample can then be nearer)."""
    for a in range(starts.size - 1):
        c = _rotate(rot[a], centres[a]) + origin[a]
        r = rot[a]
        for k in range(kinds.size):
            out_distance[a, k], out_point[a, k] = reach, -1
            gap = shape_distance(kinds[k], sizes[k], rotations[k], positions[k], field, c[0], c[1], c[2])
            if gap - radii[a] > reach:
                continue
            for m in range(starts[a], starts[a + 1]):
                x, y, z = local[m, 0], local[m, 1], local[m, 2]
                d = shape_distance(kinds[k], sizes[k], rotations[k], positions[k], field,
                                   r[0, 0] * x + r[0, 1] * y + r[0, 2] * z + origin[a, 0],
                                   r[1, 0] * x + r[1, 1] * y + r[1, 2] * z + origin[a, 1],
                                   r[2, 0] * x + r[2, 1] * y + r[2, 2] * z + origin[a, 2])
                if d < out_distance[a, k]:
                    out_distance[a, k], out_point[a, k] = d, m


#: Passes over the obstacle damper's constraints: correcting one pair may break another's (projections onto
#: half-spaces in turn converge to their intersection).
DAMPER_PASSES = 8


@numba.njit(cache=True, nogil=True)
def obstacle_damped_velocity(q_dot, distance, index, local, rot, origin, axes, kinds, sizes, rotations, positions,
                             field, reach, safety, damper):
    """The velocity damper of the module docstring against the known obstacles, on ``q_dot`` (7,) in place:
    for each (link a, shape k) within ``reach``, p the sample ``index`` nearest k, n the shape's outward
    normal there (its distance's central difference), d_dot = g . q_dot with g_j = z_j . ((p - o_j) x n)
    over the joints up to a; q_dot += max(0, -(d - safety) / damper - g . q_dot) g / |g|^2 for each pair in
    turn, the closest first, over up to DAMPER_PASSES passes until none falls short."""
    flat = distance.ravel()
    shapes = distance.shape[1]
    order = np.argsort(flat)
    near = 0
    while near < order.size and flat[order[near]] < reach:
        near += 1
    rows = np.zeros((near, q_dot.size))
    floors = np.empty(near)
    step = 1e-5
    for c in range(near):
        f = order[c]
        a, k = f // shapes, f % shapes
        p = _rotate(rot[a], local[index[a, k]]) + origin[a]
        n = np.empty(3)
        for i in range(3):
            hi, lo = p.copy(), p.copy()
            hi[i] += step
            lo[i] -= step
            up = shape_distance(kinds[k], sizes[k], rotations[k], positions[k], field, hi[0], hi[1], hi[2])
            down = shape_distance(kinds[k], sizes[k], rotations[k], positions[k], field, lo[0], lo[1], lo[2])
            n[i] = (up - down) / (2 * step)
        size = np.sqrt(n[0] * n[0] + n[1] * n[1] + n[2] * n[2])
        floors[c] = -(flat[f] - safety) / damper
        if size < 1e-9:
            continue
        for j in range(a + 1):  # the joints that move link a (0-based a: joints 1 .. a + 1)
            r = p - origin[j]
            rows[c, j] = (axes[j, 0] * (r[1] * n[2] - r[2] * n[1]) + axes[j, 1] * (r[2] * n[0] - r[0] * n[2])
                          + axes[j, 2] * (r[0] * n[1] - r[1] * n[0])) / size
    for _ in range(DAMPER_PASSES):
        corrected = False
        for c in range(near):
            norm2, rate = 0.0, 0.0
            for j in range(q_dot.size):  # in order: numba's @ calls the CPU's BLAS
                norm2 += rows[c, j] * rows[c, j]
                rate += rows[c, j] * q_dot[j]
            shortfall = floors[c] - rate
            if shortfall > 1e-9 and norm2 > 1e-12:
                q_dot += (shortfall / norm2) * rows[c]
                corrected = True
        if not corrected:
            break


class ObstacleClearance:
    """The velocity damper of the module docstring between the robot's links and the scene's known obstacles.

    points: samples of the links' surfaces (sorted by link); shapes: the obstacles; reach [m]: pairs
    farther apart are not damped (nor looked at closely); safety_m [m], damper_s [s].
    """

    def __init__(self, model: Panda, points: SurfacePoints, shapes: Sequence[Shape], reach: float = 0.1,
                 safety_m: float = OBSTACLE_SAFETY_M, damper_s: float = DAMPER_S) -> None:
        self.model, self.points, self.shapes = model, points, tuple(shapes)
        self.reach, self.safety_m, self.damper_s = reach, safety_m, damper_s
        self._packed = packed(self.shapes)
        self._starts, self._centres, self._radii = link_spheres(points)
        self._distance = np.empty((N_LINKS, len(self.shapes)))
        self._point = np.empty((N_LINKS, len(self.shapes)), dtype=np.int64)
        self._links = list(range(1, N_LINKS + 1))
        self._origins = np.zeros((N_LINKS, 3))

    def distances_at(self, q: np.ndarray) -> np.ndarray:
        """(7, K) [m] the least distance of each link's samples to each obstacle at ``q``, capped at ``reach``."""
        self._measure(q)
        return self._distance.copy()

    def _measure(self, q: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        states = self.model.link_states(q, self._links, self._origins)
        obstacle_distances(self._starts, self.points.local, self._centres, self._radii, states.rotation,
                           states.origin, *self._packed, self.reach, self._distance, self._point)
        return states.rotation, states.origin, np.ascontiguousarray(states.jacobian[-1, 3:].T)

    def guard(self, q: np.ndarray, q_dot: np.ndarray) -> np.ndarray:
        """``q_dot`` [rad/s] at the measured ``q``, corrected so that no link closes in on an obstacle faster
        than the damper allows (:func:`obstacle_damped_velocity`); ``q_dot`` itself when none is within reach."""
        rotation, origin, axes = self._measure(q)
        if self._distance.min() >= self.reach:
            return q_dot
        q_dot = np.array(q_dot, dtype=float)
        obstacle_damped_velocity(q_dot, self._distance, self._point, self.points.local, rotation, origin, axes,
                                 *self._packed, self.reach, self.safety_m, self.damper_s)
        return q_dot


class CommandGuard(Protocol):
    """What corrects a joint velocity command at the measured configuration before it is sent."""

    def guard(self, q: np.ndarray, q_dot: np.ndarray) -> np.ndarray: ...


class Guards:
    """Several guards of a command applied in turn (each :meth:`guard` sees the one before's output)."""

    def __init__(self, guards: Sequence[CommandGuard]) -> None:
        self.guards = tuple(guards)

    def guard(self, q: np.ndarray, q_dot: np.ndarray) -> np.ndarray:
        for g in self.guards:
            q_dot = g.guard(q, q_dot)
        return q_dot


__all__ = ["CommandGuard", "Guards", "ObstacleClearance", "SelfClearance", "damped_velocity", "link_spheres",
           "obstacle_damped_velocity", "obstacle_distances", "pair_distances", "sample_distances"]
