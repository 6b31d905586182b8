"""A stalled explorer backs off towards the middle of its joint ranges (not in the paper; ``[control] stall_s``).

Among known obstacles the consensus (eqs. 17-19) can settle where the field pulls the active links
into a margin or past a joint limit: joints at their limits, a link held at the margin, a command
of a few hundredths of a rad/s, for the rest of the trial. The field does not free it: the heat the
links are pulled towards lies where they cannot go from there. A :class:`Retreat` sees the stall
in the robot's own kinematics (every active body's point within ``stall_m`` of where it was
``stall_s`` ago) and then commands the joints towards the middle of their ranges, away from the limits
the stall holds them at, for ``retreat_s``, while the agents go on covering; the consensus takes over
again from there. (Backing off towards the start configuration instead freed fewer wedged arms on the
table: the field pulled them back into the same wedge; docs/architecture.md, Decisions.)

It watches every tick the explorer is asked for, also while something else drives (a belief's probe,
the detector's touch-and-release), whose command then stands in for its own.
"""

from __future__ import annotations

from collections import deque

import numpy as np

from wbloc.robots.base import JointLimits

#: [1/s] the retreat's joint rates per radian from the configuration it backs off towards; their bound [rad/s].
RETREAT_GAIN = 2.0
RETREAT_RATE = 0.6


class Retreat:
    """Watches the active bodies' points tick by tick and overrides the command while it backs off.

    ``stall_s`` [s] the window, ``stall_m`` [m] the least displacement of some body's point over it
    that is not a stall, ``retreat_s`` [s] how long it backs off, ``dt`` [s] the control tick, ``limits``
    the robot's joint limits: it backs off towards the middle of their ranges (:attr:`home`), within them.
    """

    def __init__(self, stall_s: float, stall_m: float, retreat_s: float, dt: float, limits: JointLimits) -> None:
        self.window = max(1, int(round(stall_s / dt)))
        self._stall_sq = stall_m * stall_m
        self.retreat_ticks = max(1, int(round(retreat_s / dt)))
        self.limits, self.dt = limits, dt
        #: (n,) [rad] the configuration it backs off towards.
        self.home = (limits.lower + limits.upper) / 2
        self._points: deque[np.ndarray] = deque(maxlen=self.window + 1)
        self._left = 0
        #: How many times it backed off.
        self.retreats = 0

    def command(self, q: np.ndarray, points: np.ndarray, q_dot: np.ndarray) -> np.ndarray:
        """The command for this tick: ``q_dot`` (n,) [rad/s], or the retreat's while it backs off.

        ``q`` (n,) the measured configuration [rad], ``points`` (B, d) the active bodies' points there [m].
        """
        if self._left:
            self._left -= 1
            return self._towards_home(q)
        self._points.append(np.array(points, dtype=float))
        if len(self._points) <= self.window:
            return q_dot
        moved = self._points[-1] - self._points[0]
        if np.max(np.einsum("bi,bi->b", moved, moved)) >= self._stall_sq:
            return q_dot
        self._points.clear()
        self._left = self.retreat_ticks - 1
        self.retreats += 1
        return self._towards_home(q)

    def _towards_home(self, q: np.ndarray) -> np.ndarray:
        rates = np.clip(RETREAT_GAIN * (self.home - q), -RETREAT_RATE, RETREAT_RATE)
        return self.limits.admissible(q, rates, self.dt)


__all__ = ["RETREAT_GAIN", "RETREAT_RATE", "Retreat"]
