"""One localization trial (paper §IV-B): the Panda explores under velocity control until a link touches the ball.

The explorer sees only the robot's joint state; the ball's position and the
contact points are read by the detectors alone. Robot time advances by
control ticks of ``run.dt`` over physics at ``world.physics_hz``.
"""

from __future__ import annotations

import numpy as np

from wbloc import rigs
from wbloc.contact import ContactDetector, Touch, make_detector, other_collisions
from wbloc.render import render_scene
from wbloc.scenario import Scenario
from wbloc.trial import TrialResult, make_explorer, trial_seed
from wbloc.world import World

#: Clearance between the ball and the robot's start configuration [m].
START_CLEARANCE = 0.01
#: Self-collision is checked every this many ticks (it costs about 0.1 ms).
SELF_CHECK_EVERY = 10


def _stream(seed: int, purpose: int) -> np.random.Generator:
    """Independent generators of one trial: 1 = ball position, 2 = sensor noise (3 = random baseline)."""
    return np.random.default_rng(np.random.SeedSequence(seed, spawn_key=(purpose,)))


def place_ball(world: World, scenario: Scenario, rng: np.random.Generator, max_tries: int = 1000) -> np.ndarray:
    """The ball's centre: the scenario's, or uniform with the ball fully inside the cube, clear of the robot."""
    ball = scenario.ball
    if ball.position is not None:
        return np.array(ball.position)
    grid = scenario.grid.grid()
    lo, hi = np.array(grid.lower) + ball.radius, np.array(grid.upper) - ball.radius
    probe = world.add_ball(lo, ball.radius, 0.0, dynamic=False)
    try:
        for _ in range(max_tries):
            centre = rng.uniform(lo, hi)
            world.client.resetBasePositionAndOrientation(probe, centre.tolist(), [0, 0, 0, 1])
            if not world.client.getClosestPoints(world.robot_id, probe, START_CLEARANCE):
                return centre
    finally:
        world.client.removeBody(probe)
    raise RuntimeError("no ball position clear of the robot's start configuration")


def _touch_fields(touch: Touch | None, ball_centre: np.ndarray, radius: float) -> dict:
    if touch is None or touch.point is None:
        return {"link": None, "body": None, "contact_point": None, "estimate": None, "estimate_error_m": None}
    # the normal points from the ball towards the robot: the centre lies one radius behind the point
    estimate = touch.point - radius * touch.normal
    return {"link": touch.link, "body": touch.body, "contact_point": [float(v) for v in touch.point],
            "estimate": [float(v) for v in estimate],
            "estimate_error_m": float(np.linalg.norm(estimate - ball_centre))}


def run_localization_trial(scenario: Scenario, variant_name: str, trial: int, snapshot: bool = False) -> TrialResult:
    """Explore until the detector reports a touch on the ball, or until ``world.budget_s``."""
    seed = trial_seed(scenario.run.seed, trial)
    dt, budget = scenario.run.dt, scenario.world.budget_s
    with World.from_config(scenario.world, scenario.robot.base, control_dt=dt) as world:
        panda = world.panda
        explorer = make_explorer(scenario, panda, variant_name, trial)
        start_rng = np.random.default_rng(seed)
        q0 = rigs.initial_configuration(panda, explorer.field.grid, start_rng)
        world.reset_arm(q0)
        centre = place_ball(world, scenario, _stream(seed, 1))
        ball = world.add_ball(centre, scenario.ball.radius, scenario.ball.mass, scenario.ball.dynamic)
        while world.client.getClosestPoints(world.robot_id, ball, START_CLEARANCE):  # a fixed ball in the way
            q0 = rigs.initial_configuration(panda, explorer.field.grid, start_rng)
            world.reset_arm(q0)
        truth = ContactDetector(world, ball)
        detector = truth if scenario.detector.kind == "contact" else make_detector(
            world, scenario.detector, ball, _stream(seed, 2))
        curve, path = [], [q0]
        false_detections, others = 0, set()
        found: Touch | None = None
        for tick in range(int(round(budget / dt))):
            q = world.joint_state()[0]
            command = explorer.tick(q)
            world.command(command.q_dot)
            world.tick()
            curve.append(command.ergodicity)
            path.append(q)
            others.update(other_collisions(world, ball, check_self=tick % SELF_CHECK_EVERY == 0))
            touch = detector.check()
            if touch is not None:
                if touch.on_ball:
                    found = touch
                    break
                false_detections += 1
                detector.reset()
        first_truth = truth.check()
        image = None
        if snapshot:
            grid = scenario.grid.grid()
            world.add_outline(grid.lower, grid.upper)
            image = render_scene(world.client, target=np.add(grid.lower, grid.upper) / 2, distance=1.35, yaw=50.0)
        time_s = float(found.time_s) if found else None
        record = {
            "variant": variant_name, "trial": trial, "seed": seed, "found": found is not None,
            "time_s": time_s, "detector": scenario.detector.kind,
            **_touch_fields(found, centre, scenario.ball.radius),
            "ball_position": [float(v) for v in centre],
            "true_touch_s": float(first_truth.time_s) if first_truth else None,
            "detection_delay_s": (time_s - first_truth.time_s) if (found and first_truth) else None,
            "false_detections": false_detections,
            "other_collisions": sorted(others),
            "budget_s": budget, "agents": len(explorer.agents),
            "ergodic_final": float(curve[-1]) if curve else None,
        }
    return TrialResult(record, np.array(curve), np.array(path), image)
