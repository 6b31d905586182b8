"""From a scenario to the objects of a trial: robot, agents, field, policy and start configuration.

This is the one module that knows both robot kinds; the trials above it see
only the :class:`~wbloc.robots.Robot` protocol and a
:class:`~wbloc.hedac.Policy`. A policy is built by a factory from a
:class:`~wbloc.hedac.PolicyContext`: ``hedac``, ``random`` and ``smc`` are built in,
and a variant may name a user's ``package.module:factory``, imported only if the
scenario allows it.
"""

from __future__ import annotations

from contextlib import AbstractContextManager, nullcontext
from dataclasses import replace
from functools import partial
from typing import TYPE_CHECKING, Sequence

import numpy as np

from wbloc.cache import cached_arrays, digest
from wbloc.errors import InfeasibleSetup
from wbloc.experiments.scenario import PlanarRobotConfig, RobotConfig, Scenario, Variant, load_policy_factory
from wbloc.experiments.seeds import Stream, trial_seed, trial_stream
from wbloc.hedac import (Agents, Body, ControlGains, Explorer, HeatField, Policy, PolicyContext, PolicyFactory,
                         RandomExplorer)
from wbloc.hedac.agents import spread_on_segment
from wbloc.hedac.grid import Box
from wbloc.hedac.smc import SmcExplorer
from wbloc.portable import matmul
from wbloc.robots import JointLimits, Panda, PlanarArm, Robot, sample_surfaces
from wbloc.robots.panda import N_LINKS
from wbloc.sensing import ContactIsolator, SceneKnowledge, SurfacePoints, surface_points
from wbloc.sensing.belief import Belief, LinkDistances
from wbloc.sensing.belief import link_distances as compute_link_distances
from wbloc.sensing.isolation import COARSE_SPACING, FINE_SPACING
from wbloc.sensing.clearance import ObstacleClearance, SelfClearance
from wbloc.sensing.manifold import ManifoldModel
from wbloc.sensing.pose import PoseBelief
from wbloc.shapes import Shape

if TYPE_CHECKING:
    from wbloc.sim import PandaBody

#: Volume given to a single end-effector agent (only matters beside other active bodies).
POINT_VOLUME = 1e-6
#: Spacing [m] of the surface samples the robot uses for the distance between its links.
SCENE_SPACING = 0.01
#: The surface samples a belief on the contact manifold draws from [m]: 5 mm apart, moved a radius out and
#: jittered within 8 mm (wbloc.sensing.manifold.JITTER_M), they reach 98 % of links 5-7's manifold (1 cm: 73 %).
MANIFOLD_SPACING = 0.005

#: The built-in policies by name.
POLICIES: dict[str, PolicyFactory] = {"hedac": Explorer.from_context, "random": RandomExplorer.from_context,
                                      "smc": SmcExplorer.from_context}


def make_robot(cfg: RobotConfig) -> Robot:
    """The robot model a scenario's ``[robot]`` table describes."""
    if isinstance(cfg, PlanarRobotConfig):
        n = cfg.n_links
        limits = JointLimits(np.full(n, cfg.lower), np.full(n, cfg.upper), np.full(n, cfg.velocity))
        return PlanarArm(cfg.lengths, cfg.width, cfg.base, cfg.base_angle, limits)
    return Panda(base_position=cfg.base, dynamics=cfg.dynamics)


def _split(total: int, sizes: np.ndarray) -> np.ndarray:
    """Integer counts proportional to sizes, summing to total, at least one each."""
    raw = total * sizes / sizes.sum()
    counts = np.maximum(1, np.floor(raw).astype(int))
    while counts.sum() < total:
        counts[np.argmax(raw - counts)] += 1
    while counts.sum() > total:
        counts[np.argmax(counts - raw)] -= 1
    return counts


def make_agents(robot: Robot, variant: Variant, seed: int) -> Agents:
    """The variant's bodies: agents on its links (even density across links) and the ee agent."""
    if isinstance(robot, PlanarArm):
        return Agents(tuple(_planar_bodies(robot, variant)))
    if isinstance(robot, Panda):
        return Agents(tuple(_panda_bodies(robot, variant, seed)))
    raise NotImplementedError(type(robot).__name__)


def _planar_bodies(arm: PlanarArm, variant: Variant) -> list[Body]:
    bodies = []
    links = variant.links
    if links:
        lengths = arm.lengths[[k - 1 for k in links]]
        for k, count in zip(links, _split(variant.agents, lengths)):
            length = arm.lengths[k - 1]
            bodies.append(Body(f"link{k}", k - 1, spread_on_segment(length, arm.width, count),
                               np.array([length / 2, 0.0]), length * arm.width, k in variant.active_links))
    if variant.ee_agent:
        tip = np.array([arm.lengths[-1], 0.0])
        bodies.append(Body("ee", arm.n_links - 1, tip[None], tip, POINT_VOLUME, True))
    return bodies


#: Sampled agents and link volumes per process, by (links, count, seed) and link: the
#: URDF is fixed, so every trial of a batch reuses them instead of sampling again.
_SAMPLES: dict[tuple, list[np.ndarray]] = {}
_VOLUMES: dict[int, float] = {}


def _panda_bodies(panda: Panda, variant: Variant, seed: int) -> list[Body]:
    """Blue-noise agents on the collision surfaces, spaced evenly across the variant's links."""
    bodies = []
    if variant.links:
        key = (variant.links, variant.agents, seed)
        if key not in _SAMPLES:
            _SAMPLES[key] = sample_surfaces([panda.mesh(k) for k in variant.links], variant.agents, seed)
        for k, pts in zip(variant.links, _SAMPLES[key]):
            if k not in _VOLUMES:
                _VOLUMES[k] = panda.volume(k)
            bodies.append(Body(panda.link_name(k), k, pts, panda.com(k), _VOLUMES[k], k in variant.active_links))
    if variant.ee_agent:
        bodies.append(Body("ee", 7, panda.ee_point[None], panda.ee_point, POINT_VOLUME, True))
    return bodies


def make_field(scenario: Scenario) -> HeatField:
    """A fresh HEDAC field over the scenario's grid and target, its known obstacles walls of the field."""
    f = scenario.field
    return HeatField(scenario.grid.grid(), scenario.target_density(), alpha=f.alpha, beta=f.beta, sigma=f.sigma,
                     dt=scenario.run.dt, solver=f.solver, backend=f.backend, walls=scenario.wall_cells(),
                     no_target=scenario.target_kept_off())


def make_gains(scenario: Scenario, variant: Variant) -> ControlGains:
    """The control gains of a variant: the scenario's ``[control]``, with the variant's ``weighting`` if it has one."""
    control = scenario.control
    return replace(control, weighting=variant.weighting) if variant.weighting else control


def make_policy(scenario: Scenario, robot: Robot, variant_name: str, trial: int = 0,
                factory: PolicyFactory | None = None, seed: int | None = None) -> Policy:
    """The variant's policy (or ``factory``'s) on ``robot`` with a fresh field; the trial's seed (``seed``, or
    trial ``trial``'s) seeds its random stream.

    A variant's ``module:factory`` is imported only if the scenario allows it (``allow_policy_code``);
    otherwise a ScenarioError names the variant and the code, before anything is imported.
    """
    variant = scenario.variant(variant_name)
    if factory is None:
        scenario.refuse_policy_code(only=variant.name)
        factory = POLICIES.get(variant.policy) or load_policy_factory(variant.policy, scenario.base_dir)
        if variant.policy == "smc":
            factory = partial(factory, order=scenario.smc.order)
    rng = trial_stream(trial_seed(scenario.run.seed, trial) if seed is None else seed, Stream.POLICY)
    context = PolicyContext(robot, make_agents(robot, variant, scenario.run.seed), make_field(scenario),
                            make_gains(scenario, variant), scenario.run.dt, rng)
    return factory(context)


#: Candidate contact points on the Panda's collision shapes by spacing [m], per process (the geometry is fixed).
_SURFACES: dict[float, SurfacePoints] = {}


def panda_surface(model: Panda, spacing: float) -> SurfacePoints:
    """Samples of the Panda's collision shapes about ``spacing`` [m] apart (cached per process)."""
    if spacing not in _SURFACES:
        _SURFACES[spacing] = surface_points(model, spacing, seed=0)
    return _SURFACES[spacing]


_DISTANCES: list[LinkDistances] = []


def make_belief(scenario: Scenario, model: Panda, rng: np.random.Generator) -> Belief | PoseBelief:
    """The robot's belief as the scenario's ``[belief]`` says, drawing from ``rng``: over the ball's centre, or
    over a resting ``[object]``'s pose on its support."""
    b = scenario.belief
    o = scenario.object
    if o is not None:
        box = scenario.target_box()
        manifold = ManifoldModel(b.surface_offset_m, b.surface_std_m, b.surface_dof, b.point_std_m,
                                 float(b.point_dof), b.outlier, b.spurious)
        return PoseBelief(model, scenario.object_solid((0.0, 0.0, 0.0), (0.0, 0.0, 0.0)),
                          box.lower[2] if o.support_z is None else o.support_z, box, scenario.grid.grid(),
                          link_distances(model), panda_surface(model, MANIFOLD_SPACING), manifold,
                          miss_probability=b.miss_probability, particles=b.particles, rng=rng,
                          tolerance_m=b.tolerance_m, tolerance_deg=b.tolerance_deg,
                          repeat=b.repeat_m if b.repeat_m is not None else 2.0 * b.point_std_m,
                          obstacles=scenario.obstacle_shapes())
    manifold, surface = None, None
    if b.touch_model == "manifold":
        manifold = ManifoldModel(b.surface_offset_m, b.surface_std_m, b.surface_dof, b.point_std_m,
                                 float(b.point_dof), b.outlier, b.spurious)
        surface = panda_surface(model, MANIFOLD_SPACING)
    return Belief(model, scenario.target_box(), scenario.ball.radius, scenario.grid.grid(), link_distances(model),
                  miss_probability=b.miss_probability, point_std=b.point_std_m, outlier=b.outlier,
                  particles=b.particles, rng=rng, point_dof=b.point_dof, point_offset=b.point_offset_m,
                  repeat=b.repeat_m, manifold=manifold, surface=surface, obstacles=scenario.obstacle_shapes())


def link_distances(model: Panda) -> LinkDistances:
    """The signed distances to the Panda's links its belief and its clearance use (seconds to compute: cached
    per process and on disk, :mod:`wbloc.cache`, keyed by the links' hulls and the code that computes them)."""
    if not _DISTANCES:
        hulls = [h.vertices for link in range(1, N_LINKS + 1) for h in model.hulls(link)]
        key = digest(hulls, [compute_link_distances, surface_points, matmul, Panda, link_distances],
                     ("numpy", "scipy", "trimesh"))

        def build() -> dict[str, np.ndarray]:
            return {k: np.asarray(v) for k, v in compute_link_distances(model)._asdict().items()}

        d = LinkDistances(**cached_arrays("link-distances", key, build, LinkDistances._fields))
        _DISTANCES.append(d._replace(spacing=float(d.spacing), reach=float(d.reach)))
    return _DISTANCES[0]


def contact_isolator(model: Panda) -> ContactIsolator:
    """The robot's contact isolation with ``model``'s kinematics."""
    return ContactIsolator(model, panda_surface(model, COARSE_SPACING), panda_surface(model, FINE_SPACING))


def self_clearance(model: Panda) -> SelfClearance:
    """How the robot keeps its links apart: its surface samples against its links' distance grids."""
    return SelfClearance(model, panda_surface(model, COARSE_SPACING), link_distances(model))


def scene_knowledge(model: Panda, clearance: SelfClearance | None = None,
                    obstacles: Sequence[Shape] = (), floor_fit: bool = False) -> SceneKnowledge:
    """What the robot knows of its scene: the floor at its base's height, the known ``obstacles``, and its
    own body (with a ``clearance``, the distances between its links: a robot that may touch itself);
    ``floor_fit``: see :class:`SceneKnowledge`."""
    return SceneKnowledge(model, float(model.base_position[2]), panda_surface(model, SCENE_SPACING),
                          clearance=clearance, obstacles=obstacles, floor_fit=floor_fit)


def obstacle_clearance(model: Panda, obstacles: Sequence[Shape]) -> ObstacleClearance:
    """How the robot keeps away from the known obstacles: its surface samples against their solids."""
    return ObstacleClearance(model, panda_surface(model, COARSE_SPACING), obstacles)


#: Start configurations keep every joint this fraction of its range away from its limits:
#: a start folded against a joint stop leaves the consensus nowhere to go.
START_LIMIT_MARGIN = 0.1
#: Start configurations keep every link origin this high above the base plane [m].
FLOOR_CLEARANCE = 0.05
#: Start configurations keep the arm this far [m] from the known obstacles (twice the clearance it keeps moving).
OBSTACLE_CLEARANCE = 0.04
#: Start configurations drawn before giving up (a few seconds): the explored part of the robot must
#: fall inside the target box for at least about 1 in 1000 uniform draws.
MAX_START_TRIES = 10_000


def collision_checker(robot: Robot) -> AbstractContextManager[PandaBody | None]:
    """What :func:`initial_configuration` asks about self-collision: a Panda in a DIRECT client of
    its own (closed on exit), or nothing for the planar arm."""
    if isinstance(robot, Panda):
        from wbloc.sim import PandaBody  # only a Panda needs PyBullet

        return PandaBody(robot)
    return nullcontext(None)


def initial_configuration(robot: Robot, box: Box, rng: np.random.Generator, body: PandaBody | None = None,
                          max_tries: int = MAX_START_TRIES, obstacles: tuple[int, ...] = (),
                          where: str = "target") -> np.ndarray:
    """A uniformly drawn valid start: joints clear of their limits, the explored part inside ``box``.

    Planar: the final link inside. Panda: the end-effector inside, links clear of
    the floor and, if ``body`` (the Panda in a PyBullet client) is given, of each
    other and by OBSTACLE_CLEARANCE of the client's bodies ``obstacles`` (it is teleported to each candidate).
    ``where``: the scenario's table that sets ``box``, named when no start is found.
    """
    lim = robot.limits
    margin = START_LIMIT_MARGIN * (lim.upper - lim.lower)
    valid = _planar_start_ok if isinstance(robot, PlanarArm) else _panda_start_ok
    for _ in range(max_tries):
        q = rng.uniform(lim.lower + margin, lim.upper - margin)
        if valid(robot, box, q, body, obstacles):
            return q
    raise InfeasibleSetup(f"no valid start configuration in {max_tries} draws: the robot's "
                          f"{'final link' if isinstance(robot, PlanarArm) else 'end-effector'} must fit inside the "
                          f"box {box} with joints clear of their limits"
                          + (" and the arm clear of the known obstacles" if obstacles else ""), where)


def _planar_start_ok(arm: PlanarArm, box: Box, q: np.ndarray, body: None, obstacles: tuple[int, ...]) -> bool:
    return bool(box.contains(arm.link_corners(q)[-1]).all())


def _panda_start_ok(panda: Panda, box: Box, q: np.ndarray, body: PandaBody | None,
                    obstacles: tuple[int, ...]) -> bool:
    """End-effector inside the domain, links clear of the floor, of each other and of the obstacles."""
    links = list(range(1, 8))
    states = panda.link_states(q, links, np.zeros((7, 3)))
    ee = matmul(states.rotation[-1], panda.ee_point) + states.origin[-1]
    if not box.contains(ee).all():
        return False
    if np.any(states.origin[2:, 2] < panda.base_position[2] + FLOOR_CLEARANCE) or ee[2] < FLOOR_CLEARANCE:
        return False
    return body is None or not body.collides_at(q, obstacles, OBSTACLE_CLEARANCE)


__all__ = ["POLICIES", "collision_checker", "contact_isolator", "link_distances", "initial_configuration",
           "make_agents", "make_field", "make_policy", "make_robot", "obstacle_clearance", "scene_knowledge",
           "self_clearance"]
