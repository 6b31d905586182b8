"""The belief over the ball's centre: free space, touches, credible regions, and localizing a fixed ball."""

from __future__ import annotations

import json
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
from scipy.spatial import cKDTree

from conftest import same_record
from wbloc import Panda, load_scenario, run_trial
from wbloc.experiments import SCENARIO_DIR, builders
from wbloc.experiments.localization import (PROBE_ACCEL, PROBE_LEVEL, PROBE_PAST_M, PROBE_REACHED_M, SPREAD_PROBES,
                                           BeliefTracker, Probe)
from wbloc.experiments.scenario import BeliefConfig
from wbloc.hedac import HeatField
from wbloc.hedac.grid import Box, Grid
from wbloc.sensing.belief import Belief, check_radius, spread_ball, spread_cells
from wbloc.sensing.isolation import surface_points
from wbloc.sim.detectors import Touch

RADIUS = 0.0335
BOX = Box((0.25, -0.25, 0.10), (0.75, 0.25, 0.60))
GRID = Grid((0.15, -0.35, 0.0), 0.02, (35, 35, 35))


@pytest.fixture(scope="module")
def model() -> Panda:
    return Panda()


def _belief(model: Panda, seed: int = 0, **kw) -> Belief:
    options = dict(miss_probability=0.05, point_std=0.005, outlier=0.15, particles=2000)
    options.update(kw)
    return Belief(model, BOX, RADIUS, GRID, builders.link_distances(model), rng=np.random.default_rng(seed),
                  **options)


def _path(model: Panda, seed: int, steps: int) -> np.ndarray:
    rng = np.random.default_rng(seed)
    with builders.collision_checker(model) as body:
        q0 = builders.initial_configuration(model, BOX, rng, body)
    direction = rng.normal(size=7) * 0.01
    return np.array([q0 + k * direction for k in range(steps)])


def _distance_to_links(model: Panda, q: np.ndarray, points: np.ndarray, surface) -> np.ndarray:
    """The distance of ``points`` to the robot's collision surfaces at ``q``, from dense surface samples."""
    states = model.link_states(q, list(range(1, 8)), np.zeros((7, 3)))
    row = surface.link - 1
    world = np.einsum("mij,mj->mi", states.rotation[row], surface.local) + states.origin[row]
    return cKDTree(world).query(points)[0]


def test_free_space_removes_mass_only_where_the_links_came(model: Panda) -> None:
    """Cells farther than the ball's radius (plus a cell) from every link surface along the path keep their
    prior weight; cells well inside the swept region (the whole cell within the belief's limit) are lowered
    by the miss probability, once."""
    belief = _belief(model)
    prior = belief.weights.copy()
    surface = surface_points(model, 0.003, seed=5)
    closest = np.full(len(belief.points), np.inf)
    for q in _path(model, 3, 40):
        belief.carve(q)
        closest = np.minimum(closest, _distance_to_links(model, q, belief.points, surface))
    ratio = (belief.weights / prior) / np.max(belief.weights / prior)
    far = closest > RADIUS + GRID.cell
    deep = closest < belief.limit - belief.cell_radius - 0.003  # all of the cell; the samples' own spacing
    assert far.sum() > 100 and deep.sum() > 10
    np.testing.assert_allclose(ratio[far], 1.0, rtol=1e-12)
    np.testing.assert_allclose(ratio[deep], 0.05, rtol=1e-9)
    assert 0 < belief.mass_swept < 1 and belief.weights.sum() == pytest.approx(1.0)


def _swept_by_lookup(belief: Belief, q: np.ndarray) -> np.ndarray:
    """The cells free space sweeps at ``q``, by the definition in numpy: every cell, every link, the
    nearest node's signed distance at least a cell's farthest corner inside ``limit``."""
    d = belief.distances
    states = belief.model.link_states(q, list(range(1, 8)), np.zeros((7, 3)))
    swept = np.zeros(len(belief.cells), dtype=bool)
    for link in range(7):
        local = (belief.cells - states.origin[link]) @ states.rotation[link]
        node = np.floor((local - d.lower[link]) / d.spacing + 0.5).astype(int)
        inside = np.all((node >= 0) & (node < d.shape[link]), axis=1)
        flat = d.offset[link] + np.ravel_multi_index(np.clip(node, 0, d.shape[link] - 1).T, d.shape[link])
        distance = np.where(inside, d.values[flat], d.reach)
        swept |= distance <= belief.limit - belief.cell_radius
    return swept


@pytest.mark.parametrize("seed", range(6))
def test_compiled_carving_sweeps_exactly_the_cells_the_lookup_defines(model: Panda, seed: int) -> None:
    """The compiled carve visits each link's cells in its own frame's box only: the same cells are lowered
    as by looking every cell up on every link."""
    belief = _belief(model)
    aligned = np.array([0.0, 0.5, 0.0, -1.5, 0.0, 2.0, 0.3])  # links whose frames have an axis along z
    for q in [*_path(model, seed, 25)[::6], aligned]:
        expected = belief._cell_swept | _swept_by_lookup(belief, q)
        belief.carve(q)
        np.testing.assert_array_equal(belief._cell_swept, expected)
    assert 0 < belief._cell_swept.sum() < len(belief.cells)


def test_particles_are_carved_by_the_links_too(model: Panda) -> None:
    belief = _belief(model)
    path = _path(model, 4, 20)
    belief.touch(np.array([0.5, 0.0, 0.35]), np.array([0.0, 0.0, 1.0]))  # to particles
    before = belief.weights.copy()
    surface = surface_points(model, 0.003, seed=5)
    closest = np.full(len(belief.points), np.inf)
    for q in path:
        belief.carve(q)
        closest = np.minimum(closest, _distance_to_links(model, q, belief.points, surface))
    ratio = (belief.weights / before) / np.max(belief.weights / before)
    np.testing.assert_allclose(ratio[closest > RADIUS], 1.0, rtol=1e-12)
    inside = closest < belief.limit - 0.003
    assert inside.sum() > 5 and np.all(ratio[inside] == pytest.approx(0.05))


def test_touches_on_a_ball_concentrate_the_belief_about_its_centre(model: Panda) -> None:
    """Touches from several sides with 3 mm point errors: the mean comes within a few mm, the credible
    radius shrinks, and the truth stays inside it."""
    rng = np.random.default_rng(2)
    centre = np.array([0.52, 0.03, 0.33])
    belief = _belief(model, seed=1)
    radii = []
    for _ in range(30):
        normal = rng.normal(size=3)
        normal /= np.linalg.norm(normal)
        point = centre - RADIUS * normal + rng.normal(scale=0.003, size=3)  # the robot's surface touching it
        belief.touch(point, normal)
        radii.append(belief.credible_radius())
    assert belief.particles and belief.touches == 30
    assert np.linalg.norm(belief.mean - centre) < 0.004
    assert radii[-1] < radii[0] and radii[-1] < 0.01 and belief.contains(centre)


def test_occupancy_spreads_the_belief_over_the_ball(model: Panda) -> None:
    belief = _belief(model)
    occupancy = belief.occupancy()
    assert occupancy.shape == GRID.shape and occupancy.min() >= 0
    cells = len(belief._ball)  # the ball's cells: each centre's weight is spread over them (inside the grid)
    assert occupancy.sum() == pytest.approx(cells * belief.weights.sum())
    centres = GRID.centres()
    outside = np.any((centres < np.array(BOX.lower) - GRID.cell) | (centres > np.array(BOX.upper) + GRID.cell), axis=1)
    assert np.all(occupancy.reshape(-1)[outside] == 0)


@pytest.mark.parametrize("seed", range(12))
def test_gathered_cells_spread_as_the_scattered_ball_to_the_bit(seed: int) -> None:
    rng = np.random.default_rng(seed)
    shape = tuple(rng.integers(3, 12, 3))
    dims = np.array([rng.integers(1, n + 1) for n in shape], dtype=np.int64)
    first = np.array([rng.integers(0, n - d + 1) for n, d in zip(shape, dims)], dtype=np.int64)
    r = rng.uniform(0.5, 2.5)
    span = np.arange(-int(r), int(r) + 1)
    ball = np.array(np.meshgrid(span, span, span, indexing="ij")).reshape(3, -1).T
    ball = np.ascontiguousarray(ball[np.sum(ball**2, axis=1) <= r * r], dtype=np.int64)
    weights = np.where(rng.random(int(np.prod(dims))) < 0.3, 0.0, rng.random(int(np.prod(dims))))
    index = np.stack(np.unravel_index(np.arange(len(weights)), dims), axis=1) + first
    scattered, gathered = np.zeros(shape), np.zeros(shape)
    spread_ball(np.ascontiguousarray(index), weights, ball, scattered)
    spread_cells(weights, dims, first, ball, gathered)
    np.testing.assert_array_equal(gathered, scattered)


@pytest.mark.parametrize("backend", ["numba", "numpy"])
def test_a_new_target_steers_both_field_paths_alike(backend: str) -> None:
    grid = Grid((0.0, 0.0, 0.0), 0.05, (8, 9, 10))
    field = HeatField(grid, np.ones(grid.shape), alpha=1e-3, beta=1.0, sigma=0.06, dt=0.1, backend=backend)
    reference = HeatField(grid, np.ones(grid.shape), alpha=1e-3, beta=1.0, sigma=0.06, dt=0.1, backend="numpy")
    target = np.zeros(grid.shape)
    target[2:4, 3:6, 4:7] = 1.0
    for f in (field, reference):
        f.step(np.array([[0.2, 0.2, 0.2]]))
        f.set_target(target)
        for _ in range(5):
            f.step(np.array([[0.1, 0.3, 0.2]]))
    np.testing.assert_allclose(field.u, reference.u, rtol=1e-9, atol=1e-12)
    assert grid.integral(field.target) == pytest.approx(1.0)
    assert field.ergodicity > 1  # set after coverage: on the first target's scale (a 40 times smaller support)
    fresh = HeatField(grid, np.ones(grid.shape), alpha=1e-3, beta=1.0, sigma=0.06, dt=0.1, backend=backend)
    fresh.set_target(target)  # before any coverage: the scale is this target's
    assert fresh.step(np.array([[0.1, 0.3, 0.2]])) < 1
    with pytest.raises(ValueError):
        field.set_target(-target)


def _fixed_ball(position: tuple[float, float, float], budget: float = 120.0):
    s = load_scenario(SCENARIO_DIR / "localization.toml")
    return replace(s, world=replace(s.world, budget_s=budget), ball=replace(s.ball, position=position))


SIDES = [(0.29, 0.0, 0.35), (0.71, 0.0, 0.35), (0.5, -0.21, 0.35), (0.5, 0.21, 0.35), (0.5, 0.0, 0.14),
         (0.5, 0.0, 0.56)]


@pytest.mark.parametrize("position", [pytest.param(p, marks=pytest.mark.slow) if k != 1 else p
                                      for k, p in enumerate(SIDES)], ids=["x-", "x+", "y-", "y+", "z-", "z+"])
def test_the_belief_closes_in_on_a_fixed_ball_near_each_side_of_the_cube(position) -> None:
    """Near every side of the prior box the belief closes in on the ball within the budget: its 95 % radius
    within twice the tolerance and its mean as close to the truth (one trial per side; whether the radius
    reaches the tolerance itself, the claim, is a rate over trials: README, "Localizing with the belief")."""
    s = _fixed_ball(position)
    r = run_trial(s, "links5-7-belief", 0).to_dict()
    print(position, {k: r[k] for k in ("time_s", "time_localized_s", "touches", "estimate_error_m",
                                       "credible_radius_m", "truth_in_credible")})
    assert r["found"]
    assert r["credible_radius_m"] <= 2 * s.belief.tolerance_m
    assert r["estimate_error_m"] <= 2 * s.belief.tolerance_m


def _drive(model: Panda, probe: Probe, q: np.ndarray, ticks: int = 400) -> tuple[list[float], list[np.ndarray],
                                                                              list[int]]:
    """The probe's point speed [m/s], position and waypoints left after each tick, joints integrated at its
    command."""
    speeds, points, left = [], [], []
    while not probe.done and len(speeds) < ticks:
        before = model.link_states(q, [probe.link], probe.local[None]).point[0]
        q = q + probe.command(model, q) * probe.dt
        points.append(model.link_states(q, [probe.link], probe.local[None]).point[0])
        speeds.append(float(np.linalg.norm(points[-1] - before)) / probe.dt)
        left.append(len(probe.waypoints))
    return speeds, points, left


def test_a_probe_cuts_the_corner_it_may_pass_and_reaches_its_end(model: Panda) -> None:
    """Round a 90-degree corner to an end point at 0.15 m/s: passed within 3 cm, the corner keeps the point
    at over half that speed about the tick it is passed, where reaching it stops the point; both cruise
    within the speed, reach the end within PROBE_REACHED_M (however far off it may be passed), keep the
    point's acceleration within PROBE_ACCEL (about: the joints follow the damped least squares), and cutting
    the corner is the quicker."""
    q = _path(model, 3, 1)[0]
    start = model.link_states(q, [7], np.zeros((1, 3))).point[0]
    corner, end = start + [0.0, 0.08, 0.0], start + [0.0, 0.08, -0.06]
    speed, runs = 0.15, {}
    for within in (PROBE_REACHED_M, 0.03):
        probe = Probe(7, np.zeros(3), [corner.copy(), corner + [0.0, 0.0, -0.01], end.copy()], 0.02, speed,
                      [within, PROBE_REACHED_M, 0.05])
        speeds, points, left = _drive(model, probe, q.copy())
        assert probe.done and probe.reached and np.linalg.norm(points[-1] - end) < PROBE_REACHED_M
        assert max(speeds) < 1.01 * speed
        turn = left.index(2)  # the tick the corner was passed or reached: the speed about it
        way_round = speeds[turn - 2:turn + 3]
        velocities = np.diff(np.array(points), axis=0) / probe.dt
        assert np.max(np.linalg.norm(np.diff(velocities, axis=0), axis=1)) / probe.dt < 1.2 * PROBE_ACCEL
        runs[within] = (len(speeds), min(way_round))
    assert runs[PROBE_REACHED_M][1] < 0.05 < speed / 2 < runs[0.03][1] and runs[0.03][0] < runs[PROBE_REACHED_M][0]


@pytest.mark.parametrize("consistent", [True, False], ids=["touch-on-a-ball", "outlier-touch"])
def test_probes_around_a_concentrated_belief_then_hedac_explores_a_spread_one(model: Panda, consistent: bool) -> None:
    """A touch on a ball inside the box concentrates the belief: the probes aim at its mean. A touch no
    ball in the box can explain (its centre 0.3 m above the box) leaves the belief spread: SPREAD_PROBES
    probes aim at the centre the touch implies (brought into the box), then none, and HEDAC's target is
    the belief again; the same touch once more is no new evidence and changes nothing."""
    belief = _belief(model)
    field = HeatField(GRID, np.ones(GRID.shape), alpha=1e-3, beta=1.0, sigma=0.013, dt=0.02)
    config = BeliefConfig()
    tracker = BeliefTracker(belief, config, model, 0.02, field, localize=True, workspace=GRID.box)
    q = _path(model, 3, 1)[0]
    centre = np.array([0.5, 0.0, 0.35]) if consistent else np.array([0.5, 0.0, 0.95])
    normal = np.array([0.0, 0.0, 1.0])
    touch = Touch(1.0, "panda_link7", 7, centre - RADIUS * normal, normal, True)
    assert not tracker.on_touch(touch, q)
    assert (belief.credible_radius(PROBE_LEVEL) <= config.probe_radius_m) == consistent
    aim = belief.mean if consistent else np.clip(centre, belief.prior_box.lower, belief.prior_box.upper)
    assert np.linalg.norm(tracker.probe.waypoints[-1] - aim) == pytest.approx(RADIUS - PROBE_PAST_M)
    for _ in range(SPREAD_PROBES):  # each probe given up (as on a detection of the floor): the next one
        assert tracker.command(q) is not None and not tracker.exploring
        tracker.on_other()
        tracker.after_tick(q, 1.0)
    assert tracker.exploring != consistent and (tracker.command(q) is None) != consistent
    assert not tracker.on_touch(touch, q) and tracker.exploring != consistent
    before = field.target.copy()
    for _ in range(config.update_every):
        tracker.after_tick(q, 1.0)
    assert np.array_equal(field.target, before) == consistent


def test_the_cells_tile_the_prior_box_and_the_radius_is_checked(model: Panda) -> None:
    """Every centre the prior allows lies in exactly one cell (the outermost reach the box's faces); a
    ball too large for the links' distance grids or too small for a whole cell to be swept is refused."""
    belief = _belief(model)
    lo, hi = np.array(belief.prior_box.lower), np.array(belief.prior_box.upper)
    assert belief._cell_volume.sum() == pytest.approx(np.prod(hi - lo), rel=1e-12)
    centres = np.random.default_rng(0).uniform(lo, hi, (5000, 3))
    assert np.all(belief.cell_density(centres) > 0)
    with pytest.raises(ValueError, match="too large"):
        check_radius(0.06, 0.02)
    with pytest.raises(ValueError, match="too small"):
        check_radius(0.015, 0.02)
    check_radius(RADIUS, 0.02)


def test_the_earlier_normal_touch_error_reproduces_its_records() -> None:
    """The bundled scenario with the belief's earlier touch error (normal, std 3.5 mm, outlier 0.12, no
    offset): trial 0 of both belief variants as stored before the fitted Student-t error (every field)."""
    s = load_scenario(SCENARIO_DIR / "localization.toml")
    s = replace(s, belief=replace(s.belief, touch_model="isolation", point_dof=None, point_std_m=0.0035, outlier=0.12,
                                  point_offset_m=0.0, probe_rule="spread", min_effective=0,
                                  probe_speed_m_s=0.2, probe_pass_m=0.0))
    for line in (Path(__file__).parent / "data" / "belief_normal_trial0.jsonl").read_text().splitlines():
        stored = json.loads(line)
        assert same_record(json.loads(json.dumps(run_trial(s, stored["variant"], 0).to_dict())), stored)


@pytest.mark.parametrize("dof", [None, 1.4, 5.0])
def test_the_touch_density_integrates_to_one_and_its_radial_draws_follow_it(model: Panda, dof: float | None) -> None:
    """Normal or Student-t radial error, with an offset: the touch density over centres integrates to 1
    (on a spherical grid about the touch), the proposal's radial draws follow its radial law (KS test), and
    the t error keeps more density at 15 mm off than the normal of the same scale."""
    from scipy import stats

    belief = _belief(model, point_std=0.002, point_dof=dof, point_offset=-0.001)
    point, normal = np.array([0.5, 0.0, 0.35]), np.array([0.0, 0.0, 1.0])
    r = np.linspace(1e-4, 0.2, 4000)
    cos = np.linspace(-1.0, 1.0, 801)
    rr, cc = np.meshgrid(r, cos, indexing="ij")
    centres = point + np.stack([rr * np.sqrt(1 - cc**2), np.zeros_like(rr), rr * cc], axis=-1).reshape(-1, 3)
    density = belief.touch_density(centres, point, normal).reshape(rr.shape)
    total = np.trapezoid(np.trapezoid(density * 2 * np.pi * rr**2, cos, axis=1), r)  # symmetric about the normal
    assert total == pytest.approx(1.0, abs=0.02 if dof == 1.4 else 0.005)  # t(1.4): tails beyond 0.2 m
    z = (belief._radial_draws(4000) - RADIUS + 0.001) / 0.002
    law = stats.norm if dof is None else stats.t(dof)
    assert stats.kstest(z, law.cdf).pvalue > 0.01
    # 15 mm off the radius along the normal: the radial law's ratio, times the 1 / |c - p|^2 of the shell
    near_l, far_l = RADIUS - 0.001, RADIUS - 0.001 + 0.015
    ratio = belief.touch_density((point + far_l * normal)[None], point, normal)[0] / \
        belief.touch_density((point + near_l * normal)[None], point, normal)[0]
    assert ratio == pytest.approx(law.pdf(7.5) / law.pdf(0.0) * (near_l / far_l) ** 2, rel=1e-9)


def test_each_touch_leaves_its_credible_radius_and_direction_and_the_figure_draws_them(model: Panda) -> None:
    """Two touches on a ball's top, then one on its side, then the first again (a repeat): the tracker keeps,
    per touch, the 95 % credible radius just after it, whether it was new evidence and its direction from the
    belief's mean; the touches figure draws the radii in order and the turns between directions."""
    from wbloc.batch import figures

    belief = _belief(model)
    tracker = BeliefTracker(belief, BeliefConfig(), model, 0.02, None, localize=False, workspace=GRID.box)
    q = _path(model, 3, 1)[0]
    centre = np.array([0.5, 0.0, 0.35])
    radii = []
    for k, normal in enumerate([np.array([0.0, 0.0, 1.0]), np.array([1.0, 0.0, 0.0]), np.array([0.0, 0.0, 1.0])]):
        tracker.on_touch(Touch(1.0 + k, "panda_link7", 7, centre - RADIUS * normal, normal, True), q)
        radii.append(belief.credible_radius())
    history = tracker.arrays()["history"]
    assert history.shape == (3, 6)
    np.testing.assert_array_equal(history[:, 1], radii)
    np.testing.assert_array_equal(history[:, 2], [1.0, 1.0, 0.0])
    np.testing.assert_allclose(np.linalg.norm(history[:, 3:], axis=1), 1.0)
    fig = figures.belief_touches({"belief_history/v": history}, "v", 0.005)
    top, bottom = fig.axes
    np.testing.assert_allclose(top.lines[0].get_ydata(), 1000 * np.array(radii))
    u = history[:, 3:]
    turns = np.degrees(np.arccos(np.clip(np.sum(u[1:] * u[:-1], axis=1), -1, 1)))
    np.testing.assert_allclose(bottom.lines[0].get_ydata(), turns)
    assert turns[0] > 45  # from the top to the side
