"""Records of a few short trials of every kind, as JSON lines on stdout: run by tests/test_portable.py in
processes whose CPU kernels differ (README: "Same seed, same record")."""

from __future__ import annotations

import json
from dataclasses import replace
from typing import Any

from wbloc import load_scenario, run_trial
from wbloc.experiments import SCENARIO_DIR


def records() -> list[dict[str, Any]]:
    """Planar (an image and a Gaussian mixture target) and cube coverage (60 ticks), the default scenario's
    localization trials (a belief's for 10 s), and one among the table's clutter."""
    out = []
    for name, variants, trials in [("planar_x", ("active",), (0,)), ("planar_gmm", ("single",), (0,)),
                                   ("cube_kinematic", ("links5-7", "ee"), (0,)),
                                   ("localization", ("links5-7", "ee", "links5-7-belief"), (0, 1)),
                                   ("table", ("links5-7",), (0,))]:
        s = load_scenario(SCENARIO_DIR / f"{name}.toml")
        if s.kind == "localization":
            s = replace(s, world=replace(s.world, budget_s=10.0))
        else:
            s = replace(s, run=replace(s.run, steps=60))
        out += [run_trial(s, v, t).to_dict() for v in variants for t in trials]
    return out


if __name__ == "__main__":
    for r in records():
        print(json.dumps(r))
