"""Calibrating the momentum detector: free-motion explorations, thresholds at a false-alarm rate, held out.

A free-motion run is a localization trial with the ball out of reach and the detector unable to
fire; its residual is recorded every physics step, except around moments the robot touches
something (the floor, itself), which the simulator tells (this is calibration, offline: scoring
data, not the robot's decision). Thresholds come from some runs
(:func:`wbloc.sensing.calibration.thresholds`) and are checked on others. Every run draws from the
calibration seeds (:func:`wbloc.experiments.seeds.calibration_seed`), which no scored trial uses.
"""

from __future__ import annotations

from concurrent.futures import Executor
from dataclasses import replace
from typing import Callable, NamedTuple

import numpy as np

from wbloc.experiments.localization import LocalizationTrial
from wbloc.experiments.scenario import MAX_THRESHOLD, Scenario
from wbloc.experiments.seeds import calibration_seed
from wbloc.hedac import set_threads
from wbloc.sensing import calibration
from wbloc.sim import ProprioceptiveDetector, other_collisions

#: Residual samples dropped after the robot touched something [s] (the observer's decay, with room).
CONTACT_GUARD_S = 0.25


class Calibration(NamedTuple):
    """Thresholds (7,) [N m] and what they give: the calibration and held-out motion [s], the
    false alarms on the held-out runs (in all, and per held-out run), and each joint's largest free-motion
    |r_j| [N m]."""

    thresholds: np.ndarray
    calibration_s: float
    held_out_s: float
    held_out_false_alarms: int
    peak: np.ndarray
    held_out_per_run: tuple[int, ...] = ()

    @property
    def false_alarms_per_hour(self) -> float:
        return 3600.0 * self.held_out_false_alarms / self.held_out_s if self.held_out_s > 0 else float("nan")

    @property
    def false_alarms_upper_per_hour(self) -> float:
        """The 95 % upper bound on the false-alarm rate [1/h] the held-out runs allow (Poisson)."""
        return calibration.rate_upper_bound(self.held_out_false_alarms, self.held_out_s / 3600.0) \
            if self.held_out_s > 0 else float("nan")


def free_motion_trace(scenario: Scenario, variant: str, run: int, seconds: float) -> np.ndarray:
    """The residual (T, 7) [N m] of ``seconds`` of free exploration from calibration run ``run``'s start,
    model errors and sensing, samples near contacts with the environment left out."""
    s = replace(scenario, world=replace(scenario.world, budget_s=seconds),
                detector=replace(scenario.detector, kind="momentum", thresholds=(MAX_THRESHOLD,)))
    with LocalizationTrial(s, variant, run, free_motion=True, seed=calibration_seed(scenario.run.seed, run)) as t:
        detector = t.detector
        if not isinstance(detector, ProprioceptiveDetector):
            raise TypeError("calibration needs the momentum detector")
        samples: list[np.ndarray] = []
        touched: list[int] = []  # sample index of each tick with a contact

        class Recorder:
            def before_step(self) -> None:
                pass

            def after_step(self) -> None:
                samples.append(detector.monitor.residual.copy())

        t.world.add_observer(Recorder())
        search = t.search
        while not search.done:
            tick = t.policy.tick(search.q)
            search.advance(tick.q_dot, tick.ergodicity)
            if other_collisions(t.world, t.ball, check_self=True):
                touched.append(len(samples))
        trace = np.array(samples)
    keep = np.ones(len(trace), dtype=bool)
    guard = int(round(CONTACT_GUARD_S / t.world.dt_physics))
    for end in touched:
        keep[max(0, end - guard): end + guard] = False
    return trace[keep]


def _trace_job(scenario: Scenario, variant: str, trial: int, seconds: float) -> np.ndarray:
    """:func:`free_motion_trace` in a worker process, on one numba thread."""
    set_threads(1)
    return free_motion_trace(scenario, variant, trial, seconds)


def calibrate(scenario: Scenario, variant: str, runs: int, held_out: int, seconds: float, rate_per_hour: float,
              margin: float, executor: Executor | None = None,
              progress: Callable[[], None] | None = None) -> tuple[Calibration, list[np.ndarray]]:
    """Thresholds from ``runs`` free-motion runs (calibration runs 0..runs-1), checked on ``held_out`` others
    (runs..runs+held_out-1); the runs on ``executor`` if given. Returns the calibration and the traces
    (calibration runs first)."""
    trials = range(runs + held_out)
    if executor is None:
        jobs = (free_motion_trace(scenario, variant, t, seconds) for t in trials)
    else:
        jobs = executor.map(_trace_job, *zip(*[(scenario, variant, t, seconds) for t in trials]))
    traces = []
    for trace in jobs:
        traces.append(trace)
        if progress is not None:
            progress()
    dt = 1.0 / scenario.world.physics_hz
    fit, check = traces[:runs], traces[runs:]
    limits = calibration.thresholds(fit, dt, rate_per_hour, margin)
    peak = np.max([np.abs(t).max(axis=0) for t in fit if len(t)], axis=0)
    per_run = tuple(calibration.false_alarms([t], limits) for t in check)
    result = Calibration(limits, sum(len(t) for t in fit) * dt, sum(len(t) for t in check) * dt,
                         sum(per_run), peak, per_run)
    return result, traces
