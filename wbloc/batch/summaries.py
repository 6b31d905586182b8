"""Per-variant statistics of a batch's records: the content of summary.json."""

from __future__ import annotations

from collections import Counter
from itertools import combinations

import numpy as np

from wbloc.batch import statistics as stats
from wbloc.experiments.records import CoverageRecord, LocalizationRecord, Record
from wbloc.experiments.scenario import Scenario
from wbloc.sensing.calibration import rate_upper_bound


def summarize(scenario: Scenario, records: list[Record], curves: dict[str, np.ndarray] | None = None) -> dict:
    """The summary of a batch of the scenario's kind; ``curves`` (the run's curves.npz) adds the
    paired comparisons of a coverage run."""
    if scenario.kind == "localization":
        return localization_summary(scenario, records)
    return coverage_summary(scenario, records, curves)


def compared_steps(scenario: Scenario) -> list[int]:
    """The ticks at which variants are compared: the report's steps within the run, and the last."""
    return sorted({k for k in scenario.report.steps if k <= scenario.run.steps} | {scenario.run.steps})


def compared_pairs(scenario: Scenario) -> list[tuple[str, str]]:
    """The pairs (a, b) compared as a - b: the report's, or every pair in the order of the variants."""
    present = [v.name for v in scenario.variants]
    return list(scenario.report.pairs) if scenario.report.pairs else list(combinations(present, 2))


def paired_curves(curves: dict[str, np.ndarray], a: str, b: str) -> tuple[np.ndarray, np.ndarray]:
    """The metric curves (n, steps) of a and b over the trials both have, trial by trial."""
    if a not in curves or b not in curves:
        return np.zeros((0, 0)), np.zeros((0, 0))
    _, ia, ib = np.intersect1d(curves[f"trials/{a}"], curves[f"trials/{b}"], return_indices=True)
    width = min(curves[a].shape[1], curves[b].shape[1])
    return curves[a][ia, :width], curves[b][ib, :width]


def significant_runs(mask: np.ndarray) -> list[list[int]]:
    """The runs of True in ``mask`` as [first, last] ticks (from 1)."""
    edges = np.diff(np.concatenate([[0], mask.astype(np.int8), [0]]))
    starts, ends = np.flatnonzero(edges == 1), np.flatnonzero(edges == -1)
    return [[int(s) + 1, int(e)] for s, e in zip(starts, ends)]


def paired_at(curves: dict[str, np.ndarray], a: str, b: str, step: int) -> stats.PairedDifference:
    """a - b at tick ``step`` (from 1) over the trials both have; no pairs past the curves' end."""
    ca, cb = paired_curves(curves, a, b)
    if not 0 < step <= ca.shape[1]:
        return stats.paired_difference(np.zeros(0), np.zeros(0))
    return stats.paired_difference(ca[:, step - 1], cb[:, step - 1])


def paired_comparison(curves: dict[str, np.ndarray], a: str, b: str, steps: list[int], significance: float) -> dict:
    """a - b trial by trial: at each of ``steps``, the mean difference, its 95 % Student-t interval and the
    Wilcoxon signed-rank p-value; over all ticks, the runs where a (or b) is significantly lower."""
    ca, cb = paired_curves(curves, a, b)
    d = ca - cb
    at = [{"step": k, **paired_at(curves, a, b, k).to_dict()} for k in steps]
    _, p = stats.signed_rank(d)
    significant = p < significance
    mean = d.mean(axis=0) if len(d) else np.zeros(d.shape[1])
    return {"a": a, "b": b, "n": int(len(d)), "at": at,
            "a_lower": significant_runs(significant & (mean < 0)),
            "b_lower": significant_runs(significant & (mean > 0))}


def coverage_summary(scenario: Scenario, records: list[Record], curves: dict[str, np.ndarray] | None = None) -> dict:
    """Mean, std and median of the final ergodic metric (eq. 20 / its start value) per variant;
    with ``curves``, every compared pair trial by trial (:func:`paired_comparison`)."""
    out: dict = {"scenario": scenario.name, "kind": scenario.kind, "steps": scenario.run.steps,
                 "metric": "ergodicity = eq. 20 divided by its value before any coverage", "variants": {}}
    for v in scenario.variants:
        rows = [r for r in records if r.variant == v.name]
        vals = np.array([r.ergodic_final for r in rows if isinstance(r, CoverageRecord)])
        out["variants"][v.name] = {
            "trials": len(vals),
            "failed": sum(not r.ok for r in rows),
            "ergodic_final_mean": float(vals.mean()) if len(vals) else None,
            "ergodic_final_std": float(vals.std()) if len(vals) else None,
            "ergodic_final_median": float(np.median(vals)) if len(vals) else None,
        }
    if curves is not None:
        steps, level = compared_steps(scenario), scenario.report.significance
        out["paired"] = {
            "pairing": "trial index: every variant of a trial starts from the same configuration",
            "difference": "a - b of the metric (negative: a covers better)", "confidence": stats.CONFIDENCE,
            "interval": stats.MEAN_INTERVAL, "test": "two-sided Wilcoxon signed-rank", "significance": level,
            "steps": steps,
            "pairs": [paired_comparison(curves, a, b, steps, level) for a, b in compared_pairs(scenario)]}
    return out


def localization_summary(scenario: Scenario, records: list[Record]) -> dict:
    """Per variant: success rate, time-to-touch statistics with 95 % CIs, Kaplan-Meier curve,
    touching links, estimate error; log-rank of each variant against the first."""
    budget = scenario.world.budget_s
    out: dict = {"scenario": scenario.name, "kind": scenario.kind, "budget_s": budget,
                 "detector": scenario.detector.kind, "tolerance_m": scenario.ball.tolerance,
                 "belief_tolerance_m": scenario.belief.tolerance_m,
                 "belief_tolerance_deg": scenario.belief.tolerance_deg, "confidence": stats.CONFIDENCE,
                 "intervals": {"km_median": stats.KM_MEDIAN_INTERVAL, "of_found": "percentile bootstrap",
                               "success_rate": "Wilson score"}, "variants": {}}
    groups = {}
    for v in scenario.variants:
        rows = [r for r in records if r.variant == v.name and isinstance(r, LocalizationRecord)]
        found = [r.found for r in rows]
        times = [r.time_s for r in rows]
        groups[v.name] = (found, times)
        errors = [r.estimate_error_m for r in rows if r.estimate_error_m is not None]
        delays = [r.detection_delay_s for r in rows if r.detection_delay_s is not None]
        entry = stats.summarize(found, times, budget, seed=scenario.run.seed)
        entry.update({
            "failed": sum(1 for r in records if r.variant == v.name and not r.ok),
            "links": dict(Counter(r.link for r in rows if r.found)),
            "estimate_error_m_median": float(np.median(errors)) if errors else None,
            "detection_delay_s_max": float(max(delays)) if delays else None,
            "other_collisions": dict(Counter(c for r in rows for c in r.other_collisions)),
            **_sensing_summary(rows),
            **_belief_summary(rows, budget, scenario.run.seed, scenario.belief.tolerance_m,
                              scenario.belief.tolerance_deg),
        })
        out["variants"][v.name] = entry
    out["logrank_vs_first"] = stats.compare(groups, budget)
    out["sensing"] = scenario.sensing.preset
    return out


#: The levels at which the summary reports the belief's coverage.
COVERAGE_LEVELS = (0.5, 0.8, 0.9, 0.95)


def _belief_summary(rows: list[LocalizationRecord], budget: float, seed: int, tolerance: float,
                    tolerance_deg: float) -> dict:
    """With a belief (over the ball's centre, or an object's pose): time to localize (the Kaplan-Meier median and its interval,
    the rest censored at the budget; the median over localized trials and its CI), touches, time from the
    first touch to localized, calibration (the truth inside the 95 % credible region), prior mass removed by
    free space before the first touch; over the localized trials, the coverage at each of COVERAGE_LEVELS
    (the share whose truth_level is within it) and the wrong localizations (centre error above
    ``tolerance`` [m], or an object's yaw error above ``tolerance_deg``), each with its 95 % Wilson interval; an
    object's yaw errors over the localized trials. Empty without a belief."""
    believed = [r for r in rows if r.belief_mass_swept is not None]
    if not believed:
        return {}
    localized = [r.time_localized_s is not None for r in believed]
    times = stats.summarize(localized, [r.time_localized_s for r in believed], budget, seed=seed)
    judged = [r.truth_in_credible for r in believed if r.truth_in_credible is not None]
    after_touch = [r.time_localized_s - r.time_s for r in believed if r.time_localized_s is not None]
    claims = [r for r in believed if r.time_localized_s is not None]
    levels = [r.truth_level for r in claims if r.truth_level is not None]
    claimed = [r.estimate_error_m for r in claims if r.estimate_error_m is not None]
    wrong = [r for r in claims if r.estimate_error_m is not None and (
        r.estimate_error_m > tolerance or (r.angle_error_deg is not None and r.angle_error_deg > tolerance_deg))]
    angles = [r.angle_error_deg for r in claims if r.angle_error_deg is not None]
    samples = [r.effective_samples for r in claims if r.effective_samples is not None]
    return {
        "localized": int(sum(localized)),
        "localized_rate": float(np.mean(localized)),
        "km_time_localized_s_median": times["km_median_time_s"], "km_time_localized_ci": times["km_median_time_ci"],
        "time_localized_s_median_of_localized": times["median_time_s_of_found"],
        "time_localized_ci_of_localized": times["median_time_ci_of_found"],
        "km_localized_times": times["km_times"], "km_localized_survival": times["km_survival"],
        "touches_median": float(np.median([r.touches for r in believed])),
        "first_touch_to_localized_s_median": float(np.median(after_touch)) if after_touch else None,
        "calibration": float(np.mean(judged)) if judged else None,
        "calibration_trials": len(judged),
        "belief_mass_swept_median": float(np.median([r.belief_mass_swept for r in believed])),
        "coverage": {f"{level:g}": _share(sum(t <= level for t in levels), len(levels)) for level in COVERAGE_LEVELS},
        "wrong_localizations": _share(len(wrong), len(claimed)),
        "angle_error_deg_median": float(np.median(angles)) if angles else None,
        "angle_error_deg_p90": float(np.percentile(angles, 90)) if angles else None,
        "effective_samples_median": float(np.median(samples)) if samples else None,
    }


def _share(k: int, n: int) -> dict:
    """k of n, their share and its 95 % Wilson interval."""
    return {"count": int(k), "of": int(n), "rate": k / n if n else None, "ci": stats.proportion_interval(k, n)}


def _quantiles(values: list[float], name: str, qs: tuple[int, ...]) -> dict:
    """``name``_median and ``name``_p<q> of the values (None when there are none)."""
    out = {f"{name}_median": float(np.median(values)) if values else None}
    out.update({f"{name}_p{q}": float(np.percentile(values, q)) if values else None for q in qs})
    return out


def _largest(values: list[float | None]) -> float | None:
    """The largest of the values given (None when none is)."""
    given = [v for v in values if v is not None]
    return float(max(given)) if given else None


def _sensing_summary(rows: list[LocalizationRecord]) -> dict:
    """The robot's estimates against the simulator's truth: link attribution, point and centre errors,
    the estimate within the ball's tolerance, detection delay, forces (at the detection, and the peak through the stop), the stop's
    distance, the motion's peak acceleration and jerk against the limits, false alarms per hour of motion
    (with the 95 % Poisson upper bound), true vs estimated link."""
    scored = [r for r in rows if r.found and r.true_link is not None]
    correct = [r.link_correct for r in scored if r.link_correct is not None]
    motion_h = sum(r.motion_s or 0.0 for r in rows) / 3600.0
    alarms = int(sum(r.false_alarms for r in rows))
    confusion: dict[str, dict[str, int]] = {}  # true paper link -> estimated paper link -> count
    for r in rows:
        if r.found:
            true, estimated = (f"link {b}" if b is not None else "none" for b in (r.true_body, r.body))
            confusion.setdefault(true, {})
            confusion[true][estimated] = confusion[true].get(estimated, 0) + 1
    return {
        "link_accuracy": float(np.mean(correct)) if correct else None,
        **_quantiles([r.contact_point_error_m for r in scored if r.contact_point_error_m is not None],
                     "contact_point_error_m", (90,)),
        **_quantiles([r.estimate_error_m for r in scored if r.estimate_error_m is not None], "estimate_error_m", (90,)),
        "within_tolerance_rate": float(np.mean([r.within_tolerance for r in rows])) if rows else None,
        **_quantiles([r.detection_delay_s for r in rows if r.detection_delay_s is not None], "detection_delay_s", (95,)),
        **_quantiles([r.force_at_detection_n for r in scored if r.force_at_detection_n is not None],
                     "force_at_detection_n", (95,)),
        **_quantiles([r.peak_force_n for r in scored if r.peak_force_n is not None], "peak_force_n", (95,)),
        **_quantiles([r.stop_distance_m for r in scored if r.stop_distance_m is not None], "stop_distance_m", (95,)),
        "peak_acceleration_ratio_max": _largest([r.peak_acceleration_ratio for r in rows]),
        "peak_jerk_ratio_max": _largest([r.peak_jerk_ratio for r in rows]),
        "false_alarms": alarms,
        "false_alarms_per_hour": alarms / motion_h if motion_h > 0 else None,
        "false_alarms_per_hour_upper95": rate_upper_bound(alarms, motion_h) if motion_h > 0 else None,
        "environment_detections": int(sum(r.environment_detections for r in rows)),
        "misclassified": int(sum(r.misclassified for r in rows)),
        "motion_s": float(motion_h * 3600.0),
        "link_confusion": confusion,
    }
