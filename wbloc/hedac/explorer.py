"""The whole-body explorer: Algorithm 1 of the paper, one control tick at a time."""

from __future__ import annotations

import numpy as np

from wbloc.hedac import control
from wbloc.hedac._fast.agents import world_positions
from wbloc.hedac._fast.control import WEIGHTING, CommandGains, CommandLayout, RateLimits, agent_command
from wbloc.hedac.agents import Agents
from wbloc.hedac.field import HeatField
from wbloc.hedac.policy import ControlGains, PolicyContext, Tick
from wbloc.hedac.retreat import Retreat
from wbloc.robots.base import LinkStates, Robot

class Explorer:
    """Couples a robot, its virtual agents and a HEDAC field; :meth:`tick` returns q_dot.

    A tick is :meth:`cover` (eqs. 6-9, 1-5: the agents at q cover the field,
    which diffuses) then :meth:`command` (eqs. 10-19: the field at the agents
    gives q_dot) and :meth:`back_off` (the command, or a stall's retreat:
    :mod:`wbloc.hedac.retreat`); they are public so that an environment can
    cover for any policy and HEDAC can command from the same field.
    """

    def __init__(self, robot: Robot, agents: Agents, field: HeatField, gains: ControlGains, dt: float):
        if agents.dim != robot.dim or field.grid.dim != robot.dim:
            raise ValueError("robot, agents and field must share a dimension")
        self.robot, self.agents, self.field, self.gains, self.dt = robot, agents, field, gains, dt
        active_bodies = np.flatnonzero(agents.active)
        self._active_bodies = active_bodies
        self._act = agents.active[agents.owner]  # (N,) agent is active
        remap = np.full(len(agents.bodies), -1)
        remap[active_bodies] = np.arange(len(active_bodies))
        self._act_owner = remap[agents.owner[self._act]]  # active agent -> active body row
        self._links, self._coms = agents.links, agents.coms
        self._volumes = np.array([agents.bodies[b].volume for b in active_bodies])
        self._task_rows = [slice(0, robot.dim) if agents.bodies[b].is_point else slice(None)
                           for b in active_bodies]
        self._fast = field.backend == "numba"
        if self._fast:
            self._prepare_fast()
        self._last: tuple[np.ndarray, LinkStates] | None = None  # the configuration last covered
        #: Backs off a stall towards the middle of the joint ranges (``gains.stall_s`` > 0), else None.
        self.retreat = None if gains.stall_s == 0 else \
            Retreat(gains.stall_s, gains.stall_m, gains.retreat_s, dt, robot.limits)
        self._positions = np.zeros((len(agents), robot.dim))

    @classmethod
    def from_context(cls, context: PolicyContext) -> Explorer:
        """The HEDAC policy of a trial (see :class:`wbloc.hedac.policy.PolicyContext`)."""
        return cls(context.robot, context.agents, context.field, context.gains, context.dt)

    def _prepare_fast(self) -> None:
        """Constant arrays of the compiled path (see wbloc.hedac._fast.control.agent_command)."""
        d, g, lim = self.robot.dim, self.gains, self.robot.limits
        k = d * (d + 1) // 2
        bodies = self.agents.bodies
        padding = self.field._fast.padding
        self._x3 = padding.points3(np.zeros((len(self.agents), d)))  # 2-D: z preset
        self._x = self._x3[:, :d]
        self._wrench = np.empty((len(self._active_bodies), 6))
        self._layout = CommandLayout(
            act_index=np.flatnonzero(self._act), act_owner=self._act_owner, body_index=self._active_bodies,
            rows=np.array([d if bodies[b].is_point else k for b in self._active_bodies]), volumes=self._volumes,
            twist_cols=np.array([0, 1, 5] if d == 2 else range(6)))
        self._command_gains = CommandGains(cell=self.field.grid.cell, weighting=WEIGHTING[g.weighting],
                                           moment_scale=g.moment_scale, dim=d, damping=g.damping, speed=g.speed,
                                           dt=self.dt)
        self._limits = RateLimits(lim.lower, lim.upper, lim.velocity)

    # ------------------------------------------------------------------ a tick
    def tick(self, q: np.ndarray) -> Tick:
        """Algorithm 1 once at configuration q: cover, diffuse, weigh, agree on q_dot."""
        states = self.robot.link_states(q, self._links, self._coms)
        ergodicity = self._cover(states)
        q = np.asarray(q, dtype=float)
        q_dot, twists = self._command(q, states)
        return Tick(self._back_off(q, states, q_dot), self._positions_now(), ergodicity, twists)

    def cover(self, q: np.ndarray) -> float:
        """Eqs. 6-9, 1-5: the agents at ``q`` cover the field over one tick, which diffuses; the ergodicity."""
        states = self.robot.link_states(q, self._links, self._coms)
        self._last = (np.array(q, dtype=float), states)
        return self._cover(states)

    def command(self, q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Eqs. 10-19 at ``q`` from the field as it is: (q_dot (n,) [rad/s], twists (B_active, 3|6))."""
        q = np.asarray(q, dtype=float)
        return self._command(q, self._states_at(q))

    def drive(self, q: np.ndarray, forces: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Eqs. 13-19 at ``q`` from given forces (A, d) on the active agents (:attr:`active`), in place
        of eq. 10's: (q_dot (n,) [rad/s], twists (B_active, 3|6)). Another policy's consensus."""
        q = np.asarray(q, dtype=float)
        states = self._states_at(q)
        return self._consensus(q, states, self._positions_now()[self._act], np.asarray(forces, dtype=float))

    def back_off(self, q: np.ndarray, q_dot: np.ndarray) -> np.ndarray:
        """``q_dot`` at ``q``, or the retreat's command while a stall backs off (:attr:`retreat`); call once a
        tick, after :meth:`cover` at ``q`` (:meth:`tick` does)."""
        if self.retreat is None:
            return q_dot
        q = np.asarray(q, dtype=float)
        return self._back_off(q, self._states_at(q), q_dot)

    def _back_off(self, q: np.ndarray, states: LinkStates, q_dot: np.ndarray) -> np.ndarray:
        if self.retreat is None:
            return q_dot
        return self.retreat.command(q, states.point[self._active_bodies], q_dot)

    def _states_at(self, q: np.ndarray) -> LinkStates:
        """The link states at q, the agents placed there (reused from the last cover at the same q)."""
        if self._last is not None and np.array_equal(self._last[0], q):
            return self._last[1]
        states = self.robot.link_states(q, self._links, self._coms)
        self._place(states)
        return states

    @property
    def active(self) -> np.ndarray:
        """(N,) which agents drive (those of active bodies), in the order of :attr:`positions`."""
        return self._act.copy()

    @property
    def positions(self) -> np.ndarray:
        """(N, d) the agents' positions at the last configuration covered [m]."""
        return self._positions_now()

    def _positions_now(self) -> np.ndarray:
        return self._x.copy() if self._fast else self._positions.copy()

    def _place(self, states: LinkStates) -> None:
        """Eq. 6: every agent's world position."""
        if self._fast:
            world_positions(states.rotation, states.origin, self.agents.owner, self.agents.local, self._x)
        else:
            self._positions = self.agents.world_positions(states)

    def _cover(self, states: LinkStates) -> float:
        self._place(states)
        if self._fast:
            return self.field.step_padded(self._x3)
        return self.field.step(self._positions)  # eqs. 7-9, 1-5

    def _command(self, q: np.ndarray, states: LinkStates) -> tuple[np.ndarray, np.ndarray]:
        if self._fast:
            padding = self.field._fast.padding
            q_dot = agent_command(self.field.u.reshape(padding.shape3), padding.lower, self._x3, states.point,
                                  states.jacobian, q, self._wrench, self._layout, self._command_gains, self._limits)
            return q_dot, self._wrench[:, self._layout.twist_cols]
        return self._command_reference(q, states)

    def _command_reference(self, q: np.ndarray, states: LinkStates) -> tuple[np.ndarray, np.ndarray]:
        """Eqs. 10-19 in plain numpy, one function per equation."""
        xa = self._positions[self._act]
        u, grad = self.field.sample(xa)
        w = control.agent_weights(self.gains.weighting, u, self._act_owner, len(self._active_bodies))
        return self._consensus(q, states, xa, control.agent_forces(w, grad))

    def _consensus(self, q: np.ndarray, states: LinkStates, xa: np.ndarray,
                   forces: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Eqs. 13-19 from the forces on the active agents at ``xa``, in plain numpy."""
        coms = states.point[self._active_bodies]
        twists = control.body_wrenches(forces, xa, coms, self._act_owner, self.gains.moment_scale)
        jac = states.jacobian[self._active_bodies]
        tasks_j = [jac[k][rows] for k, rows in enumerate(self._task_rows)]
        tasks_v = control.scale_twists([twists[k][rows] for k, rows in enumerate(self._task_rows)],
                                       self.robot.dim, self.gains.speed)
        weights = np.array([control.body_weight(v, j) for v, j in zip(self._volumes, tasks_j)])
        q_dot = control.limited_consensus(q, tasks_j, tasks_v, weights, self.gains.damping, self.dt,
                                          self.robot.limits)
        return q_dot, twists
