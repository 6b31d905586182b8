"""A stalled explorer backs off towards the middle of its joint ranges, and only a stalled one."""

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from wbloc import load_scenario
from wbloc.experiments import SCENARIO_DIR
from wbloc.experiments.localization import LocalizationTrial, explore
from wbloc.errors import ScenarioError
from wbloc.hedac.retreat import RETREAT_GAIN, RETREAT_RATE, Retreat
from wbloc.robots.base import JointLimits

DT = 0.02


def test_a_stall_backs_off_towards_its_home_for_its_time_then_hands_back() -> None:
    home, q = np.zeros(7), np.linspace(-1.0, 1.0, 7)
    limits = JointLimits(np.full(7, -2.0), np.full(7, 2.0), np.full(7, 2.0))
    retreat = Retreat(stall_s=1.0, stall_m=0.03, retreat_s=0.5, dt=DT, limits=limits)
    assert np.array_equal(retreat.home, home)
    still = np.array([[0.5, 0.0, 0.3], [0.6, 0.1, 0.3]])
    command = np.full(7, 0.01)
    out = [retreat.command(q, still + 0.001 * k / 50, command) for k in range(50)]
    assert all(np.array_equal(c, command) for c in out)  # a window not yet full is no stall
    backing = [retreat.command(q, still, command) for _ in range(int(0.5 / DT))]
    expected = np.clip(RETREAT_GAIN * (home - q), -RETREAT_RATE, RETREAT_RATE)
    assert all(np.array_equal(c, expected) for c in backing) and retreat.retreats == 1
    assert np.all(np.sign(expected[q != 0]) == -np.sign(q[q != 0]))  # towards home
    assert np.array_equal(retreat.command(q, still, command), command)  # handed back, a new window begins


@given(st.floats(0.031, 0.5), st.integers(0, 2))
@settings(max_examples=30, deadline=None)
def test_a_body_that_moves_its_distance_in_every_window_never_retreats(step: float, body: int) -> None:
    """One body's point moving ``step`` per window (the others still) is no stall."""
    limits = JointLimits(np.zeros(7), np.full(7, 2.0), np.full(7, 2.0))
    retreat = Retreat(stall_s=0.5, stall_m=0.03, retreat_s=0.5, dt=DT, limits=limits)
    points = np.zeros((3, 3))
    command = np.ones(7)
    for k in range(400):
        points[body, 0] = step * k / 25
        assert np.array_equal(retreat.command(np.zeros(7), points, command), command)
    assert retreat.retreats == 0


def test_the_retreat_keeps_a_slow_robots_velocity_limits() -> None:
    limits = JointLimits(np.full(3, -3.0), np.full(3, 3.0), np.array([0.3, 0.1, 1.0]))
    retreat = Retreat(stall_s=0.1, stall_m=0.03, retreat_s=1.0, dt=DT, limits=limits)
    q, points = np.array([2.0, -2.0, 0.1]), np.zeros((2, 2))
    commands = [retreat.command(q, points, np.zeros(3)) for _ in range(10)]
    assert retreat.retreats == 1
    np.testing.assert_allclose(commands[-1], [-0.3, 0.1, -2 * 0.1])  # the limits, else the gain


def test_table_backs_off_towards_mid_range_and_without_a_window_nothing_does() -> None:
    from wbloc.experiments import builders
    s = load_scenario(SCENARIO_DIR / "table.toml")
    assert s.control.stall_s > 0
    robot = builders.make_robot(s.robot)
    retreat = builders.make_policy(s, robot, "links5-7").retreat
    assert retreat is not None
    np.testing.assert_allclose(retreat.home, (robot.limits.lower + robot.limits.upper) / 2)
    bare = s.with_values({"control.stall_s": 0})
    assert builders.make_policy(bare, robot, "links5-7").retreat is None


@pytest.mark.parametrize("values,field", [({"control.stall_s": 0.03}, "control.stall_s"),
                                          ({"control.retreat_s": 0.01}, "control.retreat_s")])
def test_a_window_or_retreat_shorter_than_its_ticks_is_refused_naming_it(values: dict, field: str) -> None:
    s = load_scenario(SCENARIO_DIR / "table.toml")
    with pytest.raises(ScenarioError) as caught:
        s.with_values(values).check()
    assert caught.value.field == field and "\n" not in str(caught.value)


@pytest.mark.parametrize("stall_s,found", [(0.0, False), (None, True)])
def test_the_arm_wedged_among_the_clutter_is_freed_by_backing_off(stall_s, found) -> None:
    """Trial 46 of table.toml's links5-7 (root seed 0) wedges for its 120 s (joints at their limits, a link at
    the margin); backing off, it finds the can."""
    s = load_scenario(SCENARIO_DIR / "table.toml")
    if stall_s is not None:
        s = s.with_values({"control.stall_s": stall_s})
    with LocalizationTrial(s, "links5-7", 46) as trial:
        touch = explore(trial.search, trial.policy)
        assert (touch is not None) == found
        retreat = trial.policy.retreat
        assert (retreat is not None and retreat.retreats > 0) == found
