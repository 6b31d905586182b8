"""The whole-body explorer: Algorithm 1 of the paper, one control tick at a time."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal, NamedTuple

import numpy as np

from wbloc import control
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
    speed:     linear speed [m/s] of the fastest active body's COM before joint limits.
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
    twists: np.ndarray       # (B_active, 3|6) desired twist per active body (eq. 14)
    body_weights: np.ndarray  # (B_active,) eq. 15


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

    def tick(self, q: np.ndarray) -> Tick:
        """Algorithm 1 once at configuration q: cover, diffuse, weigh, agree on q_dot."""
        states = self.robot.link_states(q, self._links, self._coms)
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
        q_dot = control.consensus_velocity(tasks_j, tasks_v, weights, self.gains.damping)
        q_dot = control.cap_joint_speed(q_dot, self.robot.limits)
        q_dot = control.respect_position_limits(q, q_dot, self.dt, self.robot.limits)
        return Tick(q_dot, x, ergodicity, twists, weights)
