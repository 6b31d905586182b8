"""The localization task as a Gymnasium environment (paper §IV-B): find the hidden ball by touch.

``gymnasium.make("wbloc/Touch-v0")`` or ``gymnasium.make("wbloc/Localize-v0")``
after ``import wbloc.envs``. One episode is one trial of the CLI's localization
experiment; the robot's own detection ends it (no simulator truth):

- ``Touch``: the variant ``links5-7``; terminated at the first detected touch
  on the ball. ``Localize``: the belief variant ``links5-7-belief``; after the
  first touch the robot's own probes touch the ball again (they drive, and the
  action is not used, while one is under way) until the belief localizes the
  ball (``belief.tolerance_m``, ``claim_level``, ``min_effective``): terminated then. Both are truncated at the
  scenario's budget (6000 ticks for the bundled 120 s at 50 Hz).
- action (``spaces="normalized"``, the default): 7 float32 in [-1, 1], the
  commanded joint velocities as fractions of their limits; ``spaces="raw"``:
  the 7 velocities [rad/s] in float64, within the limits. While the robot's
  touch-and-release probe runs after a detection the action is not used either.
- observation (a dict): the measured joint positions ``q``, velocities
  ``q_dot`` and the momentum observer's residual ``torque_residual`` (zeros
  with the contact detector); with ``observe_field=True`` also the HEDAC field's
  value ``field`` and gradient ``field_gradient`` at the variant's agents,
  after they covered the field at ``q``. Normalized: float32 in [-1, 1], ``q``
  mapped from the joints' position limits, ``q_dot`` over the velocity limits,
  the residual over the detection thresholds (1: a detection; clipped), the
  field and its gradient over their largest magnitude at the agents; raw: q
  [rad], q_dot [rad/s], residual [N m], field and gradient [1/m] in float64.
- reward (``reward=``): ``"time"`` -dt per tick; ``"swept"`` the prior mass
  the tick's free space takes from the robot's belief (the chance that the
  ball would have been touched, grown), and on the touch that ends the search
  the rest of it (a found ball's undiscounted return is 1); ``"information"``
  the belief's information gain, the decrease of its entropy on the field's
  cells [nats] (:meth:`wbloc.sensing.belief.Belief.entropy`). The belief is the
  robot's own (its measured configurations, its touches); where the scenario
  keeps none, the environment keeps one outside the record.
- ``info``: ``trial``, ``seed`` (the trial's), ``root_seed``; ``time_s`` at
  every step; ``record``, the trial's record (the CLI's JSON line), at the end.

``reset(seed=S, options={"trial": i})`` is trial ``i`` of ``wbloc run --seed S``
(the same start configuration and ball); ``reset(seed=S)`` is its trial 0 and a
plain ``reset()`` the next trial, of a root seed drawn from the environment's
generator on the first (so that the sub-environments of an unseeded vector
environment play distinct trials). Driven by :class:`HedacPolicy` with
``spaces="raw"``, an episode gives the same record as the CLI's trial, to the
bit (normalized float32 actions round the command).
"""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path
from typing import Any, Literal

import gymnasium
import numpy as np
from gymnasium import spaces as gspaces

from wbloc.experiments.builders import make_agents
from wbloc.experiments.localization import BeliefTracker, LocalizationTrial
from wbloc.experiments.scenario import DEFAULT_SCENARIO, Scenario, load_scenario
from wbloc.hedac import Explorer, set_threads
from wbloc.robots.panda import N_LINKS, Panda
from wbloc.sim.render import Camera, Stage

#: Bounds of the raw observations: velocities [rad/s], residuals [N m], the field and its gradient.
_VELOCITY_BOUND, _TORQUE_BOUND, _FIELD_BOUND = 100.0, 1e6, 1e12
REWARDS = ("time", "swept", "information")
SPACES = ("normalized", "raw")
#: The default picture: the target box from the front right, small enough for a video.
DEFAULT_WIDTH, DEFAULT_HEIGHT = 320, 240


class LocalizationEnv(gymnasium.Env):
    """One localization trial per episode; see the module's docstring.

    scenario: a localization scenario, a path to its TOML file or a dict of its
    tables (default: the bundled ``localization.toml``); variant: whose agents
    cover the field (and give ``observe_field`` and the record's metric);
    reward: ``"time"``, ``"swept"`` or ``"information"``; spaces: ``"normalized"``
    or ``"raw"``; render_mode: None or ``"rgb_array"`` (headless TinyRenderer
    pictures of ``width`` x ``height`` pixels from ``camera``, a
    :class:`wbloc.sim.render.Camera` or a dict of its fields, default: looking at
    the target box, no shadows; of a :class:`wbloc.sim.render.Stage`, the scene
    drawn lightly, or with ``sketch=False`` of the world itself: its visual meshes
    and floor plane); threads: the numba threads of the field's kernels, set for
    the process at every reset (:func:`wbloc.set_threads`; None: as they are).
    One, as ``wbloc run``: on a busy machine two threads cost a step up to 20x,
    and a vector environment's processes share the cores anyway.
    """

    metadata = {"render_modes": ["rgb_array"], "render_fps": 50}

    def __init__(self, scenario: Scenario | str | Path | dict | None = None, variant: str = "links5-7",
                 render_mode: str | None = None, observe_field: bool = False,
                 reward: Literal["time", "swept", "information"] = "time",
                 spaces: Literal["normalized", "raw"] = "normalized", width: int = DEFAULT_WIDTH,
                 height: int = DEFAULT_HEIGHT, camera: Camera | dict | None = None, sketch: bool = True,
                 threads: int | None = 1) -> None:
        if not isinstance(scenario, Scenario):
            scenario = load_scenario(DEFAULT_SCENARIO if scenario is None else scenario)
        if scenario.kind != "localization":
            raise ValueError(f"a localization scenario is needed, got kind = {scenario.kind!r}")
        if render_mode not in (None, *self.metadata["render_modes"]):
            raise ValueError(f"render_mode must be None or 'rgb_array', got {render_mode!r}")
        if reward not in REWARDS:
            raise ValueError(f"reward must be one of {', '.join(REWARDS)}, got {reward!r}")
        if spaces not in SPACES:
            raise ValueError(f"spaces must be one of {', '.join(SPACES)}, got {spaces!r}")
        self.scenario, self.variant_name = scenario, scenario.variant(variant).name
        self.render_mode, self.observe_field, self.reward, self.spaces = render_mode, observe_field, reward, spaces
        self.metadata = {**self.metadata, "render_fps": round(1 / scenario.run.dt)}
        box = scenario.target_box()
        view = {"target": tuple(np.add(box.lower, box.upper) / 2), "distance": 1.35, "yaw": 50.0}
        if isinstance(camera, Camera):
            camera = {f: getattr(camera, f) for f in camera.__dataclass_fields__}
        self.camera = Camera(**{**view, "shadow": False, **(camera or {}), "width": width, "height": height})
        self.sketch, self.threads = sketch, threads
        self._stage: Stage | None = None
        model = Panda(scenario.robot.base)
        self._velocity = model.limits.velocity
        self._lower, self._upper = model.hard_limits
        self._thresholds = scenario.detector.threshold_values()
        n = len(make_agents(model, scenario.variant(self.variant_name), scenario.run.seed)) if observe_field else 0
        self.action_space, self.observation_space = self._spaces(n)
        self._trial: LocalizationTrial | None = None
        self._root_seed: int | None = None
        self._next_trial = 0
        self._ergodicity: float | None = None
        self._gauge = 0.0  # what the reward measures on the belief, at the last tick

    def _spaces(self, n_agents: int) -> tuple[gspaces.Box, gspaces.Dict]:
        """The action and observation spaces (``n_agents`` > 0: with the field)."""
        if self.spaces == "normalized":
            def box(*shape: int) -> gspaces.Box:
                return gspaces.Box(-1.0, 1.0, shape, dtype=np.float32)
            action = box(N_LINKS)
            observation = {"q": box(N_LINKS), "q_dot": box(N_LINKS), "torque_residual": box(N_LINKS)}
            field = {"field": box(n_agents), "field_gradient": box(n_agents, 3)}
        else:
            def box(bound: float, *shape: int) -> gspaces.Box:  # type: ignore[misc]
                return gspaces.Box(-bound, bound, shape, dtype=np.float64)
            action = gspaces.Box(-self._velocity, self._velocity, dtype=np.float64)
            observation = {"q": gspaces.Box(self._lower - 0.1, self._upper + 0.1, dtype=np.float64),
                           "q_dot": box(_VELOCITY_BOUND, N_LINKS), "torque_residual": box(_TORQUE_BOUND, N_LINKS)}
            field = {"field": box(_FIELD_BOUND, n_agents), "field_gradient": box(_FIELD_BOUND, n_agents, 3)}
        return action, gspaces.Dict({**observation, **(field if n_agents else {})})

    # ------------------------------------------------------------------ API
    @property
    def trial(self) -> LocalizationTrial:
        """The running trial (its world, search, truth); after :meth:`reset`."""
        if self._trial is None:
            raise RuntimeError("call reset() first")
        return self._trial

    @property
    def explorer(self) -> Explorer:
        """The variant's HEDAC explorer, which covers the field at every observed configuration."""
        return self.trial.policy  # type: ignore[return-value]

    @property
    def tracker(self) -> BeliefTracker | None:
        """The robot's belief and what drives it (the record's, or the one kept for the reward), if any."""
        return self.trial.search.tracker

    def action(self, q_dot: np.ndarray) -> np.ndarray:
        """The action that commands the joint velocities ``q_dot`` [rad/s] (within their limits)."""
        if self.spaces == "raw":
            return np.asarray(q_dot, dtype=np.float64)
        return np.clip(np.asarray(q_dot) / self._velocity, -1.0, 1.0).astype(np.float32)

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):  # noqa: ANN201
        super().reset(seed=seed)
        options = options or {}
        if seed is not None:
            if seed < 0:
                raise ValueError(f"seed must be >= 0, got {seed}")
            self._root_seed, self._next_trial = seed, 0
        elif self._root_seed is None:
            self._root_seed = int(self.np_random.integers(2**63))
        trial = options.get("trial", self._next_trial)
        if not isinstance(trial, int) or isinstance(trial, bool) or trial < 0:
            raise ValueError(f"options['trial'] must be an integer >= 0, got {trial!r}")
        self._next_trial = trial + 1
        self._end_trial()
        if self.threads is not None:
            set_threads(self.threads)
        scenario = replace(self.scenario, run=replace(self.scenario.run, seed=self._root_seed))
        self._trial = LocalizationTrial(scenario, self.variant_name, trial, factory=Explorer.from_context,
                                        belief=self.reward != "time")
        self._ergodicity = self.explorer.cover(self._trial.search.q)
        self._gauge = self._measure()
        seeds = {"seed": np.uint64(self._trial.seed), "root_seed": np.uint64(self._root_seed)}  # up to 2^64 - 1
        return self._observation(), {"trial": trial, **seeds}

    def step(self, action: np.ndarray):  # noqa: ANN201
        trial = self.trial
        search = trial.search
        if search.done:
            raise RuntimeError("the episode has ended: call reset()")
        action = np.asarray(action, dtype=np.float64)
        if action.shape != (N_LINKS,) or not np.all(np.isfinite(action)):
            raise ValueError(f"action must be 7 finite numbers, got {action!r}")
        q_dot = action if self.spaces == "raw" else np.clip(action, -1.0, 1.0) * self._velocity
        search.advance(q_dot, self._ergodicity)
        terminated = search.touch is not None or (trial.tracker is not None and trial.tracker.localized)
        truncated = search.done and not terminated
        if not search.done:
            self._ergodicity = self.explorer.cover(search.q)
        info: dict[str, Any] = {"time_s": trial.world.time_s}
        if search.done:
            info["record"] = trial.record().to_dict()
        return self._observation(), self._reward(terminated), terminated, truncated, info

    def render(self) -> np.ndarray | None:
        if self.render_mode != "rgb_array":
            return None
        trial = self.trial
        if not self.sketch:
            return trial.world.render(self.camera)
        if self._stage is None:
            self._stage = Stage(self.scenario.robot.base, self.scenario.ball.radius)
        return self._stage.picture(trial.search.q, trial.world.ball_position(trial.ball), self.camera)

    def close(self) -> None:
        self._end_trial()
        if self._stage is not None:
            self._stage.close()
            self._stage = None

    def _end_trial(self) -> None:
        if self._trial is not None:
            self._trial.world.close()
            self._trial = None

    # ------------------------------------------------------------ internals
    def _measure(self) -> float:
        """What the reward is the change of: the belief's swept prior mass or its entropy (0 for ``time``)."""
        if self.reward == "swept":
            return self.tracker.belief.mass_swept
        if self.reward == "information":
            return self.tracker.belief.entropy()
        return 0.0

    def _reward(self, terminated: bool) -> float:
        if self.reward == "time":
            return -self.scenario.run.dt
        before, self._gauge = self._gauge, self._measure()
        if self.reward == "information":
            return before - self._gauge
        return self._gauge - before + (1.0 - self._gauge if terminated else 0.0)

    def _observation(self) -> dict[str, np.ndarray]:
        trial = self.trial
        q, q_dot, _ = trial.world.joint_state()
        residual = getattr(trial.detector, "residual", None)
        residual = np.zeros(N_LINKS) if residual is None else np.asarray(residual, dtype=np.float64)
        obs = {"q": q, "q_dot": q_dot, "torque_residual": residual}
        if self.observe_field:
            obs["field"], obs["field_gradient"] = self.explorer.field.sample(self.explorer.positions)
        if self.spaces == "raw":
            return obs
        obs["q"] = 2.0 * (q - self._lower) / (self._upper - self._lower) - 1.0
        obs["q_dot"] = q_dot / self._velocity
        obs["torque_residual"] = residual / self._thresholds
        if self.observe_field:
            for key in ("field", "field_gradient"):
                scale = np.max(np.abs(obs[key]))
                obs[key] = obs[key] / scale if scale > 0 else obs[key]
        return {key: np.clip(value, -1.0, 1.0).astype(np.float32) for key, value in obs.items()}


class HedacPolicy:
    """The paper's HEDAC consensus playing the environment: the action that commands the explorer's q_dot
    at the observed configuration, from the field the environment's explorer has just covered."""

    def __init__(self, env: gymnasium.Env) -> None:
        self.env = env.unwrapped

    def __call__(self, observation: dict[str, np.ndarray]) -> np.ndarray:
        q = self.env.trial.search.q
        q_dot, _ = self.env.explorer.command(q)
        return self.env.action(self.env.explorer.back_off(q, q_dot))
