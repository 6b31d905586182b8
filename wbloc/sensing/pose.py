"""A belief over the pose of an object resting on a known support: its position on the plane and its yaw.

The object (a box, an upright cylinder, or a mesh as its file stands, of known size) stands on the plane
z = ``support_z``; its pose theta = (x, y, yaw) is unknown, uniform a priori over the poses that keep it in
the target box (its footprint's diagonal inside, as the trial draws it) and out of the known obstacles. The
yaw is known only up to the object's symmetry (a period of pi for a box, pi/2 for a square one; a cylinder
has none, and no yaw is kept; a mesh is taken to have none: a full turn). A mesh's signed distance is its
grid's (:mod:`wbloc.meshes`), and a ray meets it by sphere tracing that grid. Every update uses only the
robot's model and its own detections:

- **free space**: every control tick, the cells of a grid of ``VOXEL_M`` over where the object may stand
  that lie wholly inside a link by at least the penetration a touch needs (the links' distance grids'
  error allowed) are marked free (:func:`~wbloc.sensing.belief.carve_grid`); a pose whose object holds a
  point in a free cell has its weight multiplied by ``miss_probability``, once (it would have been
  touched). The free cells keep every pose since t = 0, so new particles see all of it;
- **touch**: a contact isolated at point p at configuration q says the object touches the robot's surface
  near p (the contact manifold of Koval et al., over the object's pose). Of the robot's surface samples
  within PATCH_M of p, posed at q by the model, let x*(theta) be the one deepest in (or nearest to) the
  object at theta and d(theta) its signed distance to the object. One touch's likelihood is

      L(theta) = (1 - s) g(d) [(1 - eps) h(|x* - p|) + eps / (pi PATCH_M^2)] + s / V

  g: Student's t of the object's distance off the robot (its offset the object pressed in; the kinematic
  and sampling errors its scale), h: the bivariate Student's t of where on the robot the contact is, about
  the isolated point; eps: the chance the isolation is off (the contact then anywhere on the patch); s: the
  chance the touch was not the object (uniform over the prior's volume V in (x, y, yaw)). An object with no
  sample within NEAR_M of its bounding ball does not touch the patch (g = 0).

At each new touch the particles are drawn from a mixture (the prior; each recent touch's poses, the object
placed with one of its surface points at the touch; a Gaussian about the belief so far), weighted by the
posterior over the mixture's exact density (importance sampling), then resampled and moved by MOVES
Metropolis steps of the posterior (resample-move), and for a box of unequal sides by a quarter turn (its
faces swapped, the pair of modes a box's touches on one face leave). The estimate is the particles' mean (the yaw's
circular mean over its period); the belief is localized when ``level`` of it lies within the pose
tolerance of the mean: max(|xy - mean| / tolerance_m, |yaw - mean| / tolerance_rad) <= 1.
"""

from __future__ import annotations

import math
from typing import Sequence

import numba
import numpy as np

from wbloc.hedac.grid import Box, Grid
from wbloc.meshes import grid_distance
from wbloc.portable import cholesky3, cos, exp, log, matmul, norm, sin, solve_lower3, weighted_sum
from wbloc.robots.panda import N_LINKS, Panda
from wbloc.sensing.belief import (NOTICED_M, REDRAW_GAP, REDRAW_HELD, SHELLS, LinkDistances, carve_grid,
                                  nearest_surface, spread_ball, weighted_quantiles)
from wbloc.sensing.clearance import OBSTACLE_SAFETY_M
from wbloc.sensing.isolation import SurfacePoints
from wbloc.sensing.manifold import ManifoldModel, squared_length
from wbloc.shapes import Shape, packed, scene_distance, shape_distance

_jit = numba.njit(cache=True, nogil=True)

#: The free-space cells' size [m]; the spacing of the object's points tested against them [m].
VOXEL_M, SAMPLE_M = 0.01, 0.01
#: The robot's surface samples within PATCH_M of an isolated point are where the object may touch it (an
#: isolation off by more is its outlier: the contact anywhere on the patch) [m]; those farther than NEAR_M from the
#: object's bounding ball are not looked at [m].
PATCH_M, NEAR_M = 0.08, 0.02
#: A touch's draws: the object's surface point at the touch's height give or take HEIGHT_M [m], its position
#: jittered uniformly within JITTER_M [m]; the object's surface points are SURFACE_M apart [m].
HEIGHT_M, JITTER_M, SURFACE_M = 0.012, 0.012, 0.005
#: A new touch's draws: shares of the prior, the recent touches' poses and a Gaussian about the belief so far
#: (its covariance times GAUSS_INFLATE, plus the touch's scale squared and YAW_FLOOR_RAD squared).
SHARE_PRIOR, SHARE_TOUCH, SHARE_GAUSS = 0.1, 0.5, 0.4
GAUSS_INFLATE, YAW_FLOOR_RAD = 4.0, math.radians(1.0)
#: Metropolis steps after each resampling; their random walk's std as a share of the belief's per axis (at
#: most), halved after a step that accepted under ACCEPT_LOW of the moves, grown by half over ACCEPT_HIGH.
MOVES, MOVE_SCALE, ACCEPT_LOW, ACCEPT_HIGH = 6, 0.5, 0.15, 0.4
#: A touch's draws take their yaw uniformly, or with this chance about the belief's (its mean, or a quarter turn
#: from it: a box's faces swapped), with the belief's yaw std doubled, at least YAW_DRAW_FLOOR_RAD and at most a
#: quarter period.
YAW_FROM_BELIEF, YAW_DRAW_FLOOR_RAD = 0.5, math.radians(3.0)
#: The yaw's bins of the belief's entropy [rad].
ENTROPY_YAW_RAD = math.radians(20.0)
#: Particles not yet lowered are tested against the free cells every this many control ticks.
CHECK_EVERY = 5
#: A ray meets a mesh where its distance falls below TRACE_M [m], found in steps of its distance but at least
#: TRACE_STEP_M [m] (a grazing ray's), at most TRACE_STEPS of them.
TRACE_M, TRACE_STEP_M, TRACE_STEPS = 2e-4, 5e-4, 1000
#: The kinds of object a pose belief holds.
POSE_KINDS = ("box", "cylinder", "mesh")


@_jit
def _cells_held(x, y, c, s, z0, local, free, blocked, first, cell, dims, free_only=False):
    """Whether the object at the pose holds a point in a free cell (1), in a known obstacle's cell (2, which
    wins), or in neither (0); ``free_only``: the first free cell answers (for a pose known clear of obstacles)."""
    hit = 0
    for m in range(local.shape[0]):
        wx = x + c * local[m, 0] - s * local[m, 1]
        wy = y + s * local[m, 0] + c * local[m, 1]
        wz = z0 + local[m, 2]
        i = int(math.floor((wx - first[0]) / cell + 0.5))
        j = int(math.floor((wy - first[1]) / cell + 0.5))
        k = int(math.floor((wz - first[2]) / cell + 0.5))
        if i < 0 or j < 0 or k < 0 or i >= dims[0] or j >= dims[1] or k >= dims[2]:
            continue
        index = (i * dims[1] + j) * dims[2] + k
        if blocked[index]:
            return 2
        if free[index]:
            if free_only:
                return 1
            hit = 1
    return hit


@_jit
def touch_contact(kind, size, field, rot, position, patch, start, stop, near):
    """Where the posed object meets the patch's points patch[start:stop]: (the least signed distance, the index
    of the point that has it), over the points within ``near`` of the object's centre; (inf, -1) if none is.
    The object: packed ``kind``, ``size`` and the meshes' grids ``field`` (:func:`~wbloc.shapes.packed`)."""
    best, at = np.inf, -1
    slack = math.sqrt(3.0) * size[3] if kind == 3 else 0.0
    for m in range(start, stop):
        dx, dy, dz = patch[m, 0] - position[0], patch[m, 1] - position[1], patch[m, 2] - position[2]
        if dx * dx + dy * dy + dz * dz > near * near:
            continue
        # a mesh's grid is at least its bounding box's signed distance less sqrt(3) nodes: skip the points that
        if kind == 3 and shape_distance(0, size[8:], rot, position, field, patch[m, 0], patch[m, 1],  # cannot
                                        patch[m, 2]) - slack >= best:  # beat the best so far
            continue
        d = shape_distance(kind, size, rot, position, field, patch[m, 0], patch[m, 1], patch[m, 2])
        if d < best:
            best, at = d, m
    return best, at


@_jit
def pose_log_posterior(poses, kind, size, field, z0, local, free, blocked, first, cell, dims, prior_lo, prior_hi,
                       log_miss, patch, patch_start, points, near, offset, scale, dof, point_std, point_dof,
                       outlier, spurious, volume):
    """log of the prior times free space times every touch's likelihood (module docstring), up to a constant,
    at poses (N, 3) (x, y, yaw); and (N,) whether each holds a free cell. The object: packed ``kind``,
    ``size``, ``field`` (:func:`~wbloc.shapes.packed`), centre height z0, its points ``local`` (S, 3), its
    surface within ``near`` of its centre; the cells: free, blocked (flat, C order over dims, centres from
    first, ``cell`` apart); touch t: its patch patch[patch_start[t]:patch_start[t + 1]] and isolated point
    points[t]."""
    n = poses.shape[0]
    out = np.empty(n)
    swept = np.zeros(n, dtype=np.bool_)
    rot = np.eye(3)
    position = np.empty(3)
    norm_t = math.exp(math.lgamma(0.5 * (dof + 1)) - math.lgamma(0.5 * dof)) / math.sqrt(dof * math.pi) / scale
    norm_along = 1.0 / (2.0 * math.pi * point_std * point_std)
    for p in range(n):
        x, y, yaw = poses[p, 0], poses[p, 1], poses[p, 2]
        if x < prior_lo[0] or y < prior_lo[1] or x > prior_hi[0] or y > prior_hi[1]:
            out[p] = -np.inf
            continue
        c, s = math.cos(yaw), math.sin(yaw)
        held = _cells_held(x, y, c, s, z0, local, free, blocked, first, cell, dims)
        if held == 2:
            out[p] = -np.inf
            continue
        total = log_miss if held == 1 else 0.0
        swept[p] = held == 1
        rot[0, 0], rot[0, 1], rot[1, 0], rot[1, 1] = c, -s, s, c
        position[0], position[1], position[2] = x, y, z0
        for t in range(points.shape[0]):
            gap, at = touch_contact(kind, size, field, rot, position, patch, patch_start[t], patch_start[t + 1], near)
            likelihood = spurious / volume
            if at >= 0:
                z = (gap - offset) / scale
                g = norm_t * math.exp(-0.5 * (dof + 1) * math.log(1.0 + z * z / dof))
                dx, dy, dz = patch[at, 0] - points[t, 0], patch[at, 1] - points[t, 1], patch[at, 2] - points[t, 2]
                a2 = (dx * dx + dy * dy + dz * dz) / (point_std * point_std)
                h = (1.0 - outlier) * norm_along * math.exp(-0.5 * (point_dof + 2) * math.log(1.0 + a2 / point_dof)) \
                    + outlier / (math.pi * PATCH_M * PATCH_M)
                likelihood += (1.0 - spurious) * g * h
            total += math.log(likelihood)
        out[p] = total
    return out, swept


@_jit
def fresh_bounds(free, seen, first, cell, dims):
    """The world box (lo (3,), hi (3,)) of the cells free but not yet ``seen`` (marked seen now); lo > hi if
    none."""
    lo, hi = np.full(3, np.inf), np.full(3, -np.inf)
    for index in range(free.shape[0]):
        if free[index] and not seen[index]:
            seen[index] = True
            i, rest = divmod(index, dims[1] * dims[2])
            j, k = divmod(rest, dims[2])
            for a, n in enumerate((i, j, k)):
                lo[a] = min(lo[a], first[a] + (n - 0.5) * cell)
                hi[a] = max(hi[a], first[a] + (n + 0.5) * cell)
    return lo, hi


@_jit
def lower_held(poses, weights, lowered, z0, local, free, blocked, first, cell, dims, factor, lo, hi, reach):
    """Free space on the particles not yet lowered: a pose holding a free cell has its weight times ``factor``
    (once). Only poses whose object (within ``reach`` of its centre in the plane) meets the box [lo, hi] of the
    cells freed since the last call are looked at (the others were, against the rest). Returns the weight
    removed."""
    removed = 0.0
    for p in range(poses.shape[0]):
        if lowered[p] or weights[p] == 0.0:
            continue
        if poses[p, 0] + reach < lo[0] or poses[p, 0] - reach > hi[0] or poses[p, 1] + reach < lo[1] or \
                poses[p, 1] - reach > hi[1]:
            continue
        c, s = math.cos(poses[p, 2]), math.sin(poses[p, 2])
        if _cells_held(poses[p, 0], poses[p, 1], c, s, z0, local, free, blocked, first, cell, dims, True) == 1:
            lowered[p] = True
            removed += weights[p] * (1.0 - factor)
            weights[p] *= factor
    return removed


@_jit
def touch_draw_density(poses, surface, point, jitter):
    """(N,) the share of the touch's surface points ``surface`` (K, 3, object frame) that the object at each
    pose puts within ``jitter`` of ``point`` in the plane, over the jitter disc's area (:meth:`PoseBelief._draw_touch`
    draws a point uniformly, then the position uniformly in that disc)."""
    out = np.zeros(poses.shape[0])
    area = math.pi * jitter * jitter
    for p in range(poses.shape[0]):
        c, s = math.cos(poses[p, 2]), math.sin(poses[p, 2])
        count = 0
        for m in range(surface.shape[0]):
            dx = poses[p, 0] + c * surface[m, 0] - s * surface[m, 1] - point[0]
            dy = poses[p, 1] + s * surface[m, 0] + c * surface[m, 1] - point[1]
            if dx * dx + dy * dy <= jitter * jitter:
                count += 1
        out[p] = count / (surface.shape[0] * area)
    return out


@_jit
def ray_hits(poses, kind, size, field, z0, origin, direction, reach):
    """(N,) how far along the ray origin + t direction (3,), unit, it meets the object at each pose (packed
    ``kind``, ``size``, ``field``; centre height z0); ``reach`` if not within it. A mesh's by sphere tracing
    its distance grid to within TRACE_M."""
    out = np.full(poses.shape[0], reach)
    for p in range(poses.shape[0]):
        c, s = math.cos(poses[p, 2]), math.sin(poses[p, 2])
        ox, oy, oz = origin[0] - poses[p, 0], origin[1] - poses[p, 1], origin[2] - z0
        o = (c * ox + s * oy, -s * ox + c * oy, oz)
        d = (c * direction[0] + s * direction[1], -s * direction[0] + c * direction[1], direction[2])
        if kind == 3:
            t = 0.0
            for _ in range(TRACE_STEPS):
                gap = grid_distance(field, size, o[0] + t * d[0], o[1] + t * d[1], o[2] + t * d[2])
                if gap <= TRACE_M:
                    out[p] = t
                    break
                t += max(gap, TRACE_STEP_M)
                if t >= reach:
                    break
            continue
        if kind == 0:  # the slabs of the box
            near, far = 0.0, reach
            for k in range(3):
                if abs(d[k]) < 1e-12:
                    if abs(o[k]) > size[k]:
                        near, far = 1.0, 0.0
                    continue
                t0, t1 = (-size[k] - o[k]) / d[k], (size[k] - o[k]) / d[k]
                near, far = max(near, min(t0, t1)), min(far, max(t0, t1))
            if near <= far:
                out[p] = near
            continue
        if o[0] * o[0] + o[1] * o[1] <= size[0] * size[0] and abs(o[2]) <= size[1]:  # starts inside it
            out[p] = 0.0
            continue
        best = reach  # the cylinder: its side, then its caps
        a = d[0] * d[0] + d[1] * d[1]
        if a > 1e-12:
            b = o[0] * d[0] + o[1] * d[1]
            disc = b * b - a * (o[0] * o[0] + o[1] * o[1] - size[0] * size[0])
            if disc >= 0.0:
                t = (-b - math.sqrt(disc)) / a
                if 0.0 <= t < best and abs(o[2] + t * d[2]) <= size[1]:
                    best = t
        if abs(d[2]) > 1e-12:
            for cap in (-size[1], size[1]):
                t = (cap - o[2]) / d[2]
                x, y = o[0] + t * d[0], o[1] + t * d[1]
                if 0.0 <= t < best and x * x + y * y <= size[0] * size[0]:
                    best = t
        out[p] = best
    return out


def object_points(solid: Shape, spacing: float = SAMPLE_M) -> np.ndarray:
    """(S, 3) points filling the upright object in its own frame: the centres of a grid of about ``spacing``
    over its bounding box that lie inside it (at least one)."""
    half = solid.half_extents
    counts = np.maximum(1, np.ceil(2 * half / spacing).astype(int))
    axes = [-half[k] + (np.arange(counts[k]) + 0.5) * (2 * half[k] / counts[k]) for k in range(3)]
    grid = np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1).reshape(-1, 3)
    return np.ascontiguousarray(grid[scene_distance([_upright(solid)], grid) <= 0.0])


def _upright(solid: Shape) -> Shape:
    """The object at the origin, upright."""
    return Shape(solid.kind, solid.size, mesh=solid.mesh)


def object_surface(solid: Shape, spacing: float = SURFACE_M) -> np.ndarray:
    """(K, 3) points about ``spacing`` apart on the upright object's sides and top, in its own frame (the
    bottom stands on the support: the robot cannot touch it)."""
    half = solid.half_extents

    def steps(length: float) -> np.ndarray:
        n = max(1, int(math.ceil(length / spacing)))
        return -0.5 * length + (np.arange(n) + 0.5) * (length / n)

    if solid.kind == "mesh":
        return _mesh_surface(solid, spacing)
    heights = steps(2 * half[2])
    parts = []
    if solid.kind == "cylinder":
        r = half[0]
        around = max(8, int(math.ceil(2 * math.pi * r / spacing)))
        phi = 2.0 * math.pi * np.arange(around) / around
        ring = np.stack([r * cos(phi), r * sin(phi)], axis=1)
        parts += [np.column_stack([np.repeat(ring, len(heights), axis=0), np.tile(heights, len(ring))])]
        disc = np.stack(np.meshgrid(steps(2 * r), steps(2 * r), indexing="ij"), axis=-1).reshape(-1, 2)
        disc = disc[np.sum(disc * disc, axis=1) <= r * r]
    else:
        for axis in (0, 1):
            other = steps(2 * half[1 - axis])
            for sign in (-1.0, 1.0):
                side = np.zeros((len(other) * len(heights), 3))
                side[:, axis] = sign * half[axis]
                side[:, 1 - axis] = np.repeat(other, len(heights))
                side[:, 2] = np.tile(heights, len(other))
                parts.append(side)
        disc = np.stack(np.meshgrid(steps(2 * half[0]), steps(2 * half[1]), indexing="ij"), axis=-1).reshape(-1, 2)
    parts.append(np.column_stack([disc, np.full(len(disc), half[2])]))
    return np.ascontiguousarray(np.concatenate(parts))


def _mesh_surface(solid: Shape, spacing: float) -> np.ndarray:
    """A mesh's :func:`object_surface`: area-uniform samples, about ``spacing`` apart (seeded: the same for the
    same mesh), but for those on faces that look down from its bottom."""
    import trimesh

    mesh = solid.mesh_data.trimesh()
    count = max(64, int(round(float(mesh.area) / spacing**2)))
    points, faces = trimesh.sample.sample_surface(mesh, count, seed=np.random.default_rng(0))
    bottom = (np.asarray(mesh.face_normals)[faces, 2] < -0.99) & (points[:, 2] < -solid.half_extents[2] + 1e-6)
    return np.ascontiguousarray(points[~bottom], dtype=float)


def wrap(angle: np.ndarray | float, period: float) -> np.ndarray:
    """Angles [rad] wrapped into [-period / 2, period / 2)."""
    return (np.asarray(angle) + 0.5 * period) % period - 0.5 * period


class PoseBelief:
    """The belief over a resting object's pose of one trial (see the module's docstring).

    model: the robot's model; solid: the object, upright at the origin; support_z [m]: the plane it stands
    on; box: the target box (the object's footprint diagonal inside it); grid: the HEDAC field's grid (the
    belief's occupancy is on it); distances and surface: the robot's geometry; manifold: a touch's
    likelihood's parameters; tolerance_m [m] and tolerance_deg [deg]: the pose tolerance of ``localized``.
    """

    def __init__(self, model: Panda, solid: Shape, support_z: float, box: Box, grid: Grid,
                 distances: LinkDistances, surface: SurfacePoints, manifold: ManifoldModel, *,
                 miss_probability: float, particles: int, rng: np.random.Generator, tolerance_m: float,
                 tolerance_deg: float, repeat: float, obstacles: Sequence[Shape] = (),
                 noticed: float = NOTICED_M) -> None:
        if solid.kind not in POSE_KINDS:
            raise ValueError(f"a pose belief holds a box, a cylinder or a mesh, not a {solid.kind}")
        self.model, self.grid, self.distances, self.manifold = model, grid, distances, manifold
        self.miss_probability, self.n_particles, self.rng, self.repeat = miss_probability, particles, rng, repeat
        self.tolerance_m, self.tolerance_rad = tolerance_m, math.radians(tolerance_deg)
        self.obstacles, self._surface = tuple(obstacles), surface
        half = solid.half_extents
        self.solid, self.support_z = solid, support_z
        #: The object's centre height [m]; its symmetry period in yaw [rad] (0: a cylinder, no yaw kept; a
        #: mesh: none assumed, a full turn).
        self.z0 = support_z + float(half[2])
        self.period = 0.0 if solid.kind == "cylinder" else 2 * math.pi if solid.kind == "mesh" else \
            math.pi / 2 if abs(half[0] - half[1]) < 1e-9 else math.pi
        #: A box of unequal sides: the quarter turns' shift (hx - hy) [m], else 0 (no quarter turn).
        self._flip = abs(float(half[0] - half[1])) if self.period == math.pi else 0.0
        #: The probes' ball: the object's smallest half-width (they aim this far in) and its bounding radius.
        self.radius, self.outer = float(min(half[:2])), solid.bounding_radius
        across = float(np.hypot(half[0], half[1]))
        lo, hi = np.array(box.lower[:2]) + across, np.array(box.upper[:2]) - across
        if np.any(lo >= hi):
            raise ValueError(f"the object ({2 * across:.3g} m across) does not fit in the target box")
        self._prior = (np.ascontiguousarray(lo), np.ascontiguousarray(hi))
        self.prior_box = Box((float(lo[0]), float(lo[1]), self.z0), (float(hi[0]), float(hi[1]), self.z0))
        self._volume = float(np.prod(hi - lo)) * (self.period or 1.0)
        kinds, sizes, _, _, self._field = packed([_upright(solid)])
        self._kind, self._size = kinds[0], sizes[0]
        self._local = object_points(solid)
        self._outside = object_surface(solid)
        # the free-space cells: over the whole target box's floor, from the support to the object's top
        first = np.array([box.lower[0], box.lower[1], support_z]) + 0.5 * VOXEL_M
        dims = np.ceil((np.array([box.upper[0], box.upper[1], support_z + 2 * half[2]]) - first + 0.5 * VOXEL_M)
                       / VOXEL_M).astype(np.int64)
        self._first, self._dims = first, np.maximum(dims, 1)
        mesh = np.meshgrid(*[first[k] + VOXEL_M * np.arange(self._dims[k]) for k in range(3)], indexing="ij")
        centres = np.stack([m.ravel() for m in mesh], axis=1)
        #: Cells whose centre lies in a known obstacle: the object holds none (it stands clear of them).
        self._blocked = scene_distance(self.obstacles, centres) < 0.0 if self.obstacles else \
            np.zeros(len(centres), dtype=np.bool_)
        self._free = np.zeros(len(centres), dtype=np.bool_)
        self._seen = np.zeros(len(centres), dtype=np.bool_)  # free cells the particles were tested against
        self._across = across
        self._scratch = np.ones(len(centres))
        self._far = tuple(np.full(int(n), 0.5 * VOXEL_M) for n in self._dims)
        #: A cell is free when its centre lies this deep in a link, plus its centre-to-corner distance
        #: (the nearest node's distance is within half a node's diagonal, and an upper bound by a quarter node).
        self._limit = -(noticed + (0.5 * math.sqrt(3.0) + 0.25) * distances.spacing)
        #: Evidence: the isolated (point, normal) of each distinct touch, and the robot's patch about it.
        self.evidence: list[tuple[np.ndarray, np.ndarray]] = []
        self._patches: list[np.ndarray] = []
        self.touches = 0
        self.particles = True  # from t = 0 (the tracker's snapshots of cells are not taken)
        self.cells = np.empty((0, 3))
        self.mass_swept = 0.0
        self._ticks, self._carves, self._drawn_at, self._held = 0, 0, 0, 1.0
        self._links = list(range(1, N_LINKS + 1))
        self.poses, self.weights, self._lowered = self._prior_draws(particles)
        cells = grid.cell
        reach_xy, reach_z = int(math.floor(across / cells)), int(math.floor(half[2] / cells))
        span = np.arange(-reach_xy, reach_xy + 1)
        offsets = np.array(np.meshgrid(span, span, np.arange(-reach_z, reach_z + 1), indexing="ij")).reshape(3, -1).T
        keep = (offsets[:, 0] ** 2 + offsets[:, 1] ** 2) * cells**2 <= across**2
        self._footprint = np.ascontiguousarray(offsets[keep], dtype=np.int64)

    # ------------------------------------------------------------ the posterior's pieces
    def log_posterior(self, poses: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(N,) log of the posterior (up to a constant) at poses (N, 3), and whether each holds a free cell.
        Each touch's patch is cut to the points that can be within NEAR_M of the objects at these poses."""
        poses = np.ascontiguousarray(poses, dtype=float)
        near = self.outer + NEAR_M
        patches = []
        if len(poses):
            lo, hi = poses[:, :2].min(axis=0) - near, poses[:, :2].max(axis=0) + near
            patches = [p[np.all((p[:, :2] >= lo) & (p[:, :2] <= hi), axis=1)] for p in self._patches]
        patch = np.ascontiguousarray(np.concatenate(patches)) if patches else np.zeros((0, 3))
        start = np.cumsum([0] + [len(p) for p in patches]).astype(np.int64)
        points = np.array([p for p, _ in self.evidence]).reshape(-1, 3)[:len(patches)]
        m = self.manifold
        return pose_log_posterior(poses, self._kind, self._size, self._field, self.z0, self._local, self._free,
                                  self._blocked, self._first, VOXEL_M, self._dims, *self._prior,
                                  math.log(self.miss_probability), patch, start, points, near, m.surface_offset,
                                  m.surface_std, m.surface_dof, m.point_std, m.point_dof, m.outlier, m.spurious,
                                  self._volume)

    def _prior_draws(self, n: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """n poses drawn from the prior (clear of the known obstacles), equal weights, none lowered."""
        kept: list[np.ndarray] = []
        for _ in range(50):
            draws = self._uniform(2 * n)
            kept.append(draws[np.isfinite(self.log_posterior(draws)[0])])  # no evidence yet: the prior
            if sum(len(k) for k in kept) >= n:
                break
        poses = np.concatenate(kept)[:n]
        if not len(poses):
            raise ValueError("no pose of the object in the target box is clear of the known obstacles")
        return np.ascontiguousarray(poses), np.full(len(poses), 1.0 / len(poses)), np.zeros(len(poses), dtype=np.bool_)

    def _uniform(self, n: int) -> np.ndarray:
        lo, hi = self._prior
        yaw = self.rng.uniform(-0.5 * self.period, 0.5 * self.period, n) if self.period else np.zeros(n)
        return np.column_stack([self.rng.uniform(lo, hi, (n, 2)), yaw])

    # ------------------------------------------------------------ updates
    def carve(self, q: np.ndarray) -> float:
        """Free space at configuration ``q`` (one control tick): the cells wholly inside a link are marked
        free; every CHECK_EVERY ticks the particles holding one are lowered. Returns the weight removed."""
        states = self.model.link_states(q, self._links, np.zeros((N_LINKS, 3)))
        d = self.distances
        carve_grid(self._scratch, self._free, self._first, VOXEL_M, self._dims, *self._far, states.rotation,
                   states.origin, d.values, d.offset, d.shape, d.lower, d.spacing, d.reach, self._limit, 0.0)
        self._ticks += 1
        if self._ticks % CHECK_EVERY:
            return 0.0
        removed = self._lower_fresh()
        if removed is None:
            return 0.0
        if not self.evidence:
            self.mass_swept += removed * (1.0 - self.mass_swept)
            return removed
        self._carves += 1
        self._held *= 1.0 - removed
        if self._held < REDRAW_HELD and self._carves - self._drawn_at >= REDRAW_GAP // CHECK_EVERY:
            self._redraw()
        return removed

    def _lower_fresh(self) -> float | None:
        """The particles holding a cell freed since the last call lowered (weights renormalised); the weight
        removed, or None if no cell was freed."""
        lo, hi = fresh_bounds(self._free, self._seen, self._first, VOXEL_M, self._dims)
        if np.any(lo > hi):
            return None
        removed = lower_held(self.poses, self.weights, self._lowered, self.z0, self._local, self._free,
                             self._blocked, self._first, VOXEL_M, self._dims, self.miss_probability, lo, hi,
                             self._across)
        total = float(self.weights.sum())
        if total > 0:
            self.weights /= total
        return removed

    def touch(self, point: np.ndarray, normal: np.ndarray, q: np.ndarray | None = None) -> bool:
        """A touch isolated at ``point`` (3,) [m] with outward unit ``normal`` (3,) at configuration ``q``;
        whether it is new evidence (a touch within ``repeat`` of an earlier one repeats its error)."""
        if q is None:
            raise ValueError("a touch on an object's pose needs the configuration it was measured at")
        return self.add_touch(point, normal, self._patch(np.asarray(point, dtype=float), q))

    def add_touch(self, point: np.ndarray, normal: np.ndarray, patch: np.ndarray) -> bool:
        """:meth:`touch` with the robot's surface about the point given: ``patch`` (P, 3), world points."""
        point, normal = np.asarray(point, dtype=float), np.asarray(normal, dtype=float)
        self.touches += 1
        if any(float(norm(point - p)) < self.repeat for p, _ in self.evidence):
            return False
        self.evidence.append((point.copy(), normal / norm(normal)))
        self._patches.append(np.ascontiguousarray(patch, dtype=float))
        self._redraw()
        return True

    def _patch(self, point: np.ndarray, q: np.ndarray) -> np.ndarray:
        """The robot's surface samples (world, at ``q``) within PATCH_M of ``point`` (at least the 8 nearest)."""
        s = self._surface
        states = self.model.link_states(q, self._links, np.zeros((N_LINKS, 3)))
        row = s.link - 1
        world = matmul(states.rotation[row], s.local[:, :, None])[:, :, 0] + states.origin[row]
        near = squared_length(world - point)
        keep = near <= PATCH_M**2
        if np.count_nonzero(keep) < 8:
            keep = np.zeros(len(world), dtype=bool)
            keep[np.argsort(near)[:8]] = True
        return np.ascontiguousarray(world[keep])

    def _redraw(self) -> None:
        """New particles: importance sampling from the mixture of the prior, the recent touches' draws and a
        Gaussian about the belief so far (from the second touch on), then resample-move."""
        n = self.n_particles
        touches = self.evidence[-SHELLS:]
        gauss = self._gaussian(GAUSS_INFLATE) if len(self.evidence) > 1 else None
        shares = [SHARE_PRIOR, SHARE_TOUCH, SHARE_GAUSS] if gauss is not None else [SHARE_PRIOR, 1 - SHARE_PRIOR, 0.0]
        counts = self.rng.multinomial(n, [shares[0]] + [shares[1] / len(touches)] * len(touches) + [shares[2]])
        parts = [self._uniform(counts[0])]
        eligible = [self._eligible(p) for p, _ in touches]
        law = self._yaw_law() if gauss is not None else None
        for (point, _), surface, m in zip(touches, eligible, counts[1:-1]):
            parts.append(self._draw_touch(point, surface, m, law))
        if gauss is not None:
            parts.append(self._draw_gauss(gauss, counts[-1]))
        poses = np.ascontiguousarray(np.concatenate(parts))
        density = np.full(len(poses), shares[0] / self._volume)
        yaw_density = self._yaw_density(law, poses[:, 2])
        for (point, _), surface in zip(touches, eligible):
            density += shares[1] / len(touches) * touch_draw_density(poses, surface, point, JITTER_M) * yaw_density
        if gauss is not None:
            density += shares[2] * self._gauss_density(gauss, poses)
        log_post, swept = self.log_posterior(poses)
        log_w = log_post - log(np.maximum(density, 1e-300))
        finite = np.isfinite(log_w)
        if not finite.any():  # no draw is possible (the prior's share makes this all but impossible): keep the
            return  # particles; the touch stays in the evidence, weighing on the next draw
        weights = np.zeros(len(poses))
        weights[finite] = exp(log_w[finite] - log_w[finite].max())
        self.poses, self.weights, self._lowered = poses, weights / weights.sum(), swept
        self.move()
        self._held, self._drawn_at = 1.0, self._carves

    def _eligible(self, point: np.ndarray) -> np.ndarray:
        """The object's surface points at the touch's height (within HEIGHT_M), or all of them if none is."""
        near = np.abs(self.z0 + self._outside[:, 2] - point[2]) <= HEIGHT_M
        return np.ascontiguousarray(self._outside[near] if near.any() else self._outside)

    def _yaw_law(self) -> tuple[np.ndarray, float] | None:
        """The centres (the belief's mean yaw, and for a box of unequal sides a quarter turn from it)
        and the std [rad] a touch's draws take their yaw about, with YAW_FROM_BELIEF; None without a yaw."""
        if not self.period:
            return None
        mean = self.yaw
        spread = math.sqrt(float(weighted_sum(self.weights, wrap(self.poses[:, 2] - mean, self.period) ** 2)))
        centres = np.array([mean, mean + 0.5 * math.pi]) if self._flip else np.array([mean])
        return wrap(centres, self.period), min(max(2.0 * spread, YAW_DRAW_FLOOR_RAD), 0.25 * self.period)

    def _yaw_density(self, law: tuple[np.ndarray, float] | None, yaw: np.ndarray) -> np.ndarray:
        """The density [1/rad] of a touch's draws' yaw (1 without a yaw): uniform over the period, or with
        YAW_FROM_BELIEF a wrapped normal about one of the law's centres (the terms within two periods)."""
        if not self.period:
            return np.ones(len(yaw))
        if law is None:
            return np.full(len(yaw), 1.0 / self.period)
        centres, std = law
        about = np.zeros(len(yaw))
        for centre in centres:
            base = wrap(yaw - centre, self.period)
            for k in range(-2, 3):
                about += exp(-0.5 * ((base + k * self.period) / std) ** 2)
        about /= len(centres) * math.sqrt(2.0 * math.pi) * std
        return (1.0 - YAW_FROM_BELIEF) / self.period + YAW_FROM_BELIEF * about

    def _draw_touch(self, point: np.ndarray, surface: np.ndarray, m: int,
                    law: tuple[np.ndarray, float] | None = None) -> np.ndarray:
        """m poses with a surface point of the object (uniform among ``surface``) at the touch: the yaw from
        :meth:`_yaw_density`'s law, the position then uniform in the JITTER_M disc about where that puts the
        point on ``point``."""
        yaw = self.rng.uniform(-0.5 * self.period, 0.5 * self.period, m) if self.period else np.zeros(m)
        if law is not None:
            centres, std = law
            about = self.rng.random(m) < YAW_FROM_BELIEF
            drawn = centres[self.rng.integers(0, len(centres), m)] + std * self.rng.standard_normal(m)
            yaw = np.where(about, wrap(drawn, self.period), yaw)
        pick = surface[self.rng.integers(0, len(surface), m)]
        c, s = cos(yaw), sin(yaw)
        x = point[0] - (c * pick[:, 0] - s * pick[:, 1])
        y = point[1] - (s * pick[:, 0] + c * pick[:, 1])
        r = JITTER_M * np.sqrt(self.rng.random(m))
        phi = self.rng.uniform(0.0, 2.0 * math.pi, m)
        return np.column_stack([x + r * cos(phi), y + r * sin(phi), yaw])

    def _gaussian(self, inflate: float) -> tuple[np.ndarray, np.ndarray]:
        """(mean (3,), lower Cholesky factor (3, 3)) of the belief's Gaussian in (x, y, yaw), its covariance
        times ``inflate`` plus the floors (a touch's scale; YAW_FLOOR_RAD; no yaw: a unit placeholder)."""
        mean = self.pose
        offset = self._offsets(self.poses, mean)
        cov = inflate * weighted_sum(self.weights, offset[:, :, None] * offset[:, None, :])
        floor = self.manifold.surface_std
        cov += np.diag([floor**2, floor**2, YAW_FLOOR_RAD**2 if self.period else 1.0])
        if self.period:  # at most a quarter period's std (the wrapped density's few terms hold it), its
            shrink = min(1.0, 0.25 * self.period / math.sqrt(cov[2, 2]))  # correlations kept
            cov[2, :] *= shrink
            cov[:, 2] *= shrink
        else:
            cov[2, :2] = cov[:2, 2] = 0.0
        return mean, cholesky3(cov)

    def _offsets(self, poses: np.ndarray, mean: np.ndarray) -> np.ndarray:
        out = poses - mean
        out[:, 2] = wrap(out[:, 2], self.period) if self.period else 0.0
        return out

    def _draw_gauss(self, gauss: tuple[np.ndarray, np.ndarray], m: int) -> np.ndarray:
        mean, chol = gauss
        out = mean + matmul(self.rng.standard_normal((m, 3)), chol.T)
        out[:, 2] = wrap(out[:, 2], self.period) if self.period else 0.0
        return out

    def _gauss_density(self, gauss: tuple[np.ndarray, np.ndarray], poses: np.ndarray) -> np.ndarray:
        """The density of :meth:`_draw_gauss` (the yaw wrapped: the terms within two periods)."""
        mean, chol = gauss
        base = poses - mean
        if not self.period:
            z = solve_lower3(chol, base * np.array([1.0, 1.0, 0.0]))[:, :2]
            return exp(-0.5 * np.sum(z * z, axis=1)) / (2.0 * math.pi * chol[0, 0] * chol[1, 1])
        base[:, 2] = wrap(base[:, 2], self.period)
        out = np.zeros(len(poses))
        for k in range(-2, 3):
            z = solve_lower3(chol, base + np.array([0.0, 0.0, k * self.period]))
            out += exp(-0.5 * np.sum(z * z, axis=1))
        return out / ((2.0 * math.pi) ** 1.5 * float(np.prod(np.diag(chol))))

    def move(self) -> None:
        """Resample-move: the particles (lowered first for the cells freed since the last test) resampled by
        weight (systematic), then MOVES Metropolis steps of the posterior, a Gaussian random walk of at most
        MOVE_SCALE times the belief's spread (its covariance's factor), its scale adapted to each step's
        acceptance; then, for a box of unequal sides, a quarter turn (:meth:`_quarter_turns`)."""
        self._lower_fresh()
        n = self.n_particles
        positions = (self.rng.random() + np.arange(n)) / n
        cumulative = np.cumsum(self.weights)
        index = np.minimum(np.searchsorted(cumulative, positions * cumulative[-1]), len(self.weights) - 1)
        poses = np.ascontiguousarray(self.poses[index])
        log_post, swept = self.log_posterior(poses)
        self.poses, self.weights = poses, np.full(n, 1.0 / n)
        _, chol = self._gaussian(1.0)
        scale = MOVE_SCALE
        for _ in range(MOVES):
            proposal = poses + matmul(self.rng.standard_normal((n, 3)), scale * chol.T)
            proposal[:, 2] = wrap(proposal[:, 2], self.period) if self.period else 0.0
            rate = self._metropolis(poses, log_post, swept, proposal)
            # the next step's scale from this one's acceptance (the population's, as SMC samplers adapt)
            scale *= 0.5 if rate < ACCEPT_LOW else min(1.5, MOVE_SCALE / scale) if rate > ACCEPT_HIGH else 1.0
        if self._flip:  # a quarter turn, the faces swapped: the belief's two modes on a box's touched faces
            self._metropolis(poses, log_post, swept, self._quarter_turns(poses))
        self.poses, self._lowered = poses, swept

    def _metropolis(self, poses: np.ndarray, log_post: np.ndarray, swept: np.ndarray, proposal: np.ndarray) -> float:
        """One Metropolis step of a symmetric ``proposal`` (N, 3) from ``poses``: the accepted ones replace
        theirs in ``poses``, ``log_post`` and ``swept`` (in place); returns the share accepted."""
        proposal = np.ascontiguousarray(proposal)
        new, new_swept = self.log_posterior(proposal)
        with np.errstate(invalid="ignore"):
            take = log(self.rng.random(len(poses))) < new - log_post
        poses[take], log_post[take], swept[take] = proposal[take], new[take], new_swept[take]
        return np.count_nonzero(take) / len(poses)

    def _quarter_turns(self, poses: np.ndarray) -> np.ndarray:
        """Each pose turned a quarter about its centre, the centre then moved by (a e_x + b e_y) (hx - hy), a and
        b uniform in {-1, 0, 1} over the pose's own axes e_x, e_y, hx and hy the half-widths: a box's face
        meets the plane of the other's again (a symmetric proposal: the turn maps that set of moves on itself)."""
        n = len(poses)
        shift = self._flip * self.rng.integers(-1, 2, (n, 2))
        c, s = cos(poses[:, 2]), sin(poses[:, 2])
        out = poses.copy()
        out[:, 0] += c * shift[:, 0] - s * shift[:, 1]
        out[:, 1] += s * shift[:, 0] + c * shift[:, 1]
        out[:, 2] = wrap(poses[:, 2] + 0.5 * math.pi, self.period)
        return out

    def rejuvenate(self) -> None:
        """More effective samples where the belief concentrates: resample-move again."""
        self.move()

    def new_look(self) -> None:
        """A probe that met nothing: its free space is in the cells already (nothing to start)."""

    # ------------------------------------------------------------ reading
    @property
    def points(self) -> np.ndarray:
        """(N, 3) the particles' centres [m]."""
        return np.column_stack([self.poses[:, :2], np.full(len(self.poses), self.z0)])

    @property
    def mean(self) -> np.ndarray:
        """(3,) the belief's mean centre [m]."""
        return np.array([*weighted_sum(self.weights, self.poses[:, :2]), self.z0])

    @property
    def yaw(self) -> float:
        """The belief's circular mean yaw over its period [rad] (0 without a yaw)."""
        if not self.period:
            return 0.0
        k = 2.0 * math.pi / self.period
        angle = math.atan2(float(weighted_sum(self.weights, sin(k * self.poses[:, 2]))),
                           float(weighted_sum(self.weights, cos(k * self.poses[:, 2]))))
        return angle / k

    @property
    def pose(self) -> np.ndarray:
        """(3,) the mean pose (x, y, yaw)."""
        m = self.mean
        return np.array([m[0], m[1], self.yaw])

    @property
    def covariance(self) -> np.ndarray:
        """(3, 3) the centre's covariance [m^2] (none along z: the support fixes it)."""
        offset = self.points - self.mean
        return weighted_sum(self.weights, offset[:, :, None] * offset[:, None, :])

    @property
    def touch_scale(self) -> float:
        return self.manifold.surface_std

    def _pose_distance(self, poses: np.ndarray, xy: np.ndarray, yaw: float) -> np.ndarray:
        """(N,) max(|xy - centre| / tolerance_m, |yaw - mean| / tolerance_rad): 1 at the pose tolerance."""
        out = np.sqrt(np.sum((poses[:, :2] - xy) ** 2, axis=1)) / self.tolerance_m
        if self.period:
            out = np.maximum(out, np.abs(wrap(poses[:, 2] - yaw, self.period)) / self.tolerance_rad)
        return out

    def credible_radii(self, levels: tuple[float, ...]) -> tuple[float, ...]:
        """At each of ``levels``, the pose tolerance that holds that share of the belief about its mean, in
        metres of position (tolerance_m when it is the tolerance itself: the belief localizes at <= tolerance_m)."""
        pose = self.pose
        distance = self._pose_distance(self.poses, pose[:2], pose[2])
        return tuple(r * self.tolerance_m for r in weighted_quantiles(self.weights, distance, levels))

    def credible_radius(self, level: float = 0.95) -> float:
        return self.credible_radii((level,))[0]

    def position_radius(self, level: float = 0.95) -> float:
        """The radius about the mean centre that holds ``level`` of the belief [m]."""
        distance = np.sqrt(np.sum((self.poses[:, :2] - self.mean[:2]) ** 2, axis=1))
        return weighted_quantiles(self.weights, distance, (level,))[0]

    def angle_radius_deg(self, level: float = 0.95) -> float | None:
        """The yaw's half-width about its mean that holds ``level`` of the belief [deg] (None without a yaw)."""
        if not self.period:
            return None
        off = np.abs(wrap(self.poses[:, 2] - self.yaw, self.period))
        return math.degrees(weighted_quantiles(self.weights, off, (level,))[0])

    def angle_error_deg(self, yaw: float) -> float | None:
        """|the mean yaw - ``yaw``| over the object's symmetry [deg] (None without a yaw)."""
        return math.degrees(abs(float(wrap(self.yaw - yaw, self.period)))) if self.period else None

    def truth_level(self, centre: np.ndarray, yaw: float = 0.0) -> float:
        """The share of the belief nearer its mean pose (in the pose tolerance's units) than the true pose."""
        pose = self.pose
        truth = self._pose_distance(np.array([[centre[0], centre[1], yaw]]), pose[:2], pose[2])[0]
        inside = np.where(self._pose_distance(self.poses, pose[:2], pose[2]) < truth, self.weights, 0.0)
        return min(1.0, float(math.fsum(inside) / math.fsum(self.weights)))

    def contains(self, centre: np.ndarray, yaw: float = 0.0, level: float = 0.95) -> bool:
        """Whether the true pose lies in the ``level`` credible region about the mean pose."""
        pose = self.pose
        truth = self._pose_distance(np.array([[centre[0], centre[1], yaw]]), pose[:2], pose[2])[0]
        return bool(truth * self.tolerance_m <= self.credible_radius(level))

    def entropy(self) -> float:
        """The belief's differential entropy [nats] on bins of the HEDAC grid's cells in the plane and ENTROPY_YAW_RAD
        in yaw (coarse enough that the particles fill the prior's bins): -sum_b W_b log(W_b / V_b); about log of the
        prior's volume before any evidence, down to a bin's volume."""
        steps = np.array([self.grid.cell, self.grid.cell, ENTROPY_YAW_RAD if self.period else 1.0])
        index = np.floor((self.poses - np.array([*self._prior[0], -0.5 * self.period])) / steps).astype(np.int64)
        _, bins = np.unique(index, axis=0, return_inverse=True)
        w = np.bincount(bins.ravel(), self.weights)
        w = w[w > 0] / w.sum()
        return float(-np.sum(w * log(w / float(np.prod(steps)))))

    @property
    def effective_samples(self) -> float:
        """Kish's effective sample size of the weights, copies of one pose counted as one particle (after a
        resampling every weight is equal, but a pose drawn twice and never moved is one sample)."""
        _, copies = np.unique(self.poses, axis=0, return_inverse=True)
        w = np.bincount(copies.ravel(), self.weights)
        return math.fsum(w) ** 2 / math.fsum(w * w)

    def informative(self, floor: float) -> bool:
        """Always (a probe's choice weighs the yaw too, however small the centre's variance)."""
        return True

    def probe_scores(self, centre: np.ndarray, stand: float, directions: Sequence[np.ndarray], noise: float,
                     travel: float) -> np.ndarray:
        """Per direction u, the expected fall of the belief's variance (the pose in tolerance units: x and y over
        tolerance_m, the yaw over tolerance_rad) from a touch coming in along -u from ``stand`` off ``centre``,
        ``travel`` [m] at most: the touch measures how far along the way the object is met (a ray cast at every
        particle; ``travel`` if not), and with a linear-Gaussian model of it (error ``noise`` [m]) the fall is
        |cov(pose, t)|^2 / (var t + noise^2)."""
        pose = self.pose
        scaled = self._offsets(self.poses, pose) / np.array([self.tolerance_m, self.tolerance_m, self.tolerance_rad])
        w = self.weights / self.weights.sum()
        out = []
        for u in directions:
            t = ray_hits(self.poses, self._kind, self._size, self._field, self.z0,
                         np.ascontiguousarray(centre + stand * u), np.ascontiguousarray(-u), travel)
            dt = t - float(weighted_sum(w, t))
            cross = weighted_sum(w, scaled * dt[:, None])
            out.append(float(np.sum(cross * cross)) / (float(weighted_sum(w, dt * dt)) + noise**2))
        return np.array(out)

    def admits(self, point: np.ndarray) -> bool:
        """Whether a probe's way may pass through ``point`` (3,): above the support by the robot's margin from
        the known obstacles and a cell (never from below the support)."""
        return bool(point[2] >= self.support_z + OBSTACLE_SAFETY_M + self.grid.cell)

    def spread_radius(self, level: float) -> float:
        """The radius about the mean centre that holds ``level`` of the belief [m] (the position's alone)."""
        return self.position_radius(level)

    def implied(self, point: np.ndarray, normal: np.ndarray) -> np.ndarray:
        """The centre one touch alone implies: the smallest half-width out along the normal, on the support."""
        c = point + self.radius * normal
        lo, hi = self._prior
        return np.array([min(max(c[0], lo[0]), hi[0]), min(max(c[1], lo[1]), hi[1]), self.z0])

    def nearest_surface(self, q: np.ndarray, link: int) -> np.ndarray | None:
        """The surface sample of ``link`` (its frame) nearest the belief's mean at configuration ``q``."""
        return nearest_surface(self.model, self._surface, q, link, self.mean)

    def occupancy(self) -> np.ndarray:
        """The belief of where the object's body is, on the HEDAC field's grid (unnormalised): each particle's
        weight spread over the cells of its upright bounding cylinder."""
        grid = self.grid
        out = np.zeros(grid.shape)
        index = np.floor((self.points - np.array(grid.lower)) / grid.cell).astype(np.int64)
        index = np.clip(index, 0, np.array(grid.shape) - 1)
        cells, which = np.unique(np.ravel_multi_index(index.T, grid.shape), return_inverse=True)
        held = np.bincount(which.ravel(), self.weights)  # each cell's weight, then spread once per cell
        spread_ball(np.ascontiguousarray(np.stack(np.unravel_index(cells, grid.shape), axis=1)), held,
                    self._footprint, out)
        return out

    def arrays(self) -> dict[str, np.ndarray]:
        """The particles for figures: ``particles`` (N, 4): centre and weight; ``poses`` (N, 4): x, y, yaw, weight."""
        return {"particles": np.column_stack([self.points, self.weights]),
                "poses": np.column_stack([self.poses, self.weights])}
