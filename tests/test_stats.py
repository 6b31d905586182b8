"""Tests for wbloc.stats against hand-computed values and scipy."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest
from scipy import stats

from wbloc.batch.statistics import (LogRank, PairedDifference, Survival, bootstrap_ci, compare, kaplan_meier, logrank,
                                    mean_interval, paired_difference, signed_rank, summarize)

# Censored example: durations [1, 2, 2, 3, 4, 5]; the second 2 and the 4 are censored.
DURATIONS = [1, 2, 2, 3, 4, 5]
OBSERVED = [True, True, False, True, False, True]


def test_kaplan_meier_hand_computed() -> None:
    # t=1: at risk 6, 1 event          -> S = 5/6
    # t=2: at risk 5, 1 event (the censored 2 is still at risk at 2)
    #                                   -> S = 5/6 * (1 - 1/5) = 4/6 = 2/3
    # t=3: at risk 3 (both 2s gone), 1 event -> S = 2/3 * (1 - 1/3) = 4/9
    # t=4: censoring only, not listed; at risk drops to 1
    # t=5: at risk 1, 1 event          -> S = 4/9 * 0 = 0
    km = kaplan_meier(DURATIONS, OBSERVED)
    np.testing.assert_array_equal(km.times, [1, 2, 3, 5])
    np.testing.assert_array_equal(km.at_risk, [6, 5, 3, 1])
    np.testing.assert_array_equal(km.events, [1, 1, 1, 1])
    np.testing.assert_allclose(km.survival, [5 / 6, 2 / 3, 4 / 9, 0.0], rtol=1e-12)
    # Independent product-limit check of scipy's survival against our counts.
    np.testing.assert_allclose(km.survival, np.cumprod(1 - km.events / km.at_risk), rtol=1e-12)


def test_kaplan_meier_step_function_and_median() -> None:
    km = kaplan_meier(DURATIONS, OBSERVED)
    assert km.at(0.5) == 1.0
    assert km.at(1.0) == pytest.approx(5 / 6)  # right-continuous: value just after t
    assert km.at(2.5) == pytest.approx(2 / 3)
    assert km.at(4.0) == pytest.approx(4 / 9)
    assert km.at(10.0) == 0.0
    # S(2) = 2/3 > 0.5, S(3) = 4/9 <= 0.5 -> median 3.
    assert km.median() == 3.0


def test_kaplan_meier_loglog_greenwood_band() -> None:
    # Greenwood sums d / (n (n - d)):
    #   t=1: 1/(6*5) = 1/30
    #   t=3: 1/30 + 1/(5*4) + 1/(3*2) = 2/60 + 3/60 + 10/60 = 1/4
    # log-log: se = sqrt(sum) / |ln S|, band = S ** exp(+-z se).
    km = kaplan_meier(DURATIONS, OBSERVED)
    z = stats.norm.ppf(0.975)
    for i, s, greenwood in [(0, 5 / 6, 1 / 30), (2, 4 / 9, 1 / 4)]:
        se = math.sqrt(greenwood) / abs(math.log(s))
        assert km.lower[i] == pytest.approx(s ** math.exp(z * se), rel=1e-10)
        assert km.upper[i] == pytest.approx(s ** math.exp(-z * se), rel=1e-10)
    assert np.isnan(km.lower[3]) and np.isnan(km.upper[3])  # undefined at S = 0


def test_kaplan_meier_without_censoring_is_one_minus_ecdf() -> None:
    x = np.random.default_rng(3).exponential(2.0, size=40).round(1)  # rounding makes ties
    km = kaplan_meier(x, np.ones(x.size, dtype=bool))
    np.testing.assert_array_equal(km.times, np.unique(x))
    for t in np.linspace(-1, x.max() + 1, 97):
        assert km.at(t) == pytest.approx(1 - np.mean(x <= t), abs=1e-12)


def test_kaplan_meier_all_censored_and_empty() -> None:
    for km in (kaplan_meier([5, 5, 5], [False] * 3), kaplan_meier([], [])):
        assert isinstance(km, Survival)
        assert km.times.size == 0 and km.survival.size == 0
        assert km.at(100.0) == 1.0
        assert km.median() is None


def test_kaplan_meier_rejects_bad_input() -> None:
    with pytest.raises(ValueError):
        kaplan_meier([1, 2], [True])
    with pytest.raises(ValueError):
        kaplan_meier([1, math.nan], [True, True])
    with pytest.raises(ValueError):
        kaplan_meier([-1, 2], [True, True])


def _product_limit_median(durations: np.ndarray, observed: np.ndarray) -> tuple[float | None, float | None,
                                                                                float | None]:
    """The Kaplan-Meier median and its Brookmeyer-Crowley interval written out here: the product limit, Greenwood's
    variance, the log-log band S ** exp(-+z sqrt(V) / ln S) (0 where S = 0), and the first event times where S, the
    band's lower and its upper curve reach 0.5 (None where they do not)."""
    z = stats.norm.ppf(0.975)
    times = np.unique(durations[observed])
    at_risk = np.array([np.sum(durations >= t) for t in times], dtype=float)
    events = np.array([np.sum((durations == t) & observed) for t in times], dtype=float)
    s = np.cumprod(1 - events / at_risk)
    with np.errstate(divide="ignore", invalid="ignore"):
        se = np.sqrt(np.cumsum(events / (at_risk * (at_risk - events)))) / np.abs(np.log(s))
        lower, upper = np.where(s > 0, s ** np.exp(z * se), 0.0), np.where(s > 0, s ** np.exp(-z * se), 0.0)
    first = [np.flatnonzero(c <= 0.5 + 1e-12) for c in (s, lower, upper)]
    median, low, high = (float(times[f[0]]) if f.size else None for f in first)
    return median, low, high


def _censored_sample(rng: np.random.Generator, n: int, scale: float, budget: float) -> tuple[np.ndarray, np.ndarray]:
    """Exponential times on the control tick (0.02 s: ties), censored at the budget."""
    t = np.round(rng.exponential(scale, n) / 0.02) * 0.02
    return np.minimum(t, budget), t <= budget


@pytest.mark.parametrize("seed", range(6))
def test_km_median_interval_equals_an_independent_product_limit(seed: int) -> None:
    rng = np.random.default_rng(seed)
    budget = 60.0
    durations, observed = _censored_sample(rng, int(rng.integers(10, 60)), float(rng.uniform(20, 120)), budget)
    found = observed.tolist()
    summary = summarize(found, [float(t) if f else None for t, f in zip(durations, found, strict=True)], budget, seed=0)
    median, low, high = _product_limit_median(durations, observed)
    assert summary["km_median_time_s"] == pytest.approx(median)
    assert summary["km_median_time_ci"] == [pytest.approx(low), pytest.approx(high)]
    assert low is not None and (median is None or low <= median) and (high is None or median <= high)


def test_km_median_interval_equals_lifelines() -> None:
    lifelines = pytest.importorskip("lifelines")
    from lifelines.utils import median_survival_times

    rng = np.random.default_rng(7)
    for _ in range(5):
        durations, observed = _censored_sample(rng, 40, 50.0, 60.0)
        fit = lifelines.KaplanMeierFitter().fit(durations, observed)
        low, high = median_survival_times(fit.confidence_interval_).to_numpy()[0]
        km = kaplan_meier(durations, observed)
        assert km.median() == pytest.approx(fit.median_survival_time_) if math.isfinite(fit.median_survival_time_) \
            else km.median() is None
        assert [math.inf if t is None else t for t in km.median_interval()] == [pytest.approx(low), pytest.approx(high)]


def test_km_median_interval_at_s_zero_and_never_reached() -> None:
    km = kaplan_meier([1, 2, 3, 4], [True] * 4)  # S reaches 0 at 4: the band is 0 there
    assert km.median() == 2.0 and km.median_interval() == (1.0, 4.0)
    km = kaplan_meier([1, 2, 3, 10, 10, 10, 10], [True, True, True, False, False, False, False])
    assert km.median() is None and km.median_interval() == (1.0, None)


def test_survival_arrays_are_read_only() -> None:
    km = kaplan_meier(DURATIONS, OBSERVED)
    with pytest.raises(ValueError):
        km.survival[0] = 0.0


def test_bootstrap_ci_contains_median_deterministic_and_narrows() -> None:
    rng = np.random.default_rng(0)
    small, large = rng.normal(10, 2, size=15), rng.normal(10, 2, size=1500)
    low, high = bootstrap_ci(small, seed=1)
    assert low <= np.median(small) <= high
    assert bootstrap_ci(small, seed=1) == (low, high)
    assert bootstrap_ci(small, seed=2) != (low, high)
    low_l, high_l = bootstrap_ci(large, seed=1, n_resamples=2000)
    assert high_l - low_l < (high - low) / 3


def test_bootstrap_ci_degenerate_inputs() -> None:
    assert all(math.isnan(v) for v in bootstrap_ci([]))
    assert all(math.isnan(v) for v in bootstrap_ci([4.0]))
    assert bootstrap_ci([3.0, 3.0, 3.0]) == (3.0, 3.0)


def test_logrank_identical_and_separated_groups() -> None:
    t = [1.0, 2.0, 3.0, 4.0, 5.0, 6.0]
    e = [True, True, False, True, True, False]
    same = logrank(t, e, t, e)
    assert isinstance(same, LogRank)
    assert same.statistic == pytest.approx(0.0, abs=1e-12)
    assert same.pvalue == pytest.approx(1.0)
    fast, slow = np.arange(1.0, 21.0), np.arange(101.0, 121.0)
    separated = logrank(fast, np.ones(20, bool), slow, np.ones(20, bool))
    assert separated.pvalue < 0.01


def test_logrank_hand_computed() -> None:
    # A: [1, 3, 4+], B: [2, 4, 5] ('+' = censored). At each event time, with n at
    # risk (nA in A), d events: E_A = nA d / n, V = nA nB d (n - d) / (n^2 (n - 1)).
    #   t=1: n=6, nA=3, d=1 (A): E=3/6=1/2, V=3*3*1*5/(36*5)=1/4
    #   t=2: n=5, nA=2, d=1 (B): E=2/5,     V=2*3*1*4/(25*4)=6/25
    #   t=3: n=4, nA=2, d=1 (A): E=2/4=1/2, V=2*2*1*3/(16*3)=1/4
    #   t=4: n=3, nA=1 (4+ still at risk), d=1 (B): E=1/3, V=1*2*1*2/(9*2)=2/9
    #   t=5: n=1, nA=0, d=1 (B): E=0, V=0
    # O_A=2, E_A=15/30+12/30+15/30+10/30=26/15, O-E=4/15
    # V=225/900+216/900+225/900+200/900=433/450
    # chi2=(4/15)^2/(433/450)=(16/225)*(450/433)=32/433
    result = logrank([1, 3, 4], [True, True, False], [2, 4, 5], [True, True, True])
    assert result.statistic == pytest.approx(32 / 433, rel=1e-12)
    assert result.pvalue == pytest.approx(stats.chi2.sf(32 / 433, df=1), rel=1e-10)


def test_summarize_zero_found_is_json_safe() -> None:
    summary = summarize([False] * 5, [None] * 5, budget_s=30.0, seed=0)
    json.dumps(summary, allow_nan=False)
    assert summary["trials"] == 5 and summary["found"] == 0
    assert summary["success_rate"] == 0.0
    # Wilson score interval at k = 0: [0, z^2 / (n + z^2)] = [0, 3.8415 / 8.8415].
    z2 = stats.norm.ppf(0.975) ** 2
    assert summary["success_rate_ci"] == pytest.approx([0.0, z2 / (5 + z2)], rel=1e-10)
    for key in ("median_time_s_of_found", "median_time_ci_of_found", "mean_time_s_of_found", "mean_time_ci_of_found",
                "km_median_time_s"):
        assert summary[key] is None, key
    assert summary["km_median_time_ci"] == [None, None]  # not reached within the budget
    assert summary["km_times"] == [] and summary["km_survival"] == []


def test_summarize_no_trials_is_json_safe() -> None:
    summary = summarize([], [], budget_s=30.0, seed=0)
    json.dumps(summary, allow_nan=False)
    assert summary["trials"] == 0 and summary["success_rate"] is None
    assert summary["success_rate_ci"] is None and summary["km_median_time_ci"] is None


def test_summarize_all_found_odd_n_km_median_is_plain_median() -> None:
    times = [7.0, 1.5, 3.0, 9.0, 2.0, 3.0, 4.5]
    summary = summarize([True] * 7, times, budget_s=30.0, seed=0)
    assert summary["km_median_time_s"] == summary["median_time_s_of_found"] == float(np.median(times))
    assert summary["success_rate"] == 1.0


def test_summarize_mixed_trials() -> None:
    found = [True, False, True, True, False, True]
    times = [4.0, None, 2.0, 8.0, 12.0, 6.0]  # time_s of unfound trials is ignored
    summary = summarize(found, times, budget_s=10.0, seed=0)
    json.dumps(summary, allow_nan=False)
    assert summary["trials"] == 6 and summary["found"] == 4
    assert summary["median_time_s_of_found"] == 5.0 and summary["mean_time_s_of_found"] == 5.0
    low, high = summary["median_time_ci_of_found"]
    assert 2.0 <= low <= 5.0 <= high <= 8.0
    assert summary["km_times"] == [2.0, 4.0, 6.0, 8.0]
    # S: 5/6, 5/6*4/5=4/6, 4/6*3/4=3/6 -> median 6 (S = 0.5 counts as reached).
    assert summary["km_survival"][:3] == pytest.approx([5 / 6, 4 / 6, 3 / 6])
    assert summary["km_median_time_s"] == 6.0
    assert summary["km_lower"][0] < 5 / 6 < summary["km_upper"][0]
    with pytest.raises(ValueError):
        summarize([True], [None], budget_s=10.0, seed=0)


def test_compare_skips_first_group() -> None:
    groups = {
        "baseline": ([True] * 10, [float(t) for t in range(1, 11)]),
        "same": ([True] * 10, [float(t) for t in range(1, 11)]),
        "slow": ([True] * 10 + [False] * 10, [float(t) for t in range(50, 60)] + [None] * 10),
    }
    result = compare(groups, budget_s=100.0)
    json.dumps(result, allow_nan=False)
    assert list(result) == ["same", "slow"]
    assert result["same"]["pvalue"] == pytest.approx(1.0)
    assert result["slow"]["pvalue"] < 0.01
    assert compare({"only": ([False], [None])}, budget_s=1.0) == {}


def test_compare_no_events_gives_none() -> None:
    groups = {"a": ([False, False], [None, None]), "b": ([False], [None])}
    assert compare(groups, budget_s=5.0) == {"b": {"statistic": None, "pvalue": None}}


# Paired differences. A textbook signed-rank case (scipy's documentation): 15 differences, two negative.
DIFFERENCES = [6, 8, 14, 16, 23, 24, 28, 29, 41, -48, 49, 56, 60, -67, 75]


def _subsets_with_rank_sum_at_most(n: int, w: int) -> int:
    """How many subsets of the ranks 1..n sum to at most w (the exact null distribution of W)."""
    counts = np.zeros(n * (n + 1) // 2 + 1, dtype=np.int64)
    counts[0] = 1
    for r in range(1, n + 1):
        counts[r:] = counts[r:] + counts[:-r].copy()
    return int(counts[: w + 1].sum())


def test_signed_rank_exact_against_hand_count_and_scipy() -> None:
    # Negative differences -48 and -67 have ranks 10 and 14: W- = 24 = min(W+, W-);
    # exact two-sided p = 2 P(W <= 24) over the 2^15 equally likely sign patterns.
    statistic, pvalue = signed_rank(np.array(DIFFERENCES, dtype=float)[:, None])
    assert statistic[0] == 24.0
    assert pvalue[0] == pytest.approx(2 * _subsets_with_rank_sum_at_most(15, 24) / 2**15, rel=1e-12)
    assert pvalue[0] == pytest.approx(stats.wilcoxon(DIFFERENCES).pvalue, rel=1e-12)
    # all five of one sign: the smallest exact two-sided p, 2 / 2^5
    assert signed_rank(np.arange(1.0, 6.0)[:, None])[1][0] == pytest.approx(2 / 32)


def test_signed_rank_vectorised_normal_approximation_and_zero_columns() -> None:
    rng = np.random.default_rng(4)
    d = rng.normal(0.1, 1.0, size=(100, 3))
    d[:, 2] = 0.0
    statistic, pvalue = signed_rank(d)
    for k in range(2):  # above 50 pairs scipy uses the normal approximation
        ref = stats.wilcoxon(d[:, k])
        assert statistic[k] == ref.statistic and pvalue[k] == pytest.approx(ref.pvalue, rel=1e-12)
    assert pvalue[2] == 1.0  # no difference at all
    tied = np.round(rng.normal(0.5, 1.0, size=(12, 1)), 1)  # few pairs with ties: the normal approximation
    assert signed_rank(tied)[1][0] == pytest.approx(stats.wilcoxon(tied[:, 0], method="asymptotic").pvalue)


def test_paired_difference_sees_what_the_spread_between_trials_hides() -> None:
    rng = np.random.default_rng(5)
    start = rng.normal(0.6, 0.1, size=40)  # trial-to-trial spread (the start configuration)
    a, b = start + rng.normal(0, 0.005, 40), start + 0.01 + rng.normal(0, 0.005, 40)
    r = paired_difference(a, b)
    assert isinstance(r, PairedDifference) and r.n == 40
    assert r.mean == pytest.approx(np.mean(a - b))
    assert r.ci_low < r.mean < r.ci_high < 0
    assert r.pvalue < 1e-6 and r.pvalue == pytest.approx(stats.wilcoxon(a - b).pvalue, rel=1e-12)
    assert stats.mannwhitneyu(a, b).pvalue > 0.05  # unpaired, the same data shows nothing
    assert paired_difference(a, b) == r
    assert paired_difference(a, a).pvalue == 1.0
    assert math.isnan(paired_difference([], []).mean)
    with pytest.raises(ValueError):
        paired_difference([1.0, 2.0], [1.0])


def _paired_coverage(n: int, replications: int, seed: int) -> tuple[float, float]:
    """How often the 95 % interval of a mean paired difference holds the true one (-0.01), and how often a
    percentile bootstrap of the same differences does: trials with a shared start, noise on each variant."""
    rng = np.random.default_rng(seed)
    held = np.zeros(2)
    for _ in range(replications):
        start = rng.normal(0.6, 0.1, n)
        a, b = start + rng.normal(0, 0.02, n), start + 0.01 + rng.normal(0, 0.02, n)
        r = paired_difference(a, b)
        low, high = bootstrap_ci(a - b, np.mean, n_resamples=999, seed=1)
        held += [r.ci_low <= -0.01 <= r.ci_high, low <= -0.01 <= high]
    return held[0] / replications, held[1] / replications


@pytest.mark.parametrize("n, replications, slack", [(10, 400, 0.025)] + [
    pytest.param(n, 4000, 0.01, marks=pytest.mark.slow) for n in (10, 30, 100)])
def test_the_paired_interval_covers_95_percent(n: int, replications: int, slack: float) -> None:
    """Measured coverage within ``slack`` of 95 % (over 3 binomial standard errors); at 10 pairs a percentile
    bootstrap falls short of the same bound (it covers about 90 %)."""
    covered, percentile = _paired_coverage(n, replications, seed=n)
    assert abs(covered - 0.95) <= slack
    if n == 10:
        assert percentile < 0.95 - slack


def test_mean_interval_is_students_t() -> None:
    low, high = mean_interval(np.array([1.0, 2.0, 4.0]))
    assert (low + high) / 2 == pytest.approx(7 / 3) and high - low == pytest.approx(
        2 * stats.t.ppf(0.975, 2) * np.std([1.0, 2.0, 4.0], ddof=1) / math.sqrt(3))
    assert all(math.isnan(v) for v in mean_interval([1.0]))


def test_run_summary_pairs_variants_trial_by_trial(small_scenario, tmp_path) -> None:
    """summary.json's paired differences are scipy's on curves.npz, pairing trials by index."""
    from wbloc.cli import main

    path = small_scenario("planar_gmm", steps=30, trials=6)
    text = path.read_text()
    path.write_text(text[:text.index("[report]")] + "[report]\nsteps = [10, 400]\npairs = [[\"single\", \"active\"]]\n")
    out = tmp_path / "run"
    assert main(["run", str(path), "--out", str(out), "--quiet", "--variant", "active", "--variant", "single"]) == 0
    paired = json.loads((out / "summary.json").read_text())["paired"]
    assert paired["steps"] == [10, 30]  # ticks past the end skipped, the last added
    (pair,) = paired["pairs"]
    with np.load(out / "curves.npz") as z:
        d = z["single"] - z["active"]
    for at in pair["at"]:
        col = d[:, at["step"] - 1]
        assert at["n"] == 6 and at["mean_difference"] == pytest.approx(col.mean())
        assert at["pvalue"] == pytest.approx(stats.wilcoxon(col).pvalue)
        interval = stats.ttest_1samp(col, 0.0).confidence_interval(0.95)
        assert at["ci"] == pytest.approx([interval.low, interval.high], rel=1e-12)
    assert paired["interval"] == "Student-t" and "95 % Student-t interval" in (out / "summary.md").read_text()
    assert "single - active" in (out / "summary.md").read_text()


def _km_cell(median: float | None, low: float | None, high: float | None, budget: float) -> str:
    """How a reader sees a median and its interval: two decimals, '>budget' for what is not reached."""
    def at(t: float | None) -> str:
        return f"{t:.2f}" if t is not None else f">{budget:g}"
    return f"{at(median)} [{at(low)}, {at(high)}]"


def test_console_summary_md_and_json_show_the_same_km_medians() -> None:
    """Synthetic censored records through the run's summary, summary.md and console text: each median of time to
    touch and to localize, and its interval, equals the independent product limit in all three."""

    from wbloc.batch import report, summaries
    from wbloc.experiments import SCENARIO_DIR, load_scenario, record_from_dict

    scenario = load_scenario(SCENARIO_DIR / "localization.toml")
    budget = scenario.world.budget_s
    template = json.loads((Path(__file__).parent / "data" / "legacy_localization.jsonl").read_text().splitlines()[0])
    rng = np.random.default_rng(11)
    truth, records = {}, []
    for name, scale in (("random", 90.0), ("links5-7-belief", 30.0)):
        touch, found = _censored_sample(rng, 40, scale, budget)
        localize, localized = _censored_sample(rng, 40, 3 * scale, budget)
        localized &= found
        truth[name] = (_product_limit_median(touch, found), _product_limit_median(np.where(found, localize, budget),
                                                                                   localized))
        for i in range(40):
            belief = {"touches": int(found[i]),
                      "time_localized_s": float(localize[i]) if localized[i] else None, "belief_mass_swept": 0.1}
            records.append(record_from_dict({**template, "variant": name, "trial": i, "found": bool(found[i]),
                                             "time_s": float(touch[i]) if found[i] else None,
                                             **(belief if name.endswith("belief") else {})}, schema=1))
    s = json.loads(json.dumps(summaries.summarize(scenario, records), allow_nan=False))
    md, console = report.markdown(scenario, s), report.text(scenario, "out", records, report.Written(s, [])).splitlines()
    for name, (touch, localize) in truth.items():
        v = s["variants"][name]
        assert [v["km_median_time_s"], *v["km_median_time_ci"]] == pytest.approx(list(touch))
        row = next(line for line in md.splitlines() if line.startswith(f"| {name} | 40 |"))
        assert row.split(" | ")[3] == _km_cell(*touch, budget)
        assert any(line.startswith(name) and _km_cell(*touch, budget) in line for line in console)
        if name.endswith("belief"):
            assert [v["km_time_localized_s_median"], *v["km_time_localized_ci"]] == pytest.approx(list(localize))
            row = next(line for line in md.splitlines() if line.startswith(f"| {name} | {v['localized']}/40 |"))
            assert row.split(" | ")[2] == _km_cell(*localize, budget)
            assert any(f"median {_km_cell(*localize, budget)} s" in line for line in console)
    assert s["variants"]["random"]["median_time_s_of_found"] < s["variants"]["random"]["km_median_time_s"]


def test_the_belief_s_coverage_and_wrong_claims_are_counted_over_localized_trials_with_wilson_intervals() -> None:
    """Synthetic belief records: uniform truth levels (a calibrated belief) on the localized trials, some with
    errors beyond the tolerance, and unlocalized trials whose levels must not count. The summary's coverage
    at each level is the share of localized trials at or below it, with scipy's Wilson interval; the
    calibration figure draws it."""
    from scipy.stats import binomtest

    from wbloc.batch import figures, summaries
    from wbloc.experiments import SCENARIO_DIR, load_scenario, record_from_dict

    scenario = load_scenario(SCENARIO_DIR / "localization.toml")
    template = json.loads((Path(__file__).parent / "data" / "legacy_localization.jsonl").read_text().splitlines()[0])
    rng = np.random.default_rng(5)
    levels, errors = rng.uniform(size=60), rng.uniform(0, 0.008, size=60)
    records = [record_from_dict({**template, "variant": "links5-7-belief", "trial": i, "found": True, "time_s": 1.0,
                                 "touches": 3, "belief_mass_swept": 0.1, "truth_level": float(levels[i]),
                                 "estimate_error_m": float(errors[i]), "effective_samples": 100.0 + i,
                                 "time_localized_s": 5.0 if i < 50 else None}, schema=1) for i in range(60)]
    v = summaries.summarize(scenario, records)["variants"]["links5-7-belief"]
    claimed = levels[:50]
    for level, share in v["coverage"].items():
        k = int(np.count_nonzero(claimed <= float(level)))
        ci = binomtest(k, 50).proportion_ci(0.95, method="wilson")
        assert (share["count"], share["of"]) == (k, 50) and share["ci"] == pytest.approx([ci.low, ci.high])
    wrong = int(np.count_nonzero(errors[:50] > scenario.belief.tolerance_m))
    assert v["wrong_localizations"]["count"] == wrong and v["wrong_localizations"]["of"] == 50
    assert v["effective_samples_median"] == pytest.approx(np.median(100.0 + np.arange(50)))
    fig = figures.belief_calibration(records, ["links5-7-belief"])
    curve = fig.axes[0].lines[1].get_ydata()
    for k in (20, 50, 80):
        assert curve[k] == pytest.approx(np.mean(claimed <= k / 100))
