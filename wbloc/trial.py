"""One trial: an explorer and its robot run from a seeded start configuration.

Coverage trials (``planar``, ``kinematic``) integrate q += q_dot dt for a fixed
number of ticks and record the ergodic metric at every tick.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from wbloc import rigs
from wbloc.baselines import RandomExplorer
from wbloc.explorer import Explorer
from wbloc.field import HeatField
from wbloc.scenario import Scenario


@dataclass(frozen=True)
class TrialResult:
    """The JSON record of a trial, and its per-tick arrays (metric and joint path)."""

    record: dict
    curve: np.ndarray  # (steps,) ergodicity after each tick
    path: np.ndarray   # (steps + 1, n) joint configurations
    image: np.ndarray | None = None  # a rendered picture of the end of the trial


def trial_seed(root_seed: int, trial: int) -> int:
    """The seed of trial ``trial``: shared by all variants, independent of worker count and order."""
    return int(np.random.SeedSequence(root_seed, spawn_key=(trial,)).generate_state(1, np.uint64)[0])


#: Purposes of a trial's independent random streams (its start configuration uses the trial seed itself).
BALL, SENSOR_NOISE, RANDOM_POLICY = 1, 2, 3


def trial_stream(seed: int, purpose: int) -> np.random.Generator:
    """An independent generator of a trial for one ``purpose`` (BALL, SENSOR_NOISE, RANDOM_POLICY)."""
    return np.random.default_rng(np.random.SeedSequence(seed, spawn_key=(purpose,)))


def make_explorer(scenario: Scenario, robot, variant_name: str, trial: int = 0) -> Explorer | RandomExplorer:
    """The variant's explorer on ``robot``, with a fresh field; ``trial`` seeds a random baseline."""
    variant = scenario.variant(variant_name)
    f, run = scenario.field, scenario.run
    field = HeatField(scenario.grid.grid(), scenario.target_density(), alpha=f.alpha, beta=f.beta,
                      sigma=f.sigma, dt=run.dt, solver=f.solver, backend=f.backend)
    agents = rigs.make_agents(robot, variant, scenario.run.seed)
    if variant.policy == "random":
        rng = trial_stream(trial_seed(run.seed, trial), RANDOM_POLICY)
        return RandomExplorer(robot, agents, field, scenario.gains(variant), run.dt, rng)
    return Explorer(robot, agents, field, scenario.gains(variant), run.dt)


def run_coverage_trial(scenario: Scenario, variant_name: str, trial: int) -> TrialResult:
    """Kinematic simulation q_{t+1} = q_t + q_dot dt (paper §III-E) for ``run.steps`` ticks."""
    seed = trial_seed(scenario.run.seed, trial)
    robot = rigs.make_robot(scenario.robot)
    try:
        explorer = make_explorer(scenario, robot, variant_name, trial)
        q = rigs.initial_configuration(robot, scenario.target_box(), np.random.default_rng(seed))
        steps, dt = scenario.run.steps, scenario.run.dt
        curve = np.empty(steps)
        path = np.empty((steps + 1, len(q)))
        path[0] = q
        for k in range(steps):
            tick = explorer.tick(q)
            q = q + tick.q_dot * dt
            curve[k] = tick.ergodicity
            path[k + 1] = q
    finally:
        robot.close()
    record = {
        "variant": variant_name,
        "trial": trial,
        "seed": seed,
        "ergodic_final": float(curve[-1]),
        "steps": steps,
        "agents": len(explorer.agents),
        "q0": [float(v) for v in path[0]],
    }
    return TrialResult(record, curve, path)
