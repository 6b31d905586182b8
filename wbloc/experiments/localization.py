"""A localization trial (paper §IV-B): the Panda explores under velocity control until a link touches the ball.

The policy sees only the robot's joint state; the ball's position and the
contact points are read by the detectors alone. Robot time advances by
control ticks of ``run.dt`` over physics at ``world.physics_hz``.
:class:`LocalizationTrial` builds the scene of one trial and :class:`Search`
holds what happens between ticks, so that a trial (:func:`explore`) and the
Gymnasium environment step the world the same way.
"""

from __future__ import annotations

import math
from dataclasses import replace
from types import TracebackType
from typing import Self

import numpy as np

from wbloc.errors import InfeasibleSetup
from wbloc.experiments import builders
from wbloc.experiments.records import LocalizationRecord
from wbloc.experiments.scenario import BeliefConfig, Scenario
from wbloc.experiments.seeds import Stream, start_rng, trial_seed, trial_stream
from wbloc.hedac import HeatField, Policy, PolicyFactory
from wbloc.hedac.grid import Box
from wbloc.portable import cos, distance, dot, matmul, norm, sin, solve_spd3
from wbloc.robots import Panda
from wbloc.sensing import ContactMonitor, MomentumObserver, perturbed
from wbloc.sensing.belief import Belief
from wbloc.sensing.pose import PoseBelief
from wbloc.sensing.clearance import CommandGuard, Guards, SelfClearance
from wbloc.shapes import Shape, matrix_rpy, quaternion_matrix, scene_distance
from wbloc.sim import ContactDetector, ProprioceptiveDetector, TorqueDetector, Touch, World, other_collisions
from wbloc.sim.render import Camera
from wbloc.sim.meter import MotionMeter
from wbloc.sim.sensors import JointSensors

#: Clearance between the ball and the robot's start configuration [m].
START_CLEARANCE = 0.01
#: Contacts with the floor and other bodies are looked up every this many ticks
#: (0.1 s at 50 Hz) and at every detection; self-collision, which costs about
#: 0.1 ms, every SELF_CHECK_EVERY ticks (a multiple of it).
OTHERS_CHECK_EVERY = 5
SELF_CHECK_EVERY = 10
#: Ball positions drawn before giving up.
MAX_BALL_TRIES = 1000
#: Start configurations drawn again, at most, while a fixed ball is in the way.
MAX_CLEAR_STARTS = 30
#: A resting object stands this far [m] above its support (PyBullet's contact would hold it otherwise).
SUPPORT_GAP_M = 0.001
#: Where a free-motion run hides the ball: out of the Panda's reach, never touched [m].
UNREACHABLE = (3.0, 3.0, 0.5)
#: Damping [m] of the probes' least squares; ticks between the belief's snapshots (figures).
PROBE_DAMPING = 0.02
SNAPSHOT_EVERY = 50
#: Probes: approach speed [m/s] (the transit's is ``belief.probe_speed_m_s``), a waypoint reached within [m] (the
#: back-off and the way round's corner: passed within ``belief.probe_pass_m``) or given up after [s], the angle
#: [deg] between successive touch directions, how far past the believed surface the approach aims [m].
PROBE_APPROACH = 0.08
PROBE_REACHED_M = 0.004
PROBE_LEG_S = 2.0
PROBE_GAIN = 10.0  # [1/s] toward the waypoint, within the leg's speed
PROBE_ACCEL = 2.0  # [m/s^2]
PROBE_ANGLE_DEG = 90.0
#: The angles from the last touch of the directions the ``information`` rule chooses among (8 around each).
INFORMATION_ANGLES_DEG = (45.0, 90.0)
#: Scores within this share of the best count as a tie (a direction and its opposite score alike): the
#: first, nearest the last touch, is taken; a belief with less variance than INFORMATION_FLOOR_M2 is
#: probed by the ``spread`` rule.
INFORMATION_TIE, INFORMATION_FLOOR_M2 = 1e-6, 1e-12
PROBE_PAST_M = 0.015
#: The share of the belief that must lie within ``probe_radius_m`` of its mean for it to be probed around.
PROBE_LEVEL = 0.5
#: The probes move the touched link's point nearest the believed ball when the isolated point lies farther
#: than the radius and this from the belief's mean [m] (on the contact manifold).
REANCHOR_M = 0.01
#: Information rule: a probe given up is not planned again within this angle of its direction until the next
#: touch (cosine).
BLOCKED_COS = math.cos(math.radians(30.0))
#: Probes around the centre the last touch alone implies, when the belief is more spread, before HEDAC explores.
SPREAD_PROBES = 3
#: Fresh draws of the particles about the belief, at most, per touch, while a belief small enough has too few
#: effective samples (between touches free space only lowers particles: more draws would replay every pose again).
REJUVENATIONS = 3

Detector = ContactDetector | TorqueDetector | ProprioceptiveDetector


def robot_model(scenario: Scenario, world: World, seed: int) -> Panda:
    """The robot's own model: the simulated Panda's, with the ``[sensing]`` errors drawn for trial ``seed``."""
    sensing = scenario.sensing
    return perturbed(world.panda.model, sensing.value("mass_error"), sensing.value("com_error_m"),
                     sensing.value("inertia_error"), trial_stream(seed, Stream.MODEL_ERROR))


def make_detector(world: World, scenario: Scenario, ball_id: int, seed: int, model: Panda,
                  clearance: SelfClearance | None = None) -> Detector:
    """The detector a scenario's ``[detector]`` table asks for, with the sensing of ``[sensing]``.

    ``seed``: the trial's, for the sensor noise and bias; ``model``: the robot's own model; ``clearance``:
    its links' distances, for a robot that may touch itself.
    """
    config, sensing = scenario.detector, scenario.sensing
    rng = trial_stream(seed, Stream.SENSOR_NOISE)
    if config.kind == "contact":
        return ContactDetector(world, ball_id)
    if config.kind == "torque":
        return TorqueDetector(world, config.threshold_values(), config.noise_std, rng, ball_id)
    bias = sensing.value("torque_bias_std") * rng.standard_normal(7)
    sensors = JointSensors(world, sensing.value("friction_viscous"), sensing.value("friction_coulomb"), bias,
                           sensing.value("torque_noise_std"), rng, sensing.presliding())
    limits = world.generator.limits if world.generator is not None else None  # the robot knows its own
    monitor = ContactMonitor(MomentumObserver(model, config.gain, world.dt_physics, world.gravity),
                             config.threshold_values(), builders.contact_isolator(model),
                             builders.scene_knowledge(model, clearance, scenario.obstacle_shapes(), config.floor_fit),
                             limits, config.probe_return_s)
    return ProprioceptiveDetector(world, sensors, monitor, ball_id)


def place_ball(world: World, scenario: Scenario, rng: np.random.Generator,
               max_tries: int = MAX_BALL_TRIES) -> np.ndarray:
    """The ball's centre: the scenario's, or uniform with the ball fully inside the cube, clear of the robot and
    of the known obstacles."""
    ball = scenario.ball
    if ball.position is not None:
        return np.array(ball.position)
    box, obstacles = scenario.target_box(), scenario.obstacle_shapes()
    lo, hi = np.array(box.lower) + ball.radius, np.array(box.upper) - ball.radius
    probe = world.add_ball(lo, ball.radius, 0.0, dynamic=False)
    try:
        for _ in range(max_tries):
            centre = rng.uniform(lo, hi)
            if obstacles and scene_distance(obstacles, centre)[0] < ball.radius + START_CLEARANCE:
                continue
            world.move_body(probe, centre.tolist())
            if not world.closest(world.robot_id, probe, START_CLEARANCE):
                return centre
    finally:
        world.remove_body(probe)
    clear_of = "the robot's start configuration" + (" and the known obstacles" if obstacles else "")
    raise InfeasibleSetup(f"no ball position clear of {clear_of} in {max_tries} draws (a smaller ball.radius, or a "
                          f"larger target box)", "ball.radius")


def place_object(world: World, scenario: Scenario, obstacles: tuple[int, ...], rng: np.random.Generator,
                 max_tries: int = MAX_BALL_TRIES) -> Shape:
    """The hidden object's solid (``[object]``) at the scenario's pose, or at one drawn in the target box: upright
    on its support with a uniform yaw (resting) or in a uniform orientation (free), clear of the robot's start
    and of the known ``obstacles`` (body ids) by START_CLEARANCE (a resting object: its support aside; a mesh:
    its convex hull)."""
    o, box = scenario.object, scenario.target_box()
    if o.position is not None:
        return scenario.object_solid(o.position, o.rpy)
    lower, upper = np.array(box.lower), np.array(box.upper)
    upright = scenario.object_solid((0.0, 0.0, 0.0), (0.0, 0.0, 0.0))
    if o.resting:
        across = float(np.hypot(*upright.half_extents[:2]))
        lower[:2] += across
        upper[:2] -= across
        support = box.lower[2] if o.support_z is None else o.support_z
        height = support + float(upright.half_extents[2]) + SUPPORT_GAP_M
    else:
        lower += upright.bounding_radius
        upper -= upright.bounding_radius
    lift = START_CLEARANCE + 2 * SUPPORT_GAP_M if o.resting else 0.0  # tested clear this high: its support aside
    probe = None
    try:
        for _ in range(max_tries):
            if o.resting:
                x, y = rng.uniform(lower[:2], upper[:2])
                yaw = float(rng.uniform(-np.pi, np.pi))
                solid = scenario.object_solid((float(x), float(y), height), (0.0, 0.0, yaw))
            else:
                position = tuple(float(v) for v in rng.uniform(lower, upper))
                solid = scenario.object_solid(position, matrix_rpy(quaternion_matrix(rng.standard_normal(4))))
            test = replace(solid, position=(solid.position[0], solid.position[1], solid.position[2] + lift))
            if probe is not None:
                world.remove_body(probe)
            probe = world.add_solid(test, hull=True)  # a mesh's hull: two concave meshes never meet
            if not world.closest(world.robot_id, probe, START_CLEARANCE) and \
                    not any(world.closest(probe, other, START_CLEARANCE) for other in obstacles):
                return solid
    finally:
        if probe is not None:
            world.remove_body(probe)
    raise InfeasibleSetup(f"no pose of the object clear of the robot's start configuration and the known obstacles "
                          f"in {max_tries} draws (a smaller object, or a larger target box)", "object")


class Probe:
    """The localization phase's motion: one point of a link (in the link's frame) moved through
    waypoints around the believed ball, then straight at its centre until a touch (or past the
    surface: the ball is not there, which free space records).

    Each tick's command is the damped least-squares joint velocity that moves the point toward
    its current waypoint at PROBE_GAIN times the distance, at most ``speed`` [m/s] (PROBE_APPROACH
    on the last leg), changing by at most PROBE_ACCEL. Waypoint k counts as reached within
    ``within[k]`` [m] (default: each within PROBE_REACHED_M; the last always is): one the
    point passes farther off is a corner it cuts without slowing down.
    """

    def __init__(self, link: int, local: np.ndarray, waypoints: list[np.ndarray], dt: float, speed: float,
                 within: list[float] | None = None) -> None:
        if within is not None and len(within) != len(waypoints):
            raise ValueError(f"one distance per waypoint: {len(within)} for {len(waypoints)}")
        self.link, self.local, self.waypoints, self.dt, self.speed = link, local, waypoints, dt, speed
        self._within = [PROBE_REACHED_M] * len(waypoints) if within is None else [*within[:-1], PROBE_REACHED_M]
        self._ticks = 0
        self._v = np.zeros(3)  # the point's commanded velocity at the last tick [m/s]
        #: Whether the point reached the last waypoint (not only its leg's time ran out).
        self.reached = False

    @property
    def done(self) -> bool:
        return not self.waypoints

    def command(self, model: Panda, q: np.ndarray) -> np.ndarray:
        states = model.link_states(q, [self.link], self.local[None])
        point, jp = states.point[0], states.jacobian[0][:3]
        offset = self.waypoints[0] - point
        self._ticks += 1
        if norm(offset) < self._within[0] or self._ticks * self.dt > PROBE_LEG_S:
            self.reached = norm(offset) < PROBE_REACHED_M
            self.waypoints.pop(0)
            self._within.pop(0)
            self._ticks = 0
            if self.done:
                return np.zeros(len(q))
            offset = self.waypoints[0] - point
        speed = PROBE_APPROACH if len(self.waypoints) == 1 else self.speed
        v = offset * min(speed / max(norm(offset), 1e-9), PROBE_GAIN)
        change = v - self._v  # within PROBE_ACCEL: a jump in speed would cross the detector's thresholds
        step = PROBE_ACCEL * self.dt
        if norm(change) > step:
            v = self._v + change * (step / norm(change))
        self._v = v
        return matmul(jp.T, solve_spd3(matmul(jp, jp.T) + PROBE_DAMPING**2 * np.eye(3), v))


def probe_directions(u0: np.ndarray, angle: float, count: int = 8) -> np.ndarray:
    """``count`` unit vectors at ``angle`` [rad] from ``u0`` (3,), evenly around it."""
    e1 = np.cross(u0, [1.0, 0.0, 0.0] if abs(u0[0]) < 0.9 else [0.0, 1.0, 0.0])
    e1 /= norm(e1)
    e2 = np.cross(u0, e1)
    phi = 2.0 * np.pi * np.arange(count) / count
    around = cos(phi)[:, None] * e1 + sin(phi)[:, None] * e2
    return math.cos(angle) * u0 + math.sin(angle) * around


def way_round(u0: np.ndarray, u1: np.ndarray) -> np.ndarray:
    """The unit direction a probe passes going round from ``u0`` to ``u1`` (their bisector; ``u1`` if opposite)."""
    middle = u0 + u1
    return middle / norm(middle) if norm(middle) > 1e-6 else u1


class BeliefTracker:
    """The robot's belief over a trial (:class:`wbloc.sensing.Belief` over a ball's centre, or
    :class:`~wbloc.sensing.pose.PoseBelief` over a resting object's pose) and what it drives.

    Every control tick the free space at the measured configuration; every touch
    on the ball; for a belief variant (``field`` given, ``localize``) the HEDAC
    target from the belief every ``update_every`` ticks until the first touch,
    then, until the belief localizes the ball (its ``claim_level`` credible
    radius within the tolerance, with ``min_effective`` effective samples: the
    particles drawn again, up to REJUVENATIONS times a touch, while short), probes
    (:class:`Probe`): the touched point backs off along the normal and comes at
    the believed centre from the direction the probe rule picks
    (:meth:`_plan`). A belief too spread to probe
    around (less than PROBE_LEVEL of it within ``probe_radius_m`` of its mean: a
    touch it takes for an outlier) is probed around the centre the last new
    touch alone implies (kept in the prior box), SPREAD_PROBES times (a probe
    given up counts); then HEDAC explores it, its target the belief, until a
    new touch.
    """

    def __init__(self, belief: Belief | PoseBelief, config: BeliefConfig, model: Panda, dt: float,
                 field: HeatField | None = None, localize: bool = False, workspace: Box | None = None) -> None:
        self.belief, self.config, self.model, self.dt = belief, config, model, dt
        self.field, self.localize, self.workspace = field, localize, workspace
        #: Per tick: the probability that the ball would have been touched by then, by the belief.
        self.predicted: list[float] = []
        #: (time [s], point (3,), normal (3,)) of every touch on the ball.
        self.touches: list[tuple[float, np.ndarray, np.ndarray]] = []
        #: Per touch: time [s], the 95 % credible radius after it [m], whether it was new evidence (1) or a
        #: repeat (0), and the unit direction from the belief's mean to the touched point (3,).
        self.history: list[tuple[float, ...]] = []
        self.localized_s: float | None = None
        self._probe: Probe | None = None
        self._last: tuple[int, np.ndarray] | None = None  # (link, point in its frame) of the last touch
        self._tried: list[np.ndarray] = []  # surface directions (from the believed centre) probed or touched
        self._blocked: list[np.ndarray] = []  # unit directions of probes given up since the last touch
        self._heading = np.zeros(3)  # the unit direction the probe under way comes in from
        self._ended = False  # the probe under way has reached its way's end (seen one tick)
        self._ticks = 0
        self._spread = False  # the belief is too spread to probe around its mean
        self._rejuvenations = 0  # draws about the belief since the last touch
        self._spread_probes = 0  # probes planned while spread since the last new evidence (given up ones too)
        self._implied = np.zeros(3)  # the centre the last new evidence alone implies (in the prior box)
        #: The belief's grid weights at a few moments before the first touch (time, weights), for figures.
        self.snapshots: list[tuple[float, np.ndarray]] = []

    def arrays(self) -> dict[str, np.ndarray]:
        """The belief's arrays for figures (see LocalizationRecord.belief)."""
        belief = self.belief
        out = {"touches": np.array([[t, *p, *n] for t, p, n in self.touches]).reshape(-1, 7),
               "history": np.array(self.history).reshape(-1, 6),
               "cells": belief.cells, "grid": np.array([[t, *w] for t, w in self.snapshots]).reshape(
                   -1, 1 + len(belief.cells))}
        out.update(belief.arrays())
        return out

    def after_tick(self, q: np.ndarray, time_s: float, in_contact: bool = False) -> None:
        """One control tick at the measured ``q``: free space (not while the detector holds a contact,
        when the ball may be pressed in deeper than a touch needs), the HEDAC target, the next probe."""
        belief = self.belief
        if not in_contact:
            belief.carve(q)
        if not self.touches:  # the prediction of the first touch: the chance a touch was noticed by now
            self.predicted.append(belief.mass_swept)
        self._ticks += 1
        if not belief.particles and (self._ticks % SNAPSHOT_EVERY == 0 or self._ticks == 1):
            self.snapshots.append((time_s, belief.weights.copy()))
        update = self._ticks % self.config.update_every == 0
        if self.field is not None and self.exploring and update:
            self.field.set_target(belief.occupancy())
        if self.localize and self.touches and not self.localized:
            if update and self._gauge():
                self.localized_s = time_s  # free space alone narrowed it down
            elif not self.exploring and (self._probe is None or self._probe.done) and self._close_probe():
                self._plan(q)

    def _close_probe(self) -> bool:
        """Whether the next probe is planned now: none is under way, or the one under way ended at its way's
        end and met nothing. On the contact manifold that counts a tick later (this tick's detection, if any,
        comes first): a new look if its point got there, else as a probe given up."""
        if self._probe is None or self.belief.manifold is None:
            return True
        if not self._ended:
            self._ended = True
            return False
        if self._probe.reached:
            self.belief.new_look()
        else:  # the point could not get there
            self._blocked.append(self._heading)
        return True

    def on_touch(self, touch: Touch, q: np.ndarray) -> bool:
        """A touch on the ball; whether the search ends here."""
        if not self.belief.particles:
            self.snapshots.append((touch.time_s, self.belief.weights.copy()))
        new = self.belief.touch(touch.point, touch.normal, q)
        if new:  # a repeat changes nothing: the same draws, the same directions given up
            self._rejuvenations = 0
            self._blocked.clear()
        self.touches.append((touch.time_s, touch.point.copy(), touch.normal.copy()))
        towards = touch.point - self.belief.mean
        self.history.append((touch.time_s, self.belief.credible_radius(), float(new),
                             *(towards / max(norm(towards), 1e-12))))
        if not self.localize:
            return True
        if self._gauge():
            self.localized_s = touch.time_s
            return True
        states = self.model.link_states(q, [touch.body], np.zeros((1, 3)))
        local = matmul(states.rotation[0].T, touch.point - states.origin[0])
        if norm(touch.point - self.belief.mean) > self.belief.outer + REANCHOR_M:  # the isolation is off
            nearest = self.belief.nearest_surface(q, touch.body)
            local = local if nearest is None else nearest
        self._last = (touch.body, local)
        if new:  # a repeat of earlier evidence goes on with the probes under way
            self._implied = self.belief.implied(touch.point, touch.normal)
            self._spread_probes = 0
        self._tried.append(touch.point - self._aim)
        self._plan(q)
        return False

    def _gauge(self) -> bool:
        """Whether the belief localizes the ball; if not, :attr:`_spread` records whether it is too spread
        to probe around its mean."""
        belief, config = self.belief, self.config
        localized = belief.credible_radius(config.claim_level)
        while self._rejuvenations < REJUVENATIONS:
            if localized > config.tolerance_m or belief.effective_samples >= config.min_effective:
                break
            belief.rejuvenate()
            self._rejuvenations += 1
            localized = belief.credible_radius(config.claim_level)
        if localized <= config.tolerance_m and belief.effective_samples >= config.min_effective:
            return True
        self._spread = belief.spread_radius(PROBE_LEVEL) > self.config.probe_radius_m
        return False

    @property
    def _aim(self) -> np.ndarray:
        """The centre the probes go around: the belief's mean, or on a spread belief the last new touch's."""
        return self._implied if self._spread else self.belief.mean

    @property
    def exploring(self) -> bool:
        """HEDAC drives: before the first touch, or on a spread belief once the last touch's centre was probed."""
        return not self.touches or (self._spread and self._spread_probes > SPREAD_PROBES)

    @property
    def localized(self) -> bool:
        return self.localized_s is not None

    @property
    def probe(self) -> Probe | None:
        """The probe under way, if any."""
        return self._probe

    def _plan(self, q: np.ndarray) -> None:
        """The next probe: from where the last touched point is, out and around the believed ball to the
        direction the probe rule picks (``spread``: of those PROBE_ANGLE_DEG from the last touch, the farthest
        from those tried; ``information``: of those INFORMATION_ANGLES_DEG from it, the one whose touch would
        lower the belief's variance most), then in at the centre."""
        if self._last is None:
            return
        if self._spread:
            self._spread_probes += 1
        if self.exploring:
            self._probe = None
            return
        link, local = self._last
        centre, radius = self._aim, self.belief.radius
        point = self.model.link_states(q, [link], local[None]).point[0]
        u0 = point - centre
        u0 = u0 / norm(u0) if norm(u0) > 1e-6 else np.array([0.0, 0.0, 1.0])
        tried = np.array([t / max(norm(t), 1e-9) for t in self._tried])
        stand = self.belief.outer + self.config.standoff_m
        informed = self.config.probe_rule == "information" and not self._spread and \
            self.belief.informative(INFORMATION_FLOOR_M2)
        angles = INFORMATION_ANGLES_DEG if informed else (PROBE_ANGLE_DEG,)
        reachable, open_ = [], []
        for u1 in np.concatenate([probe_directions(u0, np.radians(a)) for a in angles]):
            start = centre + stand * u1
            if self.workspace is not None and not (np.all(start >= self.workspace.lower)
                                                   and np.all(start <= self.workspace.upper)):
                continue
            if not (self.belief.admits(start) and self.belief.admits(centre + (stand + self.config.standoff_m) *
                                                                      way_round(u0, u1))):
                continue
            reachable.append(u1)
            # information rule: not near a probe given up (the spread rule moves on by itself: it was tried)
            open_.append(not informed or all(dot(u1, b) <= BLOCKED_COS for b in self._blocked))
        if any(open_):
            reachable = [u for u, o in zip(reachable, open_) if o]
        else:  # every direction given up: all of them again
            self._blocked.clear()
        # the expected fall of the belief's variance from a touch coming in along each direction; or the farthest
        # (in angle) from every direction tried
        scores = list(self.belief.probe_scores(centre, stand, reachable, self.belief.touch_scale,
                                               stand - radius + PROBE_PAST_M)) if informed \
            else [-np.max(matmul(tried, u1)) for u1 in reachable]
        best = None
        if reachable:
            top = max(scores)
            tie = INFORMATION_TIE * abs(top) if informed else 0.0
            best = reachable[next(k for k, v in enumerate(scores) if v >= top - tie)]
        if best is None:
            best = u0
        self._tried.append(best * radius)
        self._heading, self._ended = best, False
        waypoints = [centre + stand * u0, centre + (stand + self.config.standoff_m) * way_round(u0, best),
                     centre + stand * best,
                     centre + (radius - PROBE_PAST_M) * best]
        # the back-off and the way round's corner are passed within probe_pass_m; the approach starts where planned
        passed = max(self.config.probe_pass_m, PROBE_REACHED_M)
        self._probe = Probe(link, local, waypoints, self.dt, self.config.probe_speed_m_s,
                            [passed, passed, PROBE_REACHED_M, PROBE_REACHED_M])

    def on_other(self) -> None:
        """A detection that was not the ball (the floor, the robot itself), or a threshold crossed with
        no contact held: give up the probe under way, and directions near its own until the next touch."""
        if self._probe is not None:
            self._blocked.append(self._heading)
        self._probe = None

    def command(self, q: np.ndarray) -> np.ndarray | None:
        """The probe's joint velocity while the belief is being refined, else None (the policy drives)."""
        if self._probe is None or self._probe.done:
            return None
        return self._probe.command(self.model, q)


class Search:
    """One exploration between control ticks: command, physics, detection, bookkeeping.

    A detection not on the ball (floor, self) is re-armed, and a run of
    consecutive such ticks counts as one environment detection. The first
    detection on the ball ends the search (or, with a ``tracker`` that
    localizes, the touch that localizes the ball), as does the budget. What
    else the robot touches is sampled (OTHERS_CHECK_EVERY). With a ``clearance`` the
    robot's commands keep its links apart and away from the known obstacles (:mod:`wbloc.sensing.clearance`).
    """

    def __init__(self, world: World, detector: Detector, ball: int, budget_s: float,
                 tracker: BeliefTracker | None = None, clearance: CommandGuard | None = None) -> None:
        self.world, self.detector, self.ball, self.tracker = world, detector, ball, tracker
        self.clearance = clearance
        self.max_ticks = int(round(budget_s / world.control_dt))
        self.ticks = 0
        #: (7,) the measured joint positions now [rad].
        self.q = world.joint_state()[0]
        self.curve: list[float] = []
        self.path: list[np.ndarray] = [self.q]
        #: Detection events (a run of consecutive ticks counts once), scored against the simulator:
        #: with nothing touching the robot, taken for the environment by the robot, and taken for the
        #: object while the ball was not touched or for the environment while it was.
        self.false_alarms = self.environment_detections = self.misclassified = 0
        self.others: set[str] = set()
        self._in_false = False
        #: The detection on the ball that ended the search, if any; the first one on the ball.
        self.touch: Touch | None = None
        self.first_touch: Touch | None = None
        #: The detector's detection and the simulator's contacts and configuration at the first touch (scoring).
        self.first_detection = None
        self.first_truth: list = []
        self.first_truth_q: tuple[float, ...] = ()

    @property
    def done(self) -> bool:
        localized = self.tracker is not None and self.tracker.localized
        return self.touch is not None or localized or self.ticks >= self.max_ticks

    def advance(self, q_dot: np.ndarray, ergodicity: float | None = None) -> Touch | None:
        """One control tick at ``q_dot`` [rad/s]; returns the touch on the ball if it ended the search.

        ``ergodicity``: the policy's metric for the tick, kept in :attr:`curve`.
        """
        world, detector, tick, tracker = self.world, self.detector, self.ticks, self.tracker
        dropped = getattr(detector, "dropped", 0)
        if not detector.pending:  # else the detector's contact probe drives the robot
            override = tracker.command(self.q) if tracker is not None else None
            command = q_dot if override is None else override
            world.command(command if self.clearance is None else self.clearance.guard(self.q, command))
        world.tick()
        self.ticks += 1
        self.q = world.joint_state()[0]
        if ergodicity is not None:
            self.curve.append(ergodicity)
        self.path.append(self.q)
        if tracker is not None:
            tracker.after_tick(self.q, world.time_s, in_contact=detector.pending)
        touch = detector.check()
        if touch is not None or tick % OTHERS_CHECK_EVERY == 0:
            self.others.update(other_collisions(world, self.ball, check_self=tick % SELF_CHECK_EVERY == 0))
        if touch is not None and not self._in_false:
            truth = detector.truth_kind()
            self.false_alarms += truth == "none"
            self.misclassified += touch.on_ball != (truth == "ball")
            self.environment_detections += not touch.on_ball
        if touch is not None and touch.on_ball:
            if self.first_touch is None:
                self.first_touch = touch
                self.first_detection = getattr(detector, "detection", None)
                self.first_truth = list(getattr(detector, "truth", []))
                self.first_truth_q = getattr(detector, "truth_q", ())
            held = getattr(detector, "detection", None)  # the configuration the touch was isolated at
            if tracker is None or tracker.on_touch(touch, held.q if held is not None else self.q):
                self.touch = touch
                return touch
            detector.reset()
            self._in_false = False
            return None
        if touch is not None:
            detector.reset()
            if tracker is not None and not self._in_false:
                tracker.on_other()
        elif tracker is not None and getattr(detector, "dropped", 0) != dropped:
            tracker.on_other()  # a crossing with nothing held: something presses; probe afresh
        self._in_false = touch is not None
        return None


def explore(search: Search, policy: Policy) -> Touch | None:
    """Velocity-control ticks until the search is done: measure q, ask the policy, command, step, detect."""
    while not search.done:
        tick = policy.tick(search.q)
        search.advance(tick.q_dot, tick.ergodicity)
    return search.touch


class LocalizationTrial:
    """The scene of trial ``trial`` of a scenario's variant, ready to explore (a context manager).

    A world with the Panda at the trial's start configuration, the ball where
    the trial's seed puts it, the ground-truth contact detector and the
    scenario's detector, the variant's policy on the robot's model (or the one
    ``factory`` makes), and the :class:`Search` that steps them.
    ``free_motion``: the ball out of reach (:data:`UNREACHABLE`), for calibration; ``seed``: the
    trial's seed (default: trial ``trial``'s, :func:`~wbloc.experiments.seeds.trial_seed`);
    ``belief``: the search keeps the robot's belief (``search.tracker``) even where
    the scenario keeps none, without driving the robot and outside the record.
    """

    def __init__(self, scenario: Scenario, variant_name: str, trial: int,
                 factory: PolicyFactory | None = None, free_motion: bool = False, belief: bool = False,
                 seed: int | None = None) -> None:
        self.scenario, self.variant, self.trial = scenario, variant_name, trial
        self.seed = trial_seed(scenario.run.seed, trial) if seed is None else seed
        self._factory, self._free_motion, self._belief = factory, free_motion, belief
        w = scenario.world
        self.world = World(w.physics_hz, w.gui, scenario.robot.base, control_dt=scenario.run.dt,
                           dynamics=scenario.robot.dynamics, self_collision=scenario.robot.self_collision,
                           rate_limits=scenario.robot.limits)
        try:
            self._set_up()
        except BaseException:
            self.world.close()
            raise

    def _set_up(self) -> None:
        scenario, world = self.scenario, self.world
        #: The robot's own model: the simulated Panda's kinematics, its dynamics with the sensing errors.
        self.model = robot = robot_model(scenario, world, self.seed)
        self.policy = builders.make_policy(scenario, robot, self.variant, self.trial, self._factory, self.seed)
        obstacles = scenario.obstacle_shapes()
        blocked = tuple(world.add_obstacle(shape) for shape in obstacles)
        rng = start_rng(self.seed)

        def start() -> np.ndarray:
            return builders.initial_configuration(robot, scenario.start_box(), rng, world.panda, obstacles=blocked,
                                                  where=scenario.start_table)

        world.reset_arm(start())
        #: The hidden object's solid (``[object]``; None: the ball) and its centre.
        self.solid = None
        if scenario.object is not None and not self._free_motion:
            self.solid = place_object(world, scenario, blocked, trial_stream(self.seed, Stream.BALL))
            self.centre = np.array(self.solid.position)
            self.ball = world.add_solid(self.solid)
            if scenario.object.stiffness is not None:
                o = scenario.object
                world.make_compliant(self.ball, o.stiffness, o.damping, o.friction)
        else:
            self.centre = np.array(UNREACHABLE) if self._free_motion else \
                place_ball(world, scenario, trial_stream(self.seed, Stream.BALL))
            b = scenario.ball
            self.ball = world.add_ball(self.centre, b.radius, b.mass, b.dynamic, b.stiffness, b.damping, b.friction)
        redrawn = 0
        while world.closest(world.robot_id, self.ball, START_CLEARANCE):  # a fixed ball in the way
            if redrawn == MAX_CLEAR_STARTS:
                where = [round(float(v), 4) for v in self.centre]
                raise InfeasibleSetup(f"the ball at {where} is in the way of every one of {MAX_CLEAR_STARTS + 1} "
                                      f"start configurations drawn", "ball.position")
            world.reset_arm(start())
            redrawn += 1
        self.truth = ContactDetector(world, self.ball)
        clearance = builders.self_clearance(robot) if scenario.robot.self_collision else None
        self.meter = MotionMeter(world, world.panda.model.motion_limits, world.robot_touching)
        self.detector = self.truth if scenario.detector.kind == "contact" else \
            make_detector(world, scenario, self.ball, self.seed, robot, clearance)
        variant = scenario.variant(self.variant)
        tracks, tracker = scenario.tracks_belief(variant), None
        if tracks or self._belief:
            b = scenario.belief
            belief = builders.make_belief(scenario, robot, trial_stream(self.seed, Stream.BELIEF))
            localize = tracks and variant.target == "belief"
            field = getattr(self.policy, "field", None) if localize else None
            tracker = BeliefTracker(belief, b, robot, scenario.run.dt, field, localize,
                                    workspace=scenario.grid.grid().box)
            if field is not None:
                field.set_target(belief.occupancy())
        #: The belief the record reports, if the scenario keeps one for this variant.
        self.tracker = tracker if tracks else None
        guards: list[CommandGuard] = [clearance] if clearance is not None else []
        if obstacles:
            guards.append(builders.obstacle_clearance(robot, obstacles))
        guard = guards[0] if len(guards) == 1 else Guards(guards) if guards else None
        self.search = Search(world, self.detector, self.ball, scenario.world.budget_s, tracker, guard)

    def __enter__(self) -> Self:
        return self

    def __exit__(self, exc_type: type[BaseException] | None, exc: BaseException | None,
                 tb: TracebackType | None) -> None:
        self.world.close()

    def snapshot(self) -> np.ndarray:
        """A headless picture of the scene now, the target box outlined."""
        box = self.scenario.target_box()
        self.world.add_outline(box.lower, box.upper)
        return self.world.render(Camera(target=tuple(np.add(box.lower, box.upper) / 2), distance=1.35, yaw=50.0))

    def record(self, image: np.ndarray | None = None) -> LocalizationRecord:
        """The trial's record as the search left it: the robot's estimates beside the simulator's truth.

        The touch fields are the first touch's; a trial that keeps a belief adds the belief's fields, and a
        belief variant's ``estimate`` is the belief's mean.
        """
        search, scenario, tracker = self.search, self.scenario, self.tracker
        found, first_truth = search.first_touch, self.truth.check()
        time_s = float(found.time_s) if found else None
        located = found is not None and found.point is not None
        proprioceptive = isinstance(self.detector, ProprioceptiveDetector)
        radius = scenario.ball.radius
        # the centre lies one radius out from the contact point, along the normal away from the robot
        estimate = found.point + radius * found.normal if located and proprioceptive else \
            found.point - radius * found.normal if located else None
        if self.solid is not None:  # one touch implies no centre of an object (no belief over its pose yet)
            estimate = None
        belief = tracker.belief if tracker is not None else None
        localizing = tracker is not None and tracker.localize and tracker.touches
        if localizing:
            estimate = belief.mean
        pose = isinstance(belief, PoseBelief) and bool(tracker.touches)
        # an object's pose: its centre on the support (the 1 mm the simulator lifts it aside) and its yaw (scored
        # over the object's symmetry)
        error = None if estimate is None else distance(estimate[:2], self.centre[:2]) if pose else \
            distance(estimate, self.centre)
        truth = (self.centre, self.solid.rpy[2]) if isinstance(belief, PoseBelief) else (self.centre,)
        angle_error = belief.angle_error_deg(truth[-1]) if pose and localizing else None
        tolerance = scenario.belief.tolerance_m if self.solid is not None else scenario.ball.tolerance
        within = error is not None and error <= tolerance and (
            angle_error is None or angle_error <= scenario.belief.tolerance_deg)
        contact = self._true_contact() if found else None
        agents = getattr(self.policy, "agents", None)
        detection = search.first_detection
        fit = detection.isolation.fit if located and proprioceptive and detection is not None else None
        credible = None if tracker is None or not tracker.touches else \
            belief.position_radius() if pose else belief.credible_radius()
        return LocalizationRecord(
            variant=self.variant, trial=self.trial, seed=self.seed, found=found is not None, time_s=time_s,
            detector=scenario.detector.kind,
            link=found.link if located else None, body=found.body if located else None,
            contact_point=tuple(float(v) for v in found.point) if located else None,
            estimate=tuple(float(v) for v in estimate) if estimate is not None else None,
            estimate_error_m=error, ball_position=tuple(float(v) for v in self.centre),
            object_rpy=self.solid.rpy if self.solid is not None else None,
            true_touch_s=float(first_truth.time_s) if first_truth else None,
            detection_delay_s=(time_s - first_truth.time_s) if (found and first_truth) else None,
            other_collisions=tuple(sorted(search.others)),
            budget_s=scenario.world.budget_s, agents=len(agents) if agents is not None else 0,
            ergodic_final=float(search.curve[-1]) if search.curve else None,
            policy=scenario.variant(self.variant).policy,
            sensing=scenario.sensing.preset,
            true_link=contact.link if contact else None,
            link_correct=(contact.body == found.body) if (contact and located) else None,
            true_contact_point=tuple(float(v) for v in contact.point) if contact else None,
            contact_point_error_m=distance(found.point, contact.point) if (contact and located) else None,
            within_tolerance=within,
            force_at_detection_n=self.truth.force_at(time_s) if found else None,
            peak_force_n=self.truth.peak_force(time_s) if found else None,
            false_alarms=search.false_alarms, environment_detections=search.environment_detections,
            misclassified=search.misclassified, isolation_fit=fit, motion_s=search.ticks * scenario.run.dt,
            q_detection=tuple(float(v) for v in detection.q) if located and proprioceptive and detection else None,
            true_body=contact.body if contact else None,
            time_localized_s=tracker.localized_s if tracker is not None else None,
            touches=len(tracker.touches) if tracker is not None else int(found is not None),
            credible_radius_m=credible,
            truth_in_credible=belief.contains(*truth) if credible is not None else None,
            belief_mass_swept=belief.mass_swept if belief is not None else None,
            curve=np.array(search.curve), path=np.array(search.path), image=image,
            residual=np.array(self.detector.trace) if proprioceptive else None,
            predicted=np.array(tracker.predicted) if tracker is not None else None,
            belief=tracker.arrays() if tracker is not None else None,
            peak_acceleration_ratio=float(self.meter.peak[0]), peak_jerk_ratio=float(self.meter.peak[1]),
            peak_torque_rate_ratio=float(self.meter.peak[2]),
            stop_distance_m=self._stop_distance(contact) if contact is not None else None,
            truth_level=belief.truth_level(*truth) if credible is not None else None,
            effective_samples=belief.effective_samples if credible is not None else None,
            estimate_rpy=(0.0, 0.0, belief.yaw) if pose and localizing else None, angle_error_deg=angle_error,
            credible_angle_deg=belief.angle_radius_deg() if pose else None)

    def _stop_distance(self, truth: Touch) -> float | None:
        """How far [m] the touched point of the robot moved from the threshold crossing until the robot held
        still in contact (the configuration it isolated at); None without a momentum detection."""
        search, model = self.search, self.world.panda.model
        if not search.first_truth_q or search.first_detection is None or truth.body is None or truth.body < 1:
            return None
        at = model.link_states(np.array(search.first_truth_q), [truth.body], np.zeros((1, 3)))
        local = matmul(at.rotation[0].T, truth.point - at.origin[0])
        rest = model.link_states(search.first_detection.q, [truth.body], local[None]).point[0]
        return distance(rest, truth.point)

    def _true_contact(self) -> Touch | None:
        """The simulator's robot-ball contact at the detection (the deepest point), or None if there was none."""
        if isinstance(self.detector, ProprioceptiveDetector):
            on_ball = [c for c in self.search.first_truth if c.body_b == self.ball]
            if not on_ball:
                return None
            deepest = min(on_ball, key=lambda c: c.distance)
            return Touch(self.search.first_touch.time_s, self.world.link_names[deepest.link_a],
                         Panda.body_of(deepest.link_a), np.array(deepest.position_on_a),
                         np.array(deepest.normal_on_b), True)
        touch = self.search.first_touch
        return touch if touch is not None and touch.point is not None and touch.on_ball else None


def run_localization_trial(scenario: Scenario, variant_name: str, trial: int,
                           snapshot: bool = False) -> LocalizationRecord:
    """Explore until the detector reports a touch on the ball, or until ``world.budget_s``;
    ``snapshot``: render the scene at the end into the record's ``image``."""
    with LocalizationTrial(scenario, variant_name, trial) as t:
        explore(t.search, t.policy)
        return t.record(t.snapshot() if snapshot else None)
