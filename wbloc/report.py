"""What a batch leaves for people: summary.json, figures, and a short text summary."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from wbloc import plots
from wbloc.batch import Results
from wbloc.scenario import Scenario
from wbloc.summary import coverage_summary, localization_summary


def summary(scenario: Scenario, records: list[dict]) -> dict:
    if scenario.kind == "localization":
        return localization_summary(scenario, records)
    return coverage_summary(scenario, records)


def figures(scenario: Scenario, out: Path, records: list[dict], s: dict, curves: dict[str, np.ndarray]) -> list[Path]:
    """Every figure the run supports, as PNG and PDF in ``out``; ``s`` is the summary."""
    names = [v.name for v in scenario.variants]
    paths = []
    if scenario.kind == "localization":
        paths += plots.survival(s, out / "survival")
        paths += plots.touch_times(records, names, scenario.world.budget_s, out / "touch_times")
        title = f"{scenario.name}: coverage until the touch"
    else:
        title = f"{scenario.name}: coverage ({scenario.run.steps} steps)"
    paths += plots.metric_curves(curves, names, scenario.run.dt, out / "ergodicity", title)
    trajectories = {n: curves[f"path/{n}"] for n in names if f"path/{n}" in curves}
    if scenario.kind == "planar" and trajectories:
        paths += plots.planar_trajectories(scenario, scenario.target_density(), trajectories, out / "trajectories")
    if scenario.kind != "planar" and trajectories:
        paths.append(_agents_picture(scenario, trajectories, out / "agents.png"))
    return paths


def _agents_picture(scenario: Scenario, trajectories: dict[str, np.ndarray], path: Path) -> Path:
    """Fig. 1: the agents of the variant with the most agent-carrying links, at trial 0's start."""
    from wbloc import rigs
    from wbloc.render import agents_figure
    from wbloc.robots.panda import Panda

    variant = max((scenario.variant(n) for n in trajectories), key=lambda v: (len(v.links), v.agents))
    with Panda(base_position=scenario.robot.base) as panda:
        agents = rigs.make_agents(panda, variant, scenario.run.seed)
        points = {b.link: b.points for b in agents.bodies if b.name != "ee"}
        box = scenario.target_box()
        return agents_figure(panda, trajectories[variant.name][0], points, path, (box.lower, box.upper))


def _ci(v: list[float] | None, digits: int = 2) -> str:
    return f"[{v[0]:.{digits}f}, {v[1]:.{digits}f}]" if v else "-"


def _num(v: float | None, digits: int = 2) -> str:
    return f"{v:.{digits}f}" if v is not None else "-"


def markdown(scenario: Scenario, s: dict) -> str:
    """summary.md: the statistics table of summary.json."""
    if scenario.kind != "localization":
        rows = [f"| {n} | {v['trials']} | {_num(v['ergodic_final_mean'], 4)} | {_num(v['ergodic_final_std'], 4)} |"
                for n, v in s["variants"].items()]
        return "\n".join([f"# {scenario.name}: ergodic metric after {s['steps']} steps", "",
                          "| variant | trials | mean | std |", "|---|---|---|---|", *rows, ""])
    lr = s["logrank_vs_first"]
    first = next(iter(s["variants"]))
    rows = []
    for n, v in s["variants"].items():
        p = lr.get(n, {}).get("pvalue")
        rows.append(f"| {n} | {v['trials']} | {_num(v['success_rate'])} {_ci(v['success_rate_ci'])} | "
                    f"{_num(v['median_time_s'])} {_ci(v['median_time_ci'])} | "
                    f"{_num(v['mean_time_s'])} {_ci(v['mean_time_ci'])} | {_num(v['km_median_time_s'])} | "
                    f"{'-' if n == first else _num(p, 4) if p is not None else '-'} |")
    return "\n".join([
        f"# {scenario.name}: time to touch ({s['detector']} detector, budget {s['budget_s']:g} s)", "",
        "Times in seconds of robot time; 95 % intervals in brackets (Wilson for the rate, percentile",
        "bootstrap for median and mean over found trials). Kaplan-Meier median and log-rank test",
        f"against `{first}` treat unfound trials as censored at the budget.", "",
        "| variant | trials | success | median | mean | KM median | log-rank p |",
        "|---|---|---|---|---|---|---|", *rows, ""])


def write(scenario: Scenario, out: Path, records: list[dict]) -> dict:
    """summary.json, summary.md, curves.npz and the figures; returns the summary."""
    s = summary(scenario, records)
    (out / "summary.json").write_text(json.dumps(s, indent=1, allow_nan=False) + "\n")
    (out / "summary.md").write_text(markdown(scenario, s))
    figures(scenario, out, records, s, Results(out).gather_curves(scenario))
    return s


def _localization_text(scenario: Scenario, out: Path, s: dict) -> str:
    lines = [f"{scenario.name}: {scenario.detector.kind} detection, budget {s['budget_s']:g} s, "
             f"records in {out}/trials.jsonl",
             f"{'variant':<16} {'found':>9} {'median s':>9} {'mean s':>8}  {'links that touched'}"]
    for name, v in s["variants"].items():
        med = f"{v['median_time_s']:.2f}" if v["median_time_s"] is not None else "-"
        mean = f"{v['mean_time_s']:.2f}" if v["mean_time_s"] is not None else "-"
        links = ", ".join(f"{k} x{n}" for k, n in sorted(v["links"].items(), key=lambda kv: -kv[1]))
        lines.append(f"{name:<16} {v['found']:>4}/{v['trials']:<4} {med:>9} {mean:>8}  {links}")
        extra = []
        if v["estimate_error_m_median"] is not None:
            extra.append(f"ball estimate error {1000 * v['estimate_error_m_median']:.1f} mm (median)")
        extra.append(f"false detections {v['false_detections']}")
        if v["other_collisions"]:
            extra.append("other contacts " + ", ".join(f"{k} x{n}" for k, n in v["other_collisions"].items()))
        lines.append(" " * 17 + "; ".join(extra))
    lines.append(f"figures: {out}/survival.png, {out}/touch_times.png; the touch: {out}/touch-*--0.png")
    return "\n".join(lines)


def text(scenario: Scenario, out: Path, records: list[dict], s: dict) -> str:
    """The short human summary printed at the end of a run; ``s`` is the summary."""
    if scenario.kind == "localization":
        return _localization_text(scenario, out, s)
    lines = [f"{scenario.name}: {len(records)} records in {out}/trials.jsonl",
             f"{'variant':<20} {'trials':>6} {'ergodic metric at step ' + str(scenario.run.steps):>32}"]
    for name, v in s["variants"].items():
        if v["ergodic_final_mean"] is None:
            lines.append(f"{name:<20} {v['trials']:>6} {'-':>32}")
            continue
        lines.append(f"{name:<20} {v['trials']:>6} {v['ergodic_final_mean']:>23.4f} +- {v['ergodic_final_std']:.4f}")
    lines.append(f"figures: {out}/ergodicity.png" + (f", {out}/trajectories.png" if scenario.kind == "planar" else ""))
    return "\n".join(lines)
