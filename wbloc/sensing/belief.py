"""A belief over the hidden ball's centre that the robot's own motion and touches update.

The prior is uniform over the centres that hold the ball inside the target box. Every update
uses only the robot's model and its own detections:

- **free space**: a centre that would have put the ball into a link (within the ball's radius of
  the link's collision surface, less the penetration a touch needs to be noticed) at the current
  configuration has its weight multiplied by ``miss_probability`` the first time the robot sweeps it
  (a missed touch stays possible; looking again adds nothing a systematic miss would not repeat), on the
  contact manifold once a look (:meth:`Belief.new_look`: a probe that met nothing looks anew);
- **touch**: a contact isolated at point p with outward normal n gives the likelihood
  (1 - eps) f(|c - p| - radius - offset) vMF((c - p) / |c - p|; n, kappa) / |c - p|^2 + eps / V:
  centres about a radius out from the point, in directions about the normal, or, with an outlier's
  chance eps, a touch that says nothing (uniform over the prior box of volume V); f, the radial
  error's density, is a normal of std sigma or a Student's t of scale sigma; or, given a
  :class:`~wbloc.sensing.manifold.ManifoldModel`, the touch from the robot's geometry at the configuration
  measured (:mod:`wbloc.sensing.manifold`: the centre a radius off the links, where on them about the
  centre the isolated contact implies). A touch within ``repeat`` of an earlier one (two sigma unless
  given) shares its isolation error and is not counted again.

The cells of the HEDAC field's grid that lie in the prior box carry the belief until the first touch
and are carved throughout (a cell is lowered only when all of it is inside the swept region). From
the first touch on the belief is a set of weighted particles, redrawn at every new touch (on the
contact manifold also when free space has left them under REDRAW_HELD of their mass) from the
cells, the touches' shells and a Gaussian about the belief so far, and weighted by the posterior over
that proposal (importance sampling), so that an early outlier never traps the particles; between
touches free space lowers the particles at their own positions, and the links' poses since the
first touch (on the contact manifold: since t = 0, the prior then uniform; every REPLAY_EVERY ticks)
are replayed on each new set. :meth:`Belief.rejuvenate` draws the particles again, mostly about the
belief so far, when they carry too few effective samples. The estimate is the particles' mean, the
credible radius the distance from it that holds 95 % of their weight.
The robot's links are seen through signed distances to their collision hulls, sampled on a grid
in each link's frame (:class:`LinkDistances`).
"""

from __future__ import annotations

import math
from typing import NamedTuple, Sequence

import numba
import numpy as np
from scipy.spatial import cKDTree

from wbloc.hedac.grid import Box, Grid
from wbloc.portable import (cholesky3, cos, distance, dot, exp, log, matmul, norm, sin, solve_lower3,
                            weighted_sum)
from wbloc.robots.panda import N_LINKS, Panda
from wbloc.sensing.isolation import SurfacePoints, surface_points
from wbloc.sensing.manifold import ContactManifold, ManifoldModel, squared_length
from wbloc.shapes import Shape, scene_distance

_jit = numba.njit(cache=True, nogil=True)

#: How many of the latest touches' shells the particles are drawn from (besides the cells).
SHELLS = 16
#: The links' distance grids: spacing and reach [m]; the penetration a touch needs to be noticed [m].
SPACING_M, REACH_M, NOTICED_M = 0.005, 0.04, 0.003
#: The particles' proposal at a new touch: shares of the cells, of the touches' shells and of a Gaussian
#: about the belief so far (its covariance inflated by GAUSS_INFLATE, plus the touch's scale squared).
SHARE_CELLS, SHARE_SHELLS, SHARE_GAUSS = 0.15, 0.45, 0.4
GAUSS_INFLATE = 4.0
#: A rejuvenation's shares (cells, shells, Gaussian), the Gaussian's inflation and its least std [m] (not a
#: touch's scale: after many touches the belief is narrower than one touch's error).
REJUVENATE_SHARES, REJUVENATE_INFLATE, REJUVENATE_FLOOR_M = (0.05, 0.15, 0.8), 2.0, 0.0002
#: On the contact manifold, particles whose mass free space has lowered below this share of what they held
#: when drawn are drawn again (the set no longer holds the posterior: probes met nothing where it was).
REDRAW_HELD = 0.1
#: ... at most once in this many carves (ticks: each redraw replays every pose kept).
REDRAW_GAP = 50
#: Every this many ticks the links' poses are kept (after the first touch; on the contact manifold from t = 0),
#: and replayed on redrawn particles.
REPLAY_EVERY = 5


class LinkDistances(NamedTuple):
    """Signed distances to each link's collision hulls on a grid in its frame (the robot's geometry).

    values: all links' grids, flattened one after the other (negative inside a hull) [m];
    offset (L,): where each link's grid starts; shape (L, 3); lower (L, 3) [m]: its first node;
    spacing [m]. Distances beyond ``reach`` of the surface are not needed and are capped at it.
    """

    values: np.ndarray
    offset: np.ndarray
    shape: np.ndarray
    lower: np.ndarray
    spacing: float
    reach: float


def link_distances(model: Panda, spacing: float = SPACING_M, reach: float = REACH_M, seed: int = 0) -> LinkDistances:
    """:class:`LinkDistances` of links 1..7: the distance of each node to the nearest of dense samples of
    the hulls (an upper bound of the true distance, by at most a quarter of ``spacing``), negative inside."""
    dense = surface_points(model, spacing / 2, seed)
    values, offsets, shapes, lowers = [], [], [], []
    start = 0
    for link in range(1, N_LINKS + 1):
        hulls = model.hulls(link)
        points = dense.local[dense.link == link]
        lo = np.min([h.bounds[0] for h in hulls], axis=0) - reach
        hi = np.max([h.bounds[1] for h in hulls], axis=0) + reach
        shape = np.ceil((hi - lo) / spacing).astype(int) + 1
        axes = [lo[k] + spacing * np.arange(shape[k]) for k in range(3)]
        nodes = np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1).reshape(-1, 3)
        distance, _ = cKDTree(points).query(nodes, distance_upper_bound=reach, workers=-1)
        distance = np.minimum(distance, reach)
        inside = np.zeros(len(nodes), dtype=bool)
        for hull in hulls:  # convex: inside every face's plane (only nodes in its bounds can be)
            near = np.flatnonzero(np.all((nodes >= hull.bounds[0]) & (nodes <= hull.bounds[1]), axis=1))
            planes = np.einsum("ij,ij->i", hull.face_normals, hull.triangles_center)
            inside[near] |= np.all(matmul(nodes[near], hull.face_normals.T) <= planes, axis=1)
        distance[inside] *= -1.0
        values.append(distance)
        offsets.append(start)
        shapes.append(shape)
        lowers.append(lo)
        start += len(distance)
    return LinkDistances(np.concatenate(values), np.array(offsets, dtype=np.int64), np.array(shapes, dtype=np.int64),
                         np.array(lowers), float(spacing), float(reach))


@_jit
def signed_distance(values, offset, shape, lower, spacing, reach, link, x, y, z):
    """The nearest node's signed distance of link ``link`` (0-based) at a point of its frame; ``reach`` outside."""
    i = int(math.floor((x - lower[link, 0]) / spacing + 0.5))
    j = int(math.floor((y - lower[link, 1]) / spacing + 0.5))
    k = int(math.floor((z - lower[link, 2]) / spacing + 0.5))
    nx, ny, nz = shape[link, 0], shape[link, 1], shape[link, 2]
    if i < 0 or j < 0 or k < 0 or i >= nx or j >= ny or k >= nz:
        return reach
    return values[offset[link] + (i * ny + j) * nz + k]


@_jit
def interpolated_distance(values, offset, shape, lower, spacing, reach, link, x, y, z):
    """Link ``link``'s (0-based) signed distance at a point of its frame, trilinear between the grid's
    nodes; ``reach`` outside the grid."""
    fx, fy, fz = (x - lower[link, 0]) / spacing, (y - lower[link, 1]) / spacing, (z - lower[link, 2]) / spacing
    nx, ny, nz = shape[link, 0], shape[link, 1], shape[link, 2]
    if fx < 0.0 or fy < 0.0 or fz < 0.0 or fx > nx - 1 or fy > ny - 1 or fz > nz - 1:
        return reach
    i, j, k = min(int(fx), nx - 2), min(int(fy), ny - 2), min(int(fz), nz - 2)
    u, v, w = fx - i, fy - j, fz - k
    base = offset[link] + (i * ny + j) * nz + k
    out = 0.0
    for di in range(2):
        for dj in range(2):
            a = values[base + (di * ny + dj) * nz]
            b = values[base + (di * ny + dj) * nz + 1]
            out += (u if di else 1.0 - u) * (v if dj else 1.0 - v) * (a + w * (b - a))
    return out


@_jit
def robot_distance(points, rot, origin, values, offset, shape, lower, spacing, reach):
    """(M,) the distance from each world point (M, 3) to the nearest of the links posed at (rot, origin),
    negative inside one (:func:`interpolated_distance`); at most ``reach``."""
    out = np.full(points.shape[0], reach)
    for m in range(points.shape[0]):
        x, y, z = points[m, 0], points[m, 1], points[m, 2]
        for link in range(rot.shape[0]):
            lx, ly, lz = _local(rot, origin, link, x, y, z)
            out[m] = min(out[m], interpolated_distance(values, offset, shape, lower, spacing, reach, link,
                                                       lx, ly, lz))
    return out


@_jit
def _local(rot, origin, link, x, y, z):
    """A world point in link ``link``'s frame: R^T (p - o)."""
    dx, dy, dz = x - origin[link, 0], y - origin[link, 1], z - origin[link, 2]
    return (rot[link, 0, 0] * dx + rot[link, 1, 0] * dy + rot[link, 2, 0] * dz,
            rot[link, 0, 1] * dx + rot[link, 1, 1] * dy + rot[link, 2, 1] * dz,
            rot[link, 0, 2] * dx + rot[link, 1, 2] * dy + rot[link, 2, 2] * dz)


@_jit
def _local_box(shape, lower, spacing, link, inset):
    """The box (lo (3,), hi (3,)) in link ``link``'s frame of its distance grid less ``inset`` [m] on every
    side (the grid spans the hulls' bounds plus ``reach``: an inset of reach - limit leaves every point
    within ``limit`` of the hulls)."""
    lo, hi = np.empty(3), np.empty(3)
    for k in range(3):
        lo[k] = lower[link, k] + inset
        hi[k] = lower[link, k] + (shape[link, k] - 1) * spacing - inset
    return lo, hi


@_jit
def _world_box(rot, origin, box_lo, box_hi, link):
    """The world axis-aligned box (lo (3,), hi (3,)) holding the box [box_lo, box_hi] of link ``link``'s frame."""
    lo, hi = np.full(3, np.inf), np.full(3, -np.inf)
    c = np.empty(3)
    for corner in range(8):
        for k in range(3):
            c[k] = box_hi[k] if (corner >> k) & 1 else box_lo[k]
        for r in range(3):
            w = origin[link, r] + rot[link, r, 0] * c[0] + rot[link, r, 1] * c[1] + rot[link, r, 2] * c[2]
            lo[r], hi[r] = min(lo[r], w), max(hi[r], w)
    return lo, hi


@_jit
def _lower(weights, swept, m, factor):
    """Lower point m's weight the first time it is swept; returns the weight removed."""
    if swept[m]:
        return 0.0
    swept[m] = True
    removed = weights[m] * (1.0 - factor)
    weights[m] *= factor
    return removed


@_jit
def carve_grid(weights, swept, first, cell, dims, far_x, far_y, far_z, rot, origin, values, offset, shape, lower,
               spacing, reach, limit, factor):
    """Free space on a regular grid of cells (dims (3,) centres from ``first`` (3,), ``cell`` apart), weights
    flattened C-order: a cell is lowered when its centre is within ``limit`` less the distance from the
    centre to the cell's farthest corner (far_x[i], far_y[j], far_z[k] per axis), i.e. all of it. Each link
    visits only the cells in its hulls' bounds (a box in the link's frame) grown by the largest distance
    a lowered cell can have (limit less the nearest farthest corner) plus half a node of the distance grid
    (a lookup reads the nearest node): the rows along z of that box's world bounds, each cut to the
    stretch inside the box itself. ``swept`` (M,) says which cells were swept before. Returns the
    weight removed."""
    removed = 0.0
    ny, nz = dims[1], dims[2]
    nearest = math.sqrt(far_x.min() ** 2 + far_y.min() ** 2 + far_z.min() ** 2)
    grow = limit - nearest + 0.5 * spacing
    inset = max(0.0, reach - grow)
    for link in range(rot.shape[0]):
        box_lo, box_hi = _local_box(shape, lower, spacing, link, inset)
        lo, hi = _world_box(rot, origin, box_lo, box_hi, link)
        i0 = max(0, int(math.ceil((lo[0] - first[0]) / cell)))
        i1 = min(dims[0] - 1, int(math.floor((hi[0] - first[0]) / cell)))
        j0 = max(0, int(math.ceil((lo[1] - first[1]) / cell)))
        j1 = min(ny - 1, int(math.floor((hi[1] - first[1]) / cell)))
        k0 = max(0, int(math.ceil((lo[2] - first[2]) / cell)))
        k1 = min(nz - 1, int(math.floor((hi[2] - first[2]) / cell)))
        for i in range(i0, i1 + 1):
            for j in range(j0, j1 + 1):
                # the row's cell centres in the link's frame: a + k b; keep the k inside the box (a hair wide)
                a = _local(rot, origin, link, first[0] + i * cell, first[1] + j * cell, first[2])
                t0, t1 = float(k0), float(k1)
                for d in range(3):
                    a_d, b_d = a[d], rot[link, 2, d] * cell
                    if abs(b_d) < 1e-12:
                        if a_d < box_lo[d] - 1e-9 or a_d > box_hi[d] + 1e-9:
                            t0, t1 = 1.0, 0.0
                        continue
                    u0, u1 = (box_lo[d] - a_d) / b_d, (box_hi[d] - a_d) / b_d
                    t0, t1 = max(t0, min(u0, u1) - 1e-6), min(t1, max(u0, u1) + 1e-6)
                if t0 > t1:
                    continue
                for k in range(int(math.ceil(t0)), int(math.floor(t1)) + 1):
                    m = (i * ny + j) * nz + k
                    if swept[m]:
                        continue
                    lx, ly, lz = _local(rot, origin, link, first[0] + i * cell, first[1] + j * cell,
                                        first[2] + k * cell)
                    whole = limit - math.sqrt(far_x[i] ** 2 + far_y[j] ** 2 + far_z[k] ** 2)
                    if signed_distance(values, offset, shape, lower, spacing, reach, link, lx, ly, lz) <= whole:
                        removed += _lower(weights, swept, m, factor)
    return removed


@_jit
def carve_points(points, weights, swept, rot, origin, values, offset, shape, lower, spacing, reach, limit, factor):
    """Free space on scattered points (M, 3), as :func:`carve_grid` (a point outside a link's world box is
    not looked up). Returns the weight removed."""
    removed = 0.0
    boxes = np.empty((rot.shape[0], 2, 3))
    for link in range(rot.shape[0]):
        box_lo, box_hi = _local_box(shape, lower, spacing, link, max(0.0, reach - limit))
        boxes[link, 0], boxes[link, 1] = _world_box(rot, origin, box_lo, box_hi, link)
    for m in range(points.shape[0]):
        if swept[m]:
            continue
        x, y, z = points[m, 0], points[m, 1], points[m, 2]
        for link in range(rot.shape[0]):
            if x < boxes[link, 0, 0] or x > boxes[link, 1, 0] or y < boxes[link, 0, 1] or \
                    y > boxes[link, 1, 1] or z < boxes[link, 0, 2] or z > boxes[link, 1, 2]:
                continue
            lx, ly, lz = _local(rot, origin, link, x, y, z)
            if signed_distance(values, offset, shape, lower, spacing, reach, link, lx, ly, lz) <= limit:
                removed += _lower(weights, swept, m, factor)
                break
    return removed


@_jit
def spread_ball(index, weights, offsets, out):
    """out[cell + offset] += weight for every (cell index (3,), weight) and ball offset (K, 3), inside the grid."""
    nx, ny, nz = out.shape
    for m in range(index.shape[0]):
        w = weights[m]
        if w == 0.0:
            continue
        for o in range(offsets.shape[0]):
            i, j, k = index[m, 0] + offsets[o, 0], index[m, 1] + offsets[o, 1], index[m, 2] + offsets[o, 2]
            if 0 <= i < nx and 0 <= j < ny and 0 <= k < nz:
                out[i, j, k] += w


@_jit
def spread_cells(weights, dims, first, offsets, out):
    """:func:`spread_ball` of a block of cells (weights (M,), C order over ``dims`` (3,), cell (0, 0, 0) at
    index ``first`` (3,) of ``out``, which holds zeros), gathered row by row: each cell of ``out`` adds its
    sources in the order spread_ball does, so the result is the same to the bit (``offsets`` distinct and
    in ascending lexicographic order, as Belief's are)."""
    nx, ny, nz = out.shape
    dj, dk = dims[1], dims[2]
    lo, hi = np.empty(3, dtype=np.int64), np.empty(3, dtype=np.int64)
    for a, n in enumerate((nx, ny, nz)):
        lo[a] = max(0, first[a] + offsets[:, a].min())
        hi[a] = min(n, first[a] + dims[a] + offsets[:, a].max())
    row = np.empty(nz)
    for i in range(lo[0], hi[0]):
        for j in range(lo[1], hi[1]):
            row[:] = 0.0
            for o in range(offsets.shape[0] - 1, -1, -1):  # the sources in ascending order
                si, sj = i - first[0] - offsets[o, 0], j - first[1] - offsets[o, 1]
                if si < 0 or si >= dims[0] or sj < 0 or sj >= dj:
                    continue
                shift = first[2] + offsets[o, 2]  # out's k of the source's k = 0
                base = (si * dj + sj) * dk - shift
                for k in range(max(0, shift), min(nz, shift + dk)):
                    row[k] += weights[base + k]
            out[i, j, :] = row


def check_radius(radius: float, cell: float, reach: float = REACH_M, spacing: float = SPACING_M,
                 noticed: float = NOTICED_M) -> None:
    """A ball the belief can see: its free-space distance within the links' distance grids' reach, and a
    cell of ``cell`` [m] small enough that a whole one can be swept. Raises ValueError naming what is off."""
    limit = radius - noticed - 0.5 * math.sqrt(3.0) * spacing
    if limit >= reach:
        raise ValueError(f"a ball of radius {radius:g} m is too large for the belief (at most "
                         f"{reach + noticed + 0.5 * math.sqrt(3.0) * spacing:.3f} m)")
    if limit - 0.5 * math.sqrt(3.0) * cell <= 0:
        raise ValueError(f"a ball of radius {radius:g} m is too small for the belief on cells of {cell:g} m (more "
                         f"than {noticed + 0.5 * math.sqrt(3.0) * (spacing + cell):.3f} m)")


def weighted_quantiles(weights: np.ndarray, values: np.ndarray, levels: Sequence[float]) -> tuple[float, ...]:
    """At each of ``levels``, the smallest of ``values`` whose weight and that of all smaller ones reach it
    (``weights`` summing to 1)."""
    order = np.argsort(values)
    reached = np.searchsorted(np.cumsum(weights[order]), levels)
    return tuple(float(values[order[min(r, len(order) - 1)]]) for r in reached)


def variance_reduction(cov: np.ndarray, u: np.ndarray, noise: float) -> float:
    """The expected fall of the trace of a belief's covariance ``cov`` (3, 3) [m^2] from one measurement
    of u . c with error std ``noise`` [m] (linear-Gaussian: |cov u|^2 / (u^T cov u + noise^2))."""
    cu = matmul(cov, u)
    return float(dot(cu, cu) / (dot(u, cu) + noise**2))


def nearest_surface(model: Panda, surface: SurfacePoints, q: np.ndarray, link: int, target: np.ndarray) -> np.ndarray:
    """The surface sample of ``link`` (its frame) nearest ``target`` (3,) at configuration ``q``."""
    on = np.flatnonzero(surface.link == link)
    states = model.link_states(q, [link], np.zeros((1, 3)))
    world = matmul(surface.local[on], states.rotation[0].T) + states.origin[0]
    return surface.local[on[int(np.argmin(squared_length(world - target)))]].copy()


def vmf_density(cos: np.ndarray, kappa: float) -> np.ndarray:
    """The von Mises-Fisher density on the unit sphere at directions whose cosine to the mean is ``cos``."""
    return kappa * exp(kappa * (cos - 1.0)) / (2.0 * math.pi * (1.0 - math.exp(-2.0 * kappa)))


def sample_vmf(rng: np.random.Generator, mean: np.ndarray, kappa: float, n: int) -> np.ndarray:
    """``n`` unit vectors (n, 3) from the von Mises-Fisher distribution about ``mean`` (3,) (Wood's method)."""
    xi = rng.random(n)
    w = 1.0 + log(xi + (1.0 - xi) * math.exp(-2.0 * kappa)) / kappa
    phi = rng.uniform(0.0, 2.0 * math.pi, n)
    e1 = np.cross(mean, [1.0, 0.0, 0.0] if abs(mean[0]) < 0.9 else [0.0, 1.0, 0.0])
    e1 /= norm(e1)
    e2 = np.cross(mean, e1)
    side = np.sqrt(np.maximum(0.0, 1.0 - w * w))
    return w[:, None] * mean + side[:, None] * (cos(phi)[:, None] * e1 + sin(phi)[:, None] * e2)


class Belief:
    """The belief over the ball's centre of one trial (see the module's docstring).

    model: the robot's model; box: where the ball lies (its centre at least ``radius`` inside);
    grid: the HEDAC field's grid (its cell centres in the prior box are the belief's cells);
    noticed [m]: the penetration a touch needs to be detected; distances: the links' geometry;
    direction_kappa: the concentration of the isolated normal's error (von Mises-Fisher).
    """

    def __init__(self, model: Panda, box: Box, radius: float, grid: Grid, distances: LinkDistances, *,
                 miss_probability: float, point_std: float, outlier: float, particles: int,
                 rng: np.random.Generator, noticed: float = NOTICED_M, direction_kappa: float = 7.5,
                 point_dof: float | None = None, point_offset: float = 0.0, repeat: float | None = None,
                 manifold: ManifoldModel | None = None, surface: SurfacePoints | None = None,
                 obstacles: Sequence[Shape] = ()) -> None:
        self.model, self.radius, self.grid, self.distances = model, radius, grid, distances
        #: The known obstacles: no centre lies closer than a radius to one.
        self.obstacles = tuple(obstacles)
        self.miss_probability, self.point_std, self.outlier = miss_probability, point_std, outlier
        self.point_dof, self.point_offset = point_dof, point_offset
        #: A touch this close [m] to an earlier one repeats its isolation error (default: two point stds).
        self.repeat = 2.0 * point_std if repeat is None else repeat
        self.n_particles, self.rng, self.kappa = particles, rng, direction_kappa
        #: The touch likelihood from the robot's geometry (:mod:`wbloc.sensing.manifold`), if given; else the
        #: isolated point's alone.
        self.manifold, self._surface = manifold, surface
        if manifold is not None and surface is None:
            raise ValueError("a belief on the contact manifold needs the robot's surface samples")
        # a centre this close to a link has the ball pressed into it (less the distance lookup's error)
        self.limit = radius - noticed - 0.5 * math.sqrt(3.0) * distances.spacing
        check_radius(radius, grid.cell, distances.reach, distances.spacing, noticed)
        lo, hi = np.array(box.lower) + radius, np.array(box.upper) - radius
        self.prior_box = Box(tuple(lo), tuple(hi))
        self._volume = float(np.prod(hi - lo))
        axes = grid.axes()
        keep = [np.flatnonzero((a >= lo[k]) & (a <= hi[k])) for k, a in enumerate(axes)]
        self._dims = np.array([len(k) for k in keep], dtype=np.int64)
        self._first = np.array([axes[k][keep[k][0]] for k in range(3)])
        self._first_index = np.array([keep[k][0] for k in range(3)], dtype=np.int64)
        mesh = np.meshgrid(*[axes[k][keep[k]] for k in range(3)], indexing="ij")
        #: The centres of the grid's cells in the prior box (C order) and their weights, carved throughout.
        self.cells = np.ascontiguousarray(np.stack([m.ravel() for m in mesh], axis=1))
        possible = self.in_prior(self.cells)  # all of them but those the known obstacles take
        if not possible.any():
            raise ValueError("no centre of the prior box is a radius clear of the known obstacles")
        self.cell_weights = possible / float(np.count_nonzero(possible))
        self._cell_swept = np.zeros(len(self.cells), dtype=np.bool_)
        # each cell spans half a cell about its centre, the outermost ones out to the prior box's faces: the
        # cells tile the box, each weight spread uniformly over its cell
        bounds = []
        for k in range(3):
            c = axes[k][keep[k]]
            cell_lo, cell_hi = c - 0.5 * grid.cell, c + 0.5 * grid.cell
            cell_lo[0], cell_hi[-1] = lo[k], hi[k]
            bounds.append((cell_lo, cell_hi, np.maximum(c - cell_lo, cell_hi - c)))
        index = np.stack(np.unravel_index(np.arange(len(self.cells)), self._dims), axis=1)
        self._cell_lo = np.stack([bounds[k][0][index[:, k]] for k in range(3)], axis=1)
        self._cell_hi = np.stack([bounds[k][1][index[:, k]] for k in range(3)], axis=1)
        self._cell_volume = np.prod(self._cell_hi - self._cell_lo, axis=1)
        if self.obstacles:  # the prior's volume: the cells' a radius clear of them
            self._volume = float(self._cell_volume[possible].sum())
        self._far = tuple(np.ascontiguousarray(b[2]) for b in bounds)  # centre to farthest corner, per axis
        #: (M,) each cell's centre to its farthest corner [m]: a cell is lowered at ``limit`` less this.
        self.cell_radius = np.linalg.norm(np.maximum(self.cells - self._cell_lo, self._cell_hi - self.cells), axis=1)
        #: Where the belief is now: the cells until the first touch, then weighted particles.
        self.points, self.weights, self._swept = self.cells, self.cell_weights, self._cell_swept
        self.particles = False
        #: Touches taken (every one) and the isolated (point, normal) pairs the belief holds (distinct points).
        self.touches = 0
        self.evidence: list[tuple[np.ndarray, np.ndarray]] = []
        self.mass_swept = 0.0  # prior mass taken by free space (before the first touch)
        self._held = 1.0  # the particles' mass free space has left them since they were drawn
        self._drawn_at = 0  # the carve count at the last draw
        self._carves = 0
        #: Link poses replayed on new particles, every few, per look: free space lowers a particle once a look.
        self._looks: list[list[tuple[np.ndarray, np.ndarray]]] = [[]]
        self._manifolds: list[ContactManifold] = []  # each touch of the evidence on the manifold
        self._links = list(range(1, N_LINKS + 1))
        r = radius / grid.cell
        span = np.arange(-int(r), int(r) + 1)
        ball = np.array(np.meshgrid(span, span, span, indexing="ij")).reshape(3, -1).T
        self._ball = np.ascontiguousarray(ball[np.sum(ball**2, axis=1) <= r * r], dtype=np.int64)

    # ------------------------------------------------------------ updates
    def carve(self, q: np.ndarray) -> float:
        """Free space at configuration ``q`` (one control tick); returns the weight removed (of 1 before)."""
        states = self.model.link_states(q, self._links, np.zeros((N_LINKS, 3)))
        d = self.distances
        removed = carve_grid(self.cell_weights, self._cell_swept, self._first, self.grid.cell, self._dims, *self._far,
                             states.rotation, states.origin, d.values, d.offset, d.shape, d.lower, d.spacing,
                             d.reach, self.limit, self.miss_probability)
        if not self.particles:
            self.mass_swept += removed * (1.0 - self.mass_swept)
            self._normalise(self.cell_weights)
            if self.manifold is not None:  # free space from t = 0 on the particles to come
                self._carves += 1
                if self._carves % REPLAY_EVERY == 0:
                    self._looks[-1].append((states.rotation.copy(), states.origin.copy()))
            return removed
        self._normalise(self.cell_weights)
        removed = carve_points(self.points, self.weights, self._swept, states.rotation, states.origin,
                               d.values, d.offset, d.shape, d.lower, d.spacing, d.reach, self.limit,
                               self.miss_probability)
        self._normalise(self.weights)
        self._carves += 1
        self._held *= 1.0 - removed
        stale = self.manifold is not None and self._held < REDRAW_HELD and \
            self._carves - self._drawn_at >= REDRAW_GAP
        if self._carves % REPLAY_EVERY == 0 or stale:  # a redraw replays this pose too
            self._looks[-1].append((states.rotation.copy(), states.origin.copy()))
        if stale:
            self._redraw()
        return removed

    def touch(self, point: np.ndarray, normal: np.ndarray, q: np.ndarray | None = None) -> bool:
        """A touch isolated at ``point`` (3,) [m] with outward unit ``normal`` (3,), measured at configuration
        ``q`` (needed on the contact manifold); whether it is new evidence.

        A touch within ``repeat`` of an earlier touch's point repeats its (shared) isolation error and
        is not counted twice. New evidence redraws the particles from the posterior: importance
        sampling from the cells and from each touch's shell, weighted exactly (:meth:`log_posterior`).
        """
        point, normal = np.asarray(point, dtype=float), np.asarray(normal, dtype=float)
        if self.manifold is not None and q is None:
            raise ValueError("a touch on the contact manifold needs the configuration it was measured at")
        self.touches += 1
        if any(distance(point, p) < self.repeat for p, _ in self.evidence):
            return False
        self.evidence.append((point.copy(), normal / norm(normal)))
        if self.manifold is not None:
            self._manifolds.append(self._contact_manifold(point, self.evidence[-1][1], q))
        self._redraw()
        return True

    def _contact_manifold(self, point: np.ndarray, normal: np.ndarray, q: np.ndarray) -> ContactManifold:
        states = self.model.link_states(q, self._links, np.zeros((N_LINKS, 3)))
        rot, origin, d = states.rotation.copy(), states.origin.copy(), self.distances

        def distance_to_robot(centres: np.ndarray) -> np.ndarray:
            return robot_distance(np.ascontiguousarray(centres), rot, origin, d.values, d.offset, d.shape, d.lower,
                                  d.spacing, d.reach)

        return ContactManifold(rot, origin, point, normal, self.radius, self.manifold, distance_to_robot,
                               self._surface, self.in_prior, self._volume, d.reach)

    def touch_density(self, centres: np.ndarray, point: np.ndarray, normal: np.ndarray,
                      folded: bool = False) -> np.ndarray:
        """The density of centres (M, 3) [1/m^3] that one correct touch at (point, normal) implies: the
        centre a radius plus ``point_offset`` out from the point, give or take the radial error (normal of std
        ``point_std``, or Student's t of ``point_dof`` degrees of freedom and scale ``point_std``), its
        direction from the point von Mises-Fisher about the normal. ``folded``: the density of the
        draws whose distance came out negative, at minus the centre's distance (the proposal's)."""
        offset = centres - point
        length = np.maximum(np.linalg.norm(offset, axis=1), 1e-9)
        z = ((-length if folded else length) - self.radius - self.point_offset) / self.point_std
        if self.point_dof is None:
            radial = exp(-0.5 * z**2) / (math.sqrt(2.0 * math.pi) * self.point_std)
        else:
            nu = self.point_dof
            norm_t = math.exp(math.lgamma(0.5 * (nu + 1)) - math.lgamma(0.5 * nu)) / math.sqrt(nu * math.pi)
            radial = norm_t / self.point_std * exp(-0.5 * (nu + 1) * log(1.0 + z**2 / nu))
        return radial * vmf_density(matmul(offset, normal) / length, self.kappa) / length**2

    def _radial_draws(self, m: int) -> np.ndarray:
        """m draws of the distance from a touch's point to the centre [m] (the radial error's law)."""
        z = self.rng.standard_normal(m) if self.point_dof is None else self.rng.standard_t(self.point_dof, m)
        return self.radius + self.point_offset + self.point_std * z

    def likelihood(self, centres: np.ndarray, point: np.ndarray, normal: np.ndarray) -> np.ndarray:
        """One touch's likelihood of centres (M, 3): the touch density, or with the outlier chance a
        touch that says nothing (uniform over the prior box)."""
        return (1.0 - self.outlier) * self.touch_density(centres, point, normal) + self.outlier / self._volume

    def in_prior(self, centres: np.ndarray) -> np.ndarray:
        """(M,) whether centres (M, 3) lie in the prior box, a radius clear of the known obstacles."""
        inside = np.all((centres >= self.prior_box.lower) & (centres <= self.prior_box.upper), axis=1)
        if self.obstacles:
            inside &= scene_distance(self.obstacles, centres) >= self.radius
        return inside

    def _cell_of(self, centres: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Each centre's cell index and whether it lies in the prior box."""
        inside = self.in_prior(centres)
        index = np.rint((centres - self._first) / self.grid.cell).astype(np.int64)
        index = np.clip(index, 0, self._dims - 1)
        return np.ravel_multi_index(index.T, self._dims), inside

    def cell_density(self, centres: np.ndarray) -> np.ndarray:
        """The carved cells' density at centres (M, 3) [1/m^3] (uniform in each cell, zero outside the box)."""
        cell, inside = self._cell_of(centres)
        return np.where(inside, self.cell_weights[cell] / self._cell_volume[cell], 0.0)

    def log_posterior(self, centres: np.ndarray) -> np.ndarray:
        """log of the prior times every touch's likelihood, at centres (M, 3): the prior the carved cells'
        density, or on the contact manifold (whose free space is replayed on the particles from t = 0) the
        uniform one."""
        with np.errstate(divide="ignore"):
            if self.manifold is None:
                out = log(self.cell_density(centres))
                for point, normal in self.evidence:
                    out += log(self.likelihood(centres, point, normal))
                return out
            out = log(np.where(self.in_prior(centres), 1.0 / self._volume, 0.0))
            for touch in self._manifolds:
                out += log(touch.likelihood(centres))
        return out

    def nearest_surface(self, q: np.ndarray, link: int) -> np.ndarray | None:
        """On the contact manifold: the surface sample of ``link`` (its frame) nearest the belief's mean at
        configuration ``q``, where the ball is believed to touch it; None without surface samples."""
        return None if self._surface is None else nearest_surface(self.model, self._surface, q, link, self.mean)

    def arrays(self) -> dict[str, np.ndarray]:
        """The particles for figures: ``particles`` (N, 4), centre and weight (none before the first touch)."""
        return {"particles": np.column_stack([self.points, self.weights])} if self.particles else {}

    def admits(self, point: np.ndarray) -> bool:
        """Whether a probe's way may pass through ``point`` (3,): anywhere (the workspace aside)."""
        return True

    def spread_radius(self, level: float) -> float:
        """The radius about the mean that holds ``level`` of the belief [m]: :meth:`credible_radius`."""
        return self.credible_radius(level)

    def informative(self, floor: float) -> bool:
        """Whether the belief has the variance (its covariance's trace at least ``floor`` [m^2]) to choose a
        probe by what it teaches."""
        cov = self.covariance
        return bool(cov[0, 0] + cov[1, 1] + cov[2, 2] >= floor)

    def probe_scores(self, centre: np.ndarray, stand: float, directions: Sequence[np.ndarray], noise: float,
                     travel: float) -> np.ndarray:
        """Per direction u, the expected fall of the belief's variance from a touch coming in along -u at the
        ``centre`` (:func:`variance_reduction`: the touch measures u . c with error ``noise`` [m]; where the
        probe starts and how far it goes do not enter)."""
        cov = self.covariance
        return np.array([variance_reduction(cov, u, noise) for u in directions])

    def implied(self, point: np.ndarray, normal: np.ndarray) -> np.ndarray:
        """The centre one touch alone implies: a radius out along the normal, in the prior box."""
        return np.clip(point + self.radius * normal, self.prior_box.lower, self.prior_box.upper)

    @property
    def outer(self) -> float:
        """The radius the probes stand off from (the ball's)."""
        return self.radius

    def new_look(self) -> None:
        """On the contact manifold, with particles: free space from now on is a new look (a probe that went
        to its way's end, in the believed ball or the centre a touch implies, and met nothing), lowering each
        particle once more by the miss
        probability; passing sweeps of one look are not independent, deliberate looks are."""
        if self.manifold is not None and self.particles:
            self._looks.append([])
            self._swept = np.zeros(len(self.points), dtype=np.bool_)

    def rejuvenate(self) -> None:
        """Particles drawn afresh, mostly about the belief so far (REJUVENATE_SHARES, the Gaussian's covariance
        inflated by REJUVENATE_INFLATE): importance sampling again from a proposal nearer the posterior,
        for more effective samples where the belief concentrates."""
        if self.particles:
            self._redraw(REJUVENATE_SHARES, REJUVENATE_INFLATE, None if self.manifold is None else REJUVENATE_FLOOR_M)

    def _redraw(self, shares: tuple[float, float, float] = (SHARE_CELLS, SHARE_SHELLS, SHARE_GAUSS),
                inflate: float = GAUSS_INFLATE, floor: float | None = None) -> None:
        """Particles from a mixture (``shares``) of the cells, the touches' shells and (from the second touch
        on) a Gaussian about the belief so far (its covariance times ``inflate``, plus ``floor`` squared: by
        default the touch's scale), weighted by the posterior over the mixture's density; then free space: a particle in a cell
        already swept is marked swept (on the contact manifold: the poses kept from t = 0 are replayed)."""
        n = self.n_particles
        shells = self.evidence[-SHELLS:] if self.manifold is None else self._manifolds[-SHELLS:]
        gauss = None
        if self.particles:
            mean = self.mean
            floor = self.touch_scale if floor is None else floor
            cov = inflate * self._second_moment(self.weights, mean) + floor**2 * np.eye(3)
            gauss = (mean, cholesky3(cov))
        shares = list(shares) if gauss is not None else [shares[0], 1 - shares[0], 0.0]
        counts = self.rng.multinomial(n, [shares[0]] + [shares[1] / len(shells)] * len(shells) + [shares[2]])
        cell = self.rng.choice(len(self.cells), size=counts[0], p=self.cell_weights)
        parts = [self._cell_lo[cell] + self.rng.random((counts[0], 3)) * (self._cell_hi[cell] - self._cell_lo[cell])]
        for shell, m in zip(shells, counts[1:-1]):
            if self.manifold is not None:
                parts.append(shell.draw(self.rng, m))
                continue
            point, normal = shell
            radius = self._radial_draws(m)
            parts.append(point + np.abs(radius)[:, None] * sample_vmf(self.rng, normal, self.kappa, m))
        if gauss is not None:
            parts.append(gauss[0] + matmul(self.rng.standard_normal((counts[-1], 3)), gauss[1].T))
        points = np.concatenate(parts)
        proposal = shares[0] * self.cell_density(points)
        for shell in shells:
            if self.manifold is not None:
                proposal += shares[1] / len(shells) * shell.proposal_density(points)
                continue
            point, normal = shell
            proposal += shares[1] / len(shells) * self.touch_density(points, point, normal)
            if self.point_dof is not None:  # a t draw below -radius lands on the other side (its |radius|)
                proposal += shares[1] / len(shells) * self.touch_density(points, point, normal, folded=True)
        if gauss is not None:
            z = solve_lower3(gauss[1], points - gauss[0])
            det = float(np.prod(np.diag(gauss[1])))
            proposal += shares[2] * exp(-0.5 * np.sum(z * z, axis=1)) / ((2.0 * math.pi) ** 1.5 * det)
        log_w = self.log_posterior(points) - log(np.maximum(proposal, 1e-300))
        finite = np.isfinite(log_w)
        weights = np.zeros(len(points))
        if finite.any():
            weights[finite] = exp(log_w[finite] - log_w[finite].max())
        else:  # no particle is possible: keep the cells' belief
            weights[:counts[0]] = 1.0
        self.points = np.ascontiguousarray(points)
        self.weights = weights
        # free space: the cells' before the first touch (a particle in a swept cell was lowered with it), on the
        # contact manifold every pose kept from t = 0, each look's apart; then the poses kept since
        d = self.distances
        for k, look in enumerate(self._looks):
            self._swept = self._cell_swept[self._cell_of(points)[0]].copy() if self.manifold is None and k == 0 \
                else np.zeros(len(points), dtype=np.bool_)
            for rot, origin in look:
                carve_points(self.points, self.weights, self._swept, rot, origin, d.values, d.offset, d.shape,
                             d.lower, d.spacing, d.reach, self.limit, self.miss_probability)
        self.weights = self.weights / self.weights.sum()
        self.particles = True
        self._held, self._drawn_at = 1.0, self._carves

    @staticmethod
    def _normalise(weights: np.ndarray) -> None:
        total = weights.sum()
        if total > 0:
            weights /= total

    # ------------------------------------------------------------ reading
    @property
    def mean(self) -> np.ndarray:
        return weighted_sum(self.weights, self.points)

    @property
    def covariance(self) -> np.ndarray:
        """(3, 3) the belief's covariance [m^2]."""
        return self._second_moment(self.weights / self.weights.sum(), self.mean)

    def _second_moment(self, weights: np.ndarray, about: np.ndarray) -> np.ndarray:
        """(3, 3) the ``weights``-weighted sum of the points' outer products about ``about``."""
        offset = self.points - about
        return weighted_sum(weights, offset[:, :, None] * offset[:, None, :])

    @property
    def touch_scale(self) -> float:
        """The scale of a touch's error along its normal [m]: the distance off the manifold's, or the radial."""
        return self.point_std if self.manifold is None else self.manifold.surface_std

    def credible_radius(self, level: float = 0.95) -> float:
        """The radius about the mean that holds ``level`` of the belief [m] (grid cells count at their centre)."""
        return self.credible_radii((level,))[0]

    def credible_radii(self, levels: tuple[float, ...]) -> tuple[float, ...]:
        """:meth:`credible_radius` at each of ``levels`` (one sort)."""
        return weighted_quantiles(self.weights, np.linalg.norm(self.points - self.mean, axis=1), levels)

    def entropy(self) -> float:
        """The belief's differential entropy on its cells [nats]: -sum_c W_c log(W_c / V_c), W_c the weight in
        cell c (particles binned into the cell they lie in), V_c its volume [m^3]; about log of the prior box's volume
        before any evidence, lower the more the belief is concentrated (down to a cell's volume)."""
        if self.particles:
            cell, inside = self._cell_of(self.points)
            weights = np.bincount(cell[inside], self.weights[inside], minlength=len(self.cells))
        else:
            weights = self.weights
        held = weights > 0
        w = weights[held] / weights.sum()
        return float(-np.sum(w * log(w / self._cell_volume[held])))

    def truth_level(self, centre: np.ndarray) -> float:
        """The share of the belief nearer its mean than ``centre``: the smallest level whose credible ball
        about the mean holds ``centre`` (uniform on [0, 1] over trials when the belief is calibrated)."""
        radii = np.linalg.norm(self.points - self.mean, axis=1)
        w = self.weights
        inside = np.where(radii < distance(centre, self.mean), w, 0.0)
        return min(1.0, float(math.fsum(inside) / math.fsum(w)))

    @property
    def effective_samples(self) -> float:
        """Kish's effective sample size of the weights, (sum w)^2 / sum w^2 (the cells' before the first touch)."""
        w = self.weights
        return math.fsum(w) ** 2 / math.fsum(w * w)

    def contains(self, centre: np.ndarray, level: float = 0.95) -> bool:
        """Whether ``centre`` lies in the ``level`` credible ball about the mean."""
        return bool(distance(centre, self.mean) <= self.credible_radius(level))

    def occupancy(self) -> np.ndarray:
        """The belief of where the ball's body is, on the HEDAC field's grid (unnormalised): the centre's
        belief binned into the field's cells, spread over the cells within the radius of each."""
        grid = self.grid
        out = np.zeros(grid.shape)
        if not self.particles:
            spread_cells(self.weights, self._dims, self._first_index, self._ball, out)
            return out
        index = np.floor((self.points - np.array(grid.lower)) / grid.cell).astype(np.int64)
        index = np.clip(index, 0, np.array(grid.shape) - 1)
        spread_ball(np.ascontiguousarray(index), self.weights, self._ball, out)
        return out
