"""What the robot knows of its scene: the floor plane, the known obstacles and its own body. A detected
contact that lies on or near them, or that two of its own links pressing on each other explain better, is
the environment's, not the object's; the simulator's contact list is not consulted."""

from __future__ import annotations

from typing import Literal, Sequence

import numpy as np

from wbloc.portable import matmul, norm, solve_spd3
from wbloc.robots.panda import N_LINKS, Panda
from wbloc.sensing.clearance import SelfClearance
from wbloc.sensing.isolation import Isolation, SurfacePoints
from wbloc.shapes import Shape, scene_distance

ContactKind = Literal["object", "floor", "obstacle", "self"]

#: A contact this close [m] to the floor or to another, non-adjacent link is taken for theirs.
MARGIN = 0.02
#: Two links pressing on each other are taken for the contact when they fit its residual this nearly as well
#: as the isolated contact or better: their points are COARSE_SPACING apart, the isolation's refined to 4 mm.
SELF_FIT_SLACK = 0.02


class SceneKnowledge:
    """Tell environment contacts from the object's, by the robot's kinematics and geometry.

    floor_z [m]: the height of the floor plane; points: samples of the robot's surface (about 1 cm
    apart will do), for the distance between links; margin [m]; clearance: the distances between its
    links, to weigh a self-contact against the isolated one (None: a robot that cannot touch itself);
    obstacles: the scene's known solids; floor_fit: the floor is tried as an obstacle's contact is.
    """

    def __init__(self, model: Panda, floor_z: float, points: SurfacePoints, margin: float = MARGIN,
                 clearance: SelfClearance | None = None, obstacles: Sequence[Shape] = (),
                 floor_fit: bool = False) -> None:
        self.model, self.floor_z, self.margin = model, float(floor_z), margin
        self._points = points
        self.clearance = clearance
        self.obstacles = tuple(obstacles)
        self.floor_fit = floor_fit

    def _world(self, q: np.ndarray) -> np.ndarray:
        states = self.model.link_states(q, list(range(1, N_LINKS + 1)), np.zeros((N_LINKS, 3)))
        row = self._points.link - 1
        return np.einsum("mij,mj->mi", states.rotation[row], self._points.local) + states.origin[row]

    def classify(self, q: np.ndarray, isolation: Isolation, residual: np.ndarray | None = None) -> ContactKind:
        """``floor``: the contact lies within the margin of the floor, or its link reaches that close to
        it (half the margin), or (``floor_fit``, with the ``residual``) a contact on the floor at a point
        of the robot within the margin of it explains the residual as well as the isolated one, within
        SELF_FIT_SLACK; ``obstacle``: it lies within the margin of a known obstacle, or some link
        does and (with the ``residual``) a contact there explains it as well as the isolated one, within
        SELF_FIT_SLACK (:meth:`obstacle_fit`: a mis-isolated touch of the table is still the table's);
        ``self``: it lies within the margin of a link that is not its neighbour, or (with a clearance
        and the ``residual`` isolated) two links within the margin explain the residual as well as the
        isolated contact, within SELF_FIT_SLACK (:meth:`self_fit`); else ``object``."""
        world = self._world(np.asarray(q, dtype=float))
        on_link = self._points.link == isolation.link
        if isolation.point[2] < self.floor_z + self.margin or \
                world[on_link, 2].min() < self.floor_z + self.margin / 2:
            return "floor"
        if self.floor_fit and residual is not None and \
                self._explained(q, residual, world[:, 2] < self.floor_z + self.margin, isolation):
            return "floor"
        if self.obstacles:
            near = scene_distance(self.obstacles, world) < self.margin
            if scene_distance(self.obstacles, isolation.point)[0] < self.margin or (
                    near.any() if residual is None else self._explained(q, residual, near, isolation)):
                return "obstacle"
        others = np.abs(self._points.link - isolation.link) > 1
        if np.any(np.linalg.norm(world[others] - isolation.point, axis=1) < self.margin):
            return "self"
        if residual is not None and self.self_fit(q, residual) < isolation.fit + SELF_FIT_SLACK:
            return "self"
        return "object"

    def _explained(self, q: np.ndarray, residual: np.ndarray, near: np.ndarray, isolation: Isolation) -> bool:
        """Whether a contact on the environment at some sample ``near`` explains ``residual`` as well as the
        isolated contact, within SELF_FIT_SLACK."""
        return bool(near.any()) and self.obstacle_fit(q, residual, near) < isolation.fit + SELF_FIT_SLACK

    def obstacle_fit(self, q: np.ndarray, residual: np.ndarray, near: np.ndarray) -> float:
        """How well a contact on the environment (a known obstacle, the floor) at one of the surface samples
        ``near`` (bool, per sample) explains ``residual`` (7,) [N m]: ||r - J^T f|| / ||r|| least over f and the
        samples (J: the sample's point Jacobian at ``q``; the environment does not move)."""
        index = np.flatnonzero(near)
        jacobian = self.model.link_states(np.asarray(q, dtype=float), self._points.link[index].tolist(),
                                          self._points.local[index]).jacobian[:, :3]
        return _least_unexplained(jacobian, np.asarray(residual, dtype=float))

    def self_fit(self, q: np.ndarray, residual: np.ndarray) -> float:
        """How well two of the robot's links pressing on each other explain ``residual`` (7,) [N m]:
        ||r - G^T f|| / ||r|| least over f and over the points of the pairs within the margin at ``q``
        (G = J_a - J_b at the point; :meth:`SelfClearance.near`); inf with no such pair or no clearance."""
        if self.clearance is None:
            return float("inf")
        r = np.asarray(residual, dtype=float)
        return min((_least_unexplained(relative, r) for _, _, _, relative in
                    self.clearance.near(np.asarray(q, dtype=float), self.margin)), default=float("inf"))


def _least_unexplained(jacobians: np.ndarray, r: np.ndarray) -> float:
    """min over points of ||r - G^T f|| / ||r||, f the least-squares force of each point's G (M, 3, 7), by the
    normal equations regularised as the isolation's (rank < 3 near the base)."""
    force = solve_spd3(matmul(jacobians, np.swapaxes(jacobians, 1, 2)) + 1e-9 * np.eye(3), matmul(jacobians, r))
    unexplained = r - matmul(np.swapaxes(jacobians, 1, 2), force[:, :, None])[:, :, 0]
    return float(np.sqrt(np.sum(unexplained * unexplained, axis=1)).min()) / max(norm(r), 1e-12)
