"""The PyBullet world: time keeping, velocity control within limits, held balls."""

from __future__ import annotations

from collections.abc import Iterator

import numpy as np
import pytest

from wbloc.experiments.scenario import BallConfig
from wbloc.sim import World

Q_READY = np.array([0.0, -0.3, 0.0, -2.2, 0.0, 2.0, 0.8])  # [rad] arm raised, hand 0.48 m up


@pytest.fixture
def world() -> Iterator[World]:
    with World() as w:
        w.reset_arm(Q_READY)
        yield w


def test_world_has_gravity_floor_and_the_panda(world: World) -> None:
    assert world.client.getPhysicsEngineParameters()["gravityAccelerationZ"] == pytest.approx(-9.81)
    assert world.client.getPhysicsEngineParameters()["fixedTimeStep"] == pytest.approx(1 / 240)
    assert world.client.getNumBodies() == 2
    assert world.panda.client is world.client and world.limits is world.panda.model.limits
    assert world.link_names[4] == "panda_link5" and world.link_names[8] == "panda_hand"
    assert world.link_names[-1] == "panda_link0"


def test_world_takes_the_physics_rate() -> None:
    with World(physics_hz=500.0) as w:
        assert w.dt_physics == pytest.approx(1 / 500)
        assert w.client.getPhysicsEngineParameters()["fixedTimeStep"] == pytest.approx(1 / 500)


def test_ticks_average_the_control_period(world: World) -> None:
    steps = [world.tick() for _ in range(50)]  # 1/50 s ticks at 240 Hz: 4.8 steps each
    assert set(steps) == {4, 5}
    assert sum(steps) == 240
    assert world.time_s == pytest.approx(1.0)
    for k in range(1, 51):
        assert abs(sum(steps[:k]) / 240 - k * world.control_dt) <= 0.5 / 240


def test_reset_arm_teleports_at_rest(world: World) -> None:
    world.command(np.full(7, 0.5))
    world.step(20)
    q_new = Q_READY + 0.1
    world.reset_arm(q_new)
    q, qd, _ = world.joint_state()
    np.testing.assert_allclose(q, q_new, atol=1e-12)
    np.testing.assert_array_equal(qd, np.zeros(7))
    world.step(5)  # held still by the motors afterwards
    np.testing.assert_allclose(world.joint_state()[0], q_new, atol=1e-3)


def test_commanded_velocities_are_tracked(world: World) -> None:
    """The direct LCP solver meets feasible velocity commands exactly."""
    q_dot = np.array([0.3, -0.2, 0.4, 0.3, -0.5, 0.4, 1.0])
    for _ in range(50):
        np.testing.assert_array_equal(world.command(q_dot), q_dot)
        world.tick()
        np.testing.assert_allclose(world.joint_state()[1], q_dot, atol=1e-9)


def test_commands_are_clipped_to_the_velocity_limits(world: World) -> None:
    limit = world.limits.velocity
    signs = np.array([1, -1, 1, 1, -1, 1, -1])
    sent = world.command(10.0 * signs)
    np.testing.assert_array_equal(sent, limit * signs)
    for _ in range(8):  # joint 2 lifts the arm at its 87 N m effort limit for 0.1 s
        world.command(10.0 * signs)
        world.tick()
    np.testing.assert_allclose(world.joint_state()[1], limit * signs, rtol=1e-2)


def test_joints_stop_at_the_limits(world: World) -> None:
    limits = world.limits
    hard_lower, hard_upper = world.panda.model.hard_limits
    q_dot = 10.0 * np.array([1, 0, -1, 1, 1, -1, 1])  # full speed into 6 limits
    reached = np.zeros(7, dtype=bool)
    for _ in range(150):  # 3 s
        world.command(q_dot)
        world.tick()
        q = world.joint_state()[0]
        assert np.all(q <= limits.upper + 1e-2) and np.all(q >= limits.lower - 1e-2)
        assert np.all(q < hard_upper) and np.all(q > hard_lower)
        reached |= (q > limits.upper - 1e-3) | (q < limits.lower + 1e-3)
    assert reached.sum() == 6  # every driven joint got to its limit and stopped there


def test_dynamic_ball_is_held_in_place_until_touched(world: World) -> None:
    cfg = BallConfig(dynamic=True)
    ball = world.add_ball((0.0, 0.6, 0.3), cfg.radius, cfg.mass, cfg.dynamic)
    assert world.client.getDynamicsInfo(ball, -1)[0] == pytest.approx(0.057)
    start = world.ball_position(ball)
    world.step(480)  # 2 s
    assert np.linalg.norm(world.ball_position(ball) - start) < 1e-3
    world.client.resetBaseVelocity(ball, [0.1, 0.0, 0.0])  # a push moves it
    world.step(240)
    assert world.ball_position(ball)[0] - start[0] > 0.05


def test_static_ball_has_no_mass_and_stays(world: World) -> None:
    ball = world.add_ball((0.0, 0.6, 0.3), 0.0335, 0.057, dynamic=False)
    assert world.client.getDynamicsInfo(ball, -1)[0] == 0.0
    world.step(240)
    np.testing.assert_allclose(world.ball_position(ball), [0.0, 0.6, 0.3])


def test_same_commands_give_the_same_motion() -> None:
    finals = []
    for _ in range(2):
        with World() as w:
            w.reset_arm(Q_READY)
            for k in range(30):
                w.command(np.sin(0.3 * k + np.arange(7)))
                w.tick()
            finals.append(np.concatenate(w.joint_state()))
    np.testing.assert_array_equal(finals[0], finals[1])


def test_looking_for_a_compliant_ball_only_when_the_arm_can_reach_it_changes_nothing(monkeypatch) -> None:
    """The soft ball is looked for again only once the gap to it may be used up: the same trial, to the bit,
    as looking every physics step."""
    from dataclasses import replace as _replace

    from wbloc import load_scenario, run_trial
    from wbloc.experiments import SCENARIO_DIR
    from wbloc.sim import world as world_module

    s = load_scenario(SCENARIO_DIR / "localization.toml")
    s = _replace(s, world=_replace(s.world, budget_s=4.0), belief=_replace(s.belief, track=False))
    skipping = run_trial(s, "links5-7", 3).to_dict()
    monkeypatch.setattr(world_module, "SOFT_LOOKAHEAD_M", 0.0)  # every step: the gap is never positive
    every_step = run_trial(s, "links5-7", 3).to_dict()
    assert skipping["found"] and skipping == every_step


def _pressed_ball(world: World, friction: float, link: int = 7) -> int:
    """A compliant tennis ball 3 mm into link ``link``'s surface at the arm's pose (the robot's own samples)."""
    from wbloc.experiments import builders

    points = builders.panda_surface(world.panda.model, 0.015)
    pick = np.flatnonzero(points.link == link)[len(np.flatnonzero(points.link == link)) // 2]
    q = world.joint_state()[0]
    states = world.panda.model.link_states(q, [link], points.local[pick][None])
    outward = states.rotation[0] @ points.normal[pick]
    ball = BallConfig(stiffness=12300.0, damping=5.0, friction=friction)
    return world.add_ball(states.point[0] + (ball.radius - 0.003) * outward, ball.radius, ball.mass, False,
                          ball.stiffness, ball.damping, ball.friction)


def test_the_ball_s_friction_stays_in_its_cone_opposes_the_slip_and_holds_at_rest(world: World) -> None:
    """Pressed on the ball, the arm slides over it: the tangential force is within mu F_n, against the
    contact point's velocity once sliding (its spring lags a turning slip by a few steps); stopped, the
    stuck felt holds a tangential force."""
    mu = 0.5
    ball = _pressed_ball(world, mu)
    world.command(np.array([0.3, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0]))  # joint 1 swings the hand across the ball
    sliding, at_edge = [], 0
    for _ in range(24):
        world.step()
        for c in world.contacts(world.robot_id, ball):
            assert c.friction_1 <= mu * c.normal_force * (1 + 1e-9) + 1e-12
            tangent = np.array(c.friction_dir_1) - np.dot(c.friction_dir_1, c.normal_on_b) * np.array(c.normal_on_b)
            state = world.client.getLinkState(world.robot_id, c.link_a, computeLinkVelocity=1)
            velocity = np.array(state[6]) + np.cross(state[7], np.array(c.position_on_a) - np.array(state[0]))
            slip = velocity - np.dot(velocity, c.normal_on_b) * np.array(c.normal_on_b)
            at_edge += c.friction_1 > 0.999 * mu * c.normal_force > 0
            if c.friction_1 > 0:
                sliding.append(float(np.dot(tangent, slip) / np.linalg.norm(slip)))
    # against the slip: exactly while it keeps its direction, the spring's stretch following it when it turns
    assert len(sliding) >= 20 and at_edge >= 5 and max(sliding[:8]) < -0.99 and max(sliding) < -0.5
    world.command(np.zeros(7))
    for _ in range(24):
        world.step()
    rows = [c for c in world.contacts(world.robot_id, ball) if c.normal_force > 0]
    assert rows and max(c.friction_1 for c in rows) > 0.1  # [N] stuck: held while the arm is at rest


def test_a_frictionless_ball_pushes_along_the_normal(world: World) -> None:
    ball = _pressed_ball(world, 0.0)
    world.command(np.array([0.3, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0]))
    world.step(12)
    rows = world.contacts(world.robot_id, ball)
    assert rows and all(c.normal_force > 0 and c.friction_1 == 0.0 for c in rows)


Q_SELF = np.array([-0.28, 1.02, -1.53, -2.87, -0.54, 0.76, -2.33])  # [rad] the hand inside link 1


def test_the_panda_collides_with_itself_but_not_with_its_neighbours() -> None:
    for self_collision in (False, True):
        with World(self_collision=self_collision) as w:
            w.reset_arm(Q_READY)
            w.step(24)  # at rest: link 7 and the hand, and each joint's two links, overlap but do not collide
            assert not [c for c in w.contacts(w.robot_id, w.robot_id) if c.touching]
            w.reset_arm(Q_SELF)
            w.detect_collisions()
            pairs = {(c.link_a, c.link_b) for c in w.contacts(w.robot_id, w.robot_id) if c.distance < 0}
            assert w.panda.self_collision() and bool(pairs) == self_collision


def test_the_robot_touches_the_floor_it_is_pressed_into_and_nothing_when_clear() -> None:
    """World.robot_touching (what the motion meter leaves out of its peaks): the arm folded down into the floor
    touches it; raised, it touches nothing."""
    from wbloc.sim.world import World

    world = World(self_collision=True)
    try:
        for q, touching in (([0, 0, 0, -1.5, 0, 1.5, 0], False), ([0, 1.7, 0, -0.3, 0, 2.0, 0], True)):
            world.reset_arm(np.array(q, dtype=float))
            world.detect_collisions()
            assert world.robot_touching() is touching
            assert touching == any(c.touching and c.body_b == world.floor_id for c in world.contacts(world.robot_id))
    finally:
        world.close()
