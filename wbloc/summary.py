"""Per-variant statistics of a batch, as written to summary.json."""

from __future__ import annotations

import numpy as np

from wbloc.scenario import Scenario


def coverage_summary(scenario: Scenario, records: list[dict]) -> dict:
    """Mean, std and median of the final ergodic metric (eq. 20 / its start value) per variant."""
    out: dict = {"scenario": scenario.name, "kind": scenario.kind, "steps": scenario.run.steps,
                 "metric": "ergodicity = eq. 20 divided by its value before any coverage", "variants": {}}
    for v in scenario.variants:
        rows = [r for r in records if r["variant"] == v.name]
        vals = np.array([r["ergodic_final"] for r in rows if "error" not in r])
        out["variants"][v.name] = {
            "trials": len(vals),
            "failed": sum("error" in r for r in rows),
            "ergodic_final_mean": float(vals.mean()) if len(vals) else None,
            "ergodic_final_std": float(vals.std()) if len(vals) else None,
            "ergodic_final_median": float(np.median(vals)) if len(vals) else None,
        }
    return out
