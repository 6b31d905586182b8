"""What a batch leaves for people: summary.json, figures, and a short text summary."""

from __future__ import annotations

import json
from pathlib import Path

from wbloc import plots
from wbloc.batch import Results
from wbloc.scenario import Scenario
from wbloc.summary import coverage_summary


def summary(scenario: Scenario, records: list[dict]) -> dict:
    return coverage_summary(scenario, records)


def figures(scenario: Scenario, out: Path, records: list[dict]) -> list[Path]:
    """Every figure the run supports, as PNG and PDF in ``out``."""
    curves = Results(out).gather_curves(scenario)
    names = [v.name for v in scenario.variants]
    paths = plots.metric_curves(curves, names, scenario.run.dt, out / "ergodicity",
                                f"{scenario.name}: coverage ({scenario.run.steps} steps)")
    trajectories = {n: curves[f"path/{n}"] for n in names if f"path/{n}" in curves}
    if scenario.kind == "planar" and trajectories:
        paths += plots.planar_trajectories(scenario, scenario.target_density(), trajectories, out / "trajectories")
    return paths


def write(scenario: Scenario, out: Path, records: list[dict]) -> None:
    (out / "summary.json").write_text(json.dumps(summary(scenario, records), indent=1, allow_nan=False) + "\n")
    figures(scenario, out, records)


def text(scenario: Scenario, out: Path, records: list[dict]) -> str:
    s = summary(scenario, records)
    lines = [f"{scenario.name}: {len(records)} records in {out}/trials.jsonl",
             f"{'variant':<20} {'trials':>6} {'ergodic metric at step ' + str(scenario.run.steps):>32}"]
    for name, v in s["variants"].items():
        if v["ergodic_final_mean"] is None:
            lines.append(f"{name:<20} {v['trials']:>6} {'-':>32}")
            continue
        lines.append(f"{name:<20} {v['trials']:>6} {v['ergodic_final_mean']:>23.4f} +- {v['ergodic_final_std']:.4f}")
    lines.append(f"figures: {out}/ergodicity.png" + (f", {out}/trajectories.png" if scenario.kind == "planar" else ""))
    return "\n".join(lines)
