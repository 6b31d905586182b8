"""The PyBullet scene of a localization trial: floor, fixed-base Panda, known obstacles, hidden ball.

One :class:`World` owns one PyBullet client; nothing outside :mod:`wbloc.sim`
calls PyBullet. Robot time advances only through :meth:`World.step` (physics
steps) and :meth:`World.tick` (one control tick of ``control_dt``, made of a
whole number of physics steps whose mean length is exactly ``control_dt``).
Objects registered with :meth:`World.add_observer` are called around every
physics step; the touch detectors of :mod:`wbloc.sim.detectors` use this to
see every step. Contacts and distances are read as :class:`Contact` rows.
"""

from __future__ import annotations

from pathlib import Path
from typing import Literal, NamedTuple, Protocol, Sequence

import numpy as np
import pybullet_data

from wbloc.portable import dot, norm
from wbloc.robots.base import clamp_rates
from wbloc.robots.motion import MotionGenerator
from wbloc.robots.panda import Dynamics, Panda
from wbloc.shapes import Shape
from wbloc.sim.body import ARM_JOINTS, PandaBody
from wbloc.sim.client import ClientOwner, c_output_silenced, connect, pybullet
from wbloc.sim.render import Camera, render_scene

GRAVITY = 9.81  # [m/s^2]
#: A compliant ball looks this far [m] for the arm. No point of the arm is farther than ARM_REACH_M from
#: any joint axis, so it moves at most ARM_REACH_M x (the sum of the joints' speeds, commanded or measured,
#: with a margin): the gap found is used up step by step before the ball is looked for again.
SOFT_LOOKAHEAD_M = 0.1
ARM_REACH_M = 1.3
SPEED_MARGIN = 1.5
PLANE_URDF = Path(pybullet_data.getDataPath()) / "plane.urdf"


class Contact(NamedTuple):
    """A row of PyBullet's contact or closest-point queries, robot-side body A.

    position_on_a, position_on_b (3,) [m] in the world; normal_on_b (3,): the unit contact
    normal, from B towards A; distance [m] (negative: penetration); normal_force [N] (0 for a
    closest-point query); friction_* the two lateral friction forces [N] and their directions.
    """

    flag: int
    body_a: int
    body_b: int
    link_a: int
    link_b: int
    position_on_a: tuple[float, float, float]
    position_on_b: tuple[float, float, float]
    normal_on_b: tuple[float, float, float]
    distance: float
    normal_force: float
    friction_1: float
    friction_dir_1: tuple[float, float, float]
    friction_2: float
    friction_dir_2: tuple[float, float, float]

    @property
    def touching(self) -> bool:
        """Real contact: PyBullet also reports points up to its 1 mm margin before it."""
        return self.distance <= 0.0 or self.normal_force > 0.0


#: Tangential over normal stiffness of the compliant ball's stick: Mindlin's 2 (1 - nu) / (2 - nu) for
#: rubber (Poisson's ratio nu = 0.5; R. D. Mindlin, "Compliance of elastic bodies in contact", J. Appl.
#: Mech. 16, 1949).
TANGENTIAL_STIFFNESS_RATIO = 2.0 / 3.0


class _SoftBody:
    """A static body (a ball, an object) whose contact with the robot is a spring-damper (stiffness [N/m],
    damping [N s/m]) with Coulomb friction (coefficient ``friction``, 0: none): the robot meets it through the forces
    :meth:`World._soft_contacts` applies, not through PyBullet's rigid contacts; ``contacts`` are the
    rows of the last step, ``depths`` its penetration per robot link, ``slips`` the stretch of each
    link's tangential spring [m]."""

    def __init__(self, body_id: int, stiffness: float, damping: float, friction: float = 0.0) -> None:
        self.body_id, self.stiffness, self.damping, self.friction = body_id, stiffness, damping, friction
        self.depths: dict[int, float] = {}
        self.slips: dict[int, np.ndarray] = {}
        self.contacts: list[Contact] = []
        #: What is left of the gap between the arm and the ball [m] (with the arm not teleported since: the key).
        self.gap, self.gap_key = 0.0, (-1, -1)


class StepObserver(Protocol):
    """Something called around every physics step."""

    def before_step(self) -> None: ...

    def after_step(self) -> None: ...


class World(ClientOwner):
    """Floor, fixed-base Panda and balls in one PyBullet client, with gravity.

    physics_hz: physics rate [Hz]; control_dt: control tick [s] used by
    :meth:`command` (joint-limit look-ahead) and :meth:`tick`.
    base_position: world position of ``panda_link0`` [m]; the floor is the
    plane z = base_position[2]. dynamics: the Panda's inertials
    (:data:`wbloc.robots.panda.Dynamics`); self_collision: the Panda's links
    collide with each other (:class:`PandaBody`); rate_limits: ``panda``, a
    :class:`~wbloc.robots.motion.MotionGenerator` keeps the servo's commands within
    the Panda's rate limits at every physics step; ``none``, :meth:`command` goes to
    the servo as given.
    """

    def __init__(
        self,
        physics_hz: float = 240.0,
        gui: bool = False,
        base_position: Sequence[float] = (0.0, 0.0, 0.0),
        control_dt: float = 0.02,
        dynamics: Dynamics = "identified",
        self_collision: bool = False,
        rate_limits: Literal["panda", "none"] = "none",
    ) -> None:
        if physics_hz <= 0 or control_dt <= 0:
            raise ValueError("physics_hz and control_dt must be > 0")
        self.client = connect(gui)
        self._closed = False
        self.dt_physics = 1.0 / physics_hz
        self.control_dt = control_dt
        #: (3,) gravity [m/s^2] in the world frame.
        self.gravity = np.array([0.0, 0.0, -GRAVITY])
        self.client.setGravity(*self.gravity.tolist())
        self.client.setTimeStep(self.dt_physics)
        # The direct LCP solver: exact velocity tracking where the default iterative one
        # is off by ~1e-3 rad/s, and half the cost per step (it prints on connect).
        with c_output_silenced():
            self.client.setPhysicsEngineParameter(constraintSolverType=pybullet.CONSTRAINT_SOLVER_LCP_DANTZIG)
        self.floor_id = self.client.loadURDF(
            str(PLANE_URDF), basePosition=list(base_position), useFixedBase=True
        )
        #: The simulated Panda; ``panda.model`` has the dynamics PyBullet simulates.
        self.panda = PandaBody(Panda(base_position, dynamics=dynamics), self.client, self_collision)
        self.robot_id = self.panda.body_id
        n_links = self.client.getNumJoints(self.robot_id)
        #: URDF link name of each PyBullet link index of the robot, -1 (the base) last.
        self.link_names = [self.client.getJointInfo(self.robot_id, j)[12].decode() for j in range(n_links)]
        self.link_names.append(self.client.getBodyInfo(self.robot_id)[0].decode())
        # PyBullet damps every multibody link's velocity (0.04 by default), a drag that
        # inverse dynamics does not model: about 0.1 N m of residual at 1.5 rad/s.
        for index in range(-1, n_links):
            self.client.changeDynamics(self.robot_id, index, linearDamping=0.0, angularDamping=0.0)
        #: The known obstacles' body ids and names (:meth:`add_obstacle`).
        self.obstacles: dict[int, str] = {}
        self._observers: list[StepObserver] = []
        self._held: list[tuple[int, list[float]]] = []  # (ball id, upward force [N])
        self._soft: list[_SoftBody] = []
        self._steps = 0
        self._ticks = 0
        self._teleports = 0
        self._command_speed = 0.0  # the sum of the commanded joint speeds [rad/s]
        self._states: list[tuple] = []
        self._states_key: tuple[int, int, int] | None = None
        self._kinematic_s = 0.0  # [s] of robot time spent in kinematic ticks
        self.limits = self.panda.model.limits
        self._forces = self.panda.model.effort_limits.tolist()
        #: The servo's motion generator, None without rate limits.
        self.generator = None if rate_limits == "none" else \
            MotionGenerator(self.panda.model.motion_limits, self.dt_physics, self.limits.lower, self.limits.upper)
        # Bound client methods: BulletClient builds a new partial on every attribute access.
        self._step_simulation = self.client.stepSimulation
        self._apply_force = self.client.applyExternalForce
        self._base_pose = self.client.getBasePositionAndOrientation
        self._get_joint_states = self.client.getJointStates
        self._motor_array = self.client.setJointMotorControlArray
        self._contacts = self.client.getContactPoints
        self._closest = self.client.getClosestPoints
        self._rest()

    # ----------------------------------------------------------------- lifetime
    def close(self) -> None:
        """Disconnect the client (idempotent)."""
        if not self._closed:
            self.client.disconnect()
            self._closed = True

    # -------------------------------------------------------------------- time
    @property
    def time_s(self) -> float:
        """Robot time [s]: physics steps taken times their length, plus kinematic ticks."""
        return self._steps * self.dt_physics + self._kinematic_s

    def _steps_in_tick(self, tick: int) -> int:
        """Physics steps making up control tick ``tick`` (0-based), so that ticks average ``control_dt``."""
        per_tick = self.control_dt / self.dt_physics
        return round((tick + 1) * per_tick) - round(tick * per_tick)

    def add_observer(self, observer: StepObserver) -> None:
        """Call ``observer.before_step()`` and ``.after_step()`` around every physics step."""
        self._observers.append(observer)

    def remove_observer(self, observer: StepObserver) -> None:
        """Stop calling ``observer``."""
        self._observers.remove(observer)

    def step(self, n: int = 1) -> None:
        """Advance ``n`` physics steps, holding dynamic balls and calling the observers; with a motion
        generator, the servo's command of each step is the generator's next one."""
        observers, held, generator = self._observers, self._held, self.generator
        apply_force, base_pose = self._apply_force, self._base_pose
        for _ in range(n):
            for observer in observers:
                observer.before_step()
            if generator is not None and generator.advance():
                self._send(generator.velocity)
            for body_id, force in held:
                # Forces are cleared after every step: reapply, in the world frame at the centre.
                apply_force(body_id, -1, force, base_pose(body_id)[0], pybullet.WORLD_FRAME)
            for ball in self._soft:
                self._soft_contacts(ball)
            self._step_simulation()
            self._steps += 1
            for observer in observers:
                observer.after_step()

    def tick(self) -> int:
        """Advance one control tick (about ``control_dt``); returns the number of physics steps taken.

        With a non-integer ratio control_dt / dt_physics the ticks alternate
        between the two nearest whole numbers of steps (4.8 -> 5, 5, 5, 5, 4),
        so robot time after k ticks is k * control_dt to within half a step.
        """
        n = self._steps_in_tick(self._ticks)
        self.step(n)
        self._ticks += 1
        return n

    def kinematic_tick(self, q: np.ndarray) -> None:
        """Kinematic mode: teleport the arm to ``q`` and advance robot time by
        ``control_dt`` without physics (check contacts with a fresh collision pass)."""
        self.reset_arm(q)
        self._kinematic_s += self.control_dt

    def states(self) -> list[tuple]:
        """``getJointStates`` of the 7 arm joints (the only DoF) now, read at most once per physics step.

        Rows are (position, velocity, reaction wrench, applied motor torque).
        Read again after any physics step or teleport of the arm through
        :meth:`reset_arm` or ``Panda.set_configuration`` (a teleport by raw
        PyBullet calls is not seen).
        """
        key = (self._steps, self._teleports, self.panda.teleports)
        if key != self._states_key:
            self._states = self._get_joint_states(self.robot_id, ARM_JOINTS)
            self._states_key = key
        return self._states

    # ------------------------------------------------------------------- balls
    def add_ball(self, position: Sequence[float], radius: float, mass: float, dynamic: bool,
                 stiffness: float | None = None, damping: float | None = None, friction: float = 0.0) -> int:
        """Add a sphere of ``radius`` [m] centred at ``position`` [m]; returns its body id.

        Static: a mass-0 (immovable) body. Dynamic: a body of ``mass`` [kg] under
        an upward external force m g reapplied before every physics step, so it
        floats in place until touched; after a touch it moves freely (weightless,
        with PyBullet's default damping). ``stiffness`` [N/m] and ``damping``
        [N s/m]: a compliant contact (PyBullet's soft contact) instead of a rigid one, with Coulomb
        ``friction`` (its coefficient; 0: frictionless).
        """
        if radius <= 0 or (dynamic and mass <= 0):
            raise ValueError("need radius > 0, and mass > 0 for a dynamic ball")
        shape = self.client.createCollisionShape(pybullet.GEOM_SPHERE, radius=radius)
        visual = self.client.createVisualShape(pybullet.GEOM_SPHERE, radius=radius, rgbaColor=[0.8, 0.9, 0.2, 1])
        body_mass = mass if dynamic else 0.0
        body_id = self.client.createMultiBody(
            baseMass=body_mass, baseCollisionShapeIndex=shape, baseVisualShapeIndex=visual,
            basePosition=list(position),
        )
        if dynamic:
            self._held.append((body_id, [0.0, 0.0, body_mass * GRAVITY]))
        if stiffness is not None:
            if dynamic:
                raise ValueError("a compliant ball is a static one (dynamic balls collide rigidly)")
            self.make_compliant(body_id, stiffness, damping or 0.0, friction)
        return body_id

    def make_compliant(self, body_id: int, stiffness: float, damping: float, friction: float = 0.0) -> None:
        """Make the robot meet static body ``body_id`` through a spring-damper contact of ``stiffness`` [N/m]
        and ``damping`` [N s/m] with Coulomb ``friction`` (:meth:`_soft_contacts`), not PyBullet's rigid one."""
        for link in range(-1, len(self.link_names) - 1):  # the robot meets it through _soft_contacts only
            self.client.setCollisionFilterPair(self.robot_id, body_id, link, -1, 0)
        self._soft.append(_SoftBody(body_id, float(stiffness), float(damping), float(friction)))

    def add_obstacle(self, shape: Shape) -> int:
        """Add a known obstacle (:meth:`add_solid`); its body id is kept in :attr:`obstacles` with the shape's
        name."""
        body_id = self.add_solid(shape, (0.55, 0.45, 0.35, 1.0))
        self.obstacles[body_id] = shape.name
        return body_id

    def add_solid(self, shape: Shape, colour: Sequence[float] = (0.8, 0.9, 0.2, 1.0), hull: bool = False) -> int:
        """Add an immovable (mass-0) body of ``shape``'s solid at its pose; returns its body id. A mesh: its
        triangles as they are, concave included, which PyBullet allows a static body (but two such bodies never
        meet: PyBullet finds no contact between two concave meshes); with ``hull``, its convex hull."""
        if shape.kind == "mesh":
            solid = shape.mesh_data
            geometry = dict(shapeType=pybullet.GEOM_MESH, vertices=solid.vertices.tolist(),
                            indices=solid.faces.ravel().tolist())
            collision = self.client.createCollisionShape(**geometry, flags=pybullet.GEOM_FORCE_CONCAVE_TRIMESH) \
                if not hull else self.client.createCollisionShape(pybullet.GEOM_MESH, vertices=geometry["vertices"])
            visual = self.client.createVisualShape(**geometry, rgbaColor=list(colour))
        else:
            if shape.kind == "box":
                geometry = dict(shapeType=pybullet.GEOM_BOX, halfExtents=shape.half_extents.tolist())
            elif shape.kind == "cylinder":
                geometry = dict(shapeType=pybullet.GEOM_CYLINDER, radius=shape.size[0], height=shape.size[1])
            else:
                geometry = dict(shapeType=pybullet.GEOM_SPHERE, radius=shape.size[0])
            collision = self.client.createCollisionShape(**geometry)
            visual = self.client.createVisualShape(
                **{("length" if k == "height" else k): v for k, v in geometry.items()}, rgbaColor=list(colour))
        body = self.client.createMultiBody(baseMass=0.0, baseCollisionShapeIndex=collision,
                                           baseVisualShapeIndex=visual, basePosition=list(shape.position),
                                           baseOrientation=self.client.getQuaternionFromEuler(list(shape.rpy)))
        if shape.kind == "mesh":  # a triangle mesh's default margin puts a convex link's contact 1 mm off its
            self.client.changeDynamics(body, -1, collisionMargin=0.0)  # faces (a box's is on them)
        return body

    def add_outline(self, lower: Sequence[float], upper: Sequence[float], width: float = 0.003) -> None:
        """Draw the edges of the box [lower, upper] as thin visual-only bars (no collision)."""
        lo, hi = np.asarray(lower, dtype=float), np.asarray(upper, dtype=float)
        centre, size = (lo + hi) / 2, hi - lo
        for axis in range(3):
            half = np.full(3, width / 2)
            half[axis] = size[axis] / 2
            visual = self.client.createVisualShape(pybullet.GEOM_BOX, halfExtents=half.tolist(),
                                                   rgbaColor=[0.85, 0.1, 0.1, 1])
            others = [a for a in range(3) if a != axis]
            for sa in (-1, 1):
                for sb in (-1, 1):
                    pos = centre.copy()
                    pos[others[0]] += sa * size[others[0]] / 2
                    pos[others[1]] += sb * size[others[1]] / 2
                    self.client.createMultiBody(baseMass=0, baseCollisionShapeIndex=-1,
                                                baseVisualShapeIndex=visual, basePosition=pos.tolist())

    def ball_position(self, body_id: int) -> np.ndarray:
        """(3,) world position of a ball's centre [m]."""
        return np.array(self.client.getBasePositionAndOrientation(body_id)[0])

    def move_body(self, body_id: int, position: Sequence[float]) -> None:
        """Teleport a body (a ball) to ``position`` [m], unrotated."""
        self.client.resetBasePositionAndOrientation(body_id, list(position), [0, 0, 0, 1])
        for ball in self._soft:
            if ball.body_id == body_id:
                ball.gap_key = (-1, -1)  # look for the arm again

    def remove_body(self, body_id: int) -> None:
        self.client.removeBody(body_id)

    def body_name(self, body_id: int) -> str:
        """The name a body was loaded with (the URDF's robot name, or the multibody's)."""
        return self.client.getBodyInfo(body_id)[1].decode()

    # ------------------------------------------------------------ geometry
    def contacts(self, body_a: int, body_b: int | None = None) -> list[Contact]:
        """The last physics step's contact points of ``body_a`` (with ``body_b``, or with anything),
        a compliant ball's included (robot as body A)."""
        rows = self._contacts(body_a) if body_b is None else self._contacts(body_a, body_b)
        out = [Contact._make(row) for row in rows] if rows else []
        if self._soft and body_a == self.robot_id:
            out += [c for ball in self._soft if body_b in (None, ball.body_id) for c in ball.contacts]
        return out

    def robot_touching(self) -> bool:
        """Whether the robot touches anything after the last physics step: a ball, the floor, itself."""
        return any(c.touching for c in self.contacts(self.robot_id))

    def _soft_contacts(self, ball: _SoftBody) -> None:
        """The compliant ball's push on the robot for the coming step: at each link's deepest point,
        F = k depth + d d(depth)/dt along the normal (never pulling), and with friction the tangential
        force of :meth:`_stick_slip`, applied at the robot's surface."""
        teleports = (self._teleports, self.panda.teleports)
        if teleports == ball.gap_key:
            measured = sum(abs(row[1]) for row in self.states())
            ball.gap -= ARM_REACH_M * SPEED_MARGIN * max(measured, self._command_speed) * self.dt_physics
            if ball.gap > 0.0:
                ball.depths, ball.contacts, ball.slips = {}, [], {}
                return
        deepest: dict[int, Contact] = {}
        gap = SOFT_LOOKAHEAD_M
        for row in self._closest(self.robot_id, ball.body_id, SOFT_LOOKAHEAD_M) or ():
            c = Contact._make(row)
            gap = min(gap, c.distance)
            if c.distance < 0.0 and (c.link_a not in deepest or c.distance < deepest[c.link_a].distance):
                deepest[c.link_a] = c
        ball.gap, ball.gap_key = gap, teleports
        contacts, depths = [], {}
        for link, c in deepest.items():
            depths[link] = depth = -c.distance
            rate = (depth - ball.depths.get(link, 0.0)) / self.dt_physics
            force = max(0.0, ball.stiffness * depth + ball.damping * rate)
            if ball.friction > 0.0:
                contacts.append(self._stick_slip(ball, link, c, force))
                continue
            if force > 0.0:
                n = c.normal_on_b  # from the ball towards the robot
                self._apply_force(self.robot_id, link, [force * n[0], force * n[1], force * n[2]],
                                  c.position_on_a, pybullet.WORLD_FRAME)
            contacts.append(c._replace(normal_force=force))
        ball.depths = depths
        ball.contacts = contacts
        if ball.friction > 0.0:
            ball.slips = {link: slip for link, slip in ball.slips.items() if link in depths}

    def _stick_slip(self, ball: _SoftBody, link: int, c: Contact, normal_force: float) -> Contact:
        """Apply the ball's normal force and Coulomb friction on ``link`` at contact ``c``; its row.

        Friction is a tangential spring (stiffness TANGENTIAL_STIFFNESS_RATIO x the normal one) stretched
        by the robot's slip at the point, kept in the tangent plane and within the cone: F_t = -k_t s,
        |F_t| <= mu F_n, the spring slipping to the cone's edge beyond it (the spring-Coulomb contact of
        P. A. Cundall and O. D. L. Strack, Geotechnique 29(1), 1979): it sticks, holds a tangential force
        at rest, and slides against the slip."""
        n = np.array(c.normal_on_b)  # from the ball towards the robot
        point = np.array(c.position_on_a)
        slip = ball.slips.get(link, np.zeros(3))
        slip = slip - dot(slip, n) * n
        if normal_force > 0.0:
            state = self.client.getLinkState(self.robot_id, link, computeLinkVelocity=1)
            velocity = np.array(state[6]) + np.cross(state[7], point - np.array(state[0]))
            slip = slip + (velocity - dot(velocity, n) * n) * self.dt_physics
            stiffness = TANGENTIAL_STIFFNESS_RATIO * ball.stiffness
            bound = ball.friction * normal_force
            if stiffness * norm(slip) > bound:
                slip *= bound / (stiffness * norm(slip))
            tangential = -stiffness * slip
        else:
            slip, tangential = np.zeros(3), np.zeros(3)
        ball.slips[link] = slip
        magnitude = norm(tangential)
        if normal_force > 0.0:
            self._apply_force(self.robot_id, link, (normal_force * n + tangential).tolist(), c.position_on_a,
                              pybullet.WORLD_FRAME)
        direction = tuple(float(v) for v in tangential / magnitude) if magnitude > 0.0 else c.friction_dir_1
        return c._replace(normal_force=normal_force, friction_1=magnitude, friction_dir_1=direction)

    def closest(self, body_a: int, body_b: int, max_distance: float) -> list[Contact]:
        """Points of the two bodies closer than ``max_distance`` [m] now (a fresh query, any pose)."""
        rows = self._closest(body_a, body_b, max_distance)
        return [Contact._make(row) for row in rows] if rows else []

    def render(self, camera: Camera) -> np.ndarray:
        """A headless picture (height, width, 3) of the scene from ``camera`` (:func:`render_scene`)."""
        return render_scene(self.client, camera)

    def detect_collisions(self) -> None:
        """Recompute contact points for the current poses (after a teleport they are stale)."""
        self.client.performCollisionDetection()

    # --------------------------------------------------------------------- arm
    def reset_arm(self, q: np.ndarray) -> None:
        """Teleport the arm to ``q`` (7,) [rad] at rest, motors holding still."""
        q = np.asarray(q, dtype=float)
        if q.shape != (len(ARM_JOINTS),):
            raise ValueError(f"q must have shape (7,), got {q.shape}")
        self.client.resetJointStatesMultiDof(
            self.robot_id, ARM_JOINTS, [[v] for v in q.tolist()], targetVelocities=[[0.0]] * len(ARM_JOINTS)
        )
        self._teleports += 1
        self._rest()

    def _rest(self) -> None:
        """Motors holding still (the generator at rest)."""
        if self.generator is not None:
            self.generator.reset()
            self._send(self.generator.velocity)
        self.command(np.zeros(len(ARM_JOINTS)))

    def _send(self, q_dot: np.ndarray) -> None:
        """The servo's velocity command [rad/s] within the effort limits."""
        self._motor_array(self.robot_id, ARM_JOINTS, pybullet.VELOCITY_CONTROL,
                          targetVelocities=q_dot.tolist(), forces=self._forces)

    def command(self, q_dot: np.ndarray) -> np.ndarray:
        """Drive the 7 arm joints at ``q_dot`` [rad/s] (VELOCITY_CONTROL within the effort limits).

        The command is first made safe: within the velocity limits and such that
        no joint crosses ``limits`` within the next control tick
        (:func:`wbloc.robots.base.clamp_rates`); returns what was sent. With a
        motion generator it is the generator's target (slow enough to brake before
        the limits), which the physics steps approach within the rate limits.
        """
        q_dot = np.asarray(q_dot, dtype=float)
        if q_dot.shape != (len(ARM_JOINTS),):
            raise ValueError(f"q_dot must have 7 entries, got {q_dot.shape}")
        q = np.array([s[0] for s in self.states()])
        horizon = self._steps_in_tick(self._ticks) * self.dt_physics
        lim = self.limits
        sent = clamp_rates(q, q_dot, horizon, lim.lower, lim.upper, lim.velocity, np.empty(len(ARM_JOINTS)))
        generator = self.generator
        if generator is not None:
            target = generator.aim(q, sent, horizon)
            # the commands of the coming steps lie between the present one and the target
            self._command_speed = float(np.maximum(np.abs(target), np.abs(generator.velocity)).sum())
            return target.copy()
        self._send(sent)
        self._command_speed = float(np.abs(sent).sum())
        return sent

    def joint_state(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(q [rad], q_dot [rad/s], tau [N m]) of the 7 arm joints; tau is the applied motor torque."""
        states = self.states()
        return (
            np.array([s[0] for s in states]),
            np.array([s[1] for s in states]),
            np.array([s[3] for s in states]),
        )
