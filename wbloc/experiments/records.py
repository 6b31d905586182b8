"""Typed trial records: what one trial produced, as one JSON line of ``trials.jsonl``.

Every record is a frozen, validated dataclass; :meth:`to_dict` is its JSON line
and :func:`record_from_dict` reads one back (a line that does not fit raises
:class:`~wbloc.errors.ScenarioError` naming the field), mapping a line of an
earlier schema (:data:`RECORD_SCHEMA`, kept in the run directory's run.json)
to today's fields. A record returned by a
trial also carries its per-tick arrays (``curve``, ``path``) and, for
localization trials that asked for it, a picture of the end (``image``); these
are not part of the JSON line.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from typing import Any

import numpy as np

from wbloc.config import Config, bounded, build
from wbloc.errors import ScenarioError

#: The schema of the records' JSON lines. 1: before ``policy``, with ``false_detections`` (now
#: ``environment_detections``), ``time_first_touch_s`` (always ``time_s``) and ``localized`` (now
#: ``within_tolerance``); 2: today's.
RECORD_SCHEMA = 2
#: Schema 1's fields that are today's under another name, or dropped (None: the same as ``time_s``).
_RENAMED_IN_2 = {"false_detections": "environment_detections", "localized": "within_tolerance",
                 "time_first_touch_s": None}


def _array() -> Any:
    """A per-tick array carried beside the JSON fields (internal: not in ``to_dict``)."""
    return dataclasses.field(default=None, compare=False, repr=False, metadata={"internal": True})


@dataclass(frozen=True)
class TrialRecord(Config):
    """What every record holds: the variant and the trial's index."""

    variant: str
    trial: int = bounded(ge=0)

    @property
    def ok(self) -> bool:
        """Whether the trial ran to its end (not a :class:`FailedTrial`)."""
        return True

    @property
    def job(self) -> tuple[str, int]:
        return self.variant, self.trial


@dataclass(frozen=True)
class CoverageRecord(TrialRecord):
    """A coverage trial (``planar``, ``kinematic``): the ergodic metric after ``steps`` ticks.

    seed: the trial's seed; ergodic_final: eq. 20 over its start value after the
    last tick; agents: their number; q0 (n,) [rad]: the start configuration;
    policy: what drove the robot (the variant's ``policy``: ``hedac``, ``random``,
    ``smc`` or a user's ``module:factory``). curve (steps,): the metric after each
    tick; path (steps + 1, n): the joint path.
    """

    seed: int
    ergodic_final: float
    steps: int
    agents: int
    q0: tuple[float, ...]
    policy: str = "hedac"
    curve: np.ndarray | None = _array()
    path: np.ndarray | None = _array()


@dataclass(frozen=True)
class LocalizationRecord(TrialRecord):
    """A localization trial: when and where the robot touched the ball, and what it knew.

    found: the detector reported a touch on the ball within the budget;
    time_s [s]: robot time of that first detection on the ball (with a belief, the
    first of its touches); link: the touching URDF link, body: its paper body
    (1-7; both because link 7's body holds link 8, the hand and the fingers: the
    link says which, ``link_correct`` compares bodies); contact_point (3,) [m] and
    estimate (3,) [m]: the contact and the ball centre it implies (with a belief,
    the belief's mean), estimate_error_m [m] against the truth ``ball_position``;
    within_tolerance: estimate_error_m within the ball's ``tolerance`` (scored
    against the truth, not the robot's claim: see time_localized_s);
    true_touch_s [s]: the first real contact (ground truth), detection_delay_s [s]
    the detection's delay after it; other_collisions: what else the robot touched
    (floor, self...); budget_s [s]; agents; ergodic_final: the metric at the end
    (None if no tick ran); policy: what drove the robot (as in CoverageRecord).
    The robot's estimates beside the simulator's truth: sensing (the preset);
    true_link, true_body, true_contact_point: the deepest robot-ball contact at
    the detection; link_correct: the estimated body is the true one;
    contact_point_error_m [m]; force_at_detection_n [N]: the normal force on the
    ball at the detection, peak_force_n [N] its largest over that contact (through the stop, until
    the release). Detections that
    did not end the search, counted once per run of consecutive ticks:
    false_alarms: with nothing touching the robot; environment_detections: taken
    (by the robot, or by the simulator for the ``contact`` and ``torque``
    detectors) for the floor or the robot itself; misclassified: the environment
    taken for the object or the reverse. isolation_fit: the isolation's relative
    residual; motion_s [s]: robot time in motion; q_detection (7,) [rad]: the
    configuration at which the contact was isolated.
    With a belief over the ball's centre: time_localized_s [s]: when the robot
    claimed the ball localized, its 95 % credible radius within the belief's
    ``tolerance_m`` (None if not reached); touches (on the ball),
    credible_radius_m [m] (at the end), truth_in_credible (the true centre inside
    that radius), belief_mass_swept (the prior mass free space removed before the
    first touch), truth_level (the share of the belief nearer its mean than the
    true centre, at the end: uniform on [0, 1] when the belief is calibrated),
    effective_samples (Kish's, of its particles at the end).
    object_rpy [rad]: a hidden object's true orientation (``ball_position``: its centre; None for a ball).
    With a belief over a resting object's pose: estimate_rpy [rad] the believed orientation (its yaw
    the belief's), angle_error_deg [deg] its yaw's error over the object's symmetry (None for a
    cylinder, which has no yaw), estimate_error_m the centre's error, credible_radius_m the centre's
    95 % radius and credible_angle_deg [deg] the yaw's 95 % half-width; within_tolerance: both within the
    belief's tolerance_m and tolerance_deg; truth_level and truth_in_credible over the pose (the
    largest of the position's and the yaw's errors, each over its tolerance).
    peak_acceleration_ratio, peak_jerk_ratio, peak_torque_rate_ratio: the largest
    |q_ddot_j| / a_max_j, |jerk_j| / j_max_j and |tau_dot_j| / tau_dot_max over the
    joints and the physics steps outside contact with the ball, from the simulated
    joint states, against the Panda's limits (docs/limits.md); stop_distance_m [m]:
    how far the touched point of the robot moved from the detection until the
    robot held still (momentum detector).
    curve: the metric per tick; path: the measured joint path per tick;
    image: a rendered picture of the end (or None); residual (T, 8): the momentum
    detector's last samples, time [s] then r_1..r_7 [N m] (or None); predicted
    (ticks,): the belief's probability that the ball would have been touched by then;
    belief: arrays of the belief for figures (``grid`` (K, 1 + M): snapshot times
    and cell weights, ``cells`` (M, 3) their centres, ``particles`` (N, 4): the
    last particles and weights, ``touches`` (T, 7): time, point, normal;
    ``history`` (T, 6): per touch the time, the 95 % credible radius after it,
    1 for new evidence or 0 for a repeat, and the direction from the belief's
    mean to the point).
    """

    seed: int
    found: bool
    time_s: float | None
    detector: str
    link: str | None
    body: int | None
    contact_point: tuple[float, float, float] | None
    estimate: tuple[float, float, float] | None
    estimate_error_m: float | None
    ball_position: tuple[float, float, float]
    true_touch_s: float | None
    detection_delay_s: float | None
    other_collisions: tuple[str, ...]
    budget_s: float
    agents: int
    ergodic_final: float | None
    policy: str = "hedac"
    sensing: str = "ideal"
    true_link: str | None = None
    link_correct: bool | None = None
    true_contact_point: tuple[float, float, float] | None = None
    contact_point_error_m: float | None = None
    within_tolerance: bool = False
    force_at_detection_n: float | None = None
    peak_force_n: float | None = None
    false_alarms: int = 0
    environment_detections: int = 0
    misclassified: int = 0
    isolation_fit: float | None = None
    motion_s: float | None = None
    q_detection: tuple[float, ...] | None = None
    true_body: int | None = None
    time_localized_s: float | None = None
    touches: int = 0
    credible_radius_m: float | None = None
    truth_in_credible: bool | None = None
    belief_mass_swept: float | None = None
    peak_acceleration_ratio: float | None = None
    peak_jerk_ratio: float | None = None
    peak_torque_rate_ratio: float | None = None
    stop_distance_m: float | None = None
    truth_level: float | None = bounded(None, ge=0, le=1)
    effective_samples: float | None = bounded(None, ge=0)
    object_rpy: tuple[float, float, float] | None = None
    estimate_rpy: tuple[float, float, float] | None = None
    angle_error_deg: float | None = bounded(None, ge=0)
    credible_angle_deg: float | None = bounded(None, ge=0)
    curve: np.ndarray | None = _array()
    path: np.ndarray | None = _array()
    image: np.ndarray | None = _array()
    residual: np.ndarray | None = _array()
    predicted: np.ndarray | None = _array()
    belief: dict[str, np.ndarray] | None = _array()

    def check(self) -> None:
        if self.found and self.time_s is None:
            raise ScenarioError("missing for a found ball", "time_s")
        if self.time_s is not None and self.time_s < 0:
            raise ScenarioError(f"must be >= 0, got {self.time_s}", "time_s")


@dataclass(frozen=True)
class FailedTrial(TrialRecord):
    """A trial that raised, or whose worker died under it every time it ran: the error in one line, and
    where it came from."""

    error: str
    traceback: str | None = None

    @property
    def ok(self) -> bool:
        return False


Record = CoverageRecord | LocalizationRecord | FailedTrial


def upgrade_record(data: dict[str, Any], schema: int) -> dict[str, Any]:
    """A JSON line written with records of ``schema`` as today's (RECORD_SCHEMA) fields."""
    if not 1 <= schema <= RECORD_SCHEMA:
        raise ScenarioError(f"records of schema {schema} are newer than this wbloc's ({RECORD_SCHEMA})")
    if schema >= 2:
        return data
    out = {k: v for k, v in data.items() if k not in _RENAMED_IN_2}
    for old, new in _RENAMED_IN_2.items():
        if old in data and new is not None:
            out.setdefault(new, data[old])
    return out


def record_from_dict(data: Any, schema: int = RECORD_SCHEMA) -> Record:
    """The typed record of one JSON line written with records of ``schema`` (raises ScenarioError naming
    the field if it does not fit)."""
    if not isinstance(data, dict):
        raise ScenarioError(f"a record is a JSON object, got {type(data).__name__}")
    data = upgrade_record(data, schema)
    cls = FailedTrial if "error" in data else LocalizationRecord if "found" in data else CoverageRecord
    internal = [f.name for f in dataclasses.fields(cls) if f.metadata.get("internal") and f.name in data]
    if internal:
        raise ScenarioError("unknown key", internal[0])
    return build(cls, data)
