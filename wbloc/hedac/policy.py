"""What an exploration policy is: built from a :class:`PolicyContext` (with its :class:`ControlGains`), one
:meth:`Policy.tick` per control tick.

HEDAC (:class:`wbloc.hedac.Explorer`), the random baseline and any user policy
(``policy = "package.module:factory"`` in a scenario's variant) share this
interface, so that they run through the same trials, records and statistics.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Callable, Literal, NamedTuple, Protocol

import numpy as np

from wbloc.config import Config, bounded
from wbloc.hedac.agents import Agents
from wbloc.hedac.field import HeatField
from wbloc.robots.base import Robot

Weighting = Literal["local", "uniform", "relative"]


@dataclass(frozen=True)
class ControlGains(Config):
    """How field forces become joint rates.

    weighting: agent weights, eq. 11 ("local"), uniform, or eq. 11 on u minus the body's coolest
               agent ("relative", invariant to the field's growing mean; not in the paper).
    damping:   lambda [m] of the damped consensus (eq. 18).
    speed:     [m/s] norm of the linear part of the largest desired twist (eq. 14);
               the least-squares consensus and damping make the achieved speed lower.
    moment_scale: [1/m] unit of the moment arm in eq. 14's identity inertia.
    stall_s:   [s] back off towards the middle of the joint ranges, for ``retreat_s`` [s], when every
               active body's point is within ``stall_m`` [m] of where it was this long before
               (:mod:`wbloc.hedac.retreat`; not in the paper); 0: never.
    """

    weighting: Weighting = "local"
    damping: float = bounded(0.05, ge=0, le=10)
    speed: float = bounded(0.2, gt=0, le=10)
    moment_scale: float = bounded(1.0, gt=0, le=1e4)
    stall_s: float = bounded(0.0, ge=0, le=600)
    stall_m: float = bounded(0.03, gt=0, le=1)
    retreat_s: float = bounded(1.5, gt=0, le=60)


class Tick(NamedTuple):
    """What one tick produced: the command and the quantities behind it."""

    q_dot: np.ndarray        # (n,) commanded joint rates [rad/s]
    positions: np.ndarray    # (N, d) agent positions the tick covered [m]
    ergodicity: float        # eq. 20 over its start value after the tick's coverage (1 before any)
    twists: np.ndarray       # (B_active, 3|6) desired twist per active body (eq. 14), unscaled


class PolicyContext(NamedTuple):
    """What a policy is built from for one trial.

    robot: the robot's model (kinematics, limits); agents: the variant's virtual
    agents on it; field: a fresh HEDAC field over the scenario's target (covering
    it with the agents gives the ergodic metric); gains: the control gains; dt:
    the control tick [s]; rng: a random generator of the trial's own.
    """

    robot: Robot
    agents: Agents
    field: HeatField
    gains: ControlGains
    dt: float
    rng: np.random.Generator


class Policy(Protocol):
    """An exploration policy: joint rates from the measured configuration, one control tick at a time."""

    def tick(self, q: np.ndarray) -> Tick:
        """Cover the field with the agents at ``q`` (7,) [rad] and return the command for the next tick."""
        ...


PolicyFactory = Callable[[PolicyContext], Policy]
