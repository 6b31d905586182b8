"""The robot's contact pipeline: observer residual, thresholds, a touch-and-release probe, isolation, class.

A contact is *detected* when some |r_j| exceeds its threshold; the robot stops (at once, or within its
rate limits: then each hold begins with the time the stop takes, and the back-off lasts that much
longer, to come out of what the stop pressed in). To see the
contact's part of the residual without the joint friction its model does not know (friction
vanishes at rest), it then probes: it holds still in contact until the observer settles (r_1, the
mean over the phase's last AVERAGE_S), backs off along the way it came until the contact releases,
and holds still again (r_0, likewise). The contact
residual r_1 - r_0 (friction, gravity model error and sensor bias cancel) is isolated
(:mod:`wbloc.sensing.isolation`) at the contact posture and classified by what the robot knows of
its scene. A probe whose contact residual stays below the thresholds was no contact and is dropped.
The monitor then re-arms once every |r_j| is back below its threshold.

A joint at rest holds a friction torque that depends on the way it came to rest (stiction): the hold in
contact follows a forward motion and the free hold a backward one, so their friction differs by up to
twice its Coulomb level. With a ``return_s`` > 0 the back-off ends with a short move forward again, short
of the contact, so that both holds are reached from the same direction and their friction cancels as
the rest does (the unidirectional approach of backlash and hysteresis compensation); the robot needs no
model of its friction for it. Then each joint backs off and comes forward at its own back-off speed or
RETURN_SPEED, whichever is more (a joint that barely moved in the approach moves more than it would along
the reversed approach: about 15 mrad back, 6 forward), in the sense it moved in the approach.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from wbloc.robots.motion import MotionLimits
from wbloc.sensing.isolation import ContactIsolator, Isolation
from wbloc.sensing.observer import MomentumObserver
from wbloc.sensing.scene import ContactKind, SceneKnowledge

#: The probe's phases [s]: hold in contact, back off, hold free; the residual is averaged over the last
#: AVERAGE_S of each hold (about five of the observer's time constants at K_O = 100 / s).
SETTLE_S, RETRACT_S, REST_S, AVERAGE_S = 0.10, 0.10, 0.10, 0.05
#: The back-off's joint velocity, as a fraction of the velocity before the contact (reversed).
RETRACT_FRACTION = 0.5
#: The move forward again after the back-off [s], short of the contact. With it, every joint that moved in the
#: approach backs off and moves forward again at its back-off speed, or RETURN_SPEED [rad/s] if that is more, so
#: that even a slow joint travels several mrad each way (past its friction's presliding range) and every joint
#: ends back from where it touched.
RETURN_S, RETURN_SPEED = 0.04, 0.15
#: The longest move forward again [s]: it stays well short of the back-off (RETRACT_S), so the free hold is free.
RETURN_MAX_S = 0.06


class Detection(NamedTuple):
    """A detected contact: when (the threshold crossing), where (at configuration q), and whose."""

    time_s: float
    isolation: Isolation
    kind: ContactKind
    residual: np.ndarray  # (7,) the contact part of the residual that was isolated [N m]
    q: np.ndarray         # (7,) the configuration held in contact [rad]


class _Probe:
    """A touch-and-release in progress: the phase, its samples, what was measured."""

    def __init__(self, time_s: float, approach: np.ndarray, dt: float, limits: MotionLimits | None,
                 return_s: float = 0.0) -> None:
        self.time_s, self.dt = time_s, dt
        self.forward = RETRACT_FRACTION * approach
        if return_s > 0:
            self.forward = np.sign(approach) * np.maximum(np.abs(self.forward), RETURN_SPEED)
        self.retract = -self.forward
        stop, turn = (0.0, 0.0) if limits is None else \
            (limits.stop_time(approach, dt), limits.stop_time(self.forward, dt))
        #: The ends of the phases [s]: hold in contact, back off, move forward again (none when ``return_s`` is
        #: 0; it begins with the back-off's stop), hold free (after the last move's stop). The back-off and the
        #: move forward have one speed, so one stop time.
        self.settled = stop + SETTLE_S
        self.released = self.settled + RETRACT_S + stop
        self.returned = self.released + (turn + return_s if return_s > 0 else 0.0)
        self.end = self.returned + turn + REST_S
        self.elapsed = 0.0
        self.q_contact: np.ndarray | None = None
        self.held: list[np.ndarray] = []  # residuals averaged in contact
        self.free: list[np.ndarray] = []  # and after the release

    @property
    def done(self) -> bool:
        return self.elapsed >= self.end - 1e-9

    def record(self, q: np.ndarray, r: np.ndarray) -> None:
        """Keep the samples of the averaging windows."""
        t = self.elapsed
        if self.settled - AVERAGE_S < t <= self.settled + 1e-9:
            self.held.append(r.copy())
            self.q_contact = np.array(q, dtype=float)
        elif t > self.end - AVERAGE_S:
            self.free.append(r.copy())

    def command(self) -> np.ndarray:
        """The joint velocity the robot holds in the current phase [rad/s]."""
        t = self.elapsed
        if self.settled <= t < self.released:
            return self.retract
        return self.forward if self.released <= t < self.returned else np.zeros_like(self.retract)


class ContactMonitor:
    """Detection, probing, isolation and classification from (tau, q, q_dot) samples.

    thresholds (7,) [N m] on |r_j|; the observer's sample time is the monitor's. limits: the robot's
    rate limits, which its stops and back-offs keep (None: it stops within a sample). return_s [s]: the
    probe's move forward again before the free hold (0: none).
    """

    def __init__(self, observer: MomentumObserver, thresholds: np.ndarray, isolator: ContactIsolator,
                 scene: SceneKnowledge, limits: MotionLimits | None = None, return_s: float = 0.0) -> None:
        self.observer, self.isolator, self.scene, self.limits = observer, isolator, scene, limits
        self.return_s = return_s
        self.thresholds = np.asarray(thresholds, dtype=float)
        self._probe: _Probe | None = None
        self._armed = True
        self._qd = np.zeros(7)
        #: Threshold crossings whose probe found no contact.
        self.dropped = 0

    @property
    def residual(self) -> np.ndarray:
        return self.observer.residual

    @property
    def pending(self) -> bool:
        """A threshold was crossed and the probe is running: the robot follows :meth:`command`."""
        return self._probe is not None

    def command(self) -> np.ndarray:
        """The probe's joint velocity now [rad/s] (while :attr:`pending`)."""
        return self._probe.command() if self._probe is not None else np.zeros(7)

    def start(self, q: np.ndarray, qd: np.ndarray) -> None:
        self.observer.start(q, qd)
        self._probe, self._armed, self._qd = None, True, qd

    def observe(self, time_s: float, tau: np.ndarray, q: np.ndarray, qd: np.ndarray) -> Detection | None:
        """One sample at robot time ``time_s`` [s]: tau [N m] measured over it, (q, q_dot) at its end;
        a detection when a probe has ended in one."""
        r = self.observer.update(tau, q, qd)
        return self.step(time_s, bool(np.any(np.abs(r) > self.thresholds)), q, qd)

    def step(self, time_s: float, above: bool, q: np.ndarray, qd: np.ndarray) -> Detection | None:
        """:meth:`observe` after the observer's update: ``above``, some |r_j| exceeds its threshold."""
        probe = self._probe
        if probe is None:
            if self._armed and above:
                self._probe = _Probe(time_s, np.asarray(self._qd, dtype=float), self.observer.dt, self.limits,
                                     self.return_s)
            self._armed = self._armed or not above
            self._qd = qd
            return None
        probe.elapsed += probe.dt
        probe.record(q, self.observer.residual)
        if not probe.done:
            return None
        self._probe, self._armed = None, False
        q_contact = probe.q_contact
        contact = np.mean(probe.held, axis=0) - np.mean(probe.free, axis=0)
        if not np.any(np.abs(contact) > self.thresholds):
            self.dropped += 1
            return None
        isolation = self.isolator.isolate(q_contact, contact)
        return Detection(probe.time_s, isolation, self.scene.classify(q_contact, isolation, contact), contact,
                         q_contact)
