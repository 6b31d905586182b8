"""Scenarios: an experiment as frozen, validated dataclasses, from TOML files or from Python.

A scenario names an experiment ``kind`` (``planar``, ``kinematic`` or
``localization``), the grid and target of the field, the robot, the control
gains and the variants compared side by side. Every section is a
:class:`~wbloc.config.Config`: it validates itself when built, from a TOML
table or in Python, with the same one-line messages naming the field.
:func:`load_scenario` takes a file or a dict.
"""

from __future__ import annotations

import dataclasses
import functools
import hashlib
import importlib
import importlib.util
import io
import json
import math
import re
import sys
import tomllib
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any, Callable, Literal, NamedTuple

import numpy as np

from wbloc.config import Config, show_value, bounded, build
from wbloc.errors import ScenarioError
from wbloc.files import read_user_file
from wbloc.hedac import ControlGains, Grid
from wbloc.hedac import targets
from wbloc.hedac.field import eps_from_sigma, explicit_substeps, footprint_radius_cells
from wbloc.hedac.grid import Box
from wbloc.models import MAX_SHAPES, urdf_shapes
from wbloc.robots import panda_identified
from wbloc.sensing.monitor import RETURN_MAX_S, RETURN_S
from wbloc.shapes import Shape, scene_distance, size_error

SCENARIO_DIR = Path(__file__).resolve().parent.parent / "scenarios"
DEFAULT_SCENARIO = SCENARIO_DIR / "localization.toml"

#: Limits that keep a scenario runnable on one machine (README, "Scenario files").
MAX_CELLS = 10_000_000
MAX_SUBSTEPS = 1000
MAX_TRIALS = 100_000
MAX_STEPS = 1_000_000
MAX_BUDGET_S = 3600.0
MAX_VARIANTS = 20
#: Agents of one variant.
MAX_AGENTS = 10_000
#: trials x variants of one run.
MAX_JOBS = 1_000_000
#: Cells the agents' footprints touch per tick (agents x cells of one footprint's box).
MAX_STAMP_CELLS = 50_000_000
#: Positions and lengths [m] stay within this distance of the origin.
MAX_EXTENT = 1000.0
#: Size of a scenario file [bytes].
MAX_SCENARIO_BYTES = 1_000_000
#: Size of a target image file [bytes] (its pixels are bounded by targets.MAX_IMAGE_PIXELS).
MAX_IMAGE_BYTES = 100_000_000
#: Dotted keys of more parts than this (``a.b.c = 1`` has 3) are refused before parsing: a
#: hostile key of 10^5 parts takes tomllib minutes.
MAX_KEY_PARTS = 32

#: The Panda's reach from its shoulder (joint 2 axis, 0.333 m above the base) [m].
PANDA_SHOULDER_HEIGHT = 0.333
PANDA_REACH = 0.855

#: Built-in exploration policies (a variant may also name ``package.module:factory``).
BUILTIN_POLICIES = ("hedac", "random", "smc")
#: Most cosine modes (order^d) an SMC variant may use: its tick costs agents x modes.
MAX_SMC_MODES = 100_000


@dataclass(frozen=True)
class RunConfig(Config):
    """How many trials, how long, from which root seed; ``dt`` is the control tick [s]."""

    trials: int = bounded(10, ge=1, le=MAX_TRIALS)
    steps: int = bounded(800, ge=1, le=MAX_STEPS)
    seed: int = bounded(0, ge=0, le=2**64 - 1)
    dt: float = bounded(0.02, ge=1e-4, le=1)


@dataclass(frozen=True)
class GridConfig(Config):
    """The field's domain: ``shape`` cubic cells of side ``cell`` [m] from corner ``lower`` [m]."""

    lower: tuple[float, ...] = bounded(ge=-MAX_EXTENT, le=MAX_EXTENT)
    cell: float = bounded(ge=1e-4, le=10)
    shape: tuple[int, ...] = bounded((), ge=2, le=1000)

    def check(self) -> None:
        if len(self.shape) not in (2, 3) or len(self.lower) != len(self.shape):
            raise ScenarioError("shape and lower must both have 2 or 3 entries")

    def grid(self) -> Grid:
        return Grid(self.lower, self.cell, self.shape)


@dataclass(frozen=True)
class TargetConfig(Config):
    """p(x): ``uniform`` over [lower, upper] (default: the grid), ``gmm``, ``image`` or ``npy``."""

    kind: Literal["uniform", "gmm", "image", "npy"] = "uniform"
    lower: tuple[float, ...] | None = bounded(None, ge=-MAX_EXTENT, le=MAX_EXTENT)
    upper: tuple[float, ...] | None = bounded(None, ge=-MAX_EXTENT, le=MAX_EXTENT)
    means: tuple[tuple[float, ...], ...] = bounded((), ge=-MAX_EXTENT, le=MAX_EXTENT)
    sigmas: tuple[tuple[float, ...], ...] = bounded((), ge=1e-6, le=MAX_EXTENT)
    weights: tuple[float, ...] = bounded((), gt=0, le=1e9)
    image: str | None = None
    array: str | None = None

    def check(self) -> None:
        if self.kind == "gmm":
            if not self.means or not (len(self.means) == len(self.sigmas) == len(self.weights)):
                raise ScenarioError("gmm needs means, sigmas and weights of equal length")
        if self.kind == "image" and self.image is None:
            raise ScenarioError("kind 'image' needs image = \"file.png\"")
        if self.kind == "npy" and self.array is None:
            raise ScenarioError("kind 'npy' needs array = \"file.npy\"")


@dataclass(frozen=True)
class FieldConfig(Config):
    """The HEDAC field: diffusivity alpha [m^2/s], source strength beta, footprint sigma [m]."""

    alpha: float = bounded(gt=0, le=1000)
    sigma: float = bounded(ge=1e-5, le=10)
    beta: float = bounded(1.0, gt=0, le=1e6)
    solver: Literal["explicit", "dct"] = "explicit"
    backend: Literal["numba", "numpy"] = "numba"


@dataclass(frozen=True)
class PlanarRobotConfig(Config):
    """An n-link planar arm: link ``lengths`` [m] of ``width`` [m], joints in [lower, upper] [rad]."""

    kind: Literal["planar"]
    lengths: tuple[float, ...] = bounded(gt=0, le=MAX_EXTENT)
    width: float = bounded(gt=0, le=MAX_EXTENT)
    base: tuple[float, float] = bounded((0.0, 0.0), ge=-MAX_EXTENT, le=MAX_EXTENT)
    base_angle: float = bounded(0.0, ge=-2 * np.pi, le=2 * np.pi)
    lower: float = bounded(-2.6, ge=-np.pi, lt=0)
    upper: float = bounded(2.6, gt=0, le=np.pi)
    velocity: float = bounded(1.0, gt=0, le=100)

    def check(self) -> None:
        if not 1 <= len(self.lengths) <= 20:
            raise ScenarioError(f"1 to 20 link lengths, got {len(self.lengths)}", "lengths")

    @property
    def n_links(self) -> int:
        return len(self.lengths)


@dataclass(frozen=True)
class PandaRobotConfig(Config):
    """The Franka Panda, its base at ``base`` [m]; ``dynamics``: its links' inertials, ``identified``
    (Gaz et al. 2019) or ``pybullet_data`` (the placeholders of earlier results); ``self_collision``:
    its links collide with each other in the simulation, and the robot keeps them apart by its own
    geometry (false: they pass through each other, as in earlier results).; ``limits``: ``panda``,
    every servo command within Franka's velocity, acceleration and jerk limits (docs/limits.md), or
    ``none``, the velocity servo driven at the commanded velocity as given (earlier results);
    ``start_lower``, ``start_upper`` [m]: the box its end-effector starts in (default: the target box; in front of
    a shelf rather than inside it)."""

    kind: Literal["panda"]
    base: tuple[float, float, float] = bounded((0.0, 0.0, 0.0), ge=-MAX_EXTENT, le=MAX_EXTENT)
    dynamics: Literal["identified", "pybullet_data"] = "identified"
    self_collision: bool = True
    limits: Literal["panda", "none"] = "panda"
    start_lower: tuple[float, float, float] | None = bounded(None, ge=-MAX_EXTENT, le=MAX_EXTENT)
    start_upper: tuple[float, float, float] | None = bounded(None, ge=-MAX_EXTENT, le=MAX_EXTENT)

    def check(self) -> None:
        if (self.start_lower is None) != (self.start_upper is None):
            raise ScenarioError("give both start_lower and start_upper, or neither", "start_lower")
        if self.start_lower is not None and not all(a < b for a, b in zip(self.start_lower, self.start_upper)):
            raise ScenarioError("start_lower must be below start_upper on every axis", "start_lower")

    @property
    def n_links(self) -> int:
        return 7


RobotConfig = PlanarRobotConfig | PandaRobotConfig


@dataclass(frozen=True)
class WorldConfig(Config):
    """The PyBullet scene of a localization trial."""

    physics_hz: float = bounded(240.0, ge=240, le=10_000)
    budget_s: float = bounded(120.0, gt=0, le=MAX_BUDGET_S)
    gui: bool = False


@dataclass(frozen=True)
class BallConfig(Config):
    """The hidden object: a tennis ball by default. ``position`` None: drawn per trial in the cube. ``urdf``: a
    model file of one sphere (relative to the scenario's folder; the bundled ``urdf/ball.urdf`` is the tennis
    ball) whose radius is the ball's.

    tolerance [m]: an estimate of the centre this close to the truth is within tolerance (scored
    against the truth: the record's ``within_tolerance``).
    stiffness [N/m], damping [N s/m]: a compliant contact (a tennis ball deforms
    about 6.5 mm under 80 N: ITF ball specification, about 12 kN/m); unset, rigid.
    friction: the Coulomb coefficient of the compliant contact (0: frictionless; docs/sensing.md); a rigid
    ball has PyBullet's own contact friction.
    """

    radius: float = bounded(0.0335, ge=1e-3, le=1)
    urdf: str | None = None
    mass: float = bounded(0.057, ge=1e-3, le=100)
    dynamic: bool = False
    position: tuple[float, float, float] | None = bounded(None, ge=-MAX_EXTENT, le=MAX_EXTENT)
    tolerance: float = bounded(0.02, gt=0, le=1)
    stiffness: float | None = bounded(None, gt=0, le=1e9)
    damping: float | None = bounded(None, ge=0, le=1e7)
    friction: float = bounded(0.0, ge=0, le=10)


#: No target within this distance [m] of a known obstacle: the 2 cm the robot keeps from them
#: (sensing.clearance.OBSTACLE_SAFETY_M) and half a cell. Its agents cannot cover that layer, whose heat pulled
#: its links against the table and held them there (4 of 50 table.toml trials of links5-7 stalled so for 100 s).
OBSTACLE_TARGET_CLEARANCE_M = 0.03


@dataclass(frozen=True)
class ObstacleConfig(Config):
    """A known object of the scene (``[[obstacles]]``): in the physics, in the robot's knowledge of its scene and
    in the exploration (no target inside it, no heat through it, a margin kept from it).

    Either ``shape`` (``box``: ``size`` its full extents [m]; ``cylinder``: ``size`` = [radius, length], its
    axis its own z; ``sphere``: ``size`` = [radius]; ``mesh``: ``mesh`` a watertight mesh's file trimesh reads,
    ``size`` its scale per axis, default [1, 1, 1], its frame the centre of its bounding box) or ``urdf``, a
    model file of such collision shapes (files relative to the scenario's folder; the bundled ones are in
    ``urdf/``: ``"../urdf/table.urdf"`` from a bundled scenario); ``position`` [m] and ``rpy`` [rad] place it in
    the world.
    """

    name: str = ""
    shape: Literal["box", "cylinder", "sphere", "mesh"] | None = None
    size: tuple[float, ...] = bounded((), gt=0, le=MAX_EXTENT)
    mesh: str | None = None
    urdf: str | None = None
    position: tuple[float, float, float] = bounded((0.0, 0.0, 0.0), ge=-MAX_EXTENT, le=MAX_EXTENT)
    rpy: tuple[float, float, float] = bounded((0.0, 0.0, 0.0), ge=-10.0, le=10.0)

    def check(self) -> None:
        if (self.shape is None) == (self.urdf is None):
            raise ScenarioError("give either shape (with size) or urdf")
        if self.urdf is not None and self.size:
            raise ScenarioError("size is the model file's: give it for a shape only", "size")
        _check_mesh(self.shape, self.mesh)
        error = None if self.shape is None else size_error(self.shape, _size(self.shape, self.size))
        if error:
            raise ScenarioError(error, "size")

    def shapes(self, base_dir: Path, label: str) -> tuple[Shape, ...]:
        """The obstacle's solids in the world (a model file's read from ``base_dir``), named after ``label``."""
        name = self.name or label
        if self.shape is not None:
            return (solid_shape(self.shape, self.size, self.mesh, base_dir, self.position, self.rpy, name),)
        try:
            parts = urdf_shapes(base_dir / self.urdf)
        except (OSError, ValueError) as exc:
            raise ScenarioError(f"{show_value(self.urdf)}: {exc}", "urdf") from None
        return tuple(replace(s.moved(self.position, self.rpy), name=f"{name}/{s.name.split('/', 1)[-1]}")
                     for s in parts)


def _check_mesh(shape: str | None, mesh: str | None) -> None:
    if shape == "mesh" and mesh is None:
        raise ScenarioError("shape = \"mesh\" needs its file: mesh = \"part.obj\" (any mesh trimesh reads)", "mesh")
    if shape != "mesh" and mesh is not None:
        raise ScenarioError("is a mesh's file: give it with shape = \"mesh\"", "mesh")


def _size(shape: str, size: tuple[float, ...]) -> tuple[float, ...]:
    """A shape's size as given, a mesh's scale [1, 1, 1] when none is."""
    return (1.0, 1.0, 1.0) if shape == "mesh" and not size else size


def solid_shape(shape: str, size: tuple[float, ...], mesh: str | None, base_dir: Path,
                position: tuple[float, float, float], rpy: tuple[float, float, float], name: str) -> Shape:
    """The solid a table describes (a mesh's file read from ``base_dir``, its errors the field ``mesh``'s)."""
    if mesh is None:
        return Shape(shape, size, position, rpy, name)  # type: ignore[arg-type]
    solid = Shape("mesh", _size(shape, size), position, rpy, name, str((base_dir / mesh).resolve()))
    try:
        solid.mesh_data
    except (OSError, ValueError) as exc:
        raise ScenarioError(f"{show_value(mesh)}: {exc}", "mesh") from None
    return solid


@dataclass(frozen=True)
class ObjectConfig(Config):
    """The hidden object when it is not a ball (``[object]``; without it the ``[ball]`` is hidden): a rigid,
    fixed solid of ``shape`` (``box``: ``size`` its extents [m]; ``cylinder``: [radius, length], its axis its
    own z; ``mesh``: ``mesh`` a watertight mesh's file relative to the scenario's folder, ``size`` its scale,
    default [1, 1, 1], its frame the centre of its bounding box, upright as in its file), or ``urdf``: a model
    file of one collision shape of these kinds (relative to the scenario's folder; the bundled ``can.urdf``,
    ``box.urdf`` and ``bracket.urdf`` in ``urdf/``; the shape's origin in it is not used: the object's frame
    is its centre), whose pose is drawn per trial in the target box, clear of the known obstacles and of the
    robot's start. ``resting``: it stands upright on the plane z = ``support_z`` [m] (default: the target box's
    floor), its position on it and its yaw drawn uniformly; else free, its orientation drawn uniformly.
    ``position`` [m] with ``rpy`` [rad]: one pose for every trial instead. stiffness [N/m], damping [N s/m]
    and friction: a compliant contact as the ball's (the compliance of the robot and the object in series;
    unset: PyBullet's rigid contact).
    """

    shape: Literal["box", "cylinder", "mesh"] | None = None
    size: tuple[float, ...] = bounded((), gt=0, le=10)
    mesh: str | None = None
    urdf: str | None = None
    resting: bool = True
    support_z: float | None = bounded(None, ge=-MAX_EXTENT, le=MAX_EXTENT)
    position: tuple[float, float, float] | None = bounded(None, ge=-MAX_EXTENT, le=MAX_EXTENT)
    rpy: tuple[float, float, float] = bounded((0.0, 0.0, 0.0), ge=-10.0, le=10.0)
    stiffness: float | None = bounded(None, gt=0, le=1e9)
    damping: float = bounded(0.0, ge=0, le=1e7)
    friction: float = bounded(0.0, ge=0, le=10)

    def check(self) -> None:
        if (self.shape is None) == (self.urdf is None):
            raise ScenarioError("give either shape (with size) or urdf")
        if self.urdf is not None and (self.size or self.mesh):
            raise ScenarioError("size and mesh are the model file's: give them for a shape only",
                                "size" if self.size else "mesh")
        if self.shape is not None:
            _check_mesh(self.shape, self.mesh)
            error = size_error(self.shape, _size(self.shape, self.size))
            if error:
                raise ScenarioError(error, "size")

    def solid(self, position: tuple[float, float, float], rpy: tuple[float, float, float], base_dir: Path) -> Shape:
        """The object's solid at a pose (a model or a mesh file read from ``base_dir``)."""
        if self.urdf is not None:
            return replace(_object_model(self.urdf, base_dir), position=tuple(position), rpy=tuple(rpy))
        try:
            return solid_shape(self.shape, self.size, self.mesh, base_dir, position, rpy, "object")
        except ScenarioError as exc:
            raise exc.within("object") from None


def _model_shape(urdf: str, base_dir: Path, field: str, kinds: tuple[str, ...], holds: str) -> Shape:
    """The one collision shape, of one of ``kinds``, of the model file ``urdf`` (read from ``base_dir``), at the
    origin and named ``object``; a ScenarioError naming ``field`` otherwise (``holds``: what such a model holds)."""
    try:
        shapes = urdf_shapes(base_dir / urdf)
    except (OSError, ValueError) as exc:
        raise ScenarioError(f"{show_value(urdf)}: {exc}", field) from None
    if len(shapes) != 1 or shapes[0].kind not in kinds:
        what = f"{len(shapes)} collision shapes" if len(shapes) != 1 else f"a {shapes[0].kind}"
        raise ScenarioError(f"{show_value(urdf)}: {holds}, not {what}", field)
    return Shape(shapes[0].kind, shapes[0].size, name="object", mesh=shapes[0].mesh)


@functools.lru_cache(maxsize=16)
def _object_model(urdf: str, base_dir: Path) -> Shape:
    """The object's model file's one box, cylinder or mesh (the [ball] is the sphere case)."""
    return _model_shape(urdf, base_dir, "object.urdf", ("box", "cylinder", "mesh"),
                        "an object's model holds one box, cylinder or mesh")


def _per_joint(values: tuple[float, ...], field: str) -> None:
    """1 value for all 7 joints, or 7 (their signs are the fields' bounds)."""
    if len(values) not in (1, 7):
        raise ScenarioError(f"give 1 value or 7 (one per joint), got {len(values)}", field)


def joints7(values: tuple[float, ...]) -> np.ndarray:
    """1 value for all 7 joints, or 7 values, as a (7,) array."""
    return np.broadcast_to(np.asarray(values, dtype=float), (7,)).copy()


#: Franka's default collision thresholds [N m] (the lower torque thresholds of ``setCollisionBehavior`` in
#: libfranka's examples, examples_common.cpp: 20, 20, 18, 18, 16, 14, 12; docs/limits.md).
FRANKA_THRESHOLDS = (20.0, 20.0, 18.0, 18.0, 16.0, 14.0, 12.0)
#: The thresholds ``wbloc calibrate`` wrote for the default scenario (docs/calibration.json).
CALIBRATION_FILE = SCENARIO_DIR / "calibration.json"
#: The largest threshold [N m] a scenario may give (what calibration's free-motion runs use: never crossed).
MAX_THRESHOLD = 1e4


@functools.cache
def calibrated_thresholds() -> tuple[float, ...]:
    """The bundled calibration's thresholds [N m] (7)."""
    return tuple(float(v) for v in json.loads(CALIBRATION_FILE.read_text())["thresholds"])


@dataclass(frozen=True)
class DetectorConfig(Config):
    """Touch detection.

    kind: ``momentum`` (a real Panda's: the momentum observer on its joint sensors,
    contacts isolated and classified from the residual alone), ``torque`` (the
    earlier residual against the simulation's own model, located from the
    simulator; kept to reproduce earlier results) or ``contact`` (ground truth).
    thresholds [N m] on each joint's |residual|: ``calibrated`` (the bundled
    output of ``wbloc calibrate`` for the default scenario, docs/calibration.json),
    ``franka`` (Franka's default collision thresholds), or one value or 7; gain
    [1/s]: the momentum observer's K_O; noise_std [N m]: the ``torque`` detector's
    sensor noise (the ``momentum`` detector's is in ``[sensing]``); probe_return_s
    [s]: the touch-and-release probe's move forward again before its free hold,
    so that stiction cancels (``wbloc.sensing.monitor``; 0: the earlier probe; at
    most 0.06 s, well short of the back-off, so the free hold stays free); floor_fit: a detection is
    the floor's also when a contact on the floor at a point of the robot near it explains the residual as
    well as the isolated contact (as a known obstacle's is; false: only the isolated point and its link
    are looked at, as in the earlier records).
    """

    kind: Literal["momentum", "contact", "torque"] = "momentum"
    thresholds: Literal["calibrated", "franka"] | tuple[float, ...] = bounded("calibrated", gt=0, le=MAX_THRESHOLD)
    gain: float = bounded(100.0, gt=0, le=1e5)
    noise_std: float = bounded(0.0, ge=0, le=1e3)
    probe_return_s: float = bounded(RETURN_S, ge=0, le=RETURN_MAX_S)
    floor_fit: bool = False

    def check(self) -> None:
        if isinstance(self.thresholds, tuple):
            _per_joint(self.thresholds, "thresholds")

    def threshold_values(self) -> np.ndarray:
        """(7,) the thresholds [N m]."""
        named = {"calibrated": calibrated_thresholds, "franka": lambda: FRANKA_THRESHOLDS}
        return joints7(named[self.thresholds]() if isinstance(self.thresholds, str) else self.thresholds)


#: Dahl's presliding displacement q_p = f_c / sigma_0 of a Panda joint [rad] (docs/sensing.md: an estimate).
PRESLIDING_RAD = 1e-3
#: The numbers of the sensing presets (docs/sensing.md gives the sources; some are estimates).
SENSING_PRESETS = {
    "ideal": {"mass_error": 0.0, "com_error_m": 0.0, "inertia_error": 0.0, "friction_viscous": (0.0,),
              "friction_coulomb": (0.0,), "stiction": False, "presliding_rad": (PRESLIDING_RAD,),
              "torque_noise_std": (0.0,), "torque_bias_std": (0.0,)},
    "panda": {"mass_error": 0.05, "com_error_m": 0.005, "inertia_error": 0.10,
              "friction_viscous": panda_identified.VISCOUS_FRICTION,
              "friction_coulomb": panda_identified.COULOMB_FRICTION, "stiction": True,
              "presliding_rad": (PRESLIDING_RAD,), "torque_noise_std": (0.05,), "torque_bias_std": (0.1,)},
}


@dataclass(frozen=True)
class SensingConfig(Config):
    """What the robot senses, and how its model differs from the simulated robot (docs/sensing.md).

    preset: ``ideal`` (the model is the simulation's own, no friction, exact
    torques) or ``panda``; any other key overrides the preset's value.
    mass_error, inertia_error: relative std of each link body's mass and
    inertia in the robot's model; com_error_m [m]: std of each centre-of-mass
    coordinate; friction_viscous [N m s/rad], friction_coulomb [N m]: the
    simulated robot's joint friction, unknown to the model; stiction: its
    Coulomb part is Dahl's friction, held at rest (else the earlier
    f_c tanh(q_dot / v_c), 0 at rest), with presliding_rad [rad] the
    displacement over which it builds up (Dahl's f_c / sigma_0); torque_noise_std
    [N m]: white noise of the torque sensors per physics step;
    torque_bias_std [N m]: std of each sensor's constant offset, drawn per trial.
    """

    preset: Literal["ideal", "panda"] = "ideal"
    mass_error: float | None = bounded(None, ge=0, le=0.5)
    com_error_m: float | None = bounded(None, ge=0, le=0.1)
    inertia_error: float | None = bounded(None, ge=0, le=0.5)
    friction_viscous: tuple[float, ...] | None = bounded(None, ge=0, le=1e3)
    friction_coulomb: tuple[float, ...] | None = bounded(None, ge=0, le=1e3)
    stiction: bool | None = None
    presliding_rad: tuple[float, ...] | None = bounded(None, gt=0, le=0.1)
    torque_noise_std: tuple[float, ...] | None = bounded(None, ge=0, le=1e3)
    torque_bias_std: tuple[float, ...] | None = bounded(None, ge=0, le=1e3)

    def check(self) -> None:
        for key in ("friction_viscous", "friction_coulomb", "presliding_rad", "torque_noise_std", "torque_bias_std"):
            value = getattr(self, key)
            if value is not None:
                _per_joint(value, key)

    def value(self, key: str) -> Any:
        """A knob's value: the one given, else the preset's (per-joint knobs as (7,) arrays)."""
        value = getattr(self, key)
        value = SENSING_PRESETS[self.preset][key] if value is None else value
        if isinstance(value, bool):
            return value
        return joints7(value) if isinstance(value, tuple) else float(value)

    def presliding(self) -> np.ndarray:
        """(7,) Dahl's presliding displacement of each joint [rad], 0 without stiction."""
        return self.value("presliding_rad") if self.value("stiction") else np.zeros(7)


@dataclass(frozen=True)
class BeliefConfig(Config):
    """The robot's belief over the ball's centre (``wbloc.sensing.belief``).

    track: keep the belief in every trial (it is kept anyway for variants whose
    ``target = "belief"``); miss_probability: the chance that a touch goes
    unnoticed, by which free space lowers a centre; point_std_m [m], outlier:
    the touch likelihood's spread and outlier chance, point_dof its radial
    error's Student-t degrees of freedom (absent: normal), point_offset_m [m]
    the radial error's mean (the ball pressed in); repeat_m [m]: a touch this
    close to an earlier one repeats its error and is not counted again
    (absent: twice point_std_m); particles: from the first
    touch on; tolerance_m [m]: a belief variant localizes the ball when its 95 %
    credible radius is this small, with at least ``min_effective`` effective
    samples (Kish's; the particles drawn again about the belief, up to three
    times, while short); update_every: control ticks between updates
    of a belief variant's HEDAC target (and checks of the credible radius);
    standoff_m [m]: how far off the believed surface the probes after the first
    touch go around the ball; probe_radius_m [m]: the probes go around the
    belief's mean while half of it lies this close to the mean; a belief more
    spread (a touch it takes for an outlier) is probed at the centre the touch
    implies, a few times, then explored by HEDAC again, its target the belief.
    probe_speed_m_s [m/s]: the probes' speed on their way round (they come in
    at 0.08 m/s); probe_pass_m [m]: a probe's back-off (``standoff_m`` off the
    believed surface) and the corner of its way round count as passed this close
    (under 4 mm: each is reached, within 4 mm), so the probe turns toward the next
    without slowing down; its approach starts where it was planned (reached);
    less than ``standoff_m``.
    claim_level: the credible level whose radius must be ``tolerance_m`` (records
    and summaries keep reporting the 95 % radius). A hidden ``[object]``'s belief
    is over its pose on its support (``wbloc.sensing.pose``: always from the robot's
    geometry, with the ``surface_*``, ``outlier`` and ``spurious`` parameters):
    localized when ``claim_level`` of it lies within ``tolerance_m`` of its mean
    position and ``tolerance_deg`` [deg] of its mean yaw.
    touch_model: ``isolation`` (the likelihood of the isolated point and normal
    alone, as above) or ``manifold`` (``wbloc.sensing.manifold``: the centre a
    radius off the robot's surface at the touch's configuration, the ball's
    distance off it Student-t of ``surface_offset_m``, ``surface_std_m`` and
    ``surface_dof``; where on it, a bivariate t of scale ``point_std_m`` and
    ``point_dof`` degrees of freedom about the centre the isolation implies,
    anywhere within 40 cm with the chance ``outlier``; ``spurious``: the chance
    the touch was not the ball; free space from t = 0 on the particles).
    probe_rule: the next probe's direction: ``spread`` (90 degrees from the last
    touch, the farthest from those tried) or ``information`` (among 16
    directions 45 and 90 degrees from it, the largest expected fall of the
    belief's variance from a touch that measures the centre along it).
    """

    track: bool = False
    miss_probability: float = bounded(0.05, gt=0, lt=1)
    point_std_m: float = bounded(0.0035, gt=0, le=0.1)
    outlier: float = bounded(0.12, gt=0, lt=1)
    point_dof: float | None = bounded(None, gt=0.5, le=1000)
    point_offset_m: float = bounded(0.0, ge=-0.02, le=0.02)
    repeat_m: float | None = bounded(None, gt=0, le=0.1)
    particles: int = bounded(4000, ge=100, le=200_000)
    tolerance_m: float = bounded(0.005, gt=0, le=0.1)
    tolerance_deg: float = bounded(5.0, gt=0, le=90)
    min_effective: int = bounded(0, ge=0, le=200_000)
    claim_level: float = bounded(0.95, ge=0.5, lt=1)
    update_every: int = bounded(5, ge=1, le=1000)
    standoff_m: float = bounded(0.04, ge=0.01, le=0.3)
    probe_radius_m: float = bounded(0.05, gt=0, le=1.0)
    probe_speed_m_s: float = bounded(0.2, gt=0, le=1.0)
    probe_pass_m: float = bounded(0.0, ge=0, le=0.1)
    touch_model: Literal["isolation", "manifold"] = "isolation"
    probe_rule: Literal["spread", "information"] = "spread"
    surface_offset_m: float = bounded(-0.002, ge=-0.02, le=0.02)
    surface_std_m: float = bounded(0.0015, gt=0, le=0.05)
    surface_dof: float = bounded(2.0, gt=0.5, le=1000)
    spurious: float = bounded(0.01, ge=0, lt=1)

    def check(self) -> None:
        if self.min_effective > self.particles:
            raise ScenarioError(f"at most particles ({self.particles}): the belief could never say localized",
                                "min_effective")
        if self.probe_pass_m >= self.standoff_m:
            raise ScenarioError(f"must be less than standoff_m ({self.standoff_m}): the probes would not back off",
                                "probe_pass_m")
        if self.touch_model == "manifold" and self.point_dof is None:
            raise ScenarioError("needed with touch_model = \"manifold\" (the error along the manifold)", "point_dof")


@dataclass(frozen=True)
class Variant(Config):
    """One way to put agents on the robot and drive it.

    active_links / passive_links: links (numbered from 1, the paper's) whose
    surfaces carry active / passive agents; ``agents`` is their total count.
    ee_agent adds one active agent at the end-effector (the original HEDAC).
    policy: ``hedac`` (the paper's consensus), ``random`` (a seeded random walk
    at the same speed, a baseline; its agents only measure coverage), ``smc``
    (spectral multiscale coverage through the same consensus, a baseline) or a
    user's ``package.module:factory`` or ``file.py:factory`` (relative to the
    scenario file; see :class:`wbloc.hedac.PolicyContext`), imported only if the
    scenario allows it (:attr:`Scenario.allow_policy_code`).
    target: ``scenario`` (the scenario's target) or ``belief`` (localization:
    the robot's belief of where the ball is, updated as it explores; after the
    first touch it goes on touching until the ball is localized).
    """

    name: str
    policy: str = "hedac"
    target: Literal["scenario", "belief"] = "scenario"
    active_links: tuple[int, ...] = bounded((), ge=1, le=20)
    passive_links: tuple[int, ...] = bounded((), ge=1, le=20)
    ee_agent: bool = False
    agents: int = bounded(0, ge=0, le=MAX_AGENTS)
    weighting: Literal["local", "uniform", "relative"] | None = None  # overrides control.weighting

    def check(self) -> None:
        if not self.name or not self.name.replace("-", "").replace("_", "").isalnum():
            raise ScenarioError(f"name {self.name!r}: use letters, digits, '-' and '_'")
        if not self.active_links and not self.ee_agent:
            raise ScenarioError(f"variant {self.name!r} has nothing active (set active_links or ee_agent)")
        for key, links in (("active_links", self.active_links), ("passive_links", self.passive_links)):
            if len(set(links)) != len(links):
                raise ScenarioError(f"variant {self.name!r}: {key} lists a link twice")
        both = set(self.active_links) & set(self.passive_links)
        if both:
            raise ScenarioError(f"variant {self.name!r}: link {min(both)} is both active and passive")
        n_links = len(self.active_links) + len(self.passive_links)
        if n_links and self.agents < n_links:
            raise ScenarioError(f"variant {self.name!r}: agents must be >= {n_links} (one per link at least)")
        if not n_links and self.agents:
            raise ScenarioError(f"variant {self.name!r}: agents given but no links to carry them")

    @property
    def links(self) -> tuple[int, ...]:
        return tuple(sorted(self.active_links + self.passive_links))


@dataclass(frozen=True)
class SmcConfig(Config):
    """The spectral multiscale coverage baseline (``policy = "smc"``): ``order`` cosine coefficients per axis."""

    order: int = bounded(10, ge=2, le=100)


@dataclass(frozen=True)
class ReportConfig(Config):
    """What the report of a coverage run compares, trial by trial (every variant of a trial starts alike).

    steps: ticks (from 1) at which each pair of variants is compared besides the last, e.g. the steps
    the paper quotes (ticks past the run's end are skipped); pairs: the pairs [a, b] compared as
    a - b (default: every pair, in the order of the variants); significance: the level below which
    a Wilcoxon p-value counts as significant (marked on the ergodicity figure); figure: the variants
    the paper-form figure draws (default: all).
    """

    steps: tuple[int, ...] = ()
    pairs: tuple[tuple[str, str], ...] = ()
    significance: float = bounded(0.01, gt=0, lt=1)
    figure: tuple[str, ...] = ()

    def check(self) -> None:
        if any(k < 1 for k in self.steps):
            raise ScenarioError(f"ticks count from 1, got {min(self.steps)}", "steps")
        if any(a == b for a, b in self.pairs):
            raise ScenarioError("a pair compares two different variants", "pairs")

    def among(self, names: set[str]) -> ReportConfig:
        """The same report restricted to the variants ``names``."""
        return replace(self, pairs=tuple(p for p in self.pairs if set(p) <= names),
                       figure=tuple(n for n in self.figure if n in names))


#: The command-line flag and the Python argument that allow importing the code a scenario names.
POLICY_CODE_FLAG, POLICY_CODE_ARGUMENT = "--allow-policy-code", "allow_policy_code=True"


def _policy_spec(policy: str) -> tuple[str, str]:
    """(module or file, factory) of a ``package.module:factory`` or ``file.py:factory`` spec, read as
    text only; ScenarioError if it is neither."""
    module, _, attr = policy.rpartition(":")
    dotted = module and all(part.isidentifier() for part in module.split("."))
    if not attr.isidentifier() or not (module.endswith(".py") or dotted):
        raise ScenarioError(f"must be one of {', '.join(map(repr, BUILTIN_POLICIES))}, "
                            f"'package.module:factory' or 'file.py:factory', got {show_value(policy)}")
    return module, attr


def _policy_file(policy: str, module: str, base_dir: Path | str) -> Path:
    """The regular file a ``file.py:factory`` spec names, relative to ``base_dir`` (stat only, never opened)."""
    try:
        path = (Path(base_dir) / module).resolve()
        if path.is_file():  # a FIFO or device would be waited on or read forever
            return path
    except (OSError, RuntimeError):  # a name too long, a loop of links
        pass
    raise ScenarioError(f"{show_value(policy)}: not a regular file: {show_value(module)}")


def policy_code(policy: str, base_dir: Path | str = ".") -> str:
    """What importing a policy spec would run, e.g. ``the file /abs/evil.py`` or ``the module pkg.mod``;
    nothing is imported. ScenarioError if the spec is malformed or its file is not a regular file."""
    module, _ = _policy_spec(policy)
    return f"the file {_policy_file(policy, module, base_dir)}" if module.endswith(".py") else f"the module {module}"


def load_policy_factory(policy: str, base_dir: Path | str = ".") -> Callable[..., Any]:
    """The callable a policy spec names: ``package.module:factory``, or ``path/to/file.py:factory``
    (relative to ``base_dir``), imported (which runs the module's code). Raises ScenarioError if it
    does not load."""
    module, attr = _policy_spec(policy)
    try:
        if module.endswith(".py"):
            path = _policy_file(policy, module, base_dir)
            name = "wbloc_policy_" + hashlib.sha1(str(path).encode()).hexdigest()[:12]
            loaded = sys.modules.get(name)
            if loaded is None:
                spec = importlib.util.spec_from_file_location(name, path)
                if spec is None or spec.loader is None:
                    raise ImportError(f"not a Python file: {path}")
                loaded = importlib.util.module_from_spec(spec)
                spec.loader.exec_module(loaded)
                sys.modules[name] = loaded
        else:
            loaded = importlib.import_module(module)
        factory = getattr(loaded, attr)
    except ScenarioError:
        raise
    except Exception as exc:  # noqa: BLE001 - a user's module may fail to import in any way
        raise ScenarioError(f"cannot load {policy!r} ({type(exc).__name__}: {exc})") from None
    if not callable(factory):
        raise ScenarioError(f"{policy!r} is not callable")
    return factory


def policy_label(policy: str) -> str:
    """A short name of a policy spec for variant names: the file's stem or the module's last part
    (``examples/greedy_policy.py:make_policy``: ``greedy_policy``), in a variant name's characters."""
    module = policy.rpartition(":")[0]
    stem = Path(module).stem if module.endswith(".py") else module.rpartition(".")[2]
    return re.sub(r"[^A-Za-z0-9_-]", "_", stem) or "policy"


def check_policy(policy: str, where: str, base_dir: Path | str = ".", load: bool = True) -> None:
    """A built-in policy name, or a spec of code: loaded as :func:`load_policy_factory` does if
    ``load``, else read as text (and its file looked up) only; the error names ``where``."""
    if policy in BUILTIN_POLICIES:
        return
    try:
        if load:
            load_policy_factory(policy, base_dir)
        else:
            policy_code(policy, base_dir)
    except ScenarioError as exc:
        raise ScenarioError(exc.detail, where) from None


def _internal(default: Any) -> Any:
    """A field that tables neither set nor hold (:func:`build` rejects it as a key)."""
    return field(default=default, compare=False, metadata={"internal": True})


@dataclass(frozen=True)
class Scenario(Config):
    """An experiment: what runs (kind, trials), where (grid, target), on what robot, which variants.

    base_dir: where the scenario's files (a target image or array, a policy's
    ``file.py``) are looked up; the scenario file's folder when loaded from a file.
    allow_policy_code: whether the Python code its variants name (``module:factory``,
    ``file.py:factory``) may be imported, which runs that code: the user's opt-in,
    never the file's (default False: such a spec is checked as text, and
    :func:`wbloc.experiments.builders.make_policy` refuses it).
    """

    name: str
    kind: Literal["planar", "kinematic", "localization"]
    grid: GridConfig
    field: FieldConfig
    robot: RobotConfig
    variants: tuple[Variant, ...]
    run: RunConfig = RunConfig()
    target: TargetConfig = TargetConfig()
    control: ControlGains = ControlGains()
    world: WorldConfig = WorldConfig()
    ball: BallConfig = BallConfig()
    detector: DetectorConfig = DetectorConfig()
    sensing: SensingConfig = SensingConfig()
    report: ReportConfig = ReportConfig()
    smc: SmcConfig = SmcConfig()
    belief: BeliefConfig = BeliefConfig()
    obstacles: tuple[ObstacleConfig, ...] = ()
    object: ObjectConfig | None = None
    base_dir: Path = _internal(Path("."))
    allow_policy_code: bool = _internal(False)

    def check(self) -> None:
        if (not self.name or len(self.name) > 100 or self.name.startswith(".")
                or not all(ch.isalnum() or ch in "-_." for ch in self.name)):
            raise ScenarioError(f"use 1 to 100 letters, digits, '-', '_' and '.' (it names the output folder), "
                                f"got {show_value(self.name)}", "name")
        names = [v.name for v in self.variants]
        if not names:
            raise ScenarioError("at least one [[variants]] table is required", "variants")
        if len(names) > MAX_VARIANTS:
            raise ScenarioError(f"{len(names)} variants is more than {MAX_VARIANTS}", "variants")
        if self.run.trials * len(names) > MAX_JOBS:
            raise ScenarioError(f"{self.run.trials} trials x {len(names)} variants is more than {MAX_JOBS} trials",
                                "run.trials")
        if len(set(names)) != len(names):
            raise ScenarioError(f"duplicate name {next(n for n in names if names.count(n) > 1)!r}", "variants")
        dim = 2 if self.robot.kind == "planar" else 3
        if len(self.grid.shape) != dim:
            raise ScenarioError(f"a {self.robot.kind} robot needs a {dim}-D grid", "grid.shape")
        if (self.kind == "planar") != (self.robot.kind == "planar"):
            raise ScenarioError(f"{self.robot.kind!r} does not fit kind = {self.kind!r}", "robot.kind")
        self._check_target(dim)
        self._check_cost()
        unknown = [n for pair in self.report.pairs for n in pair if n not in names]
        unknown += [n for n in self.report.figure if n not in names]
        if unknown:
            raise ScenarioError(f"unknown variant {unknown[0]!r} (scenario has: {', '.join(names)})", "report")
        for i, v in enumerate(self.variants):
            check_policy(v.policy, f"variants[{i}].policy", self.base_dir, load=self.allow_policy_code)
            bad = [k for k in v.links if not 1 <= k <= self.robot.n_links]
            if bad:
                raise ScenarioError(f"link {bad[0]} does not exist (robot has links 1 to {self.robot.n_links})",
                                    f"variants[{i}].links")
        if isinstance(self.robot, PandaRobotConfig):
            self._check_reach()
        else:
            self._check_planar_reach()
        if self.obstacles:
            self._check_obstacles()
        if self.object is not None:
            self._check_object()
        elif self.kind == "localization":
            self._check_ball()
        beliefs = [i for i, v in enumerate(self.variants) if v.target == "belief"]
        if beliefs and (self.kind != "localization" or self.detector.kind != "momentum"):
            raise ScenarioError("a belief target needs kind = 'localization' and the momentum detector "
                                "(the belief learns from the robot's own touches)", f"variants[{beliefs[0]}].target")
        if self.kind == "localization" and (beliefs or self.belief.track):
            from wbloc.sensing.belief import check_radius

            try:
                check_radius(self.ball.radius, self.grid.cell)
            except ValueError as exc:
                raise ScenarioError(str(exc), "ball.radius") from None

    def _check_target(self, dim: int) -> None:
        t = self.target
        for key in ("lower", "upper"):
            value = getattr(t, key)
            if value is not None and len(value) != dim:
                raise ScenarioError(f"needs {dim} values for a {dim}-D grid, got {len(value)}", f"target.{key}")
        if t.lower is not None and t.upper is not None and not all(lo < hi for lo, hi in zip(t.lower, t.upper)):
            raise ScenarioError("lower must be below upper on every axis", "target")
        for key in ("means", "sigmas"):
            if any(len(v) != dim for v in getattr(t, key)):
                raise ScenarioError(f"each entry needs {dim} values for a {dim}-D grid", f"target.{key}")

    def _check_cost(self) -> None:
        """Refuse set-ups that would not finish: huge grids, absurd substep counts, ticks shorter than physics."""
        grid = self.grid.grid()
        cells = int(np.prod(grid.shape))
        if cells > MAX_CELLS:
            raise ScenarioError(f"{cells} cells is more than {MAX_CELLS}", "grid.shape")
        if self.field.solver == "explicit":
            n = explicit_substeps(grid, self.field.alpha, self.run.dt)
            if n > MAX_SUBSTEPS:
                raise ScenarioError(f"the explicit heat step would need {n} substeps per tick (at most "
                                    f"{MAX_SUBSTEPS}); lower alpha or dt, or use solver = \"dct\"", "field.alpha")
        radius = footprint_radius_cells(grid, eps_from_sigma(self.field.sigma))
        footprint = min(cells, (2 * radius + 1) ** grid.dim)
        for i, v in enumerate(self.variants):
            if (v.agents + v.ee_agent) * footprint > MAX_STAMP_CELLS:
                raise ScenarioError(f"{v.agents + v.ee_agent} agents whose footprints span {footprint} cells each "
                                    f"stamp more than {MAX_STAMP_CELLS} cells per tick: fewer agents, or a "
                                    f"smaller field.sigma", f"variants[{i}].agents")
        modes = self.smc.order ** grid.dim
        if modes > MAX_SMC_MODES and any(v.policy == "smc" for v in self.variants):
            raise ScenarioError(f"{modes} cosine modes in {grid.dim}-D is more than {MAX_SMC_MODES}", "smc.order")
        c = self.control
        if c.stall_s and c.stall_s < 2 * self.run.dt:
            raise ScenarioError(f"a stall window of {c.stall_s:g} s is shorter than two control ticks "
                                f"(run.dt = {self.run.dt:g} s); 0 turns it off", "control.stall_s")
        if c.stall_s and c.retreat_s < self.run.dt:
            raise ScenarioError(f"a retreat of {c.retreat_s:g} s is shorter than one control tick "
                                f"(run.dt = {self.run.dt:g} s)", "control.retreat_s")
        if self.kind == "localization" and self.run.dt < 1.0 / self.world.physics_hz:
            raise ScenarioError(f"a control tick of {self.run.dt:g} s is shorter than one physics step "
                                f"(1 / world.physics_hz = {1 / self.world.physics_hz:g} s)", "run.dt")

    def target_box(self) -> Box:
        """Where the target lives: a uniform target's [lower, upper] (clipped to the grid), else the grid."""
        grid, t = self.grid.grid(), self.target
        if t.kind != "uniform":
            return grid.box
        lower = np.maximum(t.lower or grid.lower, grid.lower)
        upper = np.minimum(t.upper or grid.upper, grid.upper)
        return Box(tuple(float(v) for v in lower), tuple(float(v) for v in upper))

    def start_box(self) -> Box:
        """Where the robot's end-effector starts: ``robot.start_lower``..``start_upper``, else the target box."""
        r = self.robot
        if isinstance(r, PandaRobotConfig) and r.start_lower is not None:
            return Box(r.start_lower, r.start_upper)
        return self.target_box()

    @property
    def start_table(self) -> str:
        """The table that sets :meth:`start_box`."""
        r = self.robot
        return "robot.start_lower" if isinstance(r, PandaRobotConfig) and r.start_lower is not None \
            else self.box_table

    @property
    def box_table(self) -> str:
        """The table that sets :meth:`target_box`: ``target`` (its lower and upper) or ``grid``."""
        return "target" if self.target.lower or self.target.upper else "grid"

    def _check_reach(self) -> None:
        box, where = self.target_box(), self.box_table
        shoulder = np.array(self.robot.base) + [0.0, 0.0, PANDA_SHOULDER_HEIGHT]
        corners = np.array(np.meshgrid(*zip(box.lower, box.upper), indexing="ij")).reshape(3, -1).T
        far = np.linalg.norm(corners - shoulder, axis=1).max()
        if far > PANDA_REACH:
            raise ScenarioError(f"the box {box} is out of the Panda's reach "
                                f"(a corner is {far:.3f} m from the shoulder, reach {PANDA_REACH} m)", where)
        if box.lower[2] < self.robot.base[2]:
            raise ScenarioError("the box reaches below the floor (z < base height)", f"{where}.lower")

    def _check_planar_reach(self) -> None:
        """Some point of the box within the arm's reach (the search for a start configuration does the rest)."""
        box = self.target_box()
        nearest = np.clip(self.robot.base, box.lower, box.upper)
        gap = float(np.linalg.norm(nearest - np.array(self.robot.base)))
        if gap > sum(self.robot.lengths):
            raise ScenarioError(f"the box {box} is {gap:.3g} m from the arm's base, beyond its reach of "
                                f"{sum(self.robot.lengths):.3g} m", self.box_table)

    def _check_ball(self) -> None:
        box, b = self.target_box(), self.ball
        size = min(u - lo for lo, u in zip(box.lower, box.upper))
        if 2 * b.radius >= size:
            raise ScenarioError(f"a ball of diameter {2 * b.radius:g} m does not fit in the {size:g} m target box",
                                "ball.radius")
        if b.position is not None:
            p = np.array(b.position)
            if np.any(p - b.radius < np.array(box.lower)) or np.any(p + b.radius > np.array(box.upper)):
                raise ScenarioError(f"{list(b.position)} does not hold the ball fully inside the target box "
                                    f"{box}", "ball.position")

    def _check_obstacles(self) -> None:
        if self.kind != "localization":
            raise ScenarioError("known obstacles need kind = 'localization' (a scene in the physics)", "obstacles")
        if self.field.solver != "explicit":
            raise ScenarioError("known obstacles insulate the heat field, which the DCT solver cannot: use "
                                "solver = \"explicit\"", "field.solver")
        shapes = self.obstacle_shapes()
        if self.ball.position is not None:
            gap = float(scene_distance(shapes, np.array([self.ball.position]))[0]) - self.ball.radius
            if gap < 0:
                raise ScenarioError(f"the ball at {list(self.ball.position)} overlaps a known obstacle "
                                    f"({-gap * 1000:.0f} mm into it)", "ball.position")

    def _check_object(self) -> None:
        o, box = self.object, self.target_box()
        if self.kind != "localization":
            raise ScenarioError("a hidden object needs kind = 'localization'", "object")
        tracking = [i for i, v in enumerate(self.variants) if self.tracks_belief(v)]
        if tracking and not o.resting:
            raise ScenarioError("the belief over an object's pose holds a resting object (its position and yaw "
                                "on its support): set object.resting = true, or drop the belief",
                                f"variants[{tracking[0]}].target" if self.variants[tracking[0]].target == "belief"
                                else "belief.track")
        if tracking and self.belief.point_dof is None:
            raise ScenarioError("needed by a belief over an object's pose (where on the robot a touch is: a "
                                "bivariate t)", "belief.point_dof")
        half = self.object_solid((0.0, 0.0, 0.0), (0.0, 0.0, 0.0)).half_extents
        extents = [u - lo for lo, u in zip(box.lower, box.upper)]
        # drawn upright: its footprint's diagonal within the box's floor; free: its bounding ball within the box
        across, room = (2 * math.hypot(half[0], half[1]), min(extents[:2])) if o.resting else \
            (2 * float(np.sqrt(np.sum(half ** 2))), min(extents))
        if o.position is None and across >= room:
            raise ScenarioError(f"an object {across:.3g} m across does not fit in the target box {box}", "object.size")
        if o.resting and o.support_z is not None and not box.lower[2] - 1e-9 <= o.support_z < box.upper[2]:
            raise ScenarioError(f"the support at z = {o.support_z:g} m is not within the target box's heights "
                                f"[{box.lower[2]:g}, {box.upper[2]:g})", "object.support_z")
        if o.position is not None:
            if not np.all((np.array(o.position) >= box.lower) & (np.array(o.position) <= box.upper)):
                raise ScenarioError(f"{list(o.position)} is not inside the target box {box}", "object.position")
            if self.obstacles:
                inside = scene_distance(self.obstacle_shapes(), np.array([o.position]))[0]
                if inside < 0:
                    raise ScenarioError(f"the object at {list(o.position)} has its centre inside a known obstacle",
                                        "object.position")

    def object_solid(self, position: tuple[float, float, float], rpy: tuple[float, float, float]) -> Shape:
        """The hidden object's solid (``[object]``) at a pose (a mesh's file read from ``base_dir``)."""
        return self.object.solid(position, rpy, self.base_dir)

    def obstacle_shapes(self) -> tuple[Shape, ...]:
        """The known obstacles' solids in the world (their model files read from ``base_dir``, once)."""
        return _obstacle_shapes(self.obstacles, self.base_dir)

    def wall_cells(self) -> np.ndarray | None:
        """Whether each cell of the grid is taken by a known obstacle (bool, the grid's shape): its centre
        within half a cell of one, so that a board thinner than a cell still walls off every row of cells
        across it; None without obstacles."""
        return self._near_obstacles(self.grid.cell / 2)

    def _near_obstacles(self, within: float) -> np.ndarray | None:
        """Whether each cell's centre lies within ``within`` [m] of a known obstacle; None without obstacles."""
        if not self.obstacles:
            return None
        return _cell_distances(self.obstacle_shapes(), self.grid) < within

    def variant(self, name: str) -> Variant:
        for v in self.variants:
            if v.name == name:
                return v
        raise ScenarioError(f"unknown variant {name!r} (scenario has: {', '.join(v.name for v in self.variants)})",
                            "--variant")

    def select(self, names: list[str] | None) -> Scenario:
        """The same scenario restricted to some variants, in the given order."""
        if not names:
            return self
        variants = tuple(self.variant(n) for n in names)
        return replace(self, variants=variants, report=self.report.among({v.name for v in variants}))

    def code_variants(self) -> tuple[str, ...]:
        """The variants whose policy is Python code this scenario may not import (none if ``allow_policy_code``)."""
        if self.allow_policy_code:
            return ()
        return tuple(v.name for v in self.variants if v.policy not in BUILTIN_POLICIES)

    def refuse_policy_code(self, opt_in: str = POLICY_CODE_ARGUMENT, only: str | None = None) -> None:
        """Raise a ScenarioError if a variant (or variant ``only``) names code this scenario may not import:
        one line naming the variant, the code it would run and ``opt_in``, how to allow it. Imports nothing."""
        names = [n for n in self.code_variants() if only in (None, n)]
        if not names:
            return
        i, v = next((i, v) for i, v in enumerate(self.variants) if v.name == names[0])
        others = f", and {len(names) - 1} other variant(s) name code too" if len(names) > 1 else ""
        raise ScenarioError(f"{show_value(v.policy)} of variant {v.name!r} would run "
                            f"{policy_code(v.policy, self.base_dir)} (by importing it){others}: the code a "
                            f"scenario names runs only with {opt_in}", f"variants[{i}].policy")

    def with_values(self, values: dict[str, Any]) -> Scenario:
        """The same scenario with dotted keys set (``sensing.stiction``, ``variants.<name>.<key>`` for one
        variant), validated again; a ScenarioError names the key it could not set, or the field found
        invalid."""
        table = self.to_dict()
        for key, value in values.items():
            try:
                set_dotted(table, key, value)
            except ScenarioError as exc:
                raise ScenarioError(exc.detail, key) from None
        return scenario_from_table(table, self.name, self.base_dir, self.allow_policy_code)

    def driven_by(self, policy: str) -> Scenario:
        """The same scenario with its variants driven by a user's ``policy`` (``module:factory``), each named
        by what drives it: ``<policy's name>-<variant>``. The baselines (variants of the ``random`` and
        ``smc`` policies) are left out: with another policy they are another variant's agents again."""
        label = policy_label(policy)
        kept = [v for v in self.variants if v.policy == "hedac"]
        if not kept:
            raise ScenarioError(f"the variants ({', '.join(v.name for v in self.variants)}) are all baselines of "
                                f"{', '.join(BUILTIN_POLICIES[1:])}: select a hedac variant for the policy's agents",
                                "--policy")
        names = {v.name: f"{label}-{v.name}" for v in kept}
        report = self.report.among(set(names))
        report = replace(report, pairs=tuple((names[a], names[b]) for a, b in report.pairs),
                         figure=tuple(names[n] for n in report.figure))
        variants = tuple(replace(v, name=names[v.name], policy=policy) for v in kept)
        return replace(self, variants=variants, report=report)

    def tracks_belief(self, variant: Variant) -> bool:
        """Whether trials of ``variant`` keep the robot's belief over the ball's centre."""
        return self.kind == "localization" and self.detector.kind == "momentum" and (
            self.belief.track or variant.target == "belief")

    def target_density(self) -> np.ndarray:
        """p on the grid, normalised (loads files relative to ``base_dir``); zero within
        OBSTACLE_TARGET_CLEARANCE_M of a known obstacle (its walls, and the layer the robot's margin keeps
        its agents out of)."""
        grid, t = self.grid.grid(), self.target
        name = {"image": t.image, "npy": t.array}.get(t.kind)
        density = self._target_density(grid, t, name)
        kept_off = self.target_kept_off()
        if kept_off is None:
            return density
        try:
            return targets.normalized(grid, density * ~kept_off)
        except ValueError:
            raise ScenarioError("the known obstacles fill the whole target", "obstacles") from None

    def target_kept_off(self) -> np.ndarray | None:
        """The cells where no target may be (bool, the grid's shape): within OBSTACLE_TARGET_CLEARANCE_M of a
        known obstacle; None without obstacles."""
        return self._near_obstacles(OBSTACLE_TARGET_CLEARANCE_M)

    def _target_density(self, grid: Grid, t: TargetConfig, name: str | None) -> np.ndarray:
        try:
            if t.kind == "uniform":
                return targets.uniform_box(grid, t.lower or grid.lower, t.upper or grid.upper)
            if t.kind == "gmm":
                return targets.gaussian_mixture(grid, t.means, t.sigmas, t.weights)
            if t.kind == "image":
                return targets.from_image(grid, io.BytesIO(read_user_file(self.base_dir / name, MAX_IMAGE_BYTES)))
            limit = targets.MAX_ITEM_BYTES * int(np.prod(grid.shape)) + targets.MAX_NPY_HEADER
            return targets.from_array(grid, io.BytesIO(read_user_file(self.base_dir / name, limit)))
        except (OSError, ValueError) as exc:
            key = {"image": "image", "npy": "array"}.get(t.kind, "kind")
            raise ScenarioError(f"{show_value(name)}: {exc}" if name else str(exc), f"target.{key}") from None



@functools.lru_cache(maxsize=4)
def _cell_distances(shapes: tuple[Shape, ...], grid: GridConfig) -> np.ndarray:
    """The signed distance [m] of each cell centre of ``grid`` to the nearest of ``shapes`` (read-only, the grid's
    shape): once per scene, for the walls and the target's clearance of every trial."""
    g = grid.grid()
    out = scene_distance(shapes, g.centres()).reshape(g.shape)
    out.setflags(write=False)
    return out


@functools.lru_cache(maxsize=16)
def _obstacle_shapes(obstacles: tuple[ObstacleConfig, ...], base_dir: Path) -> tuple[Shape, ...]:
    shapes: list[Shape] = []
    for i, obstacle in enumerate(obstacles):
        try:
            shapes += obstacle.shapes(base_dir, f"obstacle{i}")
        except ScenarioError as exc:
            raise exc.within(f"obstacles[{i}]") from None
        if len(shapes) > MAX_SHAPES:
            raise ScenarioError(f"more than {MAX_SHAPES} solids in all (every one is checked at every control "
                                f"tick)", f"obstacles[{i}]")
    return tuple(shapes)


_KEY_PART = r"""(?:(?<![A-Za-z0-9_-])[A-Za-z0-9_-]++|"(?:[^"\\\n]|\\.)*+"|'[^'\n]*+')"""
_LONG_KEY = re.compile(rf"(?:{_KEY_PART}[ \t]*+\.[ \t]*+){{{MAX_KEY_PARTS},}}{_KEY_PART}")


def set_dotted(table: dict[str, Any], key: str, value: Any) -> None:
    """Set dotted ``key`` in a scenario's plain data (``variants.<name>.<key>`` addresses one variant)."""
    parts = key.split(".")
    if not all(part.isidentifier() or "-" in part for part in parts):
        raise ScenarioError("expected a dotted key such as field.sigma or variants.<name>.<key>")
    if parts[0] == "variants":
        if len(parts) != 3:
            raise ScenarioError("a variant's key is variants.<name>.<key>")
        match = [v for v in table["variants"] if v["name"] == parts[1]]
        if not match:
            names = ", ".join(v["name"] for v in table["variants"])
            raise ScenarioError(f"unknown variant {parts[1]!r} (scenario has: {names})")
        match[0][parts[2]] = value
        return
    node = table
    for part in parts[:-1]:
        child = node.get(part)
        if child is None:
            child = node[part] = {}
        if not isinstance(child, dict):
            raise ScenarioError(f"{part!r} is not a table")
        node = child
    node[parts[-1]] = value


class ScenarioFile(NamedTuple):
    """A scenario read from a file: the scenario, and the file's text exactly as it was read once."""

    scenario: Scenario
    text: str
    path: Path


def _ball_from_model(ball: dict[str, Any], base_dir: Path) -> dict[str, Any]:
    """``[ball]`` with its radius from its model file (``urdf``: one sphere); a radius given beside it must be
    the model's."""
    name = ball["urdf"]
    if not isinstance(name, str):
        raise ScenarioError(f"a model file's path, got {show_value(name)}", "ball.urdf")
    radius = _model_shape(name, base_dir, "ball.urdf", ("sphere",), "a ball's model holds one sphere").size[0]
    if ball.get("radius", radius) != radius:
        raise ScenarioError(f"the model file's sphere has radius {radius:g} m: give one or the other, or the same",
                            "ball.radius")
    return {**ball, "radius": radius}


def scenario_from_table(data: dict[str, Any], name: str = "scenario", base_dir: Path | str = ".",
                        allow_policy_code: bool = False) -> Scenario:
    """Build and validate a scenario from a parsed TOML document or an equivalent dict.

    ``name`` is used when the table has none; target and policy files are looked up in ``base_dir``;
    ``allow_policy_code``: see :class:`Scenario` (the code is imported here, to check that it loads).
    """
    if not isinstance(data, dict):
        raise ScenarioError(f"a scenario is a table, got {type(data).__name__}")
    internal = sorted(f.name for f in dataclasses.fields(Scenario) if f.metadata.get("internal") and f.name in data)
    if internal:
        raise ScenarioError("unknown key (set it with load_scenario's argument)", internal[0])
    table = dict(data)
    table.setdefault("name", name)
    ball = table.get("ball")
    if isinstance(ball, dict) and ball.get("urdf") is not None:
        table["ball"] = _ball_from_model(ball, Path(base_dir))
    scenario = build(Scenario, {**table, "base_dir": Path(base_dir), "allow_policy_code": allow_policy_code})
    scenario.target_density()  # files exist and fit the grid
    return scenario


def read_scenario(path: str | Path, allow_policy_code: bool = False) -> ScenarioFile:
    """Read a scenario file once and validate it; the text is kept for the run directory's copy.

    ``allow_policy_code``: the code its variants name may be imported (see :class:`Scenario`).
    """
    path = Path(path)
    try:
        raw = read_user_file(path, MAX_SCENARIO_BYTES)
    except ValueError as exc:
        raise ScenarioError(f"{path}: {exc}") from None
    try:
        text = raw.decode("utf-8")
    except UnicodeDecodeError:
        raise ScenarioError(f"{path}: not UTF-8 text (a TOML file must be)") from None
    if _LONG_KEY.search(text):
        raise ScenarioError(f"{path}: a dotted key of more than {MAX_KEY_PARTS} parts") from None
    try:
        data = tomllib.loads(text)
    except RecursionError:
        raise ScenarioError(f"{path}: malformed TOML (arrays or tables nested too deeply)") from None
    except ValueError as exc:  # TOMLDecodeError, or an integer of more digits than Python converts
        raise ScenarioError(f"{path}: malformed TOML ({str(exc).splitlines()[0]})") from None
    stem = "".join(ch if ch.isalnum() or ch in "-_." else "-" for ch in path.stem).lstrip(".")
    return ScenarioFile(scenario_from_table(data, stem, path.parent.resolve(), allow_policy_code), text, path)


def scenario_of_schema_1(table: dict[str, Any]) -> dict[str, Any]:
    """A scenario stored with records of schema 1 (before the real arm's effects) as today's tables: its
    ``[detector] threshold`` is ``thresholds``, and the Panda it ran had no motion limits, no stiction, no
    ball friction and no self-collision (today's defaults would describe another run)."""
    out = {k: dict(v) if isinstance(v, dict) else v for k, v in table.items()}
    detector = out.get("detector")
    if isinstance(detector, dict) and "threshold" in detector:
        detector.setdefault("thresholds", detector.pop("threshold"))
    robot = out.get("robot")
    if isinstance(robot, dict) and robot.get("kind", "panda") == "panda":
        robot.setdefault("limits", "none")
        robot.setdefault("self_collision", False)
    if isinstance(out.get("sensing"), dict):
        out["sensing"].setdefault("stiction", False)
    if isinstance(out.get("ball"), dict):
        out["ball"].setdefault("friction", 0.0)
    return out


def load_scenario(source: str | Path | dict[str, Any], base_dir: str | Path | None = None,
                  allow_policy_code: bool = False) -> Scenario:
    """A validated scenario from a TOML file's path or from a dict of its tables.

    For a dict, ``base_dir`` (default: the current folder) is where target and policy files are looked
    up. ``allow_policy_code``: the Python code its variants name (``module:factory``, ``file.py:factory``)
    may be imported, here (to check that it loads) and by its trials; without it nothing a scenario
    names is imported, and its trials refuse such a variant.
    """
    if isinstance(source, dict):
        return scenario_from_table(source, base_dir=base_dir or ".", allow_policy_code=allow_policy_code)
    return read_scenario(source, allow_policy_code).scenario
