"""``wbloc bench``: rates of the full control step, fast path against the numpy reference.

A step is everything one kinematic tick does: forward kinematics of every
agent, coverage, source, heat step, value and gradient at the agents, weights,
wrenches, Jacobians, the consensus and q += q_dot dt. The SMC baseline's step
covers the same field and replaces the field's forces by its cosine-basis
feedback. Rates are medians over repeats, all measured in one run so that they
compare. ``--realtime``: a localization trial's real-time factor and its parts;
``--startup``: the seconds a fresh process takes to its first trial.
"""

from __future__ import annotations

import argparse
import json
import math
import resource
import statistics
import subprocess
import sys
import time
from dataclasses import replace
from typing import Callable

import numpy as np

from wbloc.experiments.builders import (collision_checker, initial_configuration, make_policy, make_robot,
                                       obstacle_clearance)
from wbloc.experiments.scenario import DEFAULT_SCENARIO, SCENARIO_DIR, Scenario, load_scenario, read_scenario
from wbloc.experiments.seeds import start_rng, trial_seed
from wbloc.hedac import Explorer, Grid, set_threads
from wbloc.hedac import field as field_module
from wbloc.hedac.field import footprint_reach_cells


def _with_backend(scenario: Scenario, backend: str) -> Scenario:
    return replace(scenario, field=replace(scenario.field, backend=backend))


def _rate(scenario: Scenario, variant: str, steps: int, repeats: int) -> tuple[float, np.ndarray]:
    """Median steps/s of ``steps`` ticks from trial 0's start, and the q_dot of each tick of one repeat."""
    robot = make_robot(scenario.robot)
    with collision_checker(robot) as body:
        q0 = initial_configuration(robot, scenario.start_box(), start_rng(trial_seed(0, 0)), body)
    explorer = make_policy(scenario, robot, variant)
    explorer.tick(q0)  # compile and warm caches
    rates, q_dots = [], []
    for _ in range(repeats):
        explorer = make_policy(scenario, robot, variant)
        q, q_dots = q0.copy(), []
        start = time.perf_counter()
        for _ in range(steps):
            tick = explorer.tick(q)
            q = q + tick.q_dot * scenario.run.dt
            q_dots.append(tick.q_dot)
        rates.append(steps / (time.perf_counter() - start))
    return statistics.median(rates), np.array(q_dots)


def vectorised_stamp(grid: Grid, coverage: np.ndarray, points: np.ndarray, eps: float, dt: float) -> float:
    """Eq. 7 for all agents at once, as an independent numpy implementation would write it (for the rate it
    runs at, not for records: its sums are ordered otherwise than :func:`wbloc.hedac.field.stamp_coverage`'s).

    Each axis' window of cells within reach of each agent, its factor exp(-eps^2 d^2) (eq. 8 is separable),
    their outer product, and one unbuffered scatter-add into the coverage. Returns the integral added."""
    reach = footprint_reach_cells(grid, eps)
    width = 2 * math.ceil(reach) + 1
    points = np.atleast_2d(points)
    lower, cell, shape = np.array(grid.lower), grid.cell, np.array(grid.shape)
    t = (points - lower) / cell - 0.5  # (N, d) positions in cells
    first = np.ceil(t - reach).astype(np.int64)
    index = first[:, :, None] + np.arange(width)  # (N, d, width)
    offset = (index + 0.5) * cell + lower[None, :, None] - points[:, :, None]
    inside = (index >= 0) & (index < shape[None, :, None]) & (np.abs(index - t[:, :, None]) <= reach)
    factor = np.where(inside, np.exp(-(eps * eps) * offset * offset), 0.0)
    index = np.clip(index, 0, shape[None, :, None] - 1)
    if grid.dim == 3:
        phi = factor[:, 0, :, None, None] * factor[:, 1, None, :, None] * factor[:, 2, None, None, :] * dt
        flat = (index[:, 0, :, None, None] * shape[1] + index[:, 1, None, :, None]) * shape[2] \
            + index[:, 2, None, None, :]
    else:
        phi = factor[:, 0, :, None] * factor[:, 1, None, :] * dt
        flat = index[:, 0, :, None] * shape[1] + index[:, 1, None, :]
    np.add.at(coverage.reshape(-1), flat.reshape(-1), phi.reshape(-1))
    return float(phi.sum()) * grid.cell_volume


def _independent_rate(scenario: Scenario, variant: str, steps: int, repeats: int) -> tuple[float, np.ndarray]:
    """:func:`_rate` of the numpy field with :func:`vectorised_stamp` in place of the reference's per-agent
    stamp: the independent numpy step the compiled one is measured against."""
    original = field_module.stamp_coverage
    field_module.stamp_coverage = vectorised_stamp
    try:
        return _rate(_with_backend(scenario, "numpy"), variant, steps, repeats)
    finally:
        field_module.stamp_coverage = original


def field_bytes_per_step(explorer: Explorer) -> int:
    """The bytes the heat field's compiled tick moves (one thread, explicit solver): each agent's footprint
    box read and written (16 B a cell; (2 reach)^d cells, the mean over agents' offsets), the source's
    integral reading the coverage (and a non-uniform target) over the target's support box, then per substep
    the stencil reading and writing u over the grid, and the source's pass reading and writing u and reading
    the coverage (and the target) over the box. Everything else a step does (kinematics, sampling, the
    consensus, the stencil's arithmetic) is not counted."""
    fast = explorer.field._fast
    if not fast.explicit:
        raise ValueError("the count is the explicit solver's")
    b = fast.support
    box = max(0, int(b[1] - b[0])) * max(0, int(b[3] - b[2])) * max(0, int(b[5] - b[4]))
    reads = 8 * (1 if fast.p_uniform > 0 else 2)  # the coverage (and the target) of a box cell
    footprint = (2.0 * fast.reach) ** (3 if fast.coverage.shape[2] > 1 else 2)
    stamp = 16 * len(explorer.agents) * footprint
    return int(stamp + reads * box + fast.n_sub * (16 * fast.u.size + (16 + reads) * box))


def stream_bandwidth(cells: int, repeats: int = 200) -> float:
    """Bytes per second of numpy's a + b into c (two reads, one write) over arrays of ``cells`` doubles,
    the field's working set: the rate its memory traffic could reach on this machine, caches included."""
    a, b, c = np.ones(cells), np.ones(cells), np.empty(cells)
    np.add(a, b, out=c)
    best = math.inf
    for _ in range(5):
        start = time.perf_counter()
        for _ in range(repeats):
            np.add(a, b, out=c)
        best = min(best, (time.perf_counter() - start) / repeats)
    return 24 * cells / best


def kernel_floors(scenario: Scenario, variants: tuple[str, ...]) -> dict[str, dict]:
    """Each variant's field memory floor: its bytes per step over the bandwidth measured here (once, on the
    field's working set), as steps/s; the step cannot beat it, and its arithmetic comes on top."""
    robot = make_robot(scenario.robot)
    explorers = {v: make_policy(scenario, robot, v) for v in variants}
    bandwidth = stream_bandwidth(next(iter(explorers.values())).field._fast.u.size)
    out = {}
    for v, explorer in explorers.items():
        nbytes = field_bytes_per_step(explorer)
        out[v] = {"bytes_per_step": nbytes, "bandwidth_gb_s": round(bandwidth / 1e9, 1),
                  "floor_steps_per_s": round(bandwidth / nbytes, 1)}
    return out


def obstacle_cost(steps: int, repeats: int) -> dict:
    """The whole-body explorer among known obstacles (table.toml: insulated walls, no target inside them) against
    the same scenario without them, interleaved, one thread; and the robot's margin from them (the obstacle
    damper) per tick along the same ticks."""
    table = _with_backend(load_scenario(SCENARIO_DIR / "table.toml"), "numba")
    bare = replace(table, obstacles=())
    walled, bare_rates = [], []
    for _ in range(repeats):
        rate, q_dots = _rate(table, "links5-7", steps, 1)
        walled.append(rate)
        bare_rates.append(_rate(bare, "links5-7", steps, 1)[0])
    robot = make_robot(table.robot)
    guard = obstacle_clearance(robot, table.obstacle_shapes())
    with collision_checker(robot) as body:
        q = initial_configuration(robot, table.start_box(), start_rng(trial_seed(0, 0)), body)
    start = time.perf_counter()
    for q_dot in q_dots:  # the explorer's ticks from trial 0's start, as _rate took them
        guard.guard(q, q_dot)
        q = q + q_dot * table.run.dt
    w, b = statistics.median(walled), statistics.median(bare_rates)
    return {"walled_steps_per_s": round(w, 1), "bare_steps_per_s": round(b, 1), "cost_ratio": round(b / w, 2),
            "obstacles": len(table.obstacle_shapes()),
            "guard_us_per_tick": round((time.perf_counter() - start) / len(q_dots) * 1e6, 1)}


def measure(steps: int, repeats: int, threads: int) -> dict:
    """Fast-path rates with 1 and with ``threads`` numba threads, and the reference, in one run."""
    cube = load_scenario(SCENARIO_DIR / "cube_kinematic.toml")
    planar = load_scenario(SCENARIO_DIR / "planar_x.toml")
    fast = _with_backend(cube, "numba")
    rates = {}
    threads = set_threads(threads)
    for n in sorted({1, threads}):
        set_threads(n)
        rates[n] = {"wholebody": _rate(fast, "links5-7", steps, repeats),
                    "ee": _rate(fast, "ee", steps, repeats)[0],
                    "planar": _rate(_with_backend(planar, "numba"), "active", steps, repeats)[0],
                    "smc_wholebody": _rate(fast, "smc-links5-7", steps, repeats)[0],
                    "smc_ee": _rate(fast, "smc-ee", steps, repeats)[0]}
    set_threads(1)
    obstacles = obstacle_cost(steps, repeats)
    floors = kernel_floors(fast, ("links5-7", "ee"))
    ref_steps = min(steps, max(10, steps // 10))
    ref, ref_qd = _rate(_with_backend(cube, "numpy"), "links5-7", ref_steps, max(1, repeats // 2))
    ind_steps = min(steps, max(20, steps // 3))
    independent = {"wholebody": _independent_rate(cube, "links5-7", ind_steps, repeats),
                   "ee": _independent_rate(cube, "ee", ind_steps, repeats)}
    best = rates[threads]
    wb, wb_qd = best["wholebody"]
    diff = float(np.abs(wb_qd[:ref_steps] - ref_qd).max())
    return {
        "wholebody_steps_per_s": round(wb, 1),
        "ee_steps_per_s": round(best["ee"], 1),
        "reference_wholebody_steps_per_s": round(ref, 1),
        "speedup_vs_reference": round(wb / ref, 1),
        "planar_active_steps_per_s": round(best["planar"], 1),
        "smc_wholebody_steps_per_s": round(best["smc_wholebody"], 1),
        "smc_ee_steps_per_s": round(best["smc_ee"], 1),
        "threads": threads,
        "single_thread": {"wholebody_steps_per_s": round(rates[1]["wholebody"][0], 1),
                          "speedup_vs_reference": round(rates[1]["wholebody"][0] / ref, 1),
                          "ee_steps_per_s": round(rates[1]["ee"], 1),
                          "planar_active_steps_per_s": round(rates[1]["planar"], 1),
                          "smc_wholebody_steps_per_s": round(rates[1]["smc_wholebody"], 1),
                          "smc_ee_steps_per_s": round(rates[1]["smc_ee"], 1)},
        "floor": {"wholebody": {**floors["links5-7"], "ratio": round(floors["links5-7"]["floor_steps_per_s"]
                                                                    / rates[1]["wholebody"][0], 2)},
                  "ee": {**floors["ee"], "ratio": round(floors["ee"]["floor_steps_per_s"] / rates[1]["ee"], 2)}},
        "independent": {
            "what": "numpy, eq. 7 vectorised over the agents (bench.vectorised_stamp), the rest the reference's",
            **{f"{name}_steps_per_s": round(independent[name][0], 1) for name in independent},
            "wholebody_speedup": round(rates[1]["wholebody"][0] / independent["wholebody"][0], 1),
            "ee_speedup": round(rates[1]["ee"] / independent["ee"][0], 1),
            "max_abs_q_dot_difference": float(np.abs(rates[1]["wholebody"][1][:ind_steps]
                                                     - independent["wholebody"][1]).max())},
        "max_abs_q_dot_difference": diff,
        "obstacles": obstacles,
        "agents": cube.variant("links5-7").agents,
        "grid": list(cube.grid.shape),
        "peak_rss_mb": round(resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024, 1),
    }


#: Largest |q_dot| difference [rad/s] accepted between the fast path and the reference.
AGREEMENT = 1e-6

class _Timed:
    """Wraps a callable: ``seconds`` of wall time spent in its calls."""

    def __init__(self, fn: Callable) -> None:
        self.fn, self.seconds = fn, 0.0

    def __call__(self, *args, **kwargs):  # noqa: ANN002, ANN003, ANN204
        start = time.perf_counter()
        result = self.fn(*args, **kwargs)
        self.seconds += time.perf_counter() - start
        return result


#: The variant whose HEDAC target is the belief, timed beside the default one; the scenario whose belief variant
#: keeps a belief over an object's pose (timed before its first touch: the object out of reach).
#: The scenarios of the pose beliefs timed: the can among primitive clutter, the bracket (a mesh) by the arch (one).
BELIEF_VARIANT, POSE_SCENARIO, MESH_SCENARIO = "links5-7-belief", "table.toml", "parts.toml"


def realtime_factor(robot_seconds: float, variant: str = "links5-7", scenario: str = "localization.toml") -> dict:
    """Robot time over wall time of one headless localization trial of ``scenario`` (a bundled file; by default
    the default scenario).

    The ball is out of reach so the run lasts ``robot_seconds``: the scenario's
    detector (the momentum observer on the simulated joint sensors) and the
    ground-truth contact detector beside it, as in a trial; physics at the
    scenario's rate, control at its tick, 800 agents. The wall time per control
    tick is split into the explorer's, the detector's (the observer, every
    physics step), the belief's (free space and, for a belief variant, the
    HEDAC target every few ticks; counted in the rest) and the rest, of which
    PyBullet's physics steps (``stepSimulation``) and the robot's self-clearance
    (its velocity damper on each command) are timed apart (the rest: commands,
    state reads, the ground truth). So are the motion generator (its servo steps
    and aims, and the servo commands: once a tick without limits) and the motion
    meter (scoring). A contact isolation, which runs only at a
    detection, is timed on its own.
    """
    from wbloc.experiments.localization import LocalizationTrial, explore

    s = load_scenario(SCENARIO_DIR / scenario)
    s = replace(s, world=replace(s.world, budget_s=robot_seconds))
    with LocalizationTrial(s, variant, 0, free_motion=True) as trial:
        explorer, detector = trial.policy, trial.detector
        explorer.tick(trial.search.q)  # compile
        timed_tick = _Timed(explorer.tick)
        explorer.tick = timed_tick
        timed_detector = _Timed(detector.after_step)
        detector.after_step = timed_detector
        world = trial.search.world
        timed_physics = _Timed(world._step_simulation)
        world._step_simulation = timed_physics  # World.step reads the bound method off the instance
        clearance = trial.search.clearance
        timed_clearance = _Timed(clearance.guard) if clearance is not None else None
        if clearance is not None:
            clearance.guard = timed_clearance
        sends: list[tuple[int, np.ndarray]] = []  # (physics step, servo command): the floor replays them
        send = world._send

        def traced_send(q_dot: np.ndarray) -> None:
            sends.append((world._steps, np.array(q_dot, dtype=float)))
            send(q_dot)

        motion = [_Timed(traced_send)]
        world._send = motion[0]
        q0 = trial.search.q.copy()
        steps0 = world._steps
        if world.generator is not None:
            motion += [_Timed(world.generator.advance), _Timed(world.generator.aim)]
            world.generator.advance, world.generator.aim = motion[1:]
        timed_meter = _Timed(trial.meter.after_step)
        trial.meter.after_step = timed_meter
        tracker = trial.tracker
        timed_belief = _Timed(tracker.after_tick) if tracker is not None else None
        if tracker is not None:
            tracker.after_tick = timed_belief
        start = time.perf_counter()
        explore(trial.search, explorer)
        wall = time.perf_counter() - start
        search = trial.search
        isolation_ms = None
        monitor = getattr(detector, "monitor", None)
        if monitor is not None:
            residual = monitor.thresholds * 3.0
            monitor.isolator.isolate(search.q, residual)  # warm
            times = []
            for _ in range(5):
                t0 = time.perf_counter()
                monitor.isolator.isolate(search.q, residual)
                times.append(time.perf_counter() - t0)
            isolation_ms = round(statistics.median(times) * 1e3, 2)
    ticks = len(search.curve)
    floor = physics_floor(s, q0, [(k - steps0, q_dot) for k, q_dot in sends if k >= steps0],
                          world._steps - steps0)
    return {"robot_s": robot_seconds, "wall_s": round(wall, 3), "realtime_factor": round(robot_seconds / wall, 1),
            "floor_us_per_tick": round(floor / ticks * 1e6, 1),
            "floor_realtime_factor": round(robot_seconds / floor, 1),
            "ratio_to_floor": round(wall / floor, 2),
            "explorer_us_per_tick": round(timed_tick.seconds / ticks * 1e6, 1),
            "detector_us_per_tick": round(timed_detector.seconds / ticks * 1e6, 1),
            "rest_us_per_tick": round((wall - timed_tick.seconds - timed_detector.seconds) / ticks * 1e6, 1),
            "physics_us_per_tick": round(timed_physics.seconds / ticks * 1e6, 1),
            "belief_us_per_tick": round(timed_belief.seconds / ticks * 1e6, 1) if timed_belief else None,
            "clearance_us_per_tick": round(timed_clearance.seconds / ticks * 1e6, 1) if timed_clearance else None,
            "motion_us_per_tick": round(sum(t.seconds for t in motion) / ticks * 1e6, 1),
            "meter_us_per_tick": round(timed_meter.seconds / ticks * 1e6, 1), "limits": s.robot.limits,
            "isolation_ms_per_detection": isolation_ms, "detector": s.detector.kind, "sensing": s.sensing.preset,
            "environment_detections": search.environment_detections, "false_alarms": search.false_alarms,
            "agents": len(explorer.agents), "control_hz": round(1 / s.run.dt), "physics_hz": s.world.physics_hz}


def physics_floor(s: Scenario, q0: np.ndarray, sends: list[tuple[int, np.ndarray]], steps: int) -> float:
    """Wall time [s] of PyBullet alone along a trial's servo commands: the floor and the Panda with its
    dynamics and self-collision (no ball: the timed trial keeps it out of reach), from the trial's start at
    rest, the same velocity commands before the same physics steps, and nothing else (no sensing, control,
    detection or scoring): the floor a trial runs against."""
    from wbloc.sim.world import World

    world = World(s.world.physics_hz, False, s.robot.base, control_dt=s.run.dt, dynamics=s.robot.dynamics,
                  self_collision=s.robot.self_collision)
    try:
        world.reset_arm(q0)
        send, step = world._send, world._step_simulation
        i, n = 0, len(sends)
        start = time.perf_counter()
        for k in range(steps):
            while i < n and sends[i][0] == k:
                send(sends[i][1])
                i += 1
            step()
        return time.perf_counter() - start
    finally:
        world.close()


def realtime(robot_seconds: float, repeats: int, threads: int) -> dict:
    """:func:`realtime_factor` with 1 and with ``threads`` numba threads, runs interleaved; medians."""
    threads = set_threads(threads)
    runs: dict[int | str, list[dict]] = {n: [] for n in sorted({1, threads})}
    runs[BELIEF_VARIANT] = []
    runs[POSE_SCENARIO] = []
    runs[MESH_SCENARIO] = []
    for _ in range(repeats):
        for n, done in runs.items():
            set_threads(1 if isinstance(n, str) else n)
            done.append(realtime_factor(robot_seconds, "links5-7" if isinstance(n, int) else BELIEF_VARIANT,
                                        n if n in (POSE_SCENARIO, MESH_SCENARIO) else "localization.toml"))
    set_threads(1)
    median = {n: sorted(done, key=lambda r: r["wall_s"])[len(done) // 2] for n, done in runs.items()}
    keys = ("realtime_factor", "floor_us_per_tick", "floor_realtime_factor", "ratio_to_floor",
            "explorer_us_per_tick", "detector_us_per_tick", "rest_us_per_tick",
            "physics_us_per_tick", "belief_us_per_tick", "clearance_us_per_tick", "motion_us_per_tick",
            "meter_us_per_tick")
    return {**median[threads], "threads": threads, "repeats": repeats,
            "single_thread": {k: median[1][k] for k in keys},
            "belief_single_thread": {k: median[BELIEF_VARIANT][k] for k in keys},
            "pose_belief_single_thread": {k: median[POSE_SCENARIO][k] for k in keys},
            "mesh_belief_single_thread": {k: median[MESH_SCENARIO][k] for k in keys}}


#: Seconds a process with the compiled kernels cached may take to its first trial.
STARTUP_GOAL_S = 5.0
#: The variant whose first trial :func:`first_trial` reaches.
STARTUP_VARIANT = "links5-7"
#: The phases of :func:`first_trial`, in order.
STARTUP_PHASES = ("imports_s", "rehearsal_s", "scene_s")


def first_trial(spawned: float) -> dict[str, float]:
    """What ``wbloc run`` of the default scenario does up to its first trial, in a process started at
    ``spawned`` (``time.time()``): seconds of the imports (the interpreter's start included), of the
    scenario read and rehearsed (:func:`~wbloc.experiments.trial.rehearse`, one numba thread), and of
    trial 0 of :data:`STARTUP_VARIANT`'s scene with its first control tick, on one numba thread as a worker
    runs it."""
    from wbloc.experiments.localization import LocalizationTrial
    from wbloc.experiments.trial import rehearse

    imported = time.time()
    scenario = read_scenario(DEFAULT_SCENARIO).scenario
    rehearse(scenario)
    rehearsed = time.time()
    set_threads(1)
    with LocalizationTrial(scenario, STARTUP_VARIANT, 0) as trial:
        tick = trial.policy.tick(trial.search.q)
        trial.search.advance(tick.q_dot, tick.ergodicity)
        reached = time.time()
    return dict(zip(STARTUP_PHASES, (imported - spawned, rehearsed - imported, reached - rehearsed)))


def _fresh_first_trial() -> dict[str, float]:
    """:func:`first_trial` in a new Python process (its output on stderr passed through)."""
    code = "import json, sys; from wbloc.bench import first_trial; print(json.dumps(first_trial(float(sys.argv[1]))))"
    done = subprocess.run([sys.executable, "-c", code, repr(time.time())], stdout=subprocess.PIPE, text=True,
                          check=True, timeout=900)
    return json.loads(done.stdout.splitlines()[-1])


def startup(repeats: int) -> dict:
    """Medians of :func:`first_trial` over ``repeats`` fresh processes with the kernels cached: one process
    before them fills numba's cache if need be (its total is ``first_process_s``, ``cached`` whether the
    kernels were cached before it)."""
    from wbloc.hedac import kernels_cached

    cached = kernels_cached()
    first = sum(_fresh_first_trial().values())
    runs = [_fresh_first_trial() for _ in range(repeats)]
    phases = {k: round(statistics.median(r[k] for r in runs), 2) for k in STARTUP_PHASES}
    total = statistics.median(sum(r.values()) for r in runs)
    return {**phases, "total_s": round(total, 2), "goal_s": STARTUP_GOAL_S, "met": total <= STARTUP_GOAL_S,
            "repeats": repeats, "cached": cached, "first_process_s": round(first, 2), "variant": STARTUP_VARIANT,
            "variants_rehearsed": len(read_scenario(DEFAULT_SCENARIO).scenario.variants)}


def _print_startup(r: dict) -> None:
    print(f"start-up to the first trial (trial 0 of {r['variant']} after the default scenario's rehearsal of "
          f"{r['variants_rehearsed']} variants), median of {r['repeats']} fresh processes, kernels cached:")
    for key, label in zip(STARTUP_PHASES, ("imports (the interpreter's start too)", "scenario and rehearsal",
                                           "the first trial's scene and tick")):
        print(f"  {label:<40}{r[key]:>7.2f} s")
    verdict = "met" if r["met"] else "MISSED"
    print(f"  {'to the first trial':<40}{r['total_s']:>7.2f} s  (goal: at most {r['goal_s']:g} s: {verdict})")
    before = "compiled the kernels" if not r["cached"] else "the kernels already cached"
    print(f"  the process before them: {r['first_process_s']:.2f} s ({before})")


def main(args: argparse.Namespace) -> int:
    if args.startup:
        r = startup(args.repeats)
        if args.json:
            print(json.dumps(r))
        else:
            _print_startup(r)
        return 0
    if args.realtime:
        r = realtime(args.realtime, args.repeats, args.threads)
        if args.json:
            print(json.dumps(r))
            return 0
        one, n = r["single_thread"], r["threads"]
        print(f"localization trial, {r['agents']} agents, control {r['control_hz']} Hz, physics "
              f"{r['physics_hz']:g} Hz, {r['detector']} detection ({r['sensing']} sensing), {r['robot_s']:g} s of "
              f"robot time, median of {r['repeats']} runs ({r['false_alarms']} false alarms):")
        print(f"{'':28}{'1 thread':>12}{f'{n} threads':>12}")
        print(f"  {'real-time factor':<26}{one['realtime_factor']:>11.1f}x{r['realtime_factor']:>11.1f}x")
        print(f"  {'physics floor':<26}{one['floor_realtime_factor']:>11.1f}x{r['floor_realtime_factor']:>11.1f}x"
              f"  (PyBullet alone along the same commands: {one['floor_us_per_tick']:.0f} us per tick)")
        print(f"  {'trial / floor':<26}{one['ratio_to_floor']:>11.2f}x{r['ratio_to_floor']:>11.2f}x")
        print(f"  {'explorer per tick':<26}{one['explorer_us_per_tick']:>12.0f}{r['explorer_us_per_tick']:>12.0f}  us")
        print(f"  {'detector (observer)':<26}{one['detector_us_per_tick']:>12.0f}{r['detector_us_per_tick']:>12.0f}  us")
        print(f"  {'physics and the rest':<26}{one['rest_us_per_tick']:>12.0f}{r['rest_us_per_tick']:>12.0f}  us")
        print(f"  {'  of which PyBullet steps':<26}{one['physics_us_per_tick']:>12.0f}{r['physics_us_per_tick']:>12.0f}  us")
        if one["clearance_us_per_tick"] is not None:
            print(f"  {'  and self-clearance':<26}{one['clearance_us_per_tick']:>12.0f}"
                  f"{r['clearance_us_per_tick']:>12.0f}  us")
        print(f"  {'  motion generator':<26}{one['motion_us_per_tick']:>12.1f}{r['motion_us_per_tick']:>12.1f}  us"
              f"  (limits = {r['limits']!r}; steps, aims and the servo commands)")
        print(f"  {'  motion meter (scoring)':<26}{one['meter_us_per_tick']:>12.1f}{r['meter_us_per_tick']:>12.1f}  us")
        b = r["belief_single_thread"]
        beside = one["belief_us_per_tick"]
        print(f"  {BELIEF_VARIANT}, 1 thread: {b['realtime_factor']:.1f}x real time, the belief "
              f"{b['belief_us_per_tick']:.0f} us per tick"
              + (f" ({beside:.0f} us tracked beside links5-7)" if beside is not None else ""))
        for key, what in (("pose_belief_single_thread", f"{POSE_SCENARIO} (a belief over the can's pose)"),
                          ("mesh_belief_single_thread", f"{MESH_SCENARIO} (the bracket's pose; a mesh obstacle)")):
            p = r[key]
            print(f"  {BELIEF_VARIANT} of {what}, 1 thread: {p['realtime_factor']:.1f}x real time, the belief "
                  f"{p['belief_us_per_tick']:.0f} us, the margins (its links', the obstacles') "
                  f"{p['clearance_us_per_tick'] or 0.0:.0f} us per tick")
        if r["isolation_ms_per_detection"] is not None:
            print(f"  contact isolation, once per detection: {r['isolation_ms_per_detection']:.1f} ms")
        return 0
    r = measure(args.steps, args.repeats, args.threads)
    r["agree"] = agree = r["max_abs_q_dot_difference"] <= AGREEMENT
    if args.json:
        print(json.dumps(r))
        return 0 if agree else 1
    one, n = r["single_thread"], r["threads"]
    print(f"3-D control step, {r['agents']} active agents on links 5-7, grid {r['grid']}, "
          f"median of {args.repeats} x {args.steps} steps:")
    print(f"{'':28}{'1 thread':>12}{f'{n} threads':>12}")
    print(f"  {'whole body (fast)':<26}{one['wholebody_steps_per_s']:>12.1f}{r['wholebody_steps_per_s']:>12.1f}  steps/s")
    print(f"  {'ee, one agent (fast)':<26}{one['ee_steps_per_s']:>12.1f}{r['ee_steps_per_s']:>12.1f}  steps/s")
    print(f"  {'planar active, 100 x 100':<26}{one['planar_active_steps_per_s']:>12.1f}"
          f"{r['planar_active_steps_per_s']:>12.1f}  steps/s")
    print(f"  {'SMC whole body (baseline)':<26}{one['smc_wholebody_steps_per_s']:>12.1f}"
          f"{r['smc_wholebody_steps_per_s']:>12.1f}  steps/s")
    print(f"  {'SMC ee, one agent':<26}{one['smc_ee_steps_per_s']:>12.1f}{r['smc_ee_steps_per_s']:>12.1f}  steps/s")
    print(f"  {'whole body (reference)':<26}{r['reference_wholebody_steps_per_s']:>12.1f}{'':>12}  steps/s"
          f"  -> fast is {one['speedup_vs_reference']}x (1 thread, as the reference), "
          f"{r['speedup_vs_reference']}x ({n} threads)")
    ind = r["independent"]
    print(f"  {'whole body (numpy, vect.)':<26}{ind['wholebody_steps_per_s']:>12.1f}{'':>12}  steps/s  -> fast is "
          f"{ind['wholebody_speedup']}x (1 thread; eq. 7 vectorised over the agents, the rest the reference's)")
    print(f"  {'ee (numpy, vectorised)':<26}{ind['ee_steps_per_s']:>12.1f}{'':>12}  steps/s  -> fast is "
          f"{ind['ee_speedup']}x; q_dot within {ind['max_abs_q_dot_difference']:.1e} rad/s of the fast path's")
    for name, label in (("wholebody", "whole body"), ("ee", "ee, one agent")):
        f = r["floor"][name]
        print(f"  {label + ' field floor':<26}{f['floor_steps_per_s']:>12.1f}{'':>12}  steps/s  "
              f"({f['bytes_per_step'] / 1e6:.2f} MB a step at {f['bandwidth_gb_s']} GB/s; the step runs at "
              f"1/{f['ratio']:.1f} of it, 1 thread)")
    o = r["obstacles"]
    print(f"  {'whole body among clutter':<26}{o['walled_steps_per_s']:>12.1f}{'':>12}  steps/s  (table.toml, "
          f"{o['obstacles']} known solids: {o['cost_ratio']:.2f}x the cost per tick without them, "
          f"{o['bare_steps_per_s']:.1f} steps/s; the margin from them {o['guard_us_per_tick']:.0f} us per tick)")
    verdict = "agree" if agree else f"DISAGREE (more than {AGREEMENT:g})"
    print(f"fast and reference q_dot {verdict}: largest difference {r['max_abs_q_dot_difference']:.2e} rad/s; "
          f"peak RSS {r['peak_rss_mb']} MB")
    return 0 if agree else 1
