"""Touch detection between the robot and the hidden ball.

Three detectors with one interface: each watches every physics step of its
:class:`~wbloc.sim.world.World` (it registers itself as a step observer) and
:meth:`check` returns the *first* touch seen since it was made or
:meth:`reset`, or None.

- :class:`ContactDetector`: ground truth, PyBullet's contact points between
  robot and ball (it also records the normal force on the ball).
- :class:`ProprioceptiveDetector`: what a real Panda senses and computes: its
  joint sensors (:class:`~wbloc.sim.sensors.JointSensors`) feed the robot's own
  contact pipeline (:class:`~wbloc.sensing.ContactMonitor`: momentum observer,
  isolation, classification); the simulator is read only to score it.
- :class:`TorqueDetector`: the earlier joint-torque residual against the
  simulation's own model, its touch located from the simulator's contact list
  (kept to reproduce earlier results).
"""

from __future__ import annotations

from collections import deque
from typing import Literal, NamedTuple, Sequence

import numba
import numpy as np

from wbloc.robots.chain import chain_torques
from wbloc.robots.panda import Panda
from wbloc.sensing import ContactMonitor, Detection
from wbloc.sim.sensors import JointSensors, sense_and_observe
from wbloc.sim.world import Contact, World

_N_ARM = 7

#: Residual samples a ProprioceptiveDetector keeps (1.5 s at 240 Hz): enough to show a touch and its probe.
TRACE_SAMPLES = 360

#: What the simulator says the robot touched at a detection.
TruthKind = Literal["ball", "environment", "none"]


class Touch(NamedTuple):
    """A detected touch.

    time_s: robot time of the physics step that showed it [s].
    link:   URDF name of the robot link touching (``panda_link6``, ``panda_hand``...),
            None if not known.
    body:   paper link number 1..7 holding that link (0 = the base), None if not known.
    point:  (3,) contact point on the robot in the world [m], None if not known.
    normal: (3,) unit contact normal in the world, from the other body towards
            the robot, None if not known.
    on_ball: whether the ball was among the bodies in contact.
    """

    time_s: float
    link: str | None
    body: int | None
    point: np.ndarray | None
    normal: np.ndarray | None
    on_ball: bool


def _touching(points: Sequence[Contact]) -> list[Contact]:
    """Contact points of real contact: PyBullet also reports points up to its 1 mm margin early."""
    return [p for p in points if p.touching]


def _touch_at(world: World, time_s: float, points: list[Contact], on_ball: bool) -> Touch:
    """The touch at the deepest of ``points`` (robot as body A)."""
    deepest = min(points, key=lambda p: p.distance)
    return Touch(
        time_s=time_s,
        link=world.link_names[deepest.link_a],
        body=Panda.body_of(deepest.link_a),
        point=np.array(deepest.position_on_a),
        normal=np.array(deepest.normal_on_b),
        on_ball=on_ball,
    )


class ContactDetector:
    """Ground truth: a touch when PyBullet has a robot-ball contact point with
    distance <= 0 or a normal force > 0, checked after every physics step.

    :attr:`force` is the total normal force on the ball at the last step [N] and :attr:`touching`
    whether they were in contact; :meth:`force_at` and :meth:`peak_force` read the history of the
    steps in contact.
    """

    #: Never takes over the robot's commands (see ProprioceptiveDetector.pending).
    pending = False

    def __init__(self, world: World, ball_id: int) -> None:
        self.world = world
        self.ball_id = ball_id
        self._contacts = world.contacts
        self._touch: Touch | None = None
        self.force = 0.0
        self.touching = False
        self._forces: list[tuple[float, float]] = []  # (time [s], normal force [N]) of the steps in contact
        world.add_observer(self)

    def reset(self) -> None:
        """Forget the touch seen so far."""
        self._touch = None

    def before_step(self) -> None:
        """Nothing to record before a step."""

    def after_step(self) -> None:
        points = _touching(self._contacts(self.world.robot_id, self.ball_id))
        self.force = sum(p.normal_force for p in points) if points else 0.0
        self.touching = bool(points)
        if points:
            self._forces.append((self.world.time_s, self.force))
            if self._touch is None:
                self._touch = _touch_at(self.world, self.world.time_s, points, True)

    def truth_kind(self) -> TruthKind:
        """What the robot touched at the last detection, by the simulator: this detector's are the ball."""
        return "ball"

    def force_at(self, time_s: float) -> float:
        """The normal force on the ball at the step of robot time ``time_s`` [N] (0 if not in contact)."""
        return next((f for t, f in self._forces if abs(t - time_s) < 1e-9), 0.0)

    def peak_force(self, time_s: float) -> float:
        """The largest normal force on the ball [N] over the contact episode (consecutive steps in contact)
        of robot time ``time_s`` [s], or the last one before it: through the stop and up to the release."""
        gap = 1.5 * self.world.dt_physics
        peak, last = 0.0, -np.inf
        for t, f in self._forces:
            if t > time_s + 1e-9 and t - last > gap:
                break  # a later episode
            peak = f if t - last > gap else max(peak, f)
            last = t
        return peak

    def _current(self) -> Touch | None:
        points = _touching(self._contacts(self.world.robot_id, self.ball_id))
        return _touch_at(self.world, self.world.time_s, points, True) if points else None

    def check(self, fresh: bool = False) -> Touch | None:
        """The first touch so far, or None.

        fresh: also look at the current configuration after running collision
        detection, for kinematic mode (after a teleport, contact points are
        stale until the next physics step or ``performCollisionDetection``).
        """
        if self._touch is None and fresh:
            self.world.detect_collisions()
            self._touch = self._current()
        return self._touch


@numba.njit(cache=True, nogil=True)
def _step_residual(q, qd, qd_next, tau, dt, thresholds, residual, peak, base, origins, axes, gravity, masses, coms,
                   inertias):
    """residual = tau - ID(q, qd, (qd_next - qd) / dt), peak = max(peak, |residual|); whether any
    |residual_j| > thresholds_j. The model arguments are Panda.dynamics'."""
    n = thresholds.size
    qdd = np.empty(n)
    for j in range(n):
        qdd[j] = (qd_next[j] - qd[j]) / dt
    chain_torques(q, qd, qdd, base, origins, axes, gravity, masses, coms, inertias, residual)
    hit = False
    for j in range(n):
        residual[j] = tau[j] - residual[j]
        peak[j] = max(peak[j], abs(residual[j]))
        hit = hit or abs(residual[j]) > thresholds[j]
    return hit


class TorqueDetector:
    """Joint-torque residual r = tau_measured - ID(q, q_dot, q_ddot) against the rigid-body
    model, flagged when |r_j| > threshold_j for any arm joint j.

    The model is evaluated at the state from *before* each physics step, with
    the acceleration the step produced, (q_dot_after - q_dot_before) / dt, and
    tau_measured is the motor torque applied during the step plus Gaussian
    sensor noise of std ``noise_std`` [N m] drawn from ``rng``. In free motion
    r is then only integration round-off (the semi-implicit Euler step is
    inverted exactly); any external force shows up in the very step it acts.
    ID is the simulated model's :meth:`~wbloc.robots.Panda.inverse_dynamics`
    (compiled, with the masses and inertias PyBullet simulates), equal to PyBullet's
    ``calculateInverseDynamics`` to 1e-13 N m and several times cheaper.
    Needs dynamic simulation: the arm under velocity control, physics stepped.

    Torques do not say where the robot was touched. The ``link``, ``point`` and
    ``normal`` of the reported touch are *attribution from simulation*: the
    deepest contact point of the robot at that step (with the ball if it is in
    contact, else with any other body), or None if PyBullet shows no contact.
    """

    pending = False

    def __init__(
        self,
        world: World,
        thresholds: Sequence[float] | np.ndarray,
        noise_std: float = 0.0,
        rng: np.random.Generator | None = None,
        ball_id: int | None = None,
    ) -> None:
        self.thresholds = np.broadcast_to(np.asarray(thresholds, dtype=float), (_N_ARM,)).copy()
        if np.any(self.thresholds <= 0) or noise_std < 0:
            raise ValueError("thresholds must be > 0 and noise_std >= 0")
        if noise_std > 0 and rng is None:
            raise ValueError("noise_std > 0 needs an rng")
        self.world = world
        self.noise_std = noise_std
        self.rng = rng
        self.ball_id = ball_id
        self._residual = np.zeros(_N_ARM)
        self._peak = np.zeros(_N_ARM)
        self._model = world.panda.model.dynamics(world.gravity)
        self._robot = world.robot_id
        self._dt = world.dt_physics
        self._states = world.states  # cached: the state after a step is the next one's state before
        self._contacts = world.contacts
        self._prev: list[tuple] | None = None  # the joint states the previous lists come from
        self._q_prev: tuple[float, ...] = ()
        self._qd_prev: tuple[float, ...] = ()
        self._touch: Touch | None = None
        world.add_observer(self)

    @property
    def residual(self) -> np.ndarray:
        """(7,) residual at the last physics step [N m]."""
        return self._residual.copy()

    @property
    def peak(self) -> np.ndarray:
        """(7,) largest |residual| per joint until the first touch [N m]."""
        return self._peak.copy()

    def reset(self) -> None:
        """Forget the touch and the peak residual seen so far."""
        self._touch = None
        self._peak[:] = 0.0

    def before_step(self) -> None:
        # Usually the state the last step ended in (cached by the world); read anew after a teleport.
        if self._touch is None and (states := self._states()) is not self._prev:
            self._remember(states)

    def _remember(self, states: list[tuple]) -> tuple:
        """Keep ``states`` as the state before the next step; returns its columns (q, q_dot, wrench, tau)."""
        columns = tuple(zip(*states))
        self._prev, self._q_prev, self._qd_prev = states, columns[0], columns[1]
        return columns

    def after_step(self) -> None:
        if self._touch is not None:
            return
        q_prev, qd_prev = self._q_prev, self._qd_prev
        _, qd, _, tau = self._remember(self._states())
        if self.noise_std > 0:
            tau = tuple(t + e for t, e in zip(tau, self.rng.normal(0.0, self.noise_std, _N_ARM).tolist()))
        if _step_residual(q_prev, qd_prev, qd, tau, self._dt, self.thresholds, self._residual, self._peak,
                          *self._model):
            self._touch = self._attribute()

    def truth_kind(self) -> TruthKind:
        """What the robot touched at the last detection, by the simulator (this detector's attribution)."""
        touch = self._touch
        return "none" if touch is None or touch.point is None else "ball" if touch.on_ball else "environment"

    def _attribute(self) -> Touch:
        """The touch now, located from the simulation's contact points."""
        points = _touching(self._contacts(self._robot))
        on_ball = [p for p in points if p.body_b == self.ball_id]
        if on_ball or points:
            return _touch_at(self.world, self.world.time_s, on_ball or points, bool(on_ball))
        return Touch(self.world.time_s, None, None, None, None, False)

    def check(self) -> Touch | None:
        """The first touch so far, or None."""
        return self._touch


class ProprioceptiveDetector:
    """A real Panda's touch detection: its joint sensors feed the robot's contact pipeline every step.

    The robot stops (velocity 0) at the step a threshold is crossed, as a Panda's
    collision reflex does, then follows the monitor's touch-and-release probe.
    The reported touch is the robot's: link, point and normal isolated from the
    residual, ``on_ball`` its classification as the object (not the floor, not
    itself). Beside it, for scoring only, :attr:`truth` holds the simulator's
    contacts of the robot at the step of the detection (``ball_id``: the ball's
    body, to tell its contacts).
    """

    def __init__(self, world: World, sensors: JointSensors, monitor: ContactMonitor,
                 ball_id: int | None = None) -> None:
        self.world, self.sensors, self.monitor, self.ball_id = world, sensors, monitor, ball_id
        self._touch: Touch | None = None
        #: The robot's detection behind the last touch, and the simulator's contacts and configuration at the
        #: step of its threshold crossing.
        self.detection: Detection | None = None
        self.truth: list[Contact] = []
        self.truth_q: tuple[float, ...] = ()
        self._truth_now: list[Contact] = []
        self._truth_q_now: tuple[float, ...] = ()
        self._states = world.states
        self._thresholds = monitor.thresholds
        #: (time [s], r_1..r_7 [N m]) of the last TRACE_SAMPLES physics steps.
        self.trace: deque[tuple[float, ...]] = deque(maxlen=TRACE_SAMPLES)
        q, qd = self._columns()
        monitor.start(q, qd)
        world.add_observer(self)

    def _columns(self) -> tuple[tuple, tuple]:
        columns = tuple(zip(*self._states()))
        self._tau = columns[3]
        return columns[0], columns[1]

    @property
    def residual(self) -> np.ndarray:
        """(7,) the observer's estimate of the external joint torques now [N m]."""
        return self.monitor.residual.copy()

    @property
    def pending(self) -> bool:
        """A threshold is crossed and the probe runs: the robot's commands are the probe's."""
        return self.monitor.pending

    @property
    def dropped(self) -> int:
        """Threshold crossings whose probe found no contact held."""
        return self.monitor.dropped

    def reset(self) -> None:
        """Forget the touch seen so far (the monitor re-arms itself once the residual falls)."""
        self._touch = None

    def truth_kind(self) -> TruthKind:
        """What the robot touched at the last detection, by the simulator: scoring only."""
        if not self.truth:
            return "none"
        return "ball" if any(c.body_b == self.ball_id for c in self.truth) else "environment"

    def before_step(self) -> None:
        """Nothing to record before a step."""

    def after_step(self) -> None:
        q, qd = self._columns()
        s, observer = self.sensors, self.monitor.observer
        q_prev, qd_prev = observer.previous
        above = sense_and_observe(qd, self._tau, s.noise(), *s.kernel_arguments(), q_prev, qd_prev, self._thresholds,
                                  *observer.kernel_arguments())
        observer.previous = (q, qd)
        time_s = self.world.time_s
        self.trace.append((time_s, *observer.residual))
        was_pending = self.monitor.pending
        found = self.monitor.step(time_s, above, q, qd)
        if not was_pending and self.monitor.pending:  # the step of the detection
            self._truth_now = _touching(self.world.contacts(self.world.robot_id))
            self._truth_q_now = q
        if self.monitor.pending:
            self.world.command(self.monitor.command())  # the reflex, then the probe's motion
        elif was_pending:
            self.world.command(np.zeros(_N_ARM))  # hold until the next control tick
        if found is None or self._touch is not None:
            return
        iso = found.isolation
        self.detection, self.truth, self.truth_q = found, self._truth_now, self._truth_q_now
        self._touch = Touch(time_s=found.time_s, link=self.world.panda.model.link_name(iso.link), body=iso.link,
                            point=iso.point.copy(), normal=iso.normal.copy(), on_ball=found.kind == "object")

    def check(self) -> Touch | None:
        """The first touch so far, or None."""
        return self._touch


def other_collisions(world: World, ball_id: int, check_self: bool = True) -> list[str]:
    """What the robot touches now besides the ball: ``"floor"``, ``"self"`` (two
    non-adjacent bodies overlapping, :meth:`PandaBody.self_collision`, the costly part,
    skipped unless ``check_self``), or other bodies' names; each label at most
    once. Reads the last physics step's contacts."""
    found: list[str] = []
    for point in _touching(world.contacts(world.robot_id)):
        other = point.body_b
        if other in (ball_id, world.robot_id):
            continue
        label = "floor" if other == world.floor_id else world.obstacles.get(other) or world.body_name(other)
        if label not in found:
            found.append(label)
    if check_self and world.panda.self_collision():
        found.append("self")
    return found
