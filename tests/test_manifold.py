"""The touch likelihood from the robot's geometry: distances, the contact manifold and its proposal."""

from __future__ import annotations

import json
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
from scipy.spatial import cKDTree

from conftest import same_record
from wbloc import Panda, load_scenario, run_trial
from wbloc.errors import ScenarioError
from wbloc.experiments import SCENARIO_DIR, builders
from wbloc.hedac.grid import Box, Grid
from wbloc.sensing.belief import REDRAW_HELD, REPLAY_EVERY, Belief, interpolated_distance, robot_distance, signed_distance
from wbloc.sensing.isolation import surface_points
from wbloc.sensing.manifold import JITTER_M, ContactManifold, ManifoldModel

RADIUS = 0.0335
BOX = Box((0.25, -0.25, 0.10), (0.75, 0.25, 0.60))
GRID = Grid((0.15, -0.35, 0.0), 0.02, (35, 35, 35))
MODEL = ManifoldModel(surface_offset=-0.0017, surface_std=0.0015, surface_dof=2.6, point_std=0.0058, point_dof=1.8,
                      outlier=0.12, spurious=0.01)


@pytest.fixture(scope="module")
def model() -> Panda:
    return Panda()


def _poses(model: Panda, q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    states = model.link_states(q, list(range(1, 8)), np.zeros((7, 3)))
    return states.rotation, states.origin


def _distance(model: Panda, q: np.ndarray, points: np.ndarray) -> np.ndarray:
    d = builders.link_distances(model)
    rot, origin = _poses(model, q)
    return robot_distance(np.ascontiguousarray(points), rot, origin, d.values, d.offset, d.shape, d.lower, d.spacing,
                          d.reach)


def _start(model: Panda, seed: int) -> np.ndarray:
    with builders.collision_checker(model) as body:
        return builders.initial_configuration(model, BOX, np.random.default_rng(seed), body)


def test_interpolation_is_exact_at_the_nodes_and_near_the_true_distance_a_ball_away(model: Panda) -> None:
    """At every node the trilinear distance is the node's (to rounding); at points a ball's radius off the links it is
    within 1 mm of the distance to dense samples of the hulls (the nearest node's lookup is off by up to
    half a node's diagonal, 4.3 mm)."""
    d = builders.link_distances(model)
    rng = np.random.default_rng(3)
    for link in range(7):
        nx, ny, nz = d.shape[link]
        for _ in range(50):
            i, j, k = rng.integers(0, nx), rng.integers(0, ny), rng.integers(0, nz)
            x, y, z = d.lower[link] + d.spacing * np.array([i, j, k])
            assert interpolated_distance(d.values, d.offset, d.shape, d.lower, d.spacing, d.reach, link, x, y, z) == \
                pytest.approx(signed_distance(d.values, d.offset, d.shape, d.lower, d.spacing, d.reach, link, x, y, z),
                              abs=1e-9)
    q = _start(model, 1)
    dense = surface_points(model, 0.001, seed=5)
    rot, origin = _poses(model, q)
    row = dense.link - 1
    world = np.einsum("mij,mj->mi", rot[row], dense.local) + origin[row]
    normal = np.einsum("mij,mj->mi", rot[row], dense.normal)
    pick = rng.choice(len(world), 3000, replace=False)
    points = world[pick] + RADIUS * normal[pick]
    truth = cKDTree(world).query(points)[0]
    ours = _distance(model, q, points)
    outside = truth > RADIUS - 0.005  # a point a radius off one part may lie near another
    inside = ours < 0  # a radius off one hull, inside another of the same link (the hulls overlap)
    assert (outside & ~inside).mean() > 0.5
    keep = outside & ~inside
    assert np.max(np.abs(ours[keep] - truth[keep])) < 0.001


def _manifold(model: Panda, q: np.ndarray, point: np.ndarray, normal: np.ndarray) -> ContactManifold:
    rot, origin = _poses(model, q)
    lo, hi = np.array(BOX.lower) + RADIUS, np.array(BOX.upper) - RADIUS

    def inside(c: np.ndarray) -> np.ndarray:
        return np.all((c >= lo) & (c <= hi), axis=1)

    return ContactManifold(rot, origin, point, normal, RADIUS, MODEL, lambda c: _distance(model, q, c),
                           builders.panda_surface(model, builders.MANIFOLD_SPACING), inside, float(np.prod(hi - lo)),
                           builders.link_distances(model).reach)


def _touching(model: Panda, seed: int) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """A configuration, a ball centre a radius off its link 7 (in the prior box) and the contact (point, normal)."""
    rng = np.random.default_rng(seed)
    surface = builders.panda_surface(model, builders.MANIFOLD_SPACING)
    lo, hi = np.array(BOX.lower) + RADIUS, np.array(BOX.upper) - RADIUS
    for attempt in range(100):
        q = _start(model, seed * 100 + attempt)
        rot, origin = _poses(model, q)
        on7 = np.flatnonzero(surface.link == 7)
        s = on7[rng.integers(len(on7))]
        point = rot[6] @ surface.local[s] + origin[6]
        normal = rot[6] @ surface.normal[s]
        centre = point + RADIUS * normal
        if np.all((centre > lo) & (centre < hi)) and _distance(model, q, centre[None])[0] > RADIUS - 0.001:
            return q, centre, point, normal
    raise AssertionError("no touching configuration")


def test_the_manifold_proposal_is_a_density_and_holds_its_draws(model: Panda) -> None:
    """The draws' law integrates to 1 (importance sampling from the manifold's centres), every draw has a
    positive density, and draws lie about the manifold (a radius off the robot; a centre kept may lie up to
    the jitter nearer another part, and its draws a jitter farther)."""
    q, centre, point, normal = _touching(model, 0)
    touch = _manifold(model, q, point, normal)
    rng = np.random.default_rng(1)
    draws = touch.draw(rng, 5000)
    assert np.all(touch.proposal_density(draws) > 0)
    off = touch.off_manifold(draws) - MODEL.surface_offset
    assert np.all(off > -2 * JITTER_M - 0.001) and np.median(np.abs(off)) < JITTER_M
    # its integral by importance sampling from the manifold's centres jittered uniformly (this test's own law)
    centres, n = touch.centres, 1_000_000
    direction = rng.normal(size=(n, 3))
    direction /= np.linalg.norm(direction, axis=1)[:, None]
    x = centres[rng.integers(len(centres), size=n)] + JITTER_M * np.cbrt(rng.random(n))[:, None] * direction
    ours = cKDTree(centres).query_ball_point(x, JITTER_M, return_length=True) / (
        len(centres) * 4 / 3 * np.pi * JITTER_M**3)
    assert np.mean(touch.proposal_density(x) / ours) == pytest.approx(1.0, abs=0.02)  # the near share: 0.5 % (1 sd)


def test_a_known_centre_is_recovered_from_touches_even_with_a_mis_isolated_one(model: Panda) -> None:
    """Touches at configurations that put link 7 a radius off a fixed centre (the isolated point the nearest
    surface point), one of them isolated 10+ cm away on another link: the belief's mean is within 3 mm of
    the centre, its 95 % region holds it, and drawing the particles again about it moves the mean little
    and leaves more effective samples."""
    q0, centre, _, _ = _touching(model, 2)
    surface = builders.panda_surface(model, builders.MANIFOLD_SPACING)
    dense = surface_points(model, 0.002, seed=7, links=(5, 6, 7))
    rng = np.random.default_rng(4)
    belief = Belief(model, BOX, RADIUS, GRID, builders.link_distances(model), miss_probability=0.05,
                    point_std=MODEL.point_std, outlier=MODEL.outlier, particles=4000, rng=np.random.default_rng(0),
                    point_dof=MODEL.point_dof, manifold=MODEL, surface=surface)
    touches = []
    for _ in range(4000):  # configurations about q0 whose links meet the ball without pressing in
        q = q0 + rng.normal(scale=0.15, size=7) * (np.arange(7) >= 3)
        off = _distance(model, q, centre[None])[0] - RADIUS
        if -0.002 < off < 0.0:
            rot, origin = _poses(model, q)
            row = dense.link - 1
            world = np.einsum("mij,mj->mi", rot[row], dense.local) + origin[row]
            nearest = int(np.argmin(np.sum((world - centre) ** 2, axis=1)))
            point = world[nearest]
            if all(np.linalg.norm(point - p) > 0.015 for _, p in touches):
                touches.append((q, point))
        if len(touches) == 6:
            break
    assert len(touches) == 6
    for k, (q, point) in enumerate(touches):
        if k == 3:  # mis-isolated: a point of link 5, 10+ cm from the true one, with its own normal
            rot, origin = _poses(model, q)
            on5 = np.flatnonzero(dense.link == 5)
            world = np.einsum("ij,mj->mi", rot[4], dense.local[on5]) + origin[4]
            far = np.flatnonzero(np.linalg.norm(world - point, axis=1) > 0.1)[0]
            point, normal = world[far], rot[4] @ dense.normal[on5[far]]
        else:
            normal = (centre - point) / np.linalg.norm(centre - point)
        assert belief.touch(point, normal, q)
    error = np.linalg.norm(belief.mean - centre)
    assert error < 0.003
    assert belief.contains(centre)
    before = belief.effective_samples
    belief.rejuvenate()
    assert np.linalg.norm(belief.mean - centre) < error + 0.001
    assert belief.effective_samples > before


def test_the_manifold_needs_the_error_along_it() -> None:
    """touch_model = "manifold" without point_dof is refused, naming the field."""
    table = {"kind": "localization", "belief": {"touch_model": "manifold"}}
    base = load_scenario(SCENARIO_DIR / "localization.toml").to_dict()
    base["belief"] = {**{k: v for k, v in base["belief"].items() if k != "point_dof"}, **table["belief"]}
    with pytest.raises(ScenarioError, match="point_dof"):
        load_scenario(base)


def test_the_isolation_belief_reproduces_its_records() -> None:
    """The bundled scenario with the touch likelihood of the isolated point alone (Student-t, as bundled
    before the contact manifold): trial 0 of both belief variants as stored (every field)."""
    s = load_scenario(SCENARIO_DIR / "localization.toml")
    s = replace(s, belief=replace(s.belief, touch_model="isolation", point_dof=1.4, point_std_m=0.00185,
                                  point_offset_m=-0.001, outlier=0.17, repeat_m=0.007, probe_rule="spread",
                                  min_effective=0, probe_speed_m_s=0.2, probe_pass_m=0.0))
    for line in (Path(__file__).parent / "data" / "belief_isolation_t_trial0.jsonl").read_text().splitlines():
        stored = json.loads(line)
        assert same_record(json.loads(json.dumps(run_trial(s, stored["variant"], 0).to_dict())), stored)


def test_the_information_rule_measures_along_the_widest_axis() -> None:
    """variance_reduction is the linear-Gaussian fall of the covariance's trace: largest along the principal
    axis, equal for a direction and its opposite, and (exactly) |C u|^2 / (u^T C u + sigma^2)."""
    from wbloc.sensing.belief import variance_reduction

    rng = np.random.default_rng(0)
    a = rng.normal(size=(3, 3))
    cov = a @ a.T * 1e-5
    noise = 0.002
    values, vectors = np.linalg.eigh(cov)
    directions = rng.normal(size=(500, 3))
    directions /= np.linalg.norm(directions, axis=1)[:, None]
    best = variance_reduction(cov, vectors[:, -1], noise)
    assert all(variance_reduction(cov, u, noise) <= best * (1 + 1e-12) for u in directions)
    assert best == pytest.approx(values[-1] ** 2 / (values[-1] + noise**2), rel=1e-12)
    u = directions[0]
    assert variance_reduction(cov, -u, noise) == pytest.approx(variance_reduction(cov, u, noise), rel=1e-12)
    # the posterior's trace after measuring u . c with that noise falls by exactly that much
    h = u[None]
    gain = cov @ h.T / (h @ cov @ h.T + noise**2)
    after = cov - gain @ h @ cov
    assert np.trace(cov) - np.trace(after) == pytest.approx(variance_reduction(cov, u, noise), rel=1e-9)


def test_a_touch_on_the_manifold_needs_its_configuration_and_keeps_the_belief_unchanged_without(model: Panda) -> None:
    """Without the configuration the touch is refused before anything is counted."""
    belief = Belief(model, BOX, RADIUS, GRID, builders.link_distances(model), miss_probability=0.05,
                    point_std=MODEL.point_std, outlier=MODEL.outlier, particles=500, rng=np.random.default_rng(0),
                    point_dof=MODEL.point_dof, manifold=MODEL,
                    surface=builders.panda_surface(model, builders.MANIFOLD_SPACING))
    with pytest.raises(ValueError, match="configuration"):
        belief.touch(np.array([0.5, 0.0, 0.3]), np.array([0.0, 0.0, 1.0]))
    assert belief.touches == 0 and not belief.evidence and not belief.particles


def test_min_effective_beyond_the_particles_is_refused() -> None:
    base = load_scenario(SCENARIO_DIR / "localization.toml").to_dict()
    base["belief"]["min_effective"] = base["belief"].get("particles", 4000) + 1
    with pytest.raises(ScenarioError, match="min_effective"):
        load_scenario(base)


def test_free_space_before_the_first_touch_is_replayed_on_the_manifolds_particles(model: Panda) -> None:
    """A path swept before any touch (every REPLAY_EVERY-th pose kept) lowers the particles drawn at the first
    touch: those well inside a kept pose's links are swept, those farther than the radius from every kept
    pose are not."""
    q, _, point, normal = _touching(model, 3)
    q0 = _start(model, 4)
    path = q0 + np.arange(20)[:, None] * np.random.default_rng(4).normal(size=7) * 0.01
    belief = Belief(model, BOX, RADIUS, GRID, builders.link_distances(model), miss_probability=0.05,
                    point_std=MODEL.point_std, outlier=MODEL.outlier, particles=4000, rng=np.random.default_rng(0),
                    point_dof=MODEL.point_dof, manifold=MODEL, surface=builders.panda_surface(model, 0.005))
    for p in path:
        belief.carve(p)
    belief.touch(point, normal, q)
    surface = surface_points(model, 0.003, seed=5)
    closest = np.full(len(belief.points), np.inf)
    for p in path[REPLAY_EVERY - 1::REPLAY_EVERY]:  # the kept poses' surfaces, densely sampled
        rot, origin = _poses(model, p)
        world = np.einsum("mij,mj->mi", rot[surface.link - 1], surface.local) + origin[surface.link - 1]
        closest = np.minimum(closest, cKDTree(world).query(belief.points)[0])
    inside, outside = closest < belief.limit - 0.003, closest > RADIUS
    assert inside.sum() > 5 and outside.sum() > 5
    assert np.all(belief._swept[inside]) and not np.any(belief._swept[outside])


def _manifold_belief(model: Panda, q: np.ndarray, point: np.ndarray, normal: np.ndarray) -> Belief:
    belief = Belief(model, BOX, RADIUS, GRID, builders.link_distances(model), miss_probability=0.05,
                    point_std=MODEL.point_std, outlier=MODEL.outlier, particles=4000, rng=np.random.default_rng(0),
                    point_dof=MODEL.point_dof, manifold=MODEL, surface=builders.panda_surface(model, 0.005))
    belief.touch(point, normal, q)
    return belief


def test_free_space_lowers_a_particle_once_a_look_and_a_stale_set_is_drawn_again(model: Panda) -> None:
    """The same pose again in one look lowers nothing more; after a new look it lowers the same particles by
    the miss probability once more; free space that leaves the particles under REDRAW_HELD of their mass
    draws them again (a new, normalised set)."""
    q, _, point, normal = _touching(model, 3)
    belief = _manifold_belief(model, q, point, normal)
    swept = q.copy()
    swept[5] += 0.05  # link 7 sweeps through part of the belief
    points, before = belief.points, belief.weights.copy()
    removed = belief.carve(swept)
    assert 0.2 < removed < 1 - REDRAW_HELD
    once = belief.weights.copy()
    live = before > 0
    lowered = live & (once < 0.5 * before)
    assert lowered.any() and belief.carve(swept) == 0.0
    belief.new_look()
    again = belief.carve(swept)
    assert belief.points is points  # (1 - removed)(1 - again) is still above REDRAW_HELD
    ratio = belief.weights[live] / once[live]
    np.testing.assert_allclose(ratio[lowered[live]] / ratio[~lowered[live]].max(), 0.05, rtol=1e-9)
    swept[5] += 0.05
    held = (1 - removed) * (1 - again)
    for _ in range(50):  # sweep on until the set is stale
        swept[4] += 0.02
        held *= 1 - belief.carve(swept)
        if belief.points is not points:
            break
    assert belief.points is not points and held < REDRAW_HELD
    assert belief.effective_samples > 0 and np.isclose(belief.weights.sum(), 1.0)


def test_each_look_is_replayed_on_a_new_set(model: Panda) -> None:
    """A kept pose swept in two looks lowers the particles a redraw puts in its way by the miss probability
    squared; in one look, once: drawn alike (from the cells), the two sets' weights differ by the miss
    probability exactly where the pose sweeps."""
    q, _, point, normal = _touching(model, 3)
    swept = q.copy()
    swept[5] += 0.05
    beliefs = []
    for looks in (1, 2):
        belief = _manifold_belief(model, q, point, normal)
        for k in range(looks):
            if k:
                belief.new_look()
            for _ in range(REPLAY_EVERY):  # the last of these is kept
                belief.carve(swept)
        belief._redraw((1.0, 0.0, 0.0))  # from the cells alone: the same draws in both
        beliefs.append(belief)
    one, two = beliefs
    np.testing.assert_array_equal(one.points, two.points)
    live = one.weights > 0
    ratio = two.weights[live] / one.weights[live]
    lowered = ratio < 0.5 * ratio.max()
    assert lowered.sum() > 5 and (~lowered).sum() > 5
    np.testing.assert_allclose(ratio[lowered] / ratio[~lowered].max(), 0.05, rtol=1e-9)
    np.testing.assert_array_equal(one._swept[live], lowered)


def test_the_information_rule_does_not_plan_a_probe_given_up_again_until_the_next_touch(model: Panda) -> None:
    """A probe given up (its way met the floor) is replanned more than 30 degrees from its direction, each
    time; a repeat of the touch changes nothing, a new touch lets every direction be planned again."""
    from wbloc.experiments.localization import BLOCKED_COS, BeliefTracker
    from wbloc.experiments.scenario import BeliefConfig
    from wbloc.sim.detectors import Touch

    q, _, point, normal = _touching(model, 3)
    belief = _manifold_belief(model, q, point, normal)
    tracker = BeliefTracker(belief, BeliefConfig(probe_rule="information", touch_model="manifold", point_dof=1.05),
                            model, 0.02, localize=True, workspace=GRID.box)
    touch = Touch(1.0, "panda_link7", 7, point, normal, True)
    tracker.on_touch(touch, q)
    first = tracker.probe.waypoints[-1] - belief.mean
    headings = [first / np.linalg.norm(first)]
    for _ in range(3):
        tracker.on_other()
        tracker.after_tick(q, 1.0, in_contact=True)
        heading = tracker.probe.waypoints[-1] - belief.mean
        heading /= np.linalg.norm(heading)
        assert all(heading @ h <= BLOCKED_COS + 1e-9 for h in headings)
        headings.append(heading)
    tracker.on_touch(touch, q)  # a repeat: the directions given up stay so
    again = tracker.probe.waypoints[-1] - belief.mean
    assert all(again @ h / np.linalg.norm(again) <= BLOCKED_COS + 1e-9 for h in headings[:-1])
    assert len(tracker._blocked) == 3
    tangent = np.cross(normal, [0.0, 0.0, 1.0])
    moved = point + 0.02 * tangent / np.linalg.norm(tangent)
    tracker.on_touch(Touch(2.0, "panda_link7", 7, moved, normal, True), q)  # new evidence
    assert tracker._blocked == []


def test_a_touch_isolated_far_from_the_belief_is_probed_with_the_links_point_nearest_it(model: Panda) -> None:
    """The probes move the isolated point when it lies near the believed ball, else the touched link's
    surface sample nearest the belief's mean (a mis-isolated point may be one the arm cannot bring there)."""
    from wbloc.experiments.localization import BeliefTracker
    from wbloc.experiments.scenario import BeliefConfig
    from wbloc.sim.detectors import Touch

    q, _, point, normal = _touching(model, 3)
    belief = _manifold_belief(model, q, point, normal)
    tracker = BeliefTracker(belief, BeliefConfig(probe_rule="information", touch_model="manifold", point_dof=1.05),
                            model, 0.02, localize=True, workspace=GRID.box)
    surface = builders.panda_surface(model, 0.005)
    on7 = surface.link == 7
    rot, origin = _poses(model, q)
    world = surface.local[on7] @ rot[6].T + origin[6]
    for shift, far in ((0.0, False), (0.12, True)):
        tangent = np.cross(normal, [0.0, 0.0, 1.0])
        isolated = point + shift * tangent / np.linalg.norm(tangent)
        tracker.on_touch(Touch(1.0 + shift, "panda_link7", 7, isolated, normal, True), q)
        link, local = tracker._last
        probed = rot[6] @ local + origin[6]
        nearest = world[np.argmin(np.linalg.norm(world - belief.mean, axis=1))]
        assert link == 7
        np.testing.assert_allclose(probed, nearest if far else isolated, atol=1e-9)
