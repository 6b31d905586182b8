"""One trial of any kind, by scenario, variant and index: the function batches and users call; and the
rehearsal of a scenario's trials before a batch."""

from __future__ import annotations

import os
import sys
import traceback
from dataclasses import replace

import numpy as np

from wbloc.errors import InfeasibleSetup, ScenarioError
from wbloc.experiments.coverage import run_coverage_trial
from wbloc.experiments.records import FailedTrial, Record
from wbloc.experiments.scenario import Scenario
from wbloc.hedac import get_threads, set_threads

#: Control ticks of trial 0 that :func:`rehearse` runs per variant.
REHEARSAL_TICKS = 2


def run_trial(scenario: Scenario, variant: str, trial: int, snapshot: bool = False) -> Record:
    """Trial ``trial`` (0-based) of ``variant``: the same record whatever the process, order or threads.

    ``snapshot``: a localization trial also renders the scene at its end (the record's ``image``).
    """
    if not isinstance(trial, int) or isinstance(trial, bool) or trial < 0:
        raise ValueError(f"trial must be an integer >= 0, got {trial!r}")
    variant_name = scenario.variant(variant).name
    if scenario.kind == "localization":
        from wbloc.experiments.localization import run_localization_trial  # the only kind that needs PyBullet

        return run_localization_trial(scenario, variant_name, trial, snapshot=snapshot)
    return run_coverage_trial(scenario, variant_name, trial)


def run_trial_safely(scenario: Scenario, variant: str, trial: int, snapshot: bool = False) -> Record:
    """:func:`run_trial`, with any exception turned into a :class:`FailedTrial` record: a batch goes on."""
    try:
        return run_trial(scenario, variant, trial, snapshot)
    except (Exception, SystemExit) as exc:  # noqa: BLE001 - any failure of one trial is data (a user's policy
        # that calls sys.exit too: it would otherwise take its worker down)
        return FailedTrial(variant=variant, trial=trial, error=f"{type(exc).__name__}: {exc}",
                           traceback=traceback.format_exc(limit=5))


def rehearse(scenario: Scenario, ticks: int = REHEARSAL_TICKS, threads: int = 1) -> tuple[str, ...]:
    """Set up trial 0 of every variant and run its first ``ticks`` ticks, headless, on ``threads`` numba
    threads (those of the trials to come: so it compiles, once, the kernels their workers load from numba's
    cache, and no others); raise a :class:`ScenarioError` naming the field if that fails. Returns the variants
    left out: those whose policy is code the scenario may not import (:meth:`Scenario.code_variants`; nothing
    imported).

    What ``wbloc check`` and ``wbloc run`` do before any trial: a scenario whose
    trials cannot start (no valid start configuration, a ball in the way of
    every start, numbers that overflow, a GUI without a display) is refused in
    one line instead of recording failed trials.
    """
    if scenario.world.gui and sys.platform.startswith("linux") and not os.environ.get("DISPLAY"):
        raise ScenarioError("needs a display, and DISPLAY is not set (leave gui out, or run under xvfb-run)",
                            "world.gui")
    run, world = scenario.run, scenario.world
    short = replace(scenario, run=replace(run, steps=min(ticks, run.steps)),
                    world=replace(world, budget_s=min(ticks * run.dt, world.budget_s), gui=False))
    left_out = scenario.code_variants()
    before = get_threads()
    set_threads(threads)
    try:
        _rehearse_variants(scenario, short, left_out)
    finally:
        set_threads(before)
    return left_out


def _rehearse_variants(scenario: Scenario, short: Scenario, left_out: tuple[str, ...]) -> None:
    """:func:`rehearse`'s trials: trial 0 of each variant not left out, ``short``."""
    for i, v in enumerate(scenario.variants):
        if v.name in left_out:
            continue
        try:
            record = run_trial(short, v.name, 0)
            if record.curve is not None and not np.all(np.isfinite(record.curve)):
                raise FloatingPointError("the ergodic metric is not finite")
        except InfeasibleSetup as exc:
            raise ScenarioError(exc.detail, scenario.box_table if exc.field == "target" else exc.field) from None
        except (Exception, SystemExit) as exc:  # noqa: BLE001 - whatever stops trial 0 would stop the batch's
            message = str(exc).splitlines()[0][:200] if str(exc) else ""
            raise ScenarioError(f"trial 0 of variant {v.name!r} fails: {type(exc).__name__}: {message}",
                                f"variants[{i}]") from None
