"""Proprioceptive touch: the identified Panda, the momentum observer, contact isolation and classification."""

from __future__ import annotations

import json
from collections.abc import Iterator
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
from scipy.stats import poisson

from wbloc import Panda, load_scenario, run_trial
from wbloc.experiments import SCENARIO_DIR, builders
from wbloc.experiments.localization import LocalizationTrial, explore
from wbloc.cli import main
from wbloc.experiments.records import record_from_dict, upgrade_record
from wbloc.experiments.scenario import (CALIBRATION_FILE, FRANKA_THRESHOLDS, SENSING_PRESETS, DetectorConfig,
                                        SensingConfig, joints7)
from wbloc.experiments.seeds import calibration_seed, trial_seed
from wbloc.robots.panda import N_LINKS
from wbloc.sensing import ContactMonitor, MomentumObserver, perturbed
from wbloc.sensing.calibration import false_alarms, rate_upper_bound, thresholds
from wbloc.sensing.clearance import damped_velocity
from wbloc.sensing.isolation import fit_forces
from wbloc.sensing.monitor import AVERAGE_S, RETURN_S
from wbloc.sim import JointSensors, PandaBody, World
from wbloc.sim.sensors import COULOMB_VELOCITY, dahl_friction

Q_READY = np.array([0.0, -0.3, 0.0, -2.2, 0.0, 2.0, 0.8])  # [rad] arm raised, hand 0.48 m up
Q_FLOOR = np.array([0.0, 1.6, 0.0, -0.3, 0.0, 2.5, 0.8])  # leaning forward, the fingers 5 cm above the floor
DATA = Path(__file__).parent / "data"


@pytest.fixture
def world() -> Iterator[World]:
    with World() as w:
        w.reset_arm(Q_READY)
        yield w


def _sensors(world: World, preset: str, rng: np.random.Generator) -> JointSensors:
    s = SensingConfig(preset=preset)
    return JointSensors(world, s.value("friction_viscous"), s.value("friction_coulomb"),
                        s.value("torque_bias_std") * rng.standard_normal(7), s.value("torque_noise_std"), rng)


def _observer(world: World, model: Panda) -> MomentumObserver:
    observer = MomentumObserver(model, gain=100.0, dt=world.dt_physics, gravity=world.gravity)
    q, qd, _ = world.joint_state()
    observer.start(q, qd)
    return observer


def test_the_identified_panda_is_simulated_with_its_inertias() -> None:
    """The generated URDF carries Gaz et al.'s parameters; PyBullet simulates them (not shape-derived
    inertias), and the compiled Newton-Euler equals PyBullet's inverse dynamics on random states."""
    model = Panda()
    assert model.inertia[0][0] == pytest.approx(4.970684) and model.inertia[0][6] > 1.4  # link 7 with the hand
    with PandaBody(model) as body:
        np.testing.assert_allclose(body.model.inertia[2], model.inertia[2], rtol=0, atol=1e-7)
        body.client.setGravity(0.0, 0.0, -9.81)
        rng = np.random.default_rng(5)
        for _ in range(20):
            q = rng.uniform(model.limits.lower, model.limits.upper)
            qd, qdd = rng.uniform(-2, 2, N_LINKS), rng.uniform(-8, 8, N_LINKS)
            np.testing.assert_allclose(body.model.inverse_dynamics(q, qd, qdd), body.inverse_dynamics_pybullet(q, qd, qdd),
                                       rtol=0, atol=1e-9)


def test_inverse_dynamics_equals_pinocchio() -> None:
    """An independent rigid-body library (``pip install pin``) on the same URDF."""
    pin = pytest.importorskip("pinocchio")
    model = Panda()
    reference = pin.buildModelFromUrdf(str(model.urdf))
    data = reference.createData()
    reference.gravity.linear = np.array([0.0, 0.0, -9.81])
    rng = np.random.default_rng(8)
    for _ in range(30):
        q = rng.uniform(model.limits.lower, model.limits.upper)
        qd, qdd = rng.uniform(-2, 2, N_LINKS), rng.uniform(-8, 8, N_LINKS)
        np.testing.assert_allclose(model.inverse_dynamics(q, qd, qdd), pin.rnea(reference, data, q, qd, qdd),
                                   rtol=0, atol=1e-10)


def test_model_errors_are_seeded_and_zero_errors_change_nothing() -> None:
    model = Panda()
    same = perturbed(model, 0.0, 0.0, 0.0, np.random.default_rng(1))
    for a, b in zip(same.inertia, model.inertia):
        np.testing.assert_array_equal(a, b)
    a = perturbed(model, 0.05, 0.005, 0.1, np.random.default_rng(2))
    b = perturbed(model, 0.05, 0.005, 0.1, np.random.default_rng(2))
    np.testing.assert_array_equal(a.inertia[0], b.inertia[0])
    assert 0.01 < np.abs(a.inertia[0] / model.inertia[0] - 1).max() < 0.3


def test_ideal_observer_is_zero_in_free_motion_and_converges_to_the_external_torque(world: World) -> None:
    """Exact model and sensors: round-off while the arm moves; J_p^T f under a known force at a known
    point of links 5, 6, 7 and the hand while it holds still."""
    sensors = _sensors(world, "ideal", np.random.default_rng(0))
    observer = _observer(world, world.panda.model)
    for k in range(240):  # 1 s of varied motion
        world.command(0.6 * np.sin(0.05 * k + np.arange(7)))
        world.step()
        q, qd, tau = sensors.read()
        observer.update(tau, q, qd)
        assert np.abs(observer.residual).max() < 1e-6
    world.command(np.zeros(7))
    model = world.panda.model
    rng = np.random.default_rng(3)
    for index in (4, 5, 6, 8):  # panda_link5, link6, link7, hand
        link = Panda.body_of(index)
        q = world.joint_state()[0]
        local = rng.normal(scale=0.03, size=3)
        states = model.link_states(q, [link], local[None])
        force = rng.normal(size=3) * 10.0
        for _ in range(60):  # 0.25 s: 25 time constants of K_O = 100 / s
            world.client.applyExternalForce(world.robot_id, index, force.tolist(), states.point[0].tolist(),
                                            world.client.WORLD_FRAME)
            world.step()
            q_now, qd_now, tau = sensors.read()
            observer.update(tau, q_now, qd_now)
        expected = states.jacobian[0][:3].T @ force
        np.testing.assert_allclose(observer.residual, expected, atol=0.02 * np.abs(expected).max())
        for _ in range(60):  # released: back to zero
            world.step()
            q_now, qd_now, tau = sensors.read()
            observer.update(tau, q_now, qd_now)
        assert np.abs(observer.residual).max() < 0.05 * np.abs(expected).max()


@pytest.mark.parametrize("cases", [pytest.param(100, marks=pytest.mark.slow), 40])
def test_known_forces_are_isolated_on_their_link_with_panda_sensing(cases: int) -> None:
    """Seeded known forces on links 5, 6, 7 and the hand, the robot at rest (as in the touch-and-release
    probe): the residual's change is isolated on the right link in at least 95 % of the cases, the point
    within 1 cm (median)."""
    rng = np.random.default_rng(11)
    scenario = load_scenario(SCENARIO_DIR / "localization.toml")
    right, errors = 0, []
    with World(dynamics="identified") as world:
        model = perturbed(world.panda.model, 0.05, 0.005, 0.1, np.random.default_rng(12))
        isolator = builders.contact_isolator(model)
        box = scenario.target_box()
        candidates = builders.panda_surface(model, 0.004)
        for case in range(cases):
            q = builders.initial_configuration(model, box, rng, world.panda)
            world.reset_arm(q)
            sensors = _sensors(world, "panda", rng)
            observer = _observer(world, model)
            free = _step_observer(world, sensors, observer, 48)
            link = (5, 6, 7, 7)[case % 4]
            pick = rng.choice(np.flatnonzero(candidates.link == link))
            states = model.link_states(q, [link], candidates.local[pick][None])
            point = states.point[0]
            inward = -(states.rotation[0] @ candidates.normal[pick])
            tangent = np.cross(inward, rng.normal(size=3))
            force = rng.uniform(10, 30) * (inward + 0.3 * tangent / np.linalg.norm(tangent))
            pushed = _step_observer(world, sensors, observer, 48, (link - 1 if link < 7 else 6, point, force))
            found = isolator.isolate(q, pushed - free)
            right += found.link == link
            errors.append(np.linalg.norm(found.point - point))
    print(f"{cases} forces: link right {right}/{cases}, point error median {1000 * np.median(errors):.1f} mm, "
          f"90th percentile {1000 * np.percentile(errors, 90):.1f} mm")
    assert right >= 0.95 * cases
    assert np.median(errors) <= 0.01


def _step_observer(world: World, sensors: JointSensors, observer: MomentumObserver, steps: int,
                   push: tuple[int, np.ndarray, np.ndarray] | None = None) -> np.ndarray:
    """``steps`` physics steps at rest feeding the observer, its mean residual over the last 12 (as the
    monitor's probe averages); ``push`` = (PyBullet link, world point, force)."""
    world.command(np.zeros(7))
    samples = []
    for _ in range(steps):
        if push is not None:
            index, point, force = push
            world.client.applyExternalForce(world.robot_id, index, force.tolist(), point.tolist(),
                                            world.client.WORLD_FRAME)
        world.step()
        q, qd, tau = sensors.read()
        samples.append(observer.update(tau, q, qd).copy())
    return np.mean(samples[-12:], axis=0)


def test_isolation_recovers_a_force_on_a_candidate_point() -> None:
    model = Panda()
    points = builders.panda_surface(model, 0.015)
    q = Q_READY
    rng = np.random.default_rng(4)
    isolator = builders.contact_isolator(model)
    for pick in rng.choice(np.flatnonzero(points.link >= 5), 10, replace=False):
        link = int(points.link[pick])
        states = model.link_states(q, [link], points.local[pick][None])
        force = -8.0 * (states.rotation[0] @ points.normal[pick])  # straight into the surface
        residual = states.jacobian[0][:3].T @ force
        found = isolator.isolate(q, residual)
        assert found.link == link and found.fit < 0.02
        assert np.linalg.norm(found.point - states.point[0]) < 0.01
        _, unexplained = fit_forces(states.jacobian[:, :3], (states.rotation[0] @ points.normal[pick])[None], residual)
        assert unexplained[0] < 1e-6 * np.linalg.norm(residual)


@pytest.mark.parametrize("stiction", [False, True])
def test_a_press_on_the_floor_is_classified_as_environment(stiction: bool) -> None:
    """With or without stiction (with it, the probe's move forward again makes the holds' friction cancel)."""
    s = load_scenario(SCENARIO_DIR / "localization.toml")
    s = replace(s, world=replace(s.world, budget_s=3.0), sensing=replace(s.sensing, stiction=stiction))
    with LocalizationTrial(s, "links5-7", 0, free_motion=True) as trial:
        world, search = trial.world, trial.search
        world.reset_arm(Q_FLOOR)
        q, qd, _ = world.joint_state()
        trial.detector.monitor.start(tuple(q), tuple(qd))
        down = np.array([0.0, 0.3, 0.0, 0.0, 0.0, 0.0, 0.0])  # lean further: the fingers press on the floor
        for _ in range(75):
            search.advance(down)
        assert "floor" in search.others  # the simulator's word, for scoring
        assert search.environment_detections >= 1 and search.touch is None  # the robot's own
        assert trial.detector.detection.kind == "floor" and search.misclassified == 0


@pytest.mark.parametrize("return_s", [0.0, RETURN_S])
def test_the_probe_reaches_both_holds_from_the_same_direction_so_their_friction_cancels(return_s: float) -> None:
    """The stiction each joint holds (the simulator's Dahl state, read here for the test only) over the
    probe's two averaging windows, for the first touches of trials 0-3: without the move forward again
    the free hold's friction is reversed (up to twice the Coulomb level apart); with it, both holds
    differ by under a tenth of it on every joint that moved."""
    s = load_scenario(SCENARIO_DIR / "localization.toml")
    s = replace(s, detector=replace(s.detector, probe_return_s=return_s))
    coulomb = s.sensing.value("friction_coulomb")
    worst = []
    for trial_index in range(4):
        with LocalizationTrial(s, "links5-7", trial_index) as trial:
            monitor, sensors = trial.detector.monitor, trial.detector.sensors
            windows: dict[float, tuple[list, list]] = {}  # per probe (its detection time): held, free

            class Windows:
                def before_step(self) -> None:
                    pass

                def after_step(self) -> None:  # runs after the detector's own step: the probe's clock is now's
                    probe = monitor._probe
                    if probe is not None:
                        held_now, free_now = windows.setdefault(probe.time_s, ([], []))
                        if probe.settled - AVERAGE_S < probe.elapsed <= probe.settled + 1e-9:
                            held_now.append(sensors.friction.copy())
                        elif probe.elapsed > probe.end - AVERAGE_S:
                            free_now.append(sensors.friction.copy())

            trial.world.add_observer(Windows())
            explore(trial.search, trial.policy)
            first = trial.search.first_detection
            assert first is not None
            held, free = windows[first.time_s]  # the first touch's probe
            moved = np.abs(np.mean(held, axis=0)) > 0.5 * coulomb  # joints whose friction had built up
            worst.append(np.max(np.abs(np.mean(held, axis=0) - np.mean(free, axis=0))[moved] / coulomb[moved]))
    print(f"return {return_s} s: largest friction change between the holds / Coulomb level: {np.round(worst, 3)}")
    if return_s > 0:
        assert max(worst) < 0.1
    else:
        assert min(worst) > 1.0


def test_free_exploration_with_the_calibrated_thresholds_gives_no_false_alarm() -> None:
    """60 s of free motion (a trial outside the calibration runs) under the bundled scenario's thresholds: no
    false detection (docs/limits.md: none in 3.6 h held out); a crossing would be dropped by the
    touch-and-release, which finds no contact held."""
    s = load_scenario(SCENARIO_DIR / "localization.toml")
    s = replace(s, world=replace(s.world, budget_s=60.0))
    with LocalizationTrial(s, "links5-7", 37, free_motion=True) as trial:
        explore(trial.search, trial.policy)
        assert trial.search.touch is None
        assert trial.search.false_alarms == trial.search.environment_detections == 0
        print(f"{trial.detector.monitor.dropped} crossings dropped; largest free-motion |r| / threshold: "
              f"{np.abs(np.array(trial.detector.trace)[:, 1:]).max(axis=0) / trial.detector.monitor.thresholds}")


def test_the_ideal_torque_detector_reproduces_the_earlier_records() -> None:
    """``ideal`` sensing, ``torque`` detection and ``pybullet_data`` dynamics on a rigid ball: every field of
    records written before the sensing model existed, to the bit."""
    s = load_scenario(SCENARIO_DIR / "localization.toml")
    s = replace(s, robot=replace(s.robot, dynamics="pybullet_data", limits="none"),
                sensing=SensingConfig(preset="ideal"),
                detector=replace(s.detector, kind="torque", thresholds=(0.1,)),
                ball=replace(s.ball, stiffness=None, damping=None), belief=replace(s.belief, track=False),
                variants=tuple(v for v in s.variants if v.target == "scenario"))
    for line in (DATA / "legacy_localization.jsonl").read_text().splitlines():  # records of schema 1
        earlier = upgrade_record(json.loads(line), schema=1)  # what reading them gives
        assert record_from_dict(json.loads(line), schema=1).to_dict().items() >= earlier.items()
        now = run_trial(s, earlier["variant"], earlier["trial"]).to_dict()
        assert {k: now[k] for k in earlier} == earlier


def test_dahl_friction_holds_any_torque_below_the_coulomb_level_at_rest() -> None:
    """From any state within +-f_c, presliding back and forth keeps it there (whatever the step), and a
    joint at rest holds it unchanged; a reversal retraces another branch (hysteresis)."""
    rng = np.random.default_rng(7)
    fc, qp = 0.3591, 1e-3
    for _ in range(200):
        friction = rng.uniform(-fc, fc)
        for dq in rng.normal(scale=rng.choice([1e-5, 1e-3, 1e-1]), size=20):
            friction = dahl_friction(friction, dq, fc, qp)
            assert abs(friction) <= fc
            assert dahl_friction(friction, 0.0, fc, qp) == friction  # at rest: held
    # a loop of +-2 q_p: going up and coming down pass the same position with different torques
    up, down, friction = [], [], -fc
    for dq in [qp / 10] * 20 + [-qp / 10] * 20 + [qp / 10] * 20:
        friction = dahl_friction(friction, dq, fc, qp)
        (up if dq > 0 else down).append(friction)
    assert down[9] < up[29] - 0.5 * fc  # at the loop's middle position: the torque depends on the way there
    # one large step and many small ones to the same displacement give the same torque (exact integration)
    many = 0.0
    for _ in range(100):
        many = dahl_friction(many, 3 * qp / 100, fc, qp)
    assert many == pytest.approx(dahl_friction(0.0, 3 * qp, fc, qp), rel=1e-12)


def test_the_sensors_read_the_gaz_friction_when_sliding_and_hold_it_at_rest(world: World) -> None:
    """Stiction: at steady sliding tau_J - tau_motor = f_v q_dot + f_c sign(q_dot) (Gaz et al.'s linear
    model); stopped, each joint holds +-f_c in the direction it came from; after a reversal of a few
    presliding displacements the hold and its release differ by 2 f_c (0 with the earlier friction)."""
    s = SensingConfig(preset="panda")
    fv, fc = s.value("friction_viscous"), s.value("friction_coulomb")
    held = {}
    for stiction in (True, False):
        world.reset_arm(Q_READY)
        sensors = JointSensors(world, fv, fc, np.zeros(7), np.zeros(7), np.random.default_rng(0),
                               SensingConfig(preset="panda", stiction=stiction).presliding())
        velocity = np.array([0.2, -0.2, 0.2, 0.2, -0.2, 0.2, -0.2])
        world.command(velocity)
        for _ in range(48):
            world.step()
            q, qd, tau_j = sensors.read()
        tau = world.joint_state()[2]
        if stiction:
            np.testing.assert_allclose(tau_j - tau, fv * qd + fc * np.sign(qd), rtol=0, atol=1e-9)
        world.command(np.zeros(7))
        for _ in range(24):
            world.step()
            hold = sensors.read()[2] - world.joint_state()[2]
        world.command(-0.5 * velocity)  # back off 10 q_p
        for _ in range(24):
            world.step()
            sensors.read()
        world.command(np.zeros(7))
        for _ in range(24):
            world.step()
            release = sensors.read()[2] - world.joint_state()[2]
        held[stiction] = hold - release
    np.testing.assert_allclose(held[True], 2 * fc * np.sign(velocity), rtol=1e-3)  # exp(-10) short
    np.testing.assert_allclose(held[False], 0.0, atol=1e-9)


def test_the_default_scenario_without_the_real_arms_effects_reproduces_its_records() -> None:
    """The bundled scenario without the motion limits, stiction, ball friction and self-collision, with the
    thresholds and the probe bundled before them (panda sensing, momentum detection, the compliant ball):
    every field of stored records, to the bit."""
    s = load_scenario(SCENARIO_DIR / "localization.toml")
    s = replace(s, robot=replace(s.robot, limits="none", self_collision=False),
                sensing=replace(s.sensing, stiction=False), ball=replace(s.ball, friction=0.0),
                detector=replace(s.detector, thresholds=(2.552, 4.614, 3.210, 2.848, 0.894, 0.806, 0.534),
                                 probe_return_s=0.0))
    for line in (DATA / "panda_localization.jsonl").read_text().splitlines():  # records of schema 1
        earlier = upgrade_record(json.loads(line), schema=1)
        now = run_trial(s, earlier["variant"], earlier["trial"]).to_dict()
        assert {k: now[k] for k in earlier} == earlier

def test_sensing_presets_and_overrides() -> None:
    panda = SensingConfig(preset="panda")
    assert panda.value("mass_error") == SENSING_PRESETS["panda"]["mass_error"]
    np.testing.assert_array_equal(panda.value("friction_coulomb"), joints7(SENSING_PRESETS["panda"]["friction_coulomb"]))
    mine = SensingConfig(preset="panda", torque_noise_std=(0.2,))
    np.testing.assert_array_equal(mine.value("torque_noise_std"), np.full(7, 0.2))
    assert SensingConfig().value("com_error_m") == 0.0
    with pytest.raises(ValueError, match="torque_noise_std: give 1 value or 7"):
        SensingConfig(torque_noise_std=(0.1, 0.2))
    assert COULOMB_VELOCITY > 0


def test_thresholds_hold_the_calibration_rate() -> None:
    rng = np.random.default_rng(0)
    traces = [rng.normal(scale=[1, 1, 1, 1, 0.3, 0.3, 0.3], size=(24000, 7)) for _ in range(3)]  # 5 min at 240 Hz
    strict = thresholds(traces, 1 / 240, rate_per_hour=0.0, margin=1.0)
    np.testing.assert_allclose(strict, np.max([np.abs(t).max(axis=0) for t in traces], axis=0))
    assert false_alarms(traces, strict * 1.0001) == 0
    loose = thresholds(traces, 1 / 240, rate_per_hour=7 * 120, margin=1.0)  # 120 crossings per joint-hour
    assert np.all(loose < strict)
    hours = 3 * 24000 / 240 / 3600
    for j in range(7):
        crossings = sum(int(np.count_nonzero((np.abs(t[1:, j]) > loose[j]) & (np.abs(t[:-1, j]) <= loose[j])))
                        for t in traces)
        assert crossings <= 120 * hours + 1


def test_the_monitor_drops_a_crossing_without_contact() -> None:
    """A spike in the measured torque (no contact): the probe finds no lasting change and drops it."""
    model = Panda()
    observer = MomentumObserver(model, 100.0, 1 / 240)
    monitor = ContactMonitor(observer, np.full(7, 0.5), builders.contact_isolator(model),
                             builders.scene_knowledge(model))
    q, qd = Q_READY, np.zeros(7)
    tau = model.inverse_dynamics(q, qd, qd)
    monitor.start(q, qd)
    for k in range(200):
        spike = np.full(7, 20.0) if k == 10 else 0.0
        assert monitor.observe(k / 240, tau + spike, q, qd) is None
    assert monitor.dropped == 1 and not monitor.pending


Q_SELF = np.array([-0.28, 1.02, -1.53, -2.87, -0.54, 0.76, -2.33])  # [rad] the hand inside link 1


@pytest.mark.parametrize("guarded", [False, True])
def test_the_robot_keeps_its_links_apart_and_classifies_a_self_contact_as_its_own(guarded: bool) -> None:
    """Folding joint 4 drives the hand into link 1. Unguarded, PyBullet's links collide and the robot feels
    it and takes it for its own (two of its links pressing on each other fit the residual); through the
    robot's velocity damper the links stay apart and nothing is felt."""
    s = load_scenario(SCENARIO_DIR / "localization.toml")
    assert s.robot.self_collision
    # without the motion limits: within them the unguarded press goes undetected for 2.4 s (measured; open)
    s = replace(s, robot=replace(s.robot, limits="none"))
    with LocalizationTrial(s, "links5-7", 0, free_motion=True) as trial:
        world, search = trial.world, trial.search
        start = Q_SELF + np.array([0.0, 0.0, 0.0, 0.4, 0.0, 0.0, 0.0])
        world.reset_arm(start)
        q, qd, _ = world.joint_state()
        trial.detector.monitor.start(tuple(q), tuple(qd))
        if not guarded:
            search.clearance = None
        fold = np.array([0.0, 0.0, 0.0, -1.0, 0.0, 0.0, 0.0])
        touched = False
        for _ in range(60):
            search.advance(fold)
            touched |= any(c.touching for c in world.contacts(world.robot_id, world.robot_id))
            if trial.detector.detection is not None:
                break
        detection = trial.detector.detection
        if guarded:
            assert not touched and detection is None and "self" not in search.others
            assert search.q[3] < start[3] - 0.2  # it folded as far as its links allow
        else:
            assert touched and "self" in search.others  # the simulator's word, for scoring
            assert detection is not None and detection.kind == "self" and search.misclassified == 0


def test_the_velocity_damper_acts_along_the_distance_s_gradient_by_the_model_s_jacobians() -> None:
    """At the closest pair of random configurations, the damper's gradient over the joints between the two
    links is (J_a - J_b)^T n from the model's Jacobians: a command closing the pair faster than allowed is
    slowed to the bound -(d - d_s) / T along it, one that opens the pair is left alone."""
    model = Panda()
    clearance = builders.self_clearance(model)
    rng = np.random.default_rng(1)
    checked = 0
    while checked < 40:
        q = rng.uniform(model.limits.lower, model.limits.upper)
        pairs, distance = clearance.distances_at(q)
        k = int(np.argmin(distance))
        if distance[k] >= clearance.distances.reach:
            continue
        (a, b), index = pairs[k], clearance._point[k]
        rot, origin, axes = clearance._measure(q)
        point = rot[a - 1] @ clearance.points.local[index] + origin[a - 1]
        away = -(rot[a - 1] @ clearance.points.normal[index])
        local_b = rot[b - 1].T @ (point - origin[b - 1])
        jacobian = model.link_states(q, [a, b], np.array([clearance.points.local[index], local_b])).jacobian
        gradient = (jacobian[0, :3] - jacobian[1, :3]).T @ away
        if np.linalg.norm(gradient) < 1e-6:
            continue
        bound = -(distance[k] - clearance.safety_m) / clearance.damper_s
        unit = gradient / (gradient @ gradient)
        for command, expected in ((-(abs(bound) + 1.0) * unit, bound), (unit, 1.0)):  # closing, opening
            q_dot = command.copy()
            damped_velocity(q_dot, pairs[k:k + 1], distance[k:k + 1], np.array([index]), clearance.points.local,
                            clearance.points.normal, rot, origin, axes, clearance.distances.reach,
                            clearance.safety_m, clearance.damper_s)
            assert gradient @ q_dot == pytest.approx(max(expected, bound), rel=1e-9, abs=1e-9)
        checked += 1


def test_calibrate_end_to_end_from_seeds_no_run_uses(tmp_path, capsys) -> None:
    """``wbloc calibrate`` (two short runs, one held out) writes thresholds, the held-out rate with its bound,
    and names its seeds; those seeds are none of the first trials' of any small root seed."""
    out = tmp_path / "cal"
    assert main(["calibrate", str(SCENARIO_DIR / "localization.toml"), "--runs", "1", "--held-out", "1",
                 "--seconds", "0.5", "--workers", "1", "--out", str(out), "--quiet"]) == 0
    report = json.loads((out / "calibration.json").read_text())
    assert len(report["thresholds"]) == 7 and all(t > 0 for t in report["thresholds"])
    assert report["held_out_s"] == pytest.approx(0.5, abs=0.05) and report["seed"] == 0
    hours = report["held_out_s"] / 3600
    assert report["false_alarms_per_hour_upper95"] == pytest.approx(
        rate_upper_bound(report["held_out_false_alarms"], hours))
    assert sum(report["held_out_false_alarms_per_run"].values()) == report["held_out_false_alarms"]
    assert set(report["held_out_false_alarms_per_run"]) <= {"1"}  # the held-out run is calibration run 1
    assert "thresholds = [" in capsys.readouterr().out and (out / "calibration.png").is_file()
    runs = {calibration_seed(root, i) for root in range(3) for i in range(100)}
    assert not runs & {trial_seed(root, i) for root in range(3) for i in range(10_000)}


def test_the_rate_bound_is_poissons() -> None:
    """The 95 % upper bound: 3.0 per hour for none in an hour; the bound's Poisson chance of so few is 5 %."""
    assert rate_upper_bound(0, 1.0) == pytest.approx(-np.log(0.05))
    for count, hours in ((0, 2.0), (3, 1.5), (10, 0.2)):
        mean = rate_upper_bound(count, hours) * hours
        assert poisson.cdf(count, mean) == pytest.approx(0.05)


def test_named_thresholds() -> None:
    assert tuple(DetectorConfig(thresholds="franka").threshold_values()) == FRANKA_THRESHOLDS
    bundled = json.loads(CALIBRATION_FILE.read_text())
    np.testing.assert_array_equal(DetectorConfig().threshold_values(), bundled["thresholds"])
    with pytest.raises(ValueError, match="thresholds: must be 'calibrated', 'franka' or an array of numbers"):
        DetectorConfig(thresholds="strict")


def test_isolation_refines_every_link_that_fits_almost_as_well() -> None:
    """Noise-free forces into fine candidates on links 5-7 at random configurations: refining around the best
    coarse candidates of every link within link_factor of the best finds the link and the point (within 1 cm)
    more often than refining around the overall best ones alone (link_factor 1), and in at least 97 %."""
    from wbloc.sensing.isolation import ContactIsolator

    model = Panda()
    wide = builders.contact_isolator(model)
    narrow = ContactIsolator(model, wide.coarse, wide.fine, link_factor=1.0)
    rng = np.random.default_rng(3)
    fine, cases = wide.fine, 300
    right = {"wide": 0, "narrow": 0}
    for _ in range(cases):
        q = rng.uniform(model.limits.lower, model.limits.upper)
        pick = rng.choice(np.flatnonzero(fine.link >= 5))
        link = int(fine.link[pick])
        states = model.link_states(q, [link], fine.local[pick][None])
        residual = states.jacobian[0][:3].T @ (-10.0 * (states.rotation[0] @ fine.normal[pick]))
        for name, isolator in (("wide", wide), ("narrow", narrow)):
            found = isolator.isolate(q, residual)
            right[name] += found.link == link and np.linalg.norm(found.point - states.point[0]) < 0.01
    print(f"{cases} forces: right {right}")
    assert right["wide"] >= 0.97 * cases and right["wide"] > right["narrow"]


def test_isolators_on_the_same_candidates_share_their_neighbours_and_the_memo_stays_bounded() -> None:
    """The builders' isolators of a process share the neighbour lists (computed once), those of other candidates
    get their own, equal to a fresh computation, and the memo keeps at most NEAR_KEPT of them."""
    from wbloc.sensing import isolation

    model = Panda()
    first, second = builders.contact_isolator(model), builders.contact_isolator(Panda())
    assert first._near is second._near
    for seed in range(isolation.NEAR_KEPT + 1):
        other = isolation.ContactIsolator.sampled(model, seed=10 + 2 * seed)
        assert other._near is not first._near and len(isolation._NEAR) <= isolation.NEAR_KEPT
    fresh = isolation._neighbours(other.coarse, other.fine, other.refine_near)
    assert all(np.array_equal(a, b) for a, b in zip(other._near, fresh))
