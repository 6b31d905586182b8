"""The report of a run, for people: summary.json, summary.md, curves.npz, the figures, the console table."""

from __future__ import annotations

import json
from pathlib import Path
from typing import NamedTuple

import numpy as np
from matplotlib.figure import Figure

from wbloc.batch import figures
from wbloc.batch.rundir import RunDir
from wbloc.batch.summaries import summarize
from wbloc.experiments import builders
from wbloc.experiments.records import Record
from wbloc.experiments.scenario import Scenario
from wbloc.robots import Panda


def make_figures(scenario: Scenario, records: list[Record], s: dict,
                 curves: dict[str, np.ndarray]) -> dict[str, Figure]:
    """Every figure the run supports, by file stem; ``s`` is the summary."""
    names = [v.name for v in scenario.variants]
    out: dict[str, Figure] = {}
    if scenario.kind == "localization":
        out["survival"] = figures.survival(s)
        out["touch_times"] = figures.touch_times(records, names, scenario.world.budget_s)
        if any(f"residual/{n}" in curves for n in names):
            out["residuals"] = figures.residuals(curves, records, names, scenario.detector.threshold_values())
        if any(getattr(r, "q_detection", None) is not None for r in records):
            out["contact_points"] = figures.contact_points(
                records, Panda(scenario.robot.base, dynamics=scenario.robot.dynamics))
        if scenario.obstacles or scenario.object is not None:
            out["scene"] = figures.scene_views(scenario, records)
        if any(f"predicted/{n}" in curves for n in names):
            out["predicted_touch"] = figures.predicted_touch(curves, s, names, scenario.run.dt)
        believed = [n for n in names if f"belief_cells/{n}" in curves and scenario.variant(n).target == "belief"]
        if believed:
            trial0 = next((r for r in records if r.variant == believed[0] and r.trial == 0), None)
            out["belief"] = figures.belief_slices(curves, believed[0], trial0)
            if f"belief_history/{believed[0]}" in curves:
                out["belief_touches"] = figures.belief_touches(curves, believed[0], scenario.belief.tolerance_m)
            if any(getattr(r, "truth_level", None) is not None for r in records):
                out["belief_calibration"] = figures.belief_calibration(records, believed)
        title = f"{scenario.name}: coverage until the touch" + (
            " (belief variants: until localized)" if any(v.target == "belief" for v in scenario.variants) else "")
    else:
        title = f"{scenario.name}: coverage ({scenario.run.steps} steps)"
    out["ergodicity"] = figures.metric_curves(curves, names, scenario.run.dt, title, s.get("paired"))
    trajectories = {n: curves[f"path/{n}"] for n in names if f"path/{n}" in curves}
    if scenario.kind == "planar" and trajectories:
        out["trajectories"] = figures.planar_trajectories(scenario, scenario.target_density(), trajectories)
    if scenario.kind != "localization":
        out["paper"] = figures.paper_figure([paper_panel(scenario, curves)])
    return out


def paper_panel(scenario: Scenario, curves: dict[str, np.ndarray]) -> figures.PaperPanel:
    """The run as a panel of the paper's Figs. 5-6: the report's figure variants (default all), the
    target in the corner for a planar run."""
    names = list(scenario.report.figure) or [v.name for v in scenario.variants]
    target = scenario.target_density() if scenario.kind == "planar" else None
    return figures.PaperPanel(scenario.name, curves, names, target)


def agents_picture(scenario: Scenario, trajectories: dict[str, np.ndarray]) -> Figure:
    """Fig. 1: the agents of the variant with the most agent-carrying links, at trial 0's start."""
    variant = max((scenario.variant(n) for n in trajectories), key=lambda v: (len(v.links), v.agents))
    panda = Panda(base_position=scenario.robot.base)
    agents = builders.make_agents(panda, variant, scenario.run.seed)
    points = {b.link: b.points for b in agents.bodies if b.name != "ee"}
    box = scenario.target_box()
    return figures.agents_figure(panda, trajectories[variant.name][0], points, (box.lower, box.upper))


def _ci(v: list[float] | None, digits: int = 2) -> str:
    return f"[{v[0]:.{digits}f}, {v[1]:.{digits}f}]" if v else "-"


def _num(v: float | None, digits: int = 2) -> str:
    return f"{v:.{digits}f}" if v is not None else "-"


def km_median(median: float | None, ci: list[float | None] | None, budget: float, digits: int = 2) -> str:
    """A Kaplan-Meier median and its interval, e.g. ``33.30 [19.60, 56.50]``; a median or an end not
    reached within the budget reads ``>budget``."""
    def at(t: float | None) -> str:
        return f"{t:.{digits}f}" if t is not None else f">{budget:g}"
    return f"{at(median)} [{at(ci[0])}, {at(ci[1])}]" if ci else "-"


def _runs(runs: list[list[int]]) -> str:
    return ", ".join(f"{a}-{b}" if a != b else f"{a}" for a, b in runs) or "-"


def _paired_markdown(paired: dict) -> list[str]:
    """The paired comparisons of summary.json as a table: one row per pair, one column per step."""
    level = paired["significance"]
    head = " | ".join(f"step {k}" for k in paired["steps"])
    rows = []
    for pair in paired["pairs"]:
        cells = []
        for at in pair["at"]:
            if at["mean_difference"] is None:
                cells.append("-")
                continue
            star = " **" if at["pvalue"] is not None and at["pvalue"] < level else ""
            cells.append(f"{at['mean_difference']:+.4f} {_ci(at['ci'], 4)} p={at['pvalue']:.2g}{star}")
        rows.append(f"| {pair['a']} - {pair['b']} | {pair['n']} | {' | '.join(cells)} | {_runs(pair['a_lower'])} | "
                    f"{_runs(pair['b_lower'])} |")
    return ["", "## Paired differences a - b (each trial: the same start for every variant)", "",
            f"Mean difference of the metric over the paired trials, 95 % {paired['interval']} interval, and the",
            f"two-sided Wilcoxon signed-rank p-value (** p < {level:g}). Negative: a covers better. The last two",
            f"columns list the ticks where a, or b, is lower with p < {level:g}.", "",
            f"| a - b | pairs | {head} | a lower at ticks | b lower at ticks |",
            "|---|---|" + "---|" * len(paired["steps"]) + "---|---|", *rows]


def markdown(scenario: Scenario, s: dict) -> str:
    """summary.md: the statistics table of summary.json."""
    if scenario.kind != "localization":
        rows = [f"| {n} | {v['trials']} | {_num(v['ergodic_final_mean'], 4)} | {_num(v['ergodic_final_std'], 4)} |"
                for n, v in s["variants"].items()]
        paired = _paired_markdown(s["paired"]) if "paired" in s else []
        return "\n".join([f"# {scenario.name}: ergodic metric after {s['steps']} steps", "",
                          "| variant | trials | mean | std |", "|---|---|---|---|", *rows, *paired, ""])
    lr = s["logrank_vs_first"]
    first, budget = next(iter(s["variants"])), s["budget_s"]
    rows = []
    for n, v in s["variants"].items():
        p = lr.get(n, {}).get("pvalue")
        rows.append(f"| {n} | {v['trials']} | {_num(v['success_rate'])} {_ci(v['success_rate_ci'])} | "
                    f"{km_median(v['km_median_time_s'], v['km_median_time_ci'], budget)} | "
                    f"{_num(v['median_time_s_of_found'])} {_ci(v['median_time_ci_of_found'])} | "
                    f"{_num(v['mean_time_s_of_found'])} {_ci(v['mean_time_ci_of_found'])} | "
                    f"{'-' if n == first else _num(p, 4) if p is not None else '-'} |")
    return "\n".join([
        f"# {scenario.name}: time to touch ({s['detector']} detector, budget {budget:g} s)", "",
        "Times in seconds of robot time; 95 % intervals in brackets. Median: the Kaplan-Meier median, unfound",
        f"trials censored at the budget; its interval: {s['intervals']['km_median']} (>{budget:g}: not",
        "reached within the budget). Median and mean of found: over found trials only (low when trials go",
        "unfound), percentile bootstrap intervals. Success: Wilson interval. The log-rank test against",
        f"`{first}` censors as the Kaplan-Meier median does.", "",
        "| variant | trials | success | median | median of found | mean of found | log-rank p |",
        "|---|---|---|---|---|---|---|", *rows, "", *_sensing_markdown(s), *_belief_markdown(s)])


def _belief_markdown(s: dict) -> list[str]:
    """Localizing with the belief, per variant that keeps one: how often and how fast to the tolerance,
    touches, the estimate's error, and the calibration of the 95 % credible region."""
    rows = []
    for n, v in s["variants"].items():
        if "localized" not in v:
            continue
        rows.append(f"| {n} | {v['localized']}/{v['trials']} | "
                    f"{km_median(v['km_time_localized_s_median'], v['km_time_localized_ci'], s['budget_s'])} | "
                    f"{_num(v['time_localized_s_median_of_localized'])} {_ci(v['time_localized_ci_of_localized'])} | "
                    f"{_num(v['touches_median'], 1)} | {_num(v['first_touch_to_localized_s_median'])} | "
                    f"{_mm(v['estimate_error_m_median'])} / {_mm(v['estimate_error_m_p90'])} | "
                    f"{_num(v['calibration'])} ({v['calibration_trials']}) | {_num(v['belief_mass_swept_median'])} |")
    if not rows:
        return []
    return [f"## Localized: the belief over the ball's centre, to {_mm(s['belief_tolerance_m'])} mm", "",
            "Localized: the robot's claim, its 95 % credible radius reached the belief's tolerance within the budget; time to it [s]: the "
            "Kaplan-Meier median, the rest censored at the budget, with its interval as above, and the median "
            "over localized trials with its bootstrap interval; touches per trial (median) and the time from the "
            "first touch to localized (median over localized trials); the estimate's error [mm], median / "
            "90th percentile; calibration: the fraction of trials whose true centre lies in the final 95 % "
            "region (of how many); the prior mass free space removed before the first touch (median).", "",
            "| variant | localized | median | median of localized | touches | after first touch [s] | error | "
            "calibration | swept before touch |", "|---|---|---|---|---|---|---|---|---|", *rows, "",
            *_coverage_markdown(s)]


def _share(share: dict) -> str:
    """A share of trials as 'rate [low, high] (k/n)'."""
    if share["rate"] is None:
        return "-"
    low, high = share["ci"]
    return f"{100 * share['rate']:.0f} % [{100 * low:.0f}, {100 * high:.0f}] ({share['count']}/{share['of']})"


def _coverage_markdown(s: dict) -> list[str]:
    """Over the localized trials: the coverage of the belief's credible regions and the wrong claims."""
    believed = [(n, v) for n, v in s["variants"].items() if "coverage" in v]
    if not believed:
        return []
    levels = list(believed[0][1]["coverage"])
    return ["Over the localized trials: the share whose true centre lies in the belief's credible ball at each level "
            "(calibrated: the level itself), and the claims whose centre error exceeds the tolerance, with 95 % "
            "Wilson intervals; effective samples: Kish's, of the particles at the claim (median).", "",
            "| variant | " + " | ".join(f"coverage {100 * float(x):g} %" for x in levels) + " | wrong | "
            "effective samples |", "|" + "---|" * (len(levels) + 3),
            *(f"| {n} | " + " | ".join(_share(v["coverage"][x]) for x in levels) + f" | {_share(v['wrong_localizations'])} "
              f"| {_num(v['effective_samples_median'], 0)} |" for n, v in believed), ""]


def _mm(v: float | None) -> str:
    return f"{1000 * v:.1f}" if v is not None else "-"


def _sensing_markdown(s: dict) -> list[str]:
    """What the robot sensed against the simulator's truth, per variant, and the link confusion."""
    rows, confusion = [], []
    for n, v in s["variants"].items():
        fa, fa_upper = v["false_alarms_per_hour"], v.get("false_alarms_per_hour_upper95")
        rows.append(f"| {n} | {_num(v['link_accuracy'])} | {_mm(v['contact_point_error_m_median'])} / "
                    f"{_mm(v['contact_point_error_m_p90'])} | {_mm(v['estimate_error_m_median'])} / "
                    f"{_mm(v['estimate_error_m_p90'])} | {_num(v['within_tolerance_rate'])} | "
                    f"{_mm(v['detection_delay_s_median'])} / {_mm(v['detection_delay_s_p95'])} | "
                    f"{_num(v['force_at_detection_n_median'], 1)} | {_num(v['peak_force_n_median'], 1)} / "
                    f"{_num(v['peak_force_n_p95'], 1)} | {_mm(v.get('stop_distance_m_median'))} / "
                    f"{_mm(v.get('stop_distance_m_p95'))} | {v['false_alarms']} ({_num(fa, 1)}/h, "
                    f"<= {_num(fa_upper, 1)}) | {v['environment_detections']} | {v['misclassified']} |")
        for true, estimated in sorted(v["link_confusion"].items()):
            confusion.append(f"| {n} | {true} | " + ", ".join(f"{k} x{c}" for k, c in sorted(estimated.items())) + " |")
    return [f"## What the robot sensed ({s.get('sensing', '-')} sensing), against the simulator", "",
            "Link: attribution accuracy; errors in mm, median / 90th percentile; delay in ms after the first "
            "real contact, median / 95th percentile; force on the ball [N] at detection (median), and its peak "
            "over the contact, through the stop (median / 95th percentile); within: the fraction of trials whose "
            "estimate of the centre (the first touch's, or the belief's mean) lies within the ball's tolerance of "
            "the truth, scored by the simulator; stop: how far the touched point moved after the detection [mm], "
            "median / 95th percentile; false alarms: count (per hour of motion, <= its 95 % Poisson upper bound).",
            "",
            f"| variant | link | contact point | ball centre | within {_mm(s['tolerance_m'])} mm | delay | force | "
            "peak force | stop | false alarms | environment | misclassified |",
            "|---|---|---|---|---|---|---|---|---|---|---|---|", *rows, "",
            "| variant | true link | estimated |", "|---|---|---|", *confusion, ""]


class Written(NamedTuple):
    """What :func:`write` wrote: the summary, and the figures' file names (PNG and PDF) in order."""

    summary: dict
    figures: list[str]


def write(scenario: Scenario, rundir: RunDir, records: list[Record]) -> Written:
    """summary.json, summary.md, curves.npz and the figures into ``rundir``."""
    curves = rundir.gather_curves(scenario)
    s = summarize(scenario, records, curves)
    rundir.write_text("summary.json", json.dumps(s, indent=1, allow_nan=False) + "\n")
    rundir.write_text("summary.md", markdown(scenario, s))
    written = []
    for stem, fig in make_figures(scenario, records, s, curves).items():
        written += figures.save(fig, rundir.open_binary, stem)
    trajectories = {n: curves[f"path/{n}"] for n in (v.name for v in scenario.variants) if f"path/{n}" in curves}
    if scenario.kind != "planar" and trajectories:
        written += figures.save(agents_picture(scenario, trajectories), rundir.open_binary, "agents",
                                formats=("png",))
    return Written(s, written)


def _figures_line(out: str, written: list[str]) -> str:
    """stdout's last line: every figure written (a PNG with its PDF named once) and trial 0's touches."""
    pngs = [n for n in written if n.endswith(".png")]
    both = [n for n in pngs if n[:-len(".png")] + ".pdf" in written]
    named = ", ".join(f"{out}/{n}" for n in pngs)
    touches = sorted(p.name for p in Path(out).glob("touch-*--0.png"))
    line = f"figures: {named}" + (f" ({len(both)} also as .pdf)" if both else "")
    return line + (f"; the touch: {', '.join(f'{out}/{t}' for t in touches)}" if touches else "")


def _name_width(names: list[str], least: int) -> int:
    """The width of the console table's first column: ``least``, or the longest name and a space."""
    return max([least, *(len(n) + 1 for n in names)])


def _localization_text(scenario: Scenario, out: str, s: dict, written: list[str]) -> str:
    w = _name_width(list(s["variants"]), 16)
    lines = [f"{scenario.name}: {scenario.detector.kind} detection, budget {s['budget_s']:g} s, "
             f"records in {out}/trials.jsonl",
             f"{'variant':<{w}} {'found':>9}  {'median s [95 %] (Kaplan-Meier)':<30}  {'links that touched'}"]
    budget = s["budget_s"]
    for name, v in s["variants"].items():
        med = km_median(v["km_median_time_s"], v["km_median_time_ci"], budget)
        links = ", ".join(f"{k} x{n}" for k, n in sorted(v["links"].items(), key=lambda kv: -kv[1]))
        lines.append(f"{name:<{w}} {v['found']:>4}/{v['trials']:<4}  {med:<30}  {links}")
        extra = []
        if v["link_accuracy"] is not None:
            extra.append(f"link right {100 * v['link_accuracy']:.0f} %")
        if v["contact_point_error_m_median"] is not None:
            extra.append(f"contact point error {_mm(v['contact_point_error_m_median'])} mm")
        if v["estimate_error_m_median"] is not None:
            extra.append(f"ball estimate error {_mm(v['estimate_error_m_median'])} mm (medians)")
        if v["detection_delay_s_median"] is not None:
            extra.append(f"delay {_mm(v['detection_delay_s_median'])} ms")
        if v["peak_force_n_median"] is not None:
            extra.append(f"peak force {_num(v['peak_force_n_median'], 1)} N, stop "
                         f"{_mm(v.get('stop_distance_m_median'))} mm (medians)")
        upper = v.get("false_alarms_per_hour_upper95")
        extra.append(f"false alarms {v['false_alarms']}" + (f" (<= {upper:.1f}/h at 95 %)" if upper is not None else "")
                     + f", environment {v['environment_detections']}, misclassified {v['misclassified']}")
        if v["other_collisions"]:
            extra.append("other contacts " + ", ".join(f"{k} x{n}" for k, n in v["other_collisions"].items()))
        lines.append(" " * (w + 1) + "; ".join(extra))
        if "localized" in v and scenario.variant(name).target == "belief":
            after = v["first_touch_to_localized_s_median"]
            lines.append(" " * (w + 1) + f"localized to {1000 * scenario.belief.tolerance_m:g} mm: {v['localized']}/"
                         f"{v['trials']}, median "
                         f"{km_median(v['km_time_localized_s_median'], v['km_time_localized_ci'], budget)} s"
                         f" (Kaplan-Meier), {_num(after)} s from the first touch (median of localized), "
                         f"{_num(v['touches_median'], 0)} touches; "
                         f"truth in the 95 % region {_num(v['calibration'])}; of the localized, wrong "
                         f"{_share(v['wrong_localizations'])}")
    lines.append(_figures_line(out, written))
    return "\n".join(lines)


def text(scenario: Scenario, out: str, records: list[Record], written: Written) -> str:
    """The short human summary printed at the end of a run, from what :func:`write` wrote."""
    s = written.summary
    if scenario.kind == "localization":
        return _localization_text(scenario, out, s, written.figures)
    w = _name_width(list(s["variants"]), 20)
    pairs = s.get("paired", {}).get("pairs", [])
    pw = _name_width([f"{p['a']} - {p['b']} at {p['at'][-1]['step']}" for p in pairs if p["at"]], 31)
    lines = [f"{scenario.name}: {len(records)} records in {out}/trials.jsonl",
             f"{'variant':<{w}} {'trials':>6} {'ergodic metric at step ' + str(scenario.run.steps):>32}"]
    for name, v in s["variants"].items():
        if v["ergodic_final_mean"] is None:
            lines.append(f"{name:<{w}} {v['trials']:>6} {'-':>32}")
            continue
        lines.append(f"{name:<{w}} {v['trials']:>6} {v['ergodic_final_mean']:>23.4f} +- {v['ergodic_final_std']:.4f}")
    for pair in pairs:
        last = pair["at"][-1]
        if last["mean_difference"] is not None:
            lines.append(f"{pair['a'] + ' - ' + pair['b'] + ' at ' + str(last['step']):<{pw}} "
                         f"{last['mean_difference']:>+8.4f} {_ci(last['ci'], 4)} p={last['pvalue']:.2g} "
                         f"(paired, {pair['n']} trials; 95 % {s['paired']['interval']})")
    lines.append(_figures_line(out, written.figures))
    return "\n".join(lines)
