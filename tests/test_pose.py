"""The belief over a resting object's pose: its compiled posterior against a numpy reference, its draws' densities,
free space from the robot's geometry, a known pose recovered from synthetic touches, and the scenarios that use it."""

from __future__ import annotations

import math

import numpy as np
import pytest

from wbloc import Panda, load_scenario
from wbloc.experiments import SCENARIO_DIR, builders
from wbloc.experiments.localization import LocalizationTrial, explore
from wbloc.models import MODEL_DIR
from wbloc.hedac.grid import Box, Grid
from wbloc.sensing.belief import robot_distance
from wbloc.sensing.manifold import ManifoldModel
from wbloc.sensing.pose import (PATCH_M, VOXEL_M, PoseBelief, object_points, object_surface, touch_draw_density,
                                wrap)
from wbloc.shapes import Shape, rpy_matrix, signed_distance

BOX = Box((0.35, -0.25, 0.12), (0.75, 0.25, 0.40))
MANIFOLD = ManifoldModel(-0.0017, 0.0022, 2.6, 0.0058, 1.05, 0.015, 0.01)
Q_LOW = np.array([0.0, 1.1, 0.0, -1.6, 0.0, 2.6, 0.8])  # [rad] leaning forward, the hand low over the box


@pytest.fixture(scope="module")
def model() -> Panda:
    return Panda()


def make_belief(model: Panda, kind: str = "box", size: tuple = (0.08, 0.06, 0.10), seed: int = 0,
                obstacles: tuple = (), particles: int = 3000, mesh: str | None = None) -> PoseBelief:
    return PoseBelief(model, Shape(kind, size, mesh=mesh), 0.12, BOX, Grid((0.15, -0.35, 0.0), 0.02, (35, 35, 35)),
                      builders.link_distances(model), builders.panda_surface(model, builders.MANIFOLD_SPACING),
                      MANIFOLD, miss_probability=0.05, particles=particles, rng=np.random.default_rng(seed),
                      tolerance_m=0.005, tolerance_deg=5.0, repeat=0.007, obstacles=obstacles)


def reference_log_posterior(belief: PoseBelief, poses: np.ndarray) -> np.ndarray:
    """The posterior written plainly: the object's solid at each pose and numpy's signed distances."""
    m, out = belief.manifold, []
    lo, hi = belief.prior_box.lower[:2], belief.prior_box.upper[:2]
    for x, y, yaw in poses:
        if not (lo[0] <= x <= hi[0] and lo[1] <= y <= hi[1]):
            out.append(-np.inf)
            continue
        solid = Shape(belief.solid.kind, belief.solid.size, (x, y, belief.z0), (0.0, 0.0, yaw), mesh=belief.solid.mesh)
        world = belief._local @ rpy_matrix((0.0, 0.0, yaw)).T + np.array([x, y, belief.z0])
        index = np.floor((world - belief._first) / VOXEL_M + 0.5).astype(int)
        inside = np.all((index >= 0) & (index < belief._dims), axis=1)
        flat = np.ravel_multi_index(index[inside].T, belief._dims)
        if belief._blocked[flat].any():
            out.append(-np.inf)
            continue
        total = math.log(belief.miss_probability) if belief._free[flat].any() else 0.0
        for (point, _), patch in zip(belief.evidence, belief._patches):
            near = np.sum((patch - [x, y, belief.z0]) ** 2, axis=1) <= (belief.outer + 0.02) ** 2
            likelihood = m.spurious / belief._volume
            if near.any():
                d = signed_distance(solid, patch[near])
                at = patch[near][np.argmin(d)]
                z = (d.min() - m.surface_offset) / m.surface_std
                nu = m.surface_dof
                g = math.gamma((nu + 1) / 2) / (math.gamma(nu / 2) * math.sqrt(nu * math.pi)) / m.surface_std * \
                    (1 + z * z / nu) ** (-(nu + 1) / 2)
                a2 = np.sum((at - point) ** 2) / m.point_std**2
                h = (1 - m.outlier) * (1 + a2 / m.point_dof) ** (-(m.point_dof + 2) / 2) / (2 * math.pi * m.point_std**2) \
                    + m.outlier / (math.pi * PATCH_M**2)
                likelihood += (1 - m.spurious) * g * h
            total += math.log(likelihood)
        out.append(total)
    return np.array(out)


def face_touch(solid: Shape, local_point: np.ndarray, local_normal: np.ndarray, pressed: float = 0.0017,
               radius: float = 0.03) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """A link's convex surface (a cap of a 5 cm ball) pressed ``pressed`` into the posed solid's face at
    ``local_point`` (its frame): the world point, the robot's outward normal (into the object) and the cap's
    points."""
    rot = solid.rotation
    n = rot @ local_normal
    point = rot @ local_point + np.array(solid.position) - pressed * n
    e1 = np.cross(n, [0.0, 0.0, 1.0] if abs(n[2]) < 0.9 else [1.0, 0.0, 0.0])
    e1 /= np.linalg.norm(e1)
    e2 = np.cross(n, e1)
    u = np.arange(-radius, radius + 1e-9, 0.005)
    grid = np.array([(a, b) for a in u for b in u if a * a + b * b <= radius * radius])
    sag = np.sum(grid**2, axis=1, keepdims=True) / (2 * 0.05)
    return point, -n, point + grid[:, :1] * e1 + grid[:, 1:] * e2 + sag * n


BRACKET = str(MODEL_DIR / "meshes" / "bracket.obj")


@pytest.mark.parametrize("kind,size,mesh,faces", [
    ("box", (0.08, 0.06, 0.10), None, (((0.04, 0.0, 0.01), (1.0, 0.0, 0.0)), ((0.0, -0.03, -0.02), (0.0, -1.0, 0.0)))),
    ("mesh", (1.0, 1.0, 1.0), BRACKET, (((0.06, -0.03, 0.0), (1.0, 0.0, 0.0)), ((0.0, -0.045, 0.01), (0.0, -1.0, 0.0)),
                                        ((-0.03, 0.02, 0.0), (1.0, 0.0, 0.0))))])
def test_the_compiled_posterior_is_the_reference(model, kind, size, mesh, faces) -> None:
    obstacle = Shape("box", (0.1, 0.1, 0.3), (0.45, 0.15, 0.2))
    belief = make_belief(model, kind, size, obstacles=(obstacle,), mesh=mesh)
    truth = Shape(kind, size, (0.60, -0.05, belief.z0), (0.0, 0.0, 0.3), mesh=mesh)
    for point, normal in faces:
        belief.add_touch(*face_touch(truth, np.array(point), np.array(normal)))
    belief.carve(Q_LOW)
    rng = np.random.default_rng(1)
    poses = np.column_stack([rng.uniform(0.3, 0.8, 300), rng.uniform(-0.3, 0.3, 300), rng.uniform(-2, 2, 300)])
    poses = np.concatenate([poses, belief.poses[:100], [[0.60, -0.05, 0.3], [0.45, 0.15, 0.0]]])
    fast = belief.log_posterior(poses)[0]
    slow = reference_log_posterior(belief, poses)
    assert np.isinf(fast[-1]) and np.array_equal(np.isinf(fast), np.isinf(slow))  # inside the obstacle
    assert np.allclose(fast[np.isfinite(fast)], slow[np.isfinite(slow)], rtol=0, atol=1e-9)
    random = fast[:300][np.isfinite(fast[:300])]
    assert fast[-2] > random.max()  # the true pose likelier than any drawn at random


@pytest.mark.parametrize("kind,size", [("box", (0.08, 0.06, 0.10)), ("cylinder", (0.035, 0.12))])
def test_a_touch_draws_density_holds_one_and_its_draws(model, kind, size) -> None:
    belief = make_belief(model, kind, size)
    point = np.array([0.55, 0.0, belief.z0 + 0.01])
    surface = belief._eligible(point)
    draws = belief._draw_touch(point, surface, 2000)
    assert touch_draw_density(np.ascontiguousarray(draws), surface, point, 0.012).min() > 0
    # Monte Carlo over a box that holds every draw: the density integrates to one
    n, lo, hi = 400_000, point[:2] - 0.08, point[:2] + 0.08
    rng = np.random.default_rng(2)
    yaw = rng.uniform(-belief.period / 2, belief.period / 2, n) if belief.period else np.zeros(n)
    poses = np.ascontiguousarray(np.column_stack([rng.uniform(lo, hi, (n, 2)), yaw]))
    volume = float(np.prod(hi - lo)) * (belief.period or 1.0)
    mass = touch_draw_density(poses, surface, point, 0.012).mean() * volume / (belief.period or 1.0)
    assert mass == pytest.approx(1.0, abs=0.02)


def test_the_gaussian_draws_density_holds_one_over_the_wrapped_yaw(model) -> None:
    belief = make_belief(model)
    gauss = (np.array([0.55, 0.0, 1.4]), np.diag([0.01, 0.02, 0.6]))
    rng = np.random.default_rng(3)
    n = 400_000
    poses = np.column_stack([rng.uniform(0.45, 0.65, n), rng.uniform(-0.2, 0.2, n),
                             rng.uniform(-math.pi / 2, math.pi / 2, n)])
    mass = belief._gauss_density(gauss, poses).mean() * 0.2 * 0.4 * math.pi
    assert mass == pytest.approx(1.0, abs=0.02)
    assert np.all(np.abs(belief._draw_gauss(gauss, 1000)[:, 2]) <= math.pi / 2)


def test_free_cells_lie_inside_the_links_and_lower_the_poses_that_hold_them(model) -> None:
    belief = make_belief(model)
    for _ in range(5):
        belief.carve(Q_LOW)
    free = np.flatnonzero(belief._free)
    assert len(free) > 20
    centres = belief._first + VOXEL_M * np.stack(np.unravel_index(free, belief._dims), axis=1)
    states = model.link_states(Q_LOW, list(range(1, 8)), np.zeros((7, 3)))
    d = belief.distances
    depth = robot_distance(centres, states.rotation, states.origin, d.values, d.offset, d.shape, d.lower,
                           d.spacing, d.reach)
    assert depth.max() <= -(0.003 + 0.5 * math.sqrt(3) * VOXEL_M) + 0.0015  # a whole cell pressed in
    def holds(x: float, y: float, yaw: float) -> bool:
        index = np.floor((belief._local @ rpy_matrix((0, 0, yaw)).T + [x, y, belief.z0] - belief._first) / VOXEL_M
                         + 0.5).astype(int)
        inside = np.all((index >= 0) & (index < belief._dims), axis=1)
        return bool(np.isin(np.ravel_multi_index(index[inside].T, belief._dims), free).any())

    held = np.array([holds(*pose) for pose in belief.poses])
    assert held.any() and np.array_equal(held, belief._lowered)
    assert belief.mass_swept == pytest.approx(0.95 * held.mean(), rel=1e-9)


@pytest.mark.parametrize("seed", [0, 1])
def test_a_known_pose_is_recovered_from_synthetic_touches(model, seed) -> None:
    belief = make_belief(model, seed=seed, particles=4000)
    truth = Shape("box", (0.08, 0.06, 0.10), (0.58, 0.04, belief.z0), (0.0, 0.0, 0.5))
    faces = [((0.04, -0.015, 0.0), (1, 0, 0)), ((0.04, 0.02, 0.02), (1, 0, 0)), ((0.0, 0.03, 0.0), (0, 1, 0)),
             ((-0.04, 0.01, -0.01), (-1, 0, 0)), ((0.02, -0.03, 0.01), (0, -1, 0)), ((-0.02, -0.03, 0.0), (0, -1, 0))]
    for point, normal in faces:
        assert belief.add_touch(*face_touch(truth, np.array(point, float), np.array(normal, float)))
    error = np.linalg.norm(belief.mean[:2] - truth.position[:2])
    assert error < 0.003 and belief.angle_error_deg(0.5) < 3.0
    assert belief.contains(np.array(truth.position), 0.5) and 0.0 <= belief.truth_level(truth.position, 0.5) < 0.95
    assert belief.angle_error_deg(0.5 + math.pi) == pytest.approx(belief.angle_error_deg(0.5))  # a box's symmetry


def test_object_points_fill_the_solid_and_its_surface_lies_on_it() -> None:
    for solid in (Shape("box", (0.08, 0.06, 0.10)), Shape("cylinder", (0.035, 0.12))):
        inside = object_points(solid)
        assert len(inside) > 100 and np.all(signed_distance(solid, inside) <= 0)
        surface = object_surface(solid)
        assert np.allclose(signed_distance(solid, surface), 0.0, atol=1e-12)
        assert surface[:, 2].min() > -solid.half_extents[2]  # not its bottom
    assert np.allclose(wrap(np.array([math.pi / 2 + 0.1, -math.pi / 2 - 0.1]), math.pi), [-math.pi / 2 + 0.1,
                                                                                          math.pi / 2 - 0.1])


def test_a_shelf_belief_trial_localizes_the_box_and_records_its_pose_against_the_truth() -> None:
    s = load_scenario(SCENARIO_DIR / "shelf.toml").with_values({"world.budget_s": 20.0, "run.seed": 1})
    with LocalizationTrial(s, "links5-7-belief", 16) as t:
        explore(t.search, t.policy)
        record = t.record()
        belief = t.tracker.belief
    assert isinstance(belief, PoseBelief) and record.found and record.time_localized_s is not None
    assert record.within_tolerance == (record.estimate_error_m <= 0.005 and record.angle_error_deg <= 5.0)
    assert record.estimate is not None and record.estimate[2] == pytest.approx(belief.z0)
    assert record.estimate_rpy is not None and record.angle_error_deg is not None
    # scored on the support's plane (the simulator lifts the object 1 mm off it)
    assert record.estimate_error_m == pytest.approx(np.linalg.norm(np.subtract(record.estimate, record.ball_position)[:2]))
    assert 0.0 <= record.truth_level <= 1.0 and record.credible_angle_deg is not None
    assert record.belief["poses"].shape == (belief.n_particles, 4)
    from wbloc.batch.figures import scene_views
    figure = scene_views(s, [record])
    drawn = [p for ax in figure.axes for p in ax.patches if p.get_edgecolor()[:3] == (1.0, 0.4980392156862745,
                                                                                     0.054901960784313725)]
    assert len(drawn) == 2  # the belief's final pose, from above and from the side


def test_the_entropy_falls_from_the_priors_volume_as_touches_come(model) -> None:
    belief = make_belief(model, particles=4000)
    prior = math.log(belief._volume)
    assert prior - 1.0 < belief.entropy() < prior + 0.05  # binned: a few thousand particles fill most bins
    truth = Shape("box", (0.08, 0.06, 0.10), (0.58, 0.04, belief.z0), (0.0, 0.0, 0.5))
    belief.add_touch(*face_touch(truth, np.array([0.04, 0.0, 0.0]), np.array([1.0, 0.0, 0.0])))
    one = belief.entropy()
    belief.add_touch(*face_touch(truth, np.array([0.0, 0.03, 0.0]), np.array([0.0, 1.0, 0.0])))
    assert prior - 2.0 > one > belief.entropy()


@pytest.mark.parametrize("kind,size,mesh", [("box", (0.08, 0.06, 0.10), None), ("cylinder", (0.035, 0.12), None),
                                            ("mesh", (1.0, 1.0, 1.0), BRACKET)])
def test_a_rays_hit_is_where_marching_along_it_meets_the_solid(kind, size, mesh) -> None:
    from wbloc.shapes import packed
    from wbloc.sensing.pose import TRACE_M, TRACE_STEP_M, ray_hits
    rng = np.random.default_rng(4)
    poses = np.column_stack([rng.uniform(-0.03, 0.03, 60), rng.uniform(-0.03, 0.03, 60), rng.uniform(-3, 3, 60)])
    kinds, sizes, _, _, field = packed([Shape(kind, size, mesh=mesh)])
    k, s = kinds[0], sizes[0]
    steps = np.linspace(0.0, 0.3, 30001)
    for _ in range(5):
        direction = rng.normal(size=3)
        direction /= np.linalg.norm(direction)
        origin = -0.15 * direction + rng.uniform(-0.03, 0.03, 3) + [0, 0, 0.2]
        hits = ray_hits(poses, k, s, field, 0.2, origin, direction, 0.3)
        for (x, y, yaw), t in zip(poses, hits):
            solid = Shape(kind, size, (x, y, 0.2), (0.0, 0.0, yaw), mesh=mesh)
            d = signed_distance(solid, origin + steps[:, None] * direction)
            enters = np.flatnonzero(d <= 0.0)
            if mesh is None:
                assert t == pytest.approx(steps[enters[0]] if len(enters) else 0.3, abs=2e-5)
                continue
            # sphere tracing the grid: where the ray comes within TRACE_M, by steps of at least TRACE_STEP_M (a
            # graze closer than TRACE_M may be stepped over; an entry is not)
            near = np.flatnonzero(d <= TRACE_M)
            if t < 0.3:
                assert len(near) and steps[near[0]] - 1e-4 <= t <= (steps[enters[0]] if len(enters) else 0.3) \
                    + TRACE_STEP_M and d[np.searchsorted(steps, t)] <= TRACE_M + TRACE_STEP_M
            else:
                assert not len(enters)


def test_the_occupancy_is_every_particles_footprint_spread_on_the_grid(model) -> None:
    from wbloc.sensing.belief import spread_ball
    belief = make_belief(model, "cylinder", (0.035, 0.12))
    grid = belief.grid
    index = np.clip(np.floor((belief.points - np.array(grid.lower)) / grid.cell).astype(np.int64), 0,
                    np.array(grid.shape) - 1)
    each = np.zeros(grid.shape)
    spread_ball(np.ascontiguousarray(index), belief.weights, belief._footprint, each)
    occupancy = belief.occupancy()
    assert np.allclose(occupancy, each, rtol=0, atol=1e-15) and occupancy.sum() == pytest.approx(len(belief._footprint))
    z = grid.lower[2] + grid.cell * (np.flatnonzero(occupancy.sum(axis=(0, 1)))[[0, -1]] + 0.5)
    assert z[0] >= 0.12 and z[1] <= 0.12 + 0.12 + grid.cell  # on the support, no higher than the can


def test_a_resampling_between_free_space_tests_lowers_the_cells_freed_since_first(model) -> None:
    belief = make_belief(model, particles=4000)
    for _ in range(3):  # fewer ticks than a test of the particles waits for
        belief.carve(Q_LOW)
    assert belief._free.any() and not belief._seen.any() and not belief._lowered.any()
    held = belief.log_posterior(belief.poses)[1].mean()
    belief.move()
    assert np.array_equal(belief._seen, belief._free)
    after = belief.log_posterior(belief.poses)[1].mean()
    assert held > 0.05 and after < 0.2 * held  # resampled by weights lowered by miss_probability (0.05)
