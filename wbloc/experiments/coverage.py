"""A coverage trial (``planar``, ``kinematic``; paper §IV-A): the policy and its robot, kinematically.

From the trial's seeded start configuration, q_{t+1} = q_t + q_dot dt
(paper §III-E) for ``run.steps`` ticks, recording the ergodic metric of every tick.
"""

from __future__ import annotations

import numpy as np

from wbloc.experiments import builders
from wbloc.experiments.records import CoverageRecord
from wbloc.experiments.scenario import Scenario
from wbloc.experiments.seeds import start_rng, trial_seed


def run_coverage_trial(scenario: Scenario, variant_name: str, trial: int) -> CoverageRecord:
    """Trial ``trial`` of a variant: its record, with the metric curve and the joint path."""
    seed = trial_seed(scenario.run.seed, trial)
    robot = builders.make_robot(scenario.robot)
    policy = builders.make_policy(scenario, robot, variant_name, trial)
    with builders.collision_checker(robot) as body:
        q = builders.initial_configuration(robot, scenario.start_box(), start_rng(seed), body)
    steps, dt = scenario.run.steps, scenario.run.dt
    curve = np.empty(steps)
    path = np.empty((steps + 1, len(q)))
    path[0] = q
    for k in range(steps):
        tick = policy.tick(q)
        q = q + tick.q_dot * dt
        curve[k] = tick.ergodicity
        path[k + 1] = q
    agents = getattr(policy, "agents", None)
    return CoverageRecord(variant=variant_name, trial=trial, seed=seed, ergodic_final=float(curve[-1]), steps=steps,
                          agents=len(agents) if agents is not None else 0, q0=tuple(float(v) for v in path[0]),
                          policy=scenario.variant(variant_name).policy,
                          curve=curve, path=path)
