"""One localization trial (paper §IV-B): the Panda explores under velocity control until a link touches the ball.

The explorer sees only the robot's joint state; the ball's position and the
contact points are read by the detectors alone. Robot time advances by
control ticks of ``run.dt`` over physics at ``world.physics_hz``.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from wbloc import rigs
from wbloc.contact import ContactDetector, Touch, make_detector, other_collisions
from wbloc.render import render_scene
from wbloc.scenario import Scenario
from wbloc.trial import BALL, SENSOR_NOISE, TrialResult, make_explorer, trial_seed, trial_stream
from wbloc.world import World

#: Clearance between the ball and the robot's start configuration [m].
START_CLEARANCE = 0.01
#: Contacts with the floor and other bodies are looked up every this many ticks
#: (0.1 s at 50 Hz) and at every detection; self-collision, which costs about
#: 0.1 ms, every SELF_CHECK_EVERY ticks (a multiple of it).
OTHERS_CHECK_EVERY = 5
SELF_CHECK_EVERY = 10


def place_ball(world: World, scenario: Scenario, rng: np.random.Generator, max_tries: int = 1000) -> np.ndarray:
    """The ball's centre: the scenario's, or uniform with the ball fully inside the cube, clear of the robot."""
    ball = scenario.ball
    if ball.position is not None:
        return np.array(ball.position)
    box = scenario.target_box()
    lo, hi = np.array(box.lower) + ball.radius, np.array(box.upper) - ball.radius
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


class Exploration(NamedTuple):
    """How one exploration ended: the touch on the ball (None at the budget) and what came before."""

    touch: Touch | None
    false_detections: int
    other_collisions: set[str]
    curve: np.ndarray  # ergodicity per tick
    path: np.ndarray   # measured joint configuration per tick


def explore(world: World, explorer, detector, ball: int, budget_s: float) -> Exploration:
    """Velocity-control ticks: measure q, run the explorer, command q_dot, step physics, ask the detector.

    A detection without the ball in contact (floor, self) is false: the
    detector is re-armed, and a run of consecutive false ticks counts as one
    false detection. The first detection on the ball ends the run. What else
    the robot touches is sampled (see OTHERS_CHECK_EVERY).
    """
    q = world.joint_state()[0]
    curve, path = [], [q]
    false_detections, others, in_false = 0, set(), False
    for tick in range(int(round(budget_s / world.control_dt))):
        command = explorer.tick(q)
        world.command(command.q_dot)
        world.tick()
        q = world.joint_state()[0]
        curve.append(command.ergodicity)
        path.append(q)
        touch = detector.check()
        if touch is not None or tick % OTHERS_CHECK_EVERY == 0:
            others.update(other_collisions(world, ball, check_self=tick % SELF_CHECK_EVERY == 0))
        if touch is not None and touch.on_ball:
            return Exploration(touch, false_detections, others, np.array(curve), np.array(path))
        if touch is not None:
            false_detections += not in_false
            detector.reset()
        in_false = touch is not None
    return Exploration(None, false_detections, others, np.array(curve), np.array(path))


def run_localization_trial(scenario: Scenario, variant_name: str, trial: int, snapshot: bool = False) -> TrialResult:
    """Explore until the detector reports a touch on the ball, or until ``world.budget_s``."""
    seed = trial_seed(scenario.run.seed, trial)
    dt, budget = scenario.run.dt, scenario.world.budget_s
    with World.from_config(scenario.world, scenario.robot.base, control_dt=dt) as world:
        panda = world.panda
        explorer = make_explorer(scenario, panda, variant_name, trial)
        start_rng = np.random.default_rng(seed)
        q0 = rigs.initial_configuration(panda, scenario.target_box(), start_rng)
        world.reset_arm(q0)
        centre = place_ball(world, scenario, trial_stream(seed, BALL))
        ball = world.add_ball(centre, scenario.ball.radius, scenario.ball.mass, scenario.ball.dynamic)
        while world.client.getClosestPoints(world.robot_id, ball, START_CLEARANCE):  # a fixed ball in the way
            q0 = rigs.initial_configuration(panda, scenario.target_box(), start_rng)
            world.reset_arm(q0)
        truth = ContactDetector(world, ball)
        detector = truth if scenario.detector.kind == "contact" else make_detector(
            world, scenario.detector, ball, trial_stream(seed, SENSOR_NOISE))
        run = explore(world, explorer, detector, ball, budget)
        found, first_truth = run.touch, truth.check()
        image = None
        if snapshot:
            box = scenario.target_box()
            world.add_outline(box.lower, box.upper)
            image = render_scene(world.client, target=np.add(box.lower, box.upper) / 2, distance=1.35, yaw=50.0)
        time_s = float(found.time_s) if found else None
        record = {
            "variant": variant_name, "trial": trial, "seed": seed, "found": found is not None,
            "time_s": time_s, "detector": scenario.detector.kind,
            **_touch_fields(found, centre, scenario.ball.radius),
            "ball_position": [float(v) for v in centre],
            "true_touch_s": float(first_truth.time_s) if first_truth else None,
            "detection_delay_s": (time_s - first_truth.time_s) if (found and first_truth) else None,
            "false_detections": run.false_detections,
            "other_collisions": sorted(run.other_collisions),
            "budget_s": budget, "agents": len(explorer.agents),
            "ergodic_final": float(run.curve[-1]) if len(run.curve) else None,
        }
    return TrialResult(record, run.curve, run.path, image)
