"""``wbloc bench``: rates of the full control step, fast path against the numpy reference.

A step is everything one kinematic tick does: forward kinematics of every
agent, coverage, source, heat step, value and gradient at the agents, weights,
wrenches, Jacobians, the consensus and q += q_dot dt. Rates are medians over
repeats, all measured in one run so that they compare.
"""

from __future__ import annotations

import argparse
import json
import resource
import statistics
import sys
import time
from dataclasses import replace

import numpy as np

from wbloc import rigs
from wbloc.scenario import SCENARIO_DIR, Scenario, load
from wbloc.trial import make_explorer, trial_seed


def _with_backend(scenario: Scenario, backend: str) -> Scenario:
    return replace(scenario, field=replace(scenario.field, backend=backend))


def _rate(scenario: Scenario, variant: str, steps: int, repeats: int) -> tuple[float, np.ndarray]:
    """Median steps/s of ``steps`` ticks from trial 0's start, and the q_dot of each tick of one repeat."""
    robot = rigs.make_robot(scenario.robot)
    try:
        explorer = make_explorer(scenario, robot, variant)
        q0 = rigs.initial_configuration(robot, explorer.field.grid, np.random.default_rng(trial_seed(0, 0)))
        explorer.tick(q0)  # compile and warm caches
        rates, q_dots = [], []
        for _ in range(repeats):
            explorer = make_explorer(scenario, robot, variant)
            q, q_dots = q0.copy(), []
            start = time.perf_counter()
            for _ in range(steps):
                tick = explorer.tick(q)
                q = q + tick.q_dot * scenario.run.dt
                q_dots.append(tick.q_dot)
            rates.append(steps / (time.perf_counter() - start))
    finally:
        getattr(robot, "close", lambda: None)()
    return statistics.median(rates), np.array(q_dots)


def measure(steps: int, repeats: int) -> dict:
    cube = load(SCENARIO_DIR / "cube_kinematic.toml")
    planar = load(SCENARIO_DIR / "planar_x.toml")
    fast = _with_backend(cube, "numba")
    wb, wb_qd = _rate(fast, "links5-7", steps, repeats)
    ee, _ = _rate(fast, "ee", steps, repeats)
    ref_steps = max(10, steps // 10)
    ref, ref_qd = _rate(_with_backend(cube, "numpy"), "links5-7", ref_steps, max(1, repeats // 2))
    planar_rate, _ = _rate(_with_backend(planar, "numba"), "active", steps, repeats)
    diff = float(np.abs(wb_qd[:ref_steps] - ref_qd).max())
    return {
        "wholebody_steps_per_s": round(wb, 1),
        "ee_steps_per_s": round(ee, 1),
        "reference_wholebody_steps_per_s": round(ref, 1),
        "speedup_vs_reference": round(wb / ref, 1),
        "planar_active_steps_per_s": round(planar_rate, 1),
        "max_abs_q_dot_difference": diff,
        "agents": len(rigs.make_agents(rigs.make_robot(cube.robot), cube.variant("links5-7"), 0)),
        "grid": list(cube.grid.shape),
        "peak_rss_mb": round(resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024, 1),
    }


def main(args: argparse.Namespace) -> int:
    r = measure(args.steps, args.repeats)
    if args.json:
        print(json.dumps(r))
        return 0
    print(f"3-D control step, {r['agents']} active agents on links 5-7, grid {r['grid']} (median of {args.repeats}):")
    print(f"  whole body (fast)       {r['wholebody_steps_per_s']:>9.1f} steps/s")
    print(f"  whole body (reference)  {r['reference_wholebody_steps_per_s']:>9.1f} steps/s"
          f"   -> {r['speedup_vs_reference']}x")
    print(f"  ee, one agent (fast)    {r['ee_steps_per_s']:>9.1f} steps/s")
    print(f"planar control step, active, 100 x 100: {r['planar_active_steps_per_s']:.1f} steps/s")
    print(f"fast and reference q_dot agree to {r['max_abs_q_dot_difference']:.2e} rad/s; "
          f"peak RSS {r['peak_rss_mb']} MB", file=sys.stderr if args.json else sys.stdout)
    return 0
