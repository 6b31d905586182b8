"""The whole-body explorer: Algorithm 1 of the paper, one control tick at a time."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal, NamedTuple

import numpy as np

from wbloc import control, kernels
from wbloc.agents import Agents
from wbloc.config import bounded
from wbloc.field import HeatField
from wbloc.robots.base import Robot

Weighting = Literal["local", "uniform"]


@dataclass(frozen=True)
class ControlGains:
    """How field forces become joint rates.

    weighting: agent weights, eq. 11 ("local") or uniform.
    damping:   lambda [m] of the damped consensus (eq. 18).
    speed:     [m/s] norm of the linear part of the largest desired twist (eq. 14);
               the least-squares consensus and damping make the achieved speed lower.
    moment_scale: [1/m] unit of the moment arm in eq. 14's identity inertia.
    """

    weighting: Weighting = "local"
    damping: float = bounded(0.05, ge=0)
    speed: float = bounded(0.2, gt=0)
    moment_scale: float = bounded(1.0, gt=0)


class Tick(NamedTuple):
    """What one tick produced: the command and the quantities behind it."""

    q_dot: np.ndarray        # (n,) commanded joint rates [rad/s]
    positions: np.ndarray    # (N, d) agent positions the tick covered [m]
    ergodicity: float        # eq. 20, 1 before any coverage
    twists: np.ndarray       # (B_active, 3|6) desired twist per active body (eq. 14), unscaled


class Explorer:
    """Couples a robot, its virtual agents and a HEDAC field; :meth:`tick` returns q_dot."""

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

    def _prepare_fast(self) -> None:
        """Constant arrays of the fused path (see kernels.agent_command)."""
        d, g, lim = self.robot.dim, self.gains, self.robot.limits
        k = d * (d + 1) // 2
        bodies = self.agents.bodies
        self._rows = np.array([d if bodies[b].is_point else k for b in self._active_bodies])
        self._x3 = self.field.kernels.points3(np.zeros((len(self.agents), d)))  # 2-D: z preset
        self._x = self._x3[:, :d]
        self._wrench = np.empty((len(self._active_bodies), 6))
        self._twist_cols = np.array([0, 1, 5] if d == 2 else range(6))
        self._act_index = np.flatnonzero(self._act)
        self._params = np.array([self.field.grid.cell, g.weighting == "local", g.moment_scale, d, g.damping,
                                 g.speed, self.dt])
        self._limits = np.stack([lim.lower, lim.upper, lim.velocity])

    def tick(self, q: np.ndarray) -> Tick:
        """Algorithm 1 once at configuration q: cover, diffuse, weigh, agree on q_dot."""
        states = self.robot.link_states(q, self._links, self._coms)
        return self._tick_fast(q, states) if self._fast else self._tick_reference(q, states)

    def _tick_fast(self, q: np.ndarray, states) -> Tick:
        """The same tick through the fused kernels of :mod:`wbloc.kernels`."""
        kernels.world_positions(states.rotation, states.origin, self.agents.owner, self.agents.local, self._x)
        ergodicity = self.field.step_padded(self._x3)
        fk = self.field.kernels
        q_dot = kernels.agent_command(
            self.field.u.reshape(fk.shape3), fk.lower, self._x3, self._act_index, self._act_owner, states.point,
            self._active_bodies, states.jacobian, self._rows, self._volumes, self._twist_cols, self._params,
            self._limits, np.asarray(q, dtype=float), self._wrench)
        return Tick(q_dot, self._x.copy(), ergodicity, self._wrench[:, self._twist_cols])

    def _tick_reference(self, q: np.ndarray, states) -> Tick:
        """Algorithm 1 in plain numpy, one function per equation."""
        x = self.agents.world_positions(states)  # eq. 6
        ergodicity = self.field.step(x)  # eqs. 7-9, 1-5
        xa = x[self._act]
        nb = len(self._active_bodies)
        u, grad = self.field.sample(xa)
        if self.gains.weighting == "local":
            w = control.local_weights(u, self._act_owner, nb)
        else:
            w = control.uniform_weights(self._act_owner, nb)
        forces = control.agent_forces(w, grad)
        coms = states.point[self._active_bodies]
        twists = control.body_wrenches(forces, xa, coms, self._act_owner, self.gains.moment_scale)
        jac = states.jacobian[self._active_bodies]
        tasks_j = [jac[k][rows] for k, rows in enumerate(self._task_rows)]
        tasks_v = control.scale_twists([twists[k][rows] for k, rows in enumerate(self._task_rows)],
                                       self.robot.dim, self.gains.speed)
        weights = np.array([control.body_weight(v, j) for v, j in zip(self._volumes, tasks_j)])
        q_dot = control.limited_consensus(q, tasks_j, tasks_v, weights, self.gains.damping, self.dt,
                                          self.robot.limits)
        return Tick(q_dot, x, ergodicity, twists)
