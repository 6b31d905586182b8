"""The robot protocol: what an explorer needs from a manipulator each tick."""

from __future__ import annotations

from dataclasses import dataclass
from typing import NamedTuple, Protocol, Sequence

import numpy as np


@dataclass(frozen=True)
class JointLimits:
    """Position limits [rad] and velocity limits [rad/s] of the driven joints."""

    lower: np.ndarray
    upper: np.ndarray
    velocity: np.ndarray

    def __post_init__(self) -> None:
        n = len(self.lower)
        if not (len(self.upper) == len(self.velocity) == n):
            raise ValueError("joint limit arrays must have equal lengths")
        if np.any(self.upper <= self.lower) or np.any(self.velocity <= 0):
            raise ValueError("need lower < upper and velocity > 0")

    @property
    def n(self) -> int:
        return len(self.lower)


class LinkStates(NamedTuple):
    """Poses of some links and Jacobians at one body-fixed point per link.

    rotation: (L, d, d) link-frame orientation in the world.
    origin:   (L, d) link-frame origin in the world [m].
    point:    (L, d) the requested body-fixed points, in the world [m].
    jacobian: (L, k, n) geometric Jacobian at those points, rows
              [linear; angular]: k = 6 in 3-D, k = 3 in 2-D (vx, vy, wz).
    """

    rotation: np.ndarray
    origin: np.ndarray
    point: np.ndarray
    jacobian: np.ndarray


class Robot(Protocol):
    """A serial manipulator seen through its kinematics.

    ``dim`` is 2 (planar) or 3. Link indices are the robot's own; ``points``
    are given in each link's frame.
    """

    dim: int
    limits: JointLimits

    def link_name(self, link: int) -> str: ...

    def link_states(
        self, q: np.ndarray, links: Sequence[int], points: np.ndarray
    ) -> LinkStates: ...

    def close(self) -> None:
        """Release what the robot holds (a PyBullet client); idempotent."""
        ...
