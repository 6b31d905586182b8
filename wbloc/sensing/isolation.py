"""Where the robot was touched, from the external joint torques alone (contact isolation).

For a single point contact the observer's residual is r ~= J_p(q)^T f, with p the contact point
on a link's surface, J_p the linear Jacobian at p and f the force on the robot, inside the friction
cone about the surface's inward normal. As in the contact particle filter (Manuelli and Tedrake,
IROS 2016), candidate points on the links' collision surfaces are scored by the best such f
(least squares, then projected onto the cone and rescaled) and the best fit is refined among the
denser candidates near the few best, and near the best few of every other link whose best misfit is
within a factor of the best (a coarse sample can miss a link's best spot by more than the links' fits
differ). The candidates are area-uniform samples of the convex hulls of the links' collision meshes,
the shapes the simulated robot collides with.
"""

from __future__ import annotations

from typing import NamedTuple, Sequence

import numpy as np
from scipy.spatial import cKDTree

from wbloc.portable import norm, solve_spd3
from wbloc.robots.panda import N_LINKS, Panda

#: Friction coefficient of the cone the contact force must lie in (rubber on aluminium, about).
FRICTION = 0.6


class SurfacePoints(NamedTuple):
    """Candidate contact points: each one's paper link, position and outward normal in that link's frame."""

    link: np.ndarray    # (M,) int, 1..7
    local: np.ndarray   # (M, 3) [m]
    normal: np.ndarray  # (M, 3) unit


class Isolation(NamedTuple):
    """The single contact that best explains a residual.

    link: paper link 1..7; point (3,) [m] and normal (3,) (outward from the robot) in the world;
    force (3,) [N] on the robot in the world; fit: ||r - J_p^T f|| / ||r|| (0 is a perfect fit).
    """

    link: int
    point: np.ndarray
    normal: np.ndarray
    force: np.ndarray
    fit: float


def surface_points(model: Panda, spacing: float, seed: int, links: Sequence[int] = range(1, N_LINKS + 1)
                   ) -> SurfacePoints:
    """Area-uniform samples about ``spacing`` [m] apart on the convex hulls of each link's parts."""
    import trimesh

    rng = np.random.default_rng(seed)
    link_ids, local, normal = [], [], []
    for link in links:
        for hull in model.hulls(link):
            count = max(4, int(round(hull.area / spacing**2)))
            points, faces = trimesh.sample.sample_surface(hull, count, seed=rng)
            link_ids.append(np.full(count, link))
            local.append(points)
            normal.append(hull.face_normals[faces])
    return SurfacePoints(np.concatenate(link_ids), np.concatenate(local), np.concatenate(normal))


def _to_world(model: Panda, q: np.ndarray, points: SurfacePoints, idx: np.ndarray | None = None
              ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """World positions, normals and linear Jacobians (M, 3, 7) of some candidates at q."""
    links = points.link if idx is None else points.link[idx]
    local = points.local if idx is None else points.local[idx]
    normal = points.normal if idx is None else points.normal[idx]
    states = model.link_states(q, list(range(1, N_LINKS + 1)), np.zeros((N_LINKS, 3)))
    row = links - 1
    rot, origin = states.rotation[row], states.origin[row]
    world = np.einsum("mij,mj->mi", rot, local) + origin
    normals = np.einsum("mij,mj->mi", rot, normal)
    jac = states.jacobian[row]  # linear rows at the link origin, angular rows
    offset = world - origin
    # v_p = v_o + w x d: column c of J_p is J_v[:, c] + J_w[:, c] x d
    jp = jac[:, :3, :] + np.cross(jac[:, 3:, :], offset[:, :, None], axis=1)
    return world, normals, jp


def fit_forces(jp: np.ndarray, normals: np.ndarray, residual: np.ndarray, friction: float = FRICTION
               ) -> tuple[np.ndarray, np.ndarray]:
    """For each candidate (J_p (M, 3, 7), outward normal (M, 3)): the force in the friction cone about
    the inward normal that best explains ``residual`` (7,), and the residual's norm left unexplained."""
    # J_p J_p^T, regularised (links 1-2: rank < 3); einsum and solve_spd3 round alike on every CPU (BLAS does not)
    gram = np.einsum("mij,mkj->mik", jp, jp) + 1e-9 * np.eye(3)
    rhs = np.einsum("mij,j->mi", jp, residual)
    f = solve_spd3(gram, rhs)
    inward = -normals
    fn = np.einsum("mi,mi->m", f, inward)
    ft = f - fn[:, None] * inward
    ft_norm = np.linalg.norm(ft, axis=1)
    inside = ft_norm <= friction * fn
    polar = friction * ft_norm <= -fn
    scale = (fn + friction * ft_norm) / (1 + friction**2)
    direction = inward + friction * ft / np.maximum(ft_norm, 1e-12)[:, None]
    projected = np.where(inside[:, None], f, np.where(polar[:, None], 0.0, scale[:, None] * direction))
    # best non-negative multiple of the projected force
    gp = np.einsum("mij,mj->mi", gram, projected)
    den = np.einsum("mi,mi->m", projected, gp)
    alpha = np.where(den > 0, np.einsum("mi,mi->m", projected, rhs) / np.maximum(den, 1e-300), 0.0)
    force = np.maximum(alpha, 0.0)[:, None] * projected
    unexplained = residual[None, :] - np.einsum("mij,mi->mj", jp, force)
    return force, np.linalg.norm(unexplained, axis=1)


#: Spacings [m] of the coarse and the fine candidates.
COARSE_SPACING, FINE_SPACING = 0.015, 0.004


def _neighbours(coarse: SurfacePoints, fine: SurfacePoints, radius: float) -> list[np.ndarray]:
    """For each coarse candidate, the fine candidates of its link within ``radius`` (in the link's frame)."""
    out: list[np.ndarray] = [np.empty(0, dtype=np.int64)] * len(coarse.link)
    for link in np.unique(coarse.link):
        on_fine, on_coarse = np.flatnonzero(fine.link == link), np.flatnonzero(coarse.link == link)
        tree = cKDTree(fine.local[on_fine])
        for c, near in zip(on_coarse, tree.query_ball_point(coarse.local[on_coarse], radius)):
            out[c] = on_fine[np.asarray(near, dtype=np.int64)]
    return out


#: The neighbours of this process's isolators, by the identity of their candidates (the trials' builders
#: share theirs, which no one writes to): a tenth of a second a trial. Each entry holds its candidates, so
#: their ids are not reused while it is kept. At most NEAR_KEPT entries, the oldest dropped first.
_NEAR: dict[tuple[int, int, float], tuple[SurfacePoints, SurfacePoints, list[np.ndarray]]] = {}
NEAR_KEPT = 4


def _shared_neighbours(coarse: SurfacePoints, fine: SurfacePoints, radius: float) -> list[np.ndarray]:
    """:func:`_neighbours`, computed once per process for the same candidate objects."""
    key = (id(coarse), id(fine), radius)
    if key not in _NEAR:
        while len(_NEAR) >= NEAR_KEPT:
            del _NEAR[next(iter(_NEAR))]
        _NEAR[key] = (coarse, fine, _neighbours(coarse, fine, radius))
    return _NEAR[key][2]


class ContactIsolator:
    """Isolate a single contact on the robot from its residual, coarse to fine.

    model: the robot's model (kinematics); coarse, fine: candidate points on its collision shapes
    (:func:`surface_points`); refine_near [m]: the fine candidates considered lie this close to one
    of the ``keep`` best coarse ones, or of the ``keep`` best of a link whose best coarse misfit is
    within ``link_factor`` times the best; friction: the cone's coefficient.
    """

    def __init__(self, model: Panda, coarse: SurfacePoints, fine: SurfacePoints, refine_near: float = 0.03,
                 keep: int = 4, friction: float = FRICTION, link_factor: float = 8.0) -> None:
        self.model, self.coarse, self.fine = model, coarse, fine
        self.refine_near, self.keep, self.friction, self.link_factor = refine_near, keep, friction, link_factor
        self._near = _shared_neighbours(coarse, fine, refine_near)

    @classmethod
    def sampled(cls, model: Panda, seed: int = 0) -> ContactIsolator:
        """An isolator with candidates sampled at the default spacings."""
        return cls(model, surface_points(model, COARSE_SPACING, seed), surface_points(model, FINE_SPACING, seed + 1))

    def isolate(self, q: np.ndarray, residual: np.ndarray) -> Isolation:
        """The best single contact at configuration ``q`` for external torques ``residual`` (7,) [N m]."""
        q, residual = np.asarray(q, dtype=float), np.asarray(residual, dtype=float)
        world, normals, jp = _to_world(self.model, q, self.coarse)
        _, error = fit_forces(jp, normals, residual, self.friction)
        order = np.argsort(error, kind="stable")
        best = order[: self.keep]
        links = self.coarse.link[order]
        close = error[order] <= self.link_factor * error[best[0]]
        others = [order[(links == link) & close][: self.keep] for link in np.unique(links[close])]
        idx = np.unique(np.concatenate([self._near[b] for b in np.concatenate([best, *others])]))
        f_world, f_normals, f_jp = _to_world(self.model, q, self.fine, idx)
        force, f_error = fit_forces(f_jp, f_normals, residual, self.friction)
        k = int(np.argmin(f_error))
        if f_error[k] > error[best[0]]:  # the coarse winner stays
            force0, _ = fit_forces(jp[best[:1]], normals[best[:1]], residual, self.friction)
            b = int(best[0])
            return Isolation(int(self.coarse.link[b]), world[b], normals[b], force0[0],
                             float(error[b] / max(norm(residual), 1e-300)))
        return Isolation(int(self.fine.link[idx[k]]), f_world[k], f_normals[k], force[k],
                         float(f_error[k] / max(norm(residual), 1e-300)))
