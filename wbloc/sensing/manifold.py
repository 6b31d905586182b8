"""A touch seen through the robot's geometry: the contact manifold of the ball's centre.

At a touch in configuration q the ball's centre c lies a radius off the robot's surface (the centres
whose ball just meets a link: the contact manifold of Koval et al.'s manifold particle filter), and
the isolated contact (point p, outward normal n) says where on that surface, less surely. One touch's
likelihood of a centre is

    L(c) = (1 - s) g(d_q(c) - r) [(1 - eps) h(|c - (p + r n)|) + eps / (pi R^2)] + s / V

- d_q(c): the distance from c to the nearest link posed at q (the links' distance grids, trilinear);
  g: Student's t of the ball's distance off the manifold (its offset the ball pressed in; the
  kinematic, grid and timing errors its scale), a density along the manifold's normal;
- h: the bivariate Student's t of the centre's distance from the one the isolation implies, a density
  over the manifold; eps: the chance the isolation is off (a wrong link or spot): then anywhere on the
  manifold within R of that centre, uniformly; a centre at the distance grids' reach or farther from
  every link is off the manifold (g = 0);
- s: the chance the touch was not the ball at all (uniform over the prior box of volume V).

Each factor is a density over its own dimensions, so g h is one over space where the manifold is
about flat. :meth:`ContactManifold.draw` proposes centres near the manifold: the robot's surface
samples moved a radius out along their normals (within NEAR_M of the implied centre, or anywhere within
MANIFOLD_REACH_M of it), jittered uniformly within a small ball; :meth:`ContactManifold.proposal_density`
is that mixture's exact density.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np
from scipy.spatial import cKDTree

from wbloc.portable import exp, log, matmul
from wbloc.sensing.isolation import SurfacePoints

#: How far the manifold's centres are drawn from the centre the isolation implies [m] (its outlier's R).
MANIFOLD_REACH_M = 0.4
#: A distance within this of the distance grids' reach is at it (interpolation between capped nodes) [m].
REACH_TOLERANCE_M = 1e-6
#: Each manifold draw: a surface sample's centre jittered uniformly within this radius [m].
JITTER_M = 0.008
#: The share of the draws from the manifold's centres within NEAR_M of the implied centre (the rest: all).
NEAR_SHARE, NEAR_M = 0.7, 0.02


class ManifoldModel(NamedTuple):
    """The parameters of one touch's likelihood (module docstring): off the manifold (t: offset [m],
    scale [m], degrees of freedom), along it (bivariate t: scale [m], degrees of freedom), the
    isolation's outlier chance eps and the chance s the touch was not the ball."""

    surface_offset: float
    surface_std: float
    surface_dof: float
    point_std: float
    point_dof: float
    outlier: float
    spurious: float


def squared_length(rows: np.ndarray) -> np.ndarray:
    """(M,) x^2 + y^2 + z^2 of rows (M, 3), added in that order."""
    return rows[:, 0] ** 2 + rows[:, 1] ** 2 + rows[:, 2] ** 2


def student_t(z: np.ndarray, dof: float) -> np.ndarray:
    """Student's t density of ``dof`` degrees of freedom at z (unit scale)."""
    c = math.exp(math.lgamma(0.5 * (dof + 1)) - math.lgamma(0.5 * dof)) / math.sqrt(dof * math.pi)
    return c * exp(-0.5 * (dof + 1) * log(1.0 + z * z / dof))


def bivariate_t(distance: np.ndarray, scale: float, dof: float) -> np.ndarray:
    """The isotropic bivariate Student's t density [1/m^2] at ``distance`` [m] from its centre."""
    return exp(-0.5 * (dof + 2) * log(1.0 + (distance / scale) ** 2 / dof)) / (2.0 * math.pi * scale**2)


class ContactManifold:
    """One touch through the robot's geometry (module docstring).

    rot (L, 3, 3), origin (L, 3): the links' poses at the touch's configuration, by the robot's model;
    point, normal (3,): the isolated contact; distance: the distance to the posed links of world points
    (M, 3) -> (M,) [m], at most ``reach``; surface: the robot's surface samples (link frames); inside: whether centres lie
    in the prior box; volume [m^3]: its volume.
    """

    def __init__(self, rot: np.ndarray, origin: np.ndarray, point: np.ndarray, normal: np.ndarray,
                 radius: float, model: ManifoldModel, distance, surface: SurfacePoints, inside, volume: float,
                 reach: float) -> None:
        self.point, self.normal, self.radius, self.model, self.reach = point, normal, radius, model, reach
        self._distance, self._inside, self._volume = distance, inside, volume
        self.implied = point + radius * normal
        row = surface.link - 1
        world = matmul(rot[row], surface.local[:, :, None])[:, :, 0] + origin[row]
        out = matmul(rot[row], surface.normal[:, :, None])[:, :, 0]
        centres = world + (radius + model.surface_offset) * out
        near = squared_length(centres - self.implied) <= MANIFOLD_REACH_M**2
        centres = centres[near]
        # a sample's centre inside the ball's reach of another part is not on the manifold
        keep = inside(centres) & (distance(centres) >= radius + model.surface_offset - JITTER_M)
        #: The manifold's centres within MANIFOLD_REACH_M of the implied one (M, 3): the proposal's support.
        self.centres = np.ascontiguousarray(centres[keep])
        close = squared_length(self.centres - self.implied) <= NEAR_M**2
        self._sets = [(share, c, cKDTree(c)) for share, c in
                      ((NEAR_SHARE, self.centres[close]), (1.0 - NEAR_SHARE, self.centres)) if len(c)]
        if len(self._sets) == 1:
            self._sets = [(1.0, *self._sets[0][1:])]

    def off_manifold(self, centres: np.ndarray) -> np.ndarray:
        """(M,) each centre's distance to the posed robot less the radius [m] (0 on the manifold)."""
        return self._distance(centres) - self.radius

    def likelihood(self, centres: np.ndarray, off: np.ndarray | None = None) -> np.ndarray:
        """(M,) the touch's likelihood of centres (M, 3) (module docstring); ``off``: their
        :meth:`off_manifold`, if known."""
        m = self.model
        off = self.off_manifold(centres) if off is None else off
        g = student_t((off - m.surface_offset) / m.surface_std, m.surface_dof) / m.surface_std
        g = np.where(off + self.radius < self.reach - REACH_TOLERANCE_M, g, 0.0)  # at the grids' reach: no link near
        along = np.sqrt(squared_length(centres - self.implied))
        h = (1.0 - m.outlier) * bivariate_t(along, m.point_std, m.point_dof) + \
            np.where(along <= MANIFOLD_REACH_M, m.outlier / (math.pi * MANIFOLD_REACH_M**2), 0.0)
        return (1.0 - m.spurious) * g * h + m.spurious / self._volume

    def draw(self, rng: np.random.Generator, count: int) -> np.ndarray:
        """``count`` centres (count, 3): manifold centres (near the implied one with NEAR_SHARE, else any)
        drawn uniformly, each jittered uniformly within JITTER_M."""
        if not self._sets:
            return np.empty((0, 3))
        near = rng.random(count) < self._sets[0][0]
        pick = np.where(near, rng.integers(0, len(self._sets[0][1]), count),
                        rng.integers(0, len(self._sets[-1][1]), count))
        start = np.where(near[:, None], self._sets[0][1][np.minimum(pick, len(self._sets[0][1]) - 1)],
                         self._sets[-1][1][np.minimum(pick, len(self._sets[-1][1]) - 1)])
        direction = rng.standard_normal((count, 3))
        direction /= np.maximum(np.sqrt(squared_length(direction)), 1e-12)[:, None]
        length = JITTER_M * exp(log(rng.random(count)) / 3.0)  # uniform in the ball
        return start + length[:, None] * direction

    def proposal_density(self, points: np.ndarray) -> np.ndarray:
        """(M,) the density [1/m^3] of :meth:`draw`'s law at points (M, 3)."""
        out = np.zeros(len(points))
        ball = (4.0 / 3.0) * math.pi * JITTER_M**3
        for share, centres, tree in self._sets:
            out += share * tree.query_ball_point(points, JITTER_M, return_length=True) / (len(centres) * ball)
        return out

