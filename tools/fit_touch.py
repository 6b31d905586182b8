"""Fit the belief's touch likelihood on the manifold (``[belief] touch_model = "manifold"``) to simulated touches.

Runs a belief variant's trials on a root seed no reported figure uses, and at every touch on the ball
compares the simulator's ball centre c (for fitting only) with what the robot sensed at the configuration
q it measured: the ball's distance off the contact manifold, d_q(c) - r (the robot's model and distance
grids), and the distance of c from the centre the isolated contact implies, |c - (p + r n)|. Prints, for
first touches and probes apart, the maximum-likelihood Student-t of the first (offset, scale, degrees of
freedom) and the bivariate t plus uniform outlier (within MANIFOLD_REACH_M, 40 cm) of the second, as the
scenario takes them.

With a hidden ``[object]`` (``wbloc.sensing.pose``) the two are taken at the object's true pose: the least
signed distance from the object to the robot's surface samples about the isolated point, and how far the
sample that has it lies from that point (its outlier uniform within PATCH_M); every touch that is new
evidence counts, and the scenarios given are pooled.

    python tools/fit_touch.py --seed 1 --trials 40 [--workers 2] [--set KEY=VALUE ...]
    python tools/fit_touch.py --scenario wbloc/scenarios/table.toml --scenario wbloc/scenarios/shelf.toml \
        --seed 1 --trials 16
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from wbloc.experiments import SCENARIO_DIR, builders  # noqa: E402
from wbloc.experiments.localization import LocalizationTrial, explore  # noqa: E402
from wbloc.experiments.scenario import load_scenario  # noqa: E402
from wbloc.portable import distance  # noqa: E402
from wbloc.robots.panda import N_LINKS  # noqa: E402
from wbloc.sensing.belief import robot_distance  # noqa: E402
from wbloc.sensing.manifold import MANIFOLD_REACH_M  # noqa: E402
from wbloc.sensing.pose import NEAR_M, PATCH_M, touch_contact  # noqa: E402
from wbloc.shapes import packed  # noqa: E402


def _touches(args: tuple[str, str, dict, int]) -> list[dict]:
    scenario_path, variant, values, trial = args
    scenario = load_scenario(scenario_path).with_values(values)
    rows: list[dict] = []
    with LocalizationTrial(scenario, variant, trial) as t:
        tracker, model, d = t.search.tracker, t.model, builders.link_distances(t.model)
        if tracker is None:
            raise SystemExit(f"variant {variant!r} keeps no belief")
        on_touch = tracker.on_touch
        if t.solid is not None:
            return _pose_touches(t, trial)
        r = scenario.ball.radius

        def seen(touch, q):  # the truth beside what the robot sensed, then the tracker as usual
            states = model.link_states(q, list(range(1, N_LINKS + 1)), np.zeros((N_LINKS, 3)))
            off = robot_distance(t.centre[None], states.rotation, states.origin, d.values, d.offset, d.shape,
                                 d.lower, d.spacing, d.reach)[0] - r
            rows.append({"trial": trial, "first": not tracker.touches, "off": float(off),
                         "along": float(np.linalg.norm(touch.point + r * touch.normal - t.centre))})
            return on_touch(touch, q)

        tracker.on_touch = seen
        explore(t.search, t.policy)
    return rows


def _pose_touches(t: LocalizationTrial, trial: int) -> list[dict]:
    """Explore a trial with a belief over the object's pose, keeping at each new touch its least distance and
    where, at the true pose."""
    tracker, rows = t.search.tracker, []
    belief, on_touch = tracker.belief, tracker.on_touch
    kinds, sizes, rotations, positions, field = packed([t.solid])
    kind, size, rotation, position = kinds[0], sizes[0], rotations[0], positions[0]

    def seen(touch, q):
        held = len(belief.evidence)
        out = on_touch(touch, q)
        if len(belief.evidence) > held:
            patch = belief._patches[-1]
            gap, at = touch_contact(kind, size, field, rotation, position, patch, 0, len(patch), belief.outer + NEAR_M)
            if at >= 0:
                rows.append({"trial": trial, "first": held == 0, "off": float(gap),
                             "along": distance(patch[at], touch.point)})
        return out

    tracker.on_touch = seen
    explore(t.search, t.policy)
    return rows


def fit_off(off: np.ndarray) -> tuple[float, float, float]:
    """Student's t (offset, scale, degrees of freedom) by maximum likelihood."""
    from scipy import stats

    dof, offset, scale = stats.t.fit(off)
    return float(offset), float(scale), float(dof)


def fit_along(distance: np.ndarray, reach: float = MANIFOLD_REACH_M) -> tuple[float, float, float]:
    """The bivariate t (scale, degrees of freedom) with a uniform outlier over a disc of ``reach``, by
    maximum likelihood: (scale, dof, outlier)."""
    from scipy import optimize

    def nll(p: np.ndarray) -> float:
        s, nu, eps = math.exp(p[0]), math.exp(p[1]), 1.0 / (1.0 + math.exp(-p[2]))
        h = np.exp(-0.5 * (nu + 2) * np.log1p((distance / s) ** 2 / nu)) / (2 * math.pi * s * s)
        outlier = np.where(distance <= reach, eps / (math.pi * reach**2), 0.0)
        return -float(np.sum(np.log((1 - eps) * h + outlier)))

    r = optimize.minimize(nll, [math.log(0.005), 0.0, -2.0], method="Nelder-Mead",
                          options={"maxiter": 4000, "xatol": 1e-6, "fatol": 1e-8})
    return math.exp(r.x[0]), math.exp(r.x[1]), 1.0 / (1.0 + math.exp(-r.x[2]))


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--scenario", action="append", help="repeatable: their touches pooled (default: the built-in "
                   "localization.toml)")
    p.add_argument("--variant", default="links5-7-belief")
    p.add_argument("--seed", type=int, default=1, help="root seed (no reported figure uses 1)")
    p.add_argument("--trials", type=int, default=40)
    p.add_argument("--workers", type=int, default=2)
    p.add_argument("--set", action="append", default=[], metavar="KEY=VALUE", help="as wbloc run's (JSON values)")
    p.add_argument("--out", type=Path, help="also write the touches here (JSON lines)")
    args = p.parse_args(argv)
    values = {"run.seed": args.seed}
    for item in args.set:
        key, _, text = item.partition("=")
        try:
            values[key] = json.loads(text)
        except json.JSONDecodeError:
            values[key] = text
    scenarios = args.scenario or [str(SCENARIO_DIR / "localization.toml")]
    pose = any(load_scenario(path).object is not None for path in scenarios)
    jobs = [(path, args.variant, values, k) for path in scenarios for k in range(args.trials)]
    with ProcessPoolExecutor(args.workers) as pool:
        rows = [row for part in pool.map(_touches, jobs) for row in part]
    if args.out:
        args.out.write_text("".join(json.dumps(r) + "\n" for r in rows))
    print("| touches | n | off the manifold: offset, scale, dof | along it: scale, dof, outlier |\n|---|---|---|---|")
    for label, first in (("first touches", True), ("probes", False), ("all", None)):
        sel = [r for r in rows if first is None or r["first"] == first]
        offset, scale, dof = fit_off(np.array([r["off"] for r in sel]))
        s, nu, eps = fit_along(np.array([r["along"] for r in sel]), PATCH_M if pose else MANIFOLD_REACH_M)
        print(f"| {label} | {len(sel)} | {1000 * offset:.2f} mm, {1000 * scale:.2f} mm, {dof:.2f} "
              f"| {1000 * s:.2f} mm, {nu:.2f}, {eps:.3f} |")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
