"""Scenarios: TOML files mapped onto frozen dataclasses and validated.

A scenario names an experiment ``kind`` (``planar``, ``kinematic`` or
``localization``), the grid and target of the field, the robot, the control
gains and the variants compared side by side. :func:`load` raises
:class:`~wbloc.errors.ScenarioError` with the offending field's path.
"""

from __future__ import annotations

import tomllib
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Literal

import numpy as np

from wbloc import targets
from wbloc.config import bounded, build
from wbloc.errors import ScenarioError
from wbloc.explorer import ControlGains
from wbloc.field import explicit_substeps
from wbloc.grid import Box, Grid

SCENARIO_DIR = Path(__file__).parent / "scenarios"
DEFAULT_SCENARIO = SCENARIO_DIR / "localization.toml"


@dataclass(frozen=True)
class RunConfig:
    """How many trials, how long, from which root seed; ``dt`` is the control tick [s]."""

    trials: int = bounded(10, ge=1)
    steps: int = bounded(800, ge=1)
    seed: int = bounded(0, ge=0)
    dt: float = bounded(0.02, gt=0, le=1)


@dataclass(frozen=True)
class GridConfig:
    lower: tuple[float, ...]
    cell: float = bounded(gt=0)
    shape: tuple[int, ...] = ()

    def __post_init__(self) -> None:
        if len(self.shape) not in (2, 3) or len(self.lower) != len(self.shape):
            raise ValueError("shape and lower must both have 2 or 3 entries")
        if min(self.shape) < 2 or max(self.shape) > 1000:
            raise ValueError("shape: each axis needs 2 to 1000 cells")

    def grid(self) -> Grid:
        return Grid(self.lower, self.cell, self.shape)


@dataclass(frozen=True)
class TargetConfig:
    """p(x): ``uniform`` over [lower, upper] (default: the grid), ``gmm``, ``image`` or ``npy``."""

    kind: Literal["uniform", "gmm", "image", "npy"] = "uniform"
    lower: tuple[float, ...] | None = None
    upper: tuple[float, ...] | None = None
    means: tuple[tuple[float, ...], ...] = ()
    sigmas: tuple[tuple[float, ...], ...] = ()
    weights: tuple[float, ...] = ()
    image: str | None = None
    array: str | None = None

    def __post_init__(self) -> None:
        if self.kind == "gmm":
            if not self.means or not (len(self.means) == len(self.sigmas) == len(self.weights)):
                raise ValueError("gmm needs means, sigmas and weights of equal length")
            if any(s <= 0 for sd in self.sigmas for s in sd) or any(w <= 0 for w in self.weights):
                raise ValueError("gmm sigmas and weights must be > 0")
        if self.kind == "image" and self.image is None:
            raise ValueError("kind 'image' needs image = \"file.png\"")
        if self.kind == "npy" and self.array is None:
            raise ValueError("kind 'npy' needs array = \"file.npy\"")


@dataclass(frozen=True)
class FieldConfig:
    """The HEDAC field: diffusivity alpha [m^2/s], source strength beta, footprint sigma [m]."""

    alpha: float = bounded(gt=0)
    sigma: float = bounded(gt=0)
    beta: float = bounded(1.0, gt=0)
    solver: Literal["explicit", "dct"] = "explicit"
    backend: Literal["numba", "numpy"] = "numba"


@dataclass(frozen=True)
class PlanarRobotConfig:
    kind: Literal["planar"]
    lengths: tuple[float, ...]
    width: float = bounded(gt=0)
    base: tuple[float, float] = (0.0, 0.0)
    base_angle: float = 0.0
    lower: float = bounded(-2.6, ge=-np.pi, lt=0)
    upper: float = bounded(2.6, gt=0, le=np.pi)
    velocity: float = bounded(1.0, gt=0)

    def __post_init__(self) -> None:
        if not 1 <= len(self.lengths) <= 20 or min(self.lengths) <= 0:
            raise ValueError("lengths: 1 to 20 positive link lengths")

    @property
    def n_links(self) -> int:
        return len(self.lengths)


@dataclass(frozen=True)
class PandaRobotConfig:
    kind: Literal["panda"]
    base: tuple[float, float, float] = (0.0, 0.0, 0.0)

    @property
    def n_links(self) -> int:
        return 7


RobotConfig = PlanarRobotConfig | PandaRobotConfig

#: Limits that keep a scenario runnable on one machine.
MAX_CELLS = 10_000_000
MAX_SUBSTEPS = 1000

#: The Panda's reach from its shoulder (joint 2 axis, 0.333 m above the base) [m].
PANDA_SHOULDER_HEIGHT = 0.333
PANDA_REACH = 0.855


@dataclass(frozen=True)
class WorldConfig:
    """The PyBullet scene of a localization trial."""

    physics_hz: float = bounded(240.0, ge=240, le=10_000)
    budget_s: float = bounded(120.0, gt=0)
    gui: bool = False


@dataclass(frozen=True)
class BallConfig:
    """The hidden object: a tennis ball by default. ``position`` None: drawn per trial in the cube."""

    radius: float = bounded(0.0335, gt=0)
    mass: float = bounded(0.057, gt=0)
    dynamic: bool = False
    position: tuple[float, float, float] | None = None


@dataclass(frozen=True)
class DetectorConfig:
    """Touch detection: PyBullet contact points, or joint-torque residuals against inverse dynamics.

    threshold: [N m] one value for all 7 joints or one per joint; noise_std [N m]
    of a Gaussian sensor noise added to the measured torques (seeded per trial).
    """

    kind: Literal["contact", "torque"] = "torque"
    threshold: tuple[float, ...] = (0.1,)
    noise_std: float = bounded(0.0, ge=0)

    def __post_init__(self) -> None:
        if len(self.threshold) not in (1, 7):
            raise ValueError("threshold: give 1 value or 7 (one per joint)")
        if min(self.threshold) <= 0:
            raise ValueError(f"threshold: must be > 0, got {min(self.threshold)}")

    def thresholds(self) -> np.ndarray:
        return np.broadcast_to(np.asarray(self.threshold, dtype=float), (7,)).copy()


@dataclass(frozen=True)
class Variant:
    """One way to put agents on the robot.

    active_links / passive_links: links (numbered from 1, the paper's) whose
    surfaces carry active / passive agents; ``agents`` is their total count.
    ee_agent adds one active agent at the end-effector (the original HEDAC).
    policy: ``hedac`` (the paper's consensus) or ``random`` (a seeded random
    walk at the same speed, a baseline; its agents only measure coverage).
    """

    name: str
    policy: Literal["hedac", "random"] = "hedac"
    active_links: tuple[int, ...] = ()
    passive_links: tuple[int, ...] = ()
    ee_agent: bool = False
    agents: int = bounded(0, ge=0, le=100_000)
    weighting: Literal["local", "uniform"] | None = None

    def __post_init__(self) -> None:
        if not self.name or not self.name.replace("-", "").replace("_", "").isalnum():
            raise ValueError(f"name {self.name!r}: use letters, digits, '-' and '_'")
        if not self.active_links and not self.ee_agent:
            raise ValueError(f"variant {self.name!r} has nothing active (set active_links or ee_agent)")
        for key, links in (("active_links", self.active_links), ("passive_links", self.passive_links)):
            if len(set(links)) != len(links):
                raise ValueError(f"variant {self.name!r}: {key} lists a link twice")
        both = set(self.active_links) & set(self.passive_links)
        if both:
            raise ValueError(f"variant {self.name!r}: link {min(both)} is both active and passive")
        n_links = len(self.active_links) + len(self.passive_links)
        if n_links and self.agents < n_links:
            raise ValueError(f"variant {self.name!r}: agents must be >= {n_links} (one per link at least)")
        if not n_links and self.agents:
            raise ValueError(f"variant {self.name!r}: agents given but no links to carry them")

    @property
    def links(self) -> tuple[int, ...]:
        return tuple(sorted(self.active_links + self.passive_links))


@dataclass(frozen=True)
class Scenario:
    name: str
    kind: Literal["planar", "kinematic", "localization"]
    run: RunConfig
    grid: GridConfig
    target: TargetConfig
    field: FieldConfig
    control: ControlGains
    robot: RobotConfig
    variants: tuple[Variant, ...]
    world: WorldConfig = WorldConfig()
    ball: BallConfig = BallConfig()
    detector: DetectorConfig = DetectorConfig()
    base_dir: Path = field(default=Path("."), compare=False)

    def __post_init__(self) -> None:
        names = [v.name for v in self.variants]
        if not names:
            raise ScenarioError("variants: at least one [[variants]] table is required")
        if len(set(names)) != len(names):
            raise ScenarioError(f"variants: duplicate name {next(n for n in names if names.count(n) > 1)!r}")
        dim = 2 if self.robot.kind == "planar" else 3
        if len(self.grid.shape) != dim:
            raise ScenarioError(f"grid.shape: a {self.robot.kind} robot needs a {dim}-D grid")
        if (self.kind == "planar") != (self.robot.kind == "planar"):
            raise ScenarioError(f"robot.kind: {self.robot.kind!r} does not fit kind = {self.kind!r}")
        self._check_target(dim)
        self._check_cost()
        for i, v in enumerate(self.variants):
            bad = [k for k in v.links if not 1 <= k <= self.robot.n_links]
            if bad:
                raise ScenarioError(f"variants[{i}].links: link {bad[0]} does not exist "
                                    f"(robot has links 1 to {self.robot.n_links})")
        if isinstance(self.robot, PandaRobotConfig):
            self._check_reach()
        if self.kind == "localization":
            self._check_ball()

    def _check_target(self, dim: int) -> None:
        t = self.target
        for key in ("lower", "upper"):
            value = getattr(t, key)
            if value is not None and len(value) != dim:
                raise ScenarioError(f"target.{key}: needs {dim} values for a {dim}-D grid, got {len(value)}")
        if t.lower is not None and t.upper is not None and not all(lo < hi for lo, hi in zip(t.lower, t.upper)):
            raise ScenarioError("target: lower must be below upper on every axis")
        for key in ("means", "sigmas"):
            if any(len(v) != dim for v in getattr(t, key)):
                raise ScenarioError(f"target.{key}: each entry needs {dim} values for a {dim}-D grid")

    def _check_cost(self) -> None:
        """Refuse set-ups that would not finish: huge grids, absurd substep counts, ticks shorter than physics."""
        grid = self.grid.grid()
        cells = int(np.prod(grid.shape))
        if cells > MAX_CELLS:
            raise ScenarioError(f"grid.shape: {cells} cells is more than {MAX_CELLS}")
        if self.field.solver == "explicit":
            n = explicit_substeps(grid, self.field.alpha, self.run.dt)
            if n > MAX_SUBSTEPS:
                raise ScenarioError(f"field.alpha: the explicit heat step would need {n} substeps per tick (at most "
                                    f"{MAX_SUBSTEPS}); lower alpha or dt, or use solver = \"dct\"")
        if self.kind == "localization" and self.run.dt < 1.0 / self.world.physics_hz:
            raise ScenarioError(f"run.dt: a control tick of {self.run.dt:g} s is shorter than one physics step "
                                f"(1 / world.physics_hz = {1 / self.world.physics_hz:g} s)")

    def target_box(self) -> Box:
        """Where the target lives: a uniform target's [lower, upper] (clipped to the grid), else the grid."""
        grid, t = self.grid.grid(), self.target
        if t.kind != "uniform":
            return grid.box
        lower = np.maximum(t.lower or grid.lower, grid.lower)
        upper = np.minimum(t.upper or grid.upper, grid.upper)
        return Box(tuple(float(v) for v in lower), tuple(float(v) for v in upper))

    def _check_reach(self) -> None:
        box = self.target_box()
        where = "target" if self.target.lower or self.target.upper else "grid"
        shoulder = np.array(self.robot.base) + [0.0, 0.0, PANDA_SHOULDER_HEIGHT]
        corners = np.array(np.meshgrid(*zip(box.lower, box.upper), indexing="ij")).reshape(3, -1).T
        far = np.linalg.norm(corners - shoulder, axis=1).max()
        if far > PANDA_REACH:
            raise ScenarioError(f"{where}: the box {_fmt(box.lower)}..{_fmt(box.upper)} is out of the Panda's "
                                f"reach (a corner is {far:.3f} m from the shoulder, reach {PANDA_REACH} m)")
        if box.lower[2] < self.robot.base[2]:
            raise ScenarioError(f"{where}.lower: the box reaches below the floor (z < base height)")

    def _check_ball(self) -> None:
        box, b = self.target_box(), self.ball
        size = min(u - lo for lo, u in zip(box.lower, box.upper))
        if 2 * b.radius >= size:
            raise ScenarioError(f"ball.radius: a ball of diameter {2 * b.radius:g} m does not fit in the "
                                f"{size:g} m target box")
        if b.position is not None:
            p = np.array(b.position)
            if np.any(p - b.radius < np.array(box.lower)) or np.any(p + b.radius > np.array(box.upper)):
                raise ScenarioError(f"ball.position: {list(b.position)} does not hold the ball fully inside "
                                    f"the target box {_fmt(box.lower)}..{_fmt(box.upper)}")

    def variant(self, name: str) -> Variant:
        for v in self.variants:
            if v.name == name:
                return v
        raise ScenarioError(f"--variant: unknown variant {name!r} (scenario has: "
                            f"{', '.join(v.name for v in self.variants)})")

    def select(self, names: list[str] | None) -> "Scenario":
        """The same scenario restricted to some variants, in the given order."""
        return self if not names else replace(self, variants=tuple(self.variant(n) for n in names))

    def gains(self, variant: Variant) -> ControlGains:
        return replace(self.control, weighting=variant.weighting) if variant.weighting else self.control

    def target_density(self) -> np.ndarray:
        """p on the grid, normalised (loads files relative to the scenario)."""
        grid, t = self.grid.grid(), self.target
        try:
            if t.kind == "uniform":
                return targets.uniform_box(grid, t.lower or grid.lower, t.upper or grid.upper)
            if t.kind == "gmm":
                return targets.gaussian_mixture(grid, t.means, t.sigmas, t.weights)
            if t.kind == "image":
                return targets.from_image(grid, self.base_dir / t.image)
            return targets.from_array(grid, self.base_dir / t.array)
        except (OSError, ValueError) as exc:
            key = {"image": "image", "npy": "array"}.get(t.kind, "kind")
            raise ScenarioError(f"target.{key}: {exc}") from None


def _fmt(v: tuple[float, ...]) -> str:
    return "(" + ", ".join(f"{x:g}" for x in v) + ")"


_SECTIONS = {"run": RunConfig, "grid": GridConfig, "target": TargetConfig, "field": FieldConfig,
             "control": ControlGains, "world": WorldConfig, "ball": BallConfig, "detector": DetectorConfig}
_ROBOTS = {"planar": PlanarRobotConfig, "panda": PandaRobotConfig}


def parse(data: dict, name: str, base_dir: Path) -> Scenario:
    """Build and validate a scenario from a parsed TOML document."""
    allowed = {"name", "kind", "robot", "variants", *_SECTIONS}
    unknown = sorted(set(data) - allowed)
    if unknown:
        raise ScenarioError(f"{unknown[0]}: unknown key (allowed: {', '.join(sorted(allowed))})")
    for key in ("kind", "grid", "field", "robot", "variants"):
        if key not in data:
            raise ScenarioError(f"{key}: missing (required)")
    kind = data["kind"]
    if kind not in ("planar", "kinematic", "localization"):
        raise ScenarioError(f"kind: must be one of 'planar', 'kinematic', 'localization', got {kind!r}")
    robot = data["robot"]
    if not isinstance(robot, dict) or robot.get("kind") not in _ROBOTS:
        raise ScenarioError(f"robot.kind: must be one of {', '.join(map(repr, _ROBOTS))}")
    if not isinstance(data["variants"], list):
        raise ScenarioError("variants: expected an array of tables ([[variants]])")
    label = data.get("name", "".join(ch if ch.isalnum() or ch in "-_." else "-" for ch in name).lstrip("."))
    if not isinstance(label, str) or not label or not all(ch.isalnum() or ch in "-_." for ch in label) \
            or label.startswith("."):
        raise ScenarioError(f"name: use letters, digits, '-', '_' and '.' (it names the output folder), "
                            f"got {label!r}")
    sections = {key: build(cls, data.get(key, {}), key) for key, cls in _SECTIONS.items()}
    scenario = Scenario(
        name=label,
        kind=kind,
        robot=build(_ROBOTS[robot["kind"]], robot, "robot"),
        variants=tuple(build(Variant, v, f"variants[{i}]") for i, v in enumerate(data["variants"])),
        base_dir=base_dir,
        **sections,
    )
    scenario.target_density()  # files exist and fit the grid
    return scenario


def load(path: str | Path) -> Scenario:
    """Read and validate a scenario file."""
    path = Path(path)
    try:
        text = path.read_text()
    except OSError as exc:
        raise ScenarioError(f"{path}: cannot read ({exc.strerror})") from None
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ScenarioError(f"{path}: malformed TOML ({exc})") from None
    return parse(data, path.stem, path.parent.resolve())
