"""Robot-specific set-up: build the robot, put a variant's agents on it, draw start configurations.

This is the one module that knows both robot kinds; everything above it
(trials, batches) sees only the :class:`~wbloc.robots.base.Robot` protocol.
"""

from __future__ import annotations

import numpy as np

from wbloc.agents import Agents, Body, spread_on_segment
from wbloc.grid import Box
from wbloc.robots.base import JointLimits, Robot
from wbloc.robots.panda import Panda
from wbloc.robots.planar import PlanarArm
from wbloc.sampling import sample_surfaces
from wbloc.scenario import PlanarRobotConfig, RobotConfig, Variant

#: Volume given to a single end-effector agent (only matters beside other active bodies).
POINT_VOLUME = 1e-6


def make_robot(cfg: RobotConfig) -> Robot:
    if isinstance(cfg, PlanarRobotConfig):
        n = cfg.n_links
        limits = JointLimits(np.full(n, cfg.lower), np.full(n, cfg.upper), np.full(n, cfg.velocity))
        return PlanarArm(cfg.lengths, cfg.width, cfg.base, cfg.base_angle, limits)
    return Panda(base_position=cfg.base)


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


#: Start configurations keep every joint this fraction of its range away from its limits:
#: a start folded against a joint stop leaves the consensus nowhere to go.
START_LIMIT_MARGIN = 0.1


def initial_configuration(robot: Robot, box: Box, rng: np.random.Generator, max_tries: int = 100_000) -> np.ndarray:
    """A uniformly drawn valid start: joints clear of their limits, the explored part inside ``box``.

    Planar: the final link inside; Panda: the end-effector inside, links clear of floor and each other.
    """
    lim = robot.limits
    margin = START_LIMIT_MARGIN * (lim.upper - lim.lower)
    for _ in range(max_tries):
        q = rng.uniform(lim.lower + margin, lim.upper - margin)
        if isinstance(robot, PlanarArm):
            if box.contains(robot.link_corners(q)[-1]).all():
                return q
        elif isinstance(robot, Panda) and _panda_start_ok(robot, box, q):
            return q
    raise RuntimeError("no valid initial configuration found: is the domain reachable?")


#: Start configurations keep every link origin this high above the base plane [m].
FLOOR_CLEARANCE = 0.05


def _panda_start_ok(panda: Panda, box: Box, q: np.ndarray) -> bool:
    """End-effector inside the domain, links clear of the floor and of each other."""
    links = list(range(1, 8))
    states = panda.link_states(q, links, np.zeros((7, 3)))
    ee = states.rotation[-1] @ panda.ee_point + states.origin[-1]
    if not box.contains(ee).all():
        return False
    if np.any(states.origin[2:, 2] < panda.base_position[2] + FLOOR_CLEARANCE) or ee[2] < FLOOR_CLEARANCE:
        return False
    panda.set_configuration(q)
    return not panda.self_collision()
