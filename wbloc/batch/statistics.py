"""Statistics for batches of trials.

Localization: each trial either finds the object at ``time_s`` (an event) or
runs out of the time budget (right-censored at the budget).  This module wraps
SciPy's survival and resampling tools: Kaplan-Meier curves and their median with
its Brookmeyer-Crowley interval, bootstrap confidence intervals, the log-rank test
and a JSON-ready per-variant summary.

Coverage: every variant of a trial starts from the same configuration, so two
variants are compared trial by trial (a paired design): the mean paired
difference with its Student-t interval and the Wilcoxon signed-rank test.

Requires SciPy >= 1.15 (``scipy.stats.logrank`` and the ``rng`` keyword of
``scipy.stats.bootstrap``).
"""

from __future__ import annotations

import math
import warnings
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from typing import Any, NamedTuple

import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy import stats

CONFIDENCE = 0.95
"""Confidence level used by :func:`summarize` and the Kaplan-Meier band."""

_MEDIAN_TOL = 1e-12
"""Slack on ``S(t) <= 0.5`` for rounding in the product-limit (S may be 0.5 + 1 ulp)."""


@dataclass(frozen=True, eq=False)
class Survival:
    """Kaplan-Meier estimate of the time-to-touch survival function.

    All arrays are aligned with ``times``, the distinct times at which at least
    one event (a find) happened, in ascending order; censoring-only times are
    not listed, because S(t) does not change there.  ``survival[i]`` is S just
    after ``times[i]``; ``at_risk[i]`` counts trials with duration >= times[i]
    (a trial censored at an event time is still at risk at it); ``events[i]``
    counts finds at ``times[i]``.

    ``lower`` and ``upper`` form a pointwise 95 % band by the exponential
    (log-log) Greenwood formula, which always lies inside [0, 1].  It is NaN
    where it is undefined, i.e. where S = 0.

    Arrays are read-only; equality is identity (``eq=False``) because
    element-wise array comparison has no single truth value.
    """

    times: NDArray[np.float64]
    survival: NDArray[np.float64]
    at_risk: NDArray[np.int64]
    events: NDArray[np.int64]
    lower: NDArray[np.float64]
    upper: NDArray[np.float64]

    def __post_init__(self) -> None:
        for array in (self.times, self.survival, self.at_risk, self.events, self.lower, self.upper):
            array.flags.writeable = False

    def at(self, t: float) -> float:
        """Evaluate the right-continuous step function S(t); 1 before the first event."""
        i = int(np.searchsorted(self.times, t, side="right")) - 1
        return 1.0 if i < 0 else float(self.survival[i])

    def median(self) -> float | None:
        """Smallest event time with S(t) <= 0.5, or None if S never gets there."""
        return self._first_at_half(self.survival)

    def median_interval(self) -> tuple[float | None, float | None]:
        """The 95 % interval of :meth:`median` by Brookmeyer and Crowley (1982) on the log-log band: the
        times whose band contains 0.5, from the first event time where ``lower`` reaches 0.5 to the first
        where ``upper`` does (lifelines' ``median_survival_times(confidence_interval_)``). The band is 0
        where S = 0; an end the band does not reach within the data is None (beyond the last time)."""
        return self._first_at_half(np.nan_to_num(self.lower)), self._first_at_half(np.nan_to_num(self.upper))

    def _first_at_half(self, curve: NDArray[np.float64]) -> float | None:
        """The first of ``times`` where ``curve`` <= 0.5, or None."""
        reached = np.flatnonzero(curve <= 0.5 + _MEDIAN_TOL)
        return float(self.times[reached[0]]) if reached.size else None


class PairedDifference(NamedTuple):
    """a - b over n trials paired by index: the mean difference, its Student-t interval
    (:func:`mean_interval`) and the two-sided Wilcoxon signed-rank test of a zero median difference."""

    n: int
    mean: float
    ci_low: float
    ci_high: float
    statistic: float
    pvalue: float

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready (None for NaN)."""
        return {"n": self.n, "mean_difference": _json_float(self.mean), "ci": _json_ci((self.ci_low, self.ci_high)),
                "wilcoxon_statistic": _json_float(self.statistic), "pvalue": _json_float(self.pvalue)}


class LogRank(NamedTuple):
    """Two-sided log-rank test: ``statistic`` is the chi-square (1 d.o.f.)."""

    statistic: float
    pvalue: float


def _survival_data(
    durations: ArrayLike, observed: ArrayLike
) -> tuple[NDArray[np.float64], NDArray[np.bool_]]:
    """Validate and convert (durations, observed) to 1-D float and bool arrays."""
    t = np.asarray(durations, dtype=float).ravel()
    e = np.asarray(observed, dtype=bool).ravel()
    if t.shape != e.shape:
        raise ValueError(f"durations ({t.size}) and observed ({e.size}) differ in length")
    if not np.all(np.isfinite(t)) or np.any(t < 0):
        raise ValueError("durations must be finite and non-negative")
    return t, e


def _censored(durations: ArrayLike, observed: ArrayLike) -> stats.CensoredData:
    """Build right-censored scipy data from durations and event flags."""
    t, e = _survival_data(durations, observed)
    return stats.CensoredData(uncensored=t[e], right=t[~e])


def kaplan_meier(durations: ArrayLike, observed: ArrayLike) -> Survival:
    """Kaplan-Meier estimate via ``scipy.stats.ecdf`` on right-censored data.

    ``observed[i]`` is True when trial ``i`` ended with a find at
    ``durations[i]`` and False when it was censored there.
    """
    t, e = _survival_data(durations, observed)
    times, counts = np.unique(t[e], return_counts=True)
    events = counts.astype(np.int64)
    at_risk = (t.size - np.searchsorted(np.sort(t), times, side="left")).astype(np.int64)
    if times.size == 0:
        return Survival(times, np.ones(0), at_risk, events, np.ones(0), np.ones(0))
    sf = stats.ecdf(stats.CensoredData(uncensored=t[e], right=t[~e])).sf
    with warnings.catch_warnings():
        # scipy warns where the band is undefined (S = 0); NaN there is documented.
        warnings.simplefilter("ignore", RuntimeWarning)
        band = sf.confidence_interval(CONFIDENCE, method="log-log")
    return Survival(
        times=times,
        survival=sf.evaluate(times),
        at_risk=at_risk,
        events=events,
        lower=band.low.evaluate(times),
        upper=band.high.evaluate(times),
    )


def bootstrap_ci(
    values: ArrayLike,
    statistic: Callable[..., Any] = np.median,
    confidence: float = CONFIDENCE,
    n_resamples: int = 9999,
    seed: int = 0,
) -> tuple[float, float]:
    """Percentile bootstrap CI of ``statistic`` over ``values``.

    The percentile method is used rather than BCa because BCa's jackknife
    acceleration is unstable for the median of small, tied samples (and NaN
    for constant ones).  Deterministic for a given ``seed``.  Returns
    (nan, nan) for fewer than 2 values.  ``statistic`` should accept an
    ``axis`` keyword (as NumPy reductions do) to be evaluated vectorized.
    """
    x = np.asarray(values, dtype=float).ravel()
    if x.size < 2:
        return math.nan, math.nan
    result = stats.bootstrap(
        (x,),
        statistic,
        n_resamples=n_resamples,
        batch=1000,
        confidence_level=confidence,
        method="percentile",
        rng=np.random.default_rng(seed),
    )
    ci = result.confidence_interval
    return float(ci.low), float(ci.high)


#: Up to this many pairs, without ties or zero differences, the signed-rank test uses its exact distribution.
EXACT_SIGNED_RANK = 50


def signed_rank(differences: ArrayLike) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Two-sided Wilcoxon signed-rank test of a zero median, along axis 0: (statistic, p-value).

    ``scipy.stats.wilcoxon`` vectorised over the remaining axes: the exact null distribution for
    columns of at most EXACT_SIGNED_RANK pairs without ties or zeros, else the normal approximation
    (zeros dropped, ties corrected; scipy's own choice there, a permutation test, is column by column
    and slow). Where every difference is 0 the p-value is 1.
    """
    d = np.asarray(differences, dtype=float)
    statistic, pvalue = np.zeros(d.shape[1:]), np.ones(d.shape[1:])
    if d.shape[0] == 0:
        return statistic, pvalue
    magnitude = np.sort(np.abs(d), axis=0)
    clean = np.all(magnitude > 0, axis=0) & np.all(np.diff(magnitude, axis=0) > 0, axis=0)
    exact = clean & (d.shape[0] <= EXACT_SIGNED_RANK)
    approx = ~exact & (np.count_nonzero(d, axis=0) > 0)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)  # columns left with a single non-zero difference
        for mask, method in ((exact, "exact"), (approx, "asymptotic")):
            if np.any(mask):
                result = stats.wilcoxon(d[:, mask], axis=0, method=method)
                statistic[mask], pvalue[mask] = result.statistic, result.pvalue
    return statistic, pvalue


MEAN_INTERVAL = "Student-t"
"""The interval of a mean paired difference, as summaries name it."""

KM_MEDIAN_INTERVAL = "Brookmeyer-Crowley on the log-log Greenwood band"
"""The interval of a Kaplan-Meier median, as summaries name it."""


def mean_interval(values: ArrayLike, confidence: float = CONFIDENCE) -> tuple[float, float]:
    """Student-t interval of the mean: mean -+ t_{n-1} s / sqrt(n), with s the sample standard deviation.

    Chosen over the percentile bootstrap and BCa, which at 10-30 pairs cover 89-94 % for a nominal 95 %
    (measured; tests/test_stats.py measures this one's coverage). (nan, nan) below 2 values.
    """
    x = np.asarray(values, dtype=float).ravel()
    if x.size < 2:
        return math.nan, math.nan
    half = stats.t.ppf(0.5 + confidence / 2, x.size - 1) * x.std(ddof=1) / math.sqrt(x.size)
    return float(x.mean() - half), float(x.mean() + half)


def paired_difference(a: ArrayLike, b: ArrayLike, confidence: float = CONFIDENCE) -> PairedDifference:
    """a - b paired by index (the same trial): mean, its Student-t interval, Wilcoxon test.

    NaN for what needs more pairs than there are (the interval below 2, the test below 1).
    """
    a, b = np.asarray(a, dtype=float).ravel(), np.asarray(b, dtype=float).ravel()
    if a.shape != b.shape:
        raise ValueError(f"a ({a.size}) and b ({b.size}) differ in length: the trials must pair")
    d = a - b
    if d.size == 0:
        return PairedDifference(0, math.nan, math.nan, math.nan, math.nan, math.nan)
    low, high = mean_interval(d, confidence)
    statistic, pvalue = signed_rank(d[:, None])
    return PairedDifference(int(d.size), float(d.mean()), low, high, float(statistic[0]), float(pvalue[0]))


def logrank(
    durations_a: ArrayLike, observed_a: ArrayLike, durations_b: ArrayLike, observed_b: ArrayLike
) -> LogRank:
    """Two-sided log-rank test of equal survival in groups a and b.

    ``scipy.stats.logrank`` returns a signed z statistic; it is squared here to
    give the usual chi-square.  Both fields are NaN when no events occur.
    """
    with np.errstate(divide="ignore", invalid="ignore"):
        result = stats.logrank(_censored(durations_a, observed_a), _censored(durations_b, observed_b))
    return LogRank(statistic=float(result.statistic) ** 2, pvalue=float(result.pvalue))


def _json_float(x: float) -> float | None:
    """Plain float, or None for NaN/inf so ``json.dumps(allow_nan=False)`` works."""
    x = float(x)
    return x if math.isfinite(x) else None


def _json_ci(ci: tuple[float, float]) -> list[float] | None:
    """A (low, high) pair as a list, or None if either end is undefined."""
    low, high = _json_float(ci[0]), _json_float(ci[1])
    return None if low is None or high is None else [low, high]


def _trial_durations(
    found: Sequence[bool], time_s: Sequence[float | None], budget_s: float
) -> tuple[NDArray[np.float64], NDArray[np.bool_]]:
    """Durations (find time, or ``budget_s`` if not found) and event flags."""
    if len(found) != len(time_s):
        raise ValueError(f"found ({len(found)}) and time_s ({len(time_s)}) differ in length")
    if not (math.isfinite(budget_s) and budget_s > 0):
        raise ValueError(f"budget_s must be positive and finite, got {budget_s}")
    observed = np.array([bool(f) for f in found], dtype=bool)
    durations = np.empty(observed.size)
    for i, (hit, t) in enumerate(zip(observed, time_s)):
        if hit and t is None:
            raise ValueError(f"trial {i} is found but has no time_s")
        durations[i] = t if hit else budget_s
    return durations, observed


def proportion_interval(k: int, n: int) -> list[float] | None:
    """The 95 % Wilson score interval of a proportion k / n (None when n is 0)."""
    if not n:
        return None
    wilson = stats.binomtest(k, n).proportion_ci(CONFIDENCE, method="wilson")
    return _json_ci((wilson.low, wilson.high))


def summarize(
    found: Sequence[bool], time_s: Sequence[float | None], budget_s: float, seed: int
) -> dict[str, Any]:
    """JSON-ready summary of one variant's trials.

    ``success_rate_ci`` is the 95 % Wilson score interval (no continuity
    correction), which stays informative at 0 or 100 % success and is less
    conservative than Clopper-Pearson.  The ``km_*`` fields use all trials,
    unfound ones censored at ``budget_s``: the Kaplan-Meier median and its
    Brookmeyer-Crowley interval (:meth:`Survival.median_interval`; an end None
    when not reached within the budget), and the curve with its band.  The
    ``*_of_found`` median and mean, with percentile bootstrap CIs, use found
    trials only (biased low when trials are censored).  Undefined values are None.
    """
    durations, observed = _trial_durations(found, time_s, budget_s)
    n, k = int(observed.size), int(np.count_nonzero(observed))
    hits = durations[observed]
    km = kaplan_meier(durations, observed)
    return {
        "trials": n,
        "found": k,
        "success_rate": k / n if n else None,
        "success_rate_ci": proportion_interval(k, n),
        "km_median_time_s": km.median(),
        "km_median_time_ci": list(km.median_interval()) if n else None,
        "median_time_s_of_found": float(np.median(hits)) if k else None,
        "median_time_ci_of_found": _json_ci(bootstrap_ci(hits, np.median, seed=seed)),
        "mean_time_s_of_found": float(np.mean(hits)) if k else None,
        "mean_time_ci_of_found": _json_ci(bootstrap_ci(hits, np.mean, seed=seed)),
        "km_times": [float(t) for t in km.times],
        "km_survival": [float(s) for s in km.survival],
        "km_lower": [_json_float(x) for x in km.lower],
        "km_upper": [_json_float(x) for x in km.upper],
    }


def compare(
    groups: Mapping[str, tuple[Sequence[bool], Sequence[float | None]]], budget_s: float
) -> dict[str, dict[str, float | None]]:
    """Log-rank test of every group against the first one (which is skipped).

    Each group is ``(found, time_s)`` as for :func:`summarize`; unfound trials
    are censored at ``budget_s``.  Values are JSON-ready (None for NaN).
    """
    items = [(name, _trial_durations(f, t, budget_s)) for name, (f, t) in groups.items()]
    if not items:
        return {}
    _, (ref_t, ref_e) = items[0]
    out: dict[str, dict[str, float | None]] = {}
    for name, (t, e) in items[1:]:
        result = logrank(t, e, ref_t, ref_e)
        out[name] = {"statistic": _json_float(result.statistic), "pvalue": _json_float(result.pvalue)}
    return out
