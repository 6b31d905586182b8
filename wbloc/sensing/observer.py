"""The generalized momentum observer (De Luca and Mattone, ICRA 2003; Haddadin, De Luca,
Albu-Schaeffer, T-RO 2017, eq. 27): an estimate of the external joint torques from joint positions,
velocities and measured torques only, with the robot's own rigid-body model; no acceleration.

    r(t) = K_O ( p(t) - p(0) - integral_0^t (tau + C(q, q_dot)^T q_dot - g(q) + r) ds ),  p = M(q) q_dot

so that dr/dt = K_O (tau_ext - r): each r_j is tau_ext,j through a first-order low pass of
bandwidth K_O [1/s]. Sampled every dt, with C^T q_dot = M_dot q_dot - C q_dot, the momentum's change
over a sample less the integral of M_dot q_dot is M(q) (q_dot_k - q_dot_{k-1}) to first order, so

    S_k = S_{k-1} + M(q_{k-1}) (q_dot_k - q_dot_{k-1}) - dt (tau_k - C q_dot - g + r_{k-1}),  r_k = K_O S_k

with the model evaluated at the state before the sample, as a robot's controller does at its rate:
two Newton-Euler calls of the model (:func:`wbloc.robots.chain.chain_torques`), velocities only.
With a semi-implicit Euler plant and the exact model, r is tau_ext filtered, to round-off.
"""

from __future__ import annotations

from typing import Sequence

import numba
import numpy as np

from wbloc.robots.chain import chain_torques
from wbloc.robots.panda import Panda


@numba.njit(cache=True, nogil=True)
def observer_step(q_prev, qd_prev, qd, tau, dt, gain, total, r, gravity, base, origins, axes, masses, coms,
                  inertias):
    """One sample of the observer: ``total`` (S) and ``r`` updated in place.

    q_prev, qd_prev: the state before the sample; qd: the velocity after it; tau: the joint torque
    measured over it [N m]; the model arguments are Panda.dynamics' (gravity included).
    """
    n = len(qd)
    zero3, zero = np.zeros(3), np.zeros(n)
    cqg, mdq, dqd = np.empty(n), np.empty(n), np.empty(n)
    qp, qdp = np.empty(n), np.empty(n)  # arrays whatever the caller passes: one chain_torques for the observer
    for j in range(n):
        qp[j], qdp[j] = q_prev[j], qd_prev[j]
        dqd[j] = qd[j] - qd_prev[j]
    chain_torques(qp, qdp, zero, base, origins, axes, gravity, masses, coms, inertias, cqg)  # C q_dot + g
    chain_torques(qp, zero, dqd, base, origins, axes, zero3, masses, coms, inertias, mdq)  # M dq_dot
    for j in range(n):
        total[j] += mdq[j] - dt * (tau[j] - cqg[j] + r[j])
        r[j] = gain * total[j]


class MomentumObserver:
    """The observer of one robot model, advanced one sample at a time.

    model: the robot's own model (its dynamics may differ from the real robot's);
    gain: K_O [1/s], below 1/dt for the discrete update; gravity (3,) [m/s^2].
    :attr:`residual` is r, the estimate of the external joint torques [N m].
    """

    def __init__(self, model: Panda, gain: float, dt: float, gravity: Sequence[float] = (0.0, 0.0, -9.81)) -> None:
        if not 0 < gain * dt < 1:
            raise ValueError(f"need 0 < gain dt < 1 for the discrete observer, got {gain} x {dt}")
        self.gain, self.dt = float(gain), float(dt)
        self.gravity = np.asarray(gravity, dtype=float)
        base, origins, axes, _, masses, coms, inertias = model.dynamics(self.gravity)
        self.chain = (base, origins, axes, masses, coms, inertias)
        self.residual = np.zeros(7)
        self.total = np.zeros(7)
        #: The state (q, q_dot) before the next sample.
        self.previous: tuple[Sequence[float], Sequence[float]] | None = None

    def start(self, q: Sequence[float], qd: Sequence[float]) -> None:
        """Begin at (q, q_dot) with r = 0."""
        self.total[:] = 0.0
        self.residual[:] = 0.0
        self.previous = (q, qd)

    def kernel_arguments(self) -> tuple:
        """The arguments of :func:`observer_step` after q_prev, qd_prev, qd, tau, for a compiled caller
        (which must then set :attr:`previous`)."""
        base, origins, axes, masses, coms, inertias = self.chain
        return (self.dt, self.gain, self.total, self.residual, self.gravity, base, origins, axes, masses, coms,
                inertias)

    def update(self, tau: Sequence[float], q: Sequence[float], qd: Sequence[float]) -> np.ndarray:
        """Advance by one sample: ``tau`` [N m] measured over it, (q, q_dot) at its end; returns r."""
        if self.previous is None:
            raise RuntimeError("call start(q, qd) first")
        q_prev, qd_prev = (np.asarray(a, dtype=float) for a in self.previous)
        observer_step(q_prev, qd_prev, np.asarray(qd, dtype=float), np.asarray(tau, dtype=float),
                      *self.kernel_arguments())
        self.previous = (q, qd)
        return self.residual
