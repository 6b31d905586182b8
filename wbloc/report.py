"""What a batch leaves for people: summary.json, figures, and a short text summary."""

from __future__ import annotations

import json
from pathlib import Path

from wbloc import plots
from wbloc.batch import Results
from wbloc.scenario import Scenario
from wbloc.summary import coverage_summary, localization_summary


def summary(scenario: Scenario, records: list[dict]) -> dict:
    if scenario.kind == "localization":
        return localization_summary(scenario, records)
    return coverage_summary(scenario, records)


def figures(scenario: Scenario, out: Path, records: list[dict]) -> list[Path]:
    """Every figure the run supports, as PNG and PDF in ``out``."""
    curves = Results(out).gather_curves(scenario)
    names = [v.name for v in scenario.variants]
    paths = []
    if scenario.kind == "localization":
        s = summary(scenario, records)
        paths += plots.survival(s, out / "survival")
        paths += plots.touch_times(records, names, scenario.world.budget_s, out / "touch_times")
    paths += plots.metric_curves(curves, names, scenario.run.dt, out / "ergodicity",
                                f"{scenario.name}: coverage ({scenario.run.steps} steps)")
    trajectories = {n: curves[f"path/{n}"] for n in names if f"path/{n}" in curves}
    if scenario.kind == "planar" and trajectories:
        paths += plots.planar_trajectories(scenario, scenario.target_density(), trajectories, out / "trajectories")
    return paths


def write(scenario: Scenario, out: Path, records: list[dict]) -> None:
    (out / "summary.json").write_text(json.dumps(summary(scenario, records), indent=1, allow_nan=False) + "\n")
    figures(scenario, out, records)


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


def text(scenario: Scenario, out: Path, records: list[dict]) -> str:
    s = summary(scenario, records)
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
