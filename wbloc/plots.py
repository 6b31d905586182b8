"""Figures of a batch: metric curves (paper Figs. 5-6) and planar trajectories (Fig. 4)."""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from wbloc import rigs  # noqa: E402
from wbloc.scenario import Scenario  # noqa: E402

plt.rcParams.update({"figure.dpi": 150, "savefig.bbox": "tight", "font.size": 9, "axes.grid": True,
                     "grid.alpha": 0.3})


def _save(fig: plt.Figure, stem: Path) -> list[Path]:
    paths = [stem.with_suffix(".png"), stem.with_suffix(".pdf")]
    for p in paths:
        fig.savefig(p)
    plt.close(fig)
    return paths


def metric_curves(curves: dict[str, np.ndarray], variants: list[str], dt: float, stem: Path,
                  title: str) -> list[Path]:
    """Mean +- std of the ergodic metric against the tick, one band per variant."""
    fig, ax = plt.subplots(figsize=(4.5, 3.2))
    for name in variants:
        if name not in curves:
            continue
        c = curves[name]  # localization trials end early: NaN past their end
        mean, std = np.nanmean(c, axis=0), np.nanstd(c, axis=0)
        steps = np.arange(1, c.shape[1] + 1)
        ax.plot(steps, mean, label=f"{name} (n={len(c)})", lw=1.4)
        ax.fill_between(steps, mean - std, mean + std, alpha=0.2)
    ax.set_xlabel(f"timestep (dt = {dt:g} s)")
    ax.set_ylabel("normalised ergodic metric")
    ax.set_ylim(bottom=0)
    ax.set_title(title)
    ax.legend(frameon=False)
    return _save(fig, stem)


def planar_trajectories(scenario: Scenario, target: np.ndarray, paths: dict[str, np.ndarray], stem: Path,
                        snapshots: int = 8) -> list[Path]:
    """Agent trajectories over the target, the arm drawn at equally spaced ticks (red -> blue)."""
    names = [v.name for v in scenario.variants if v.name in paths]
    fig, axes = plt.subplots(1, len(names), figsize=(3.2 * len(names), 3.3), squeeze=False)
    grid = scenario.grid.grid()
    extent = (grid.lower[0], grid.upper[0], grid.lower[1], grid.upper[1])
    robot = rigs.make_robot(scenario.robot)
    for ax, name in zip(axes[0], names):
        agents = rigs.make_agents(robot, scenario.variant(name), scenario.run.seed)
        q_path = paths[name]
        xs = np.stack([agents.world_positions(robot.link_states(q, agents.links, agents.coms)) for q in q_path])
        ax.imshow(target.T, origin="lower", extent=extent, cmap="Greys")
        colours = plt.cm.viridis(np.linspace(0, 1, xs.shape[1]))
        for i in range(xs.shape[1]):
            ax.plot(xs[:, i, 0], xs[:, i, 1], lw=1.2 if xs.shape[1] == 1 else 0.5, color=colours[i], alpha=0.8)
        for k, idx in enumerate(np.linspace(0, len(q_path) - 1, snapshots).astype(int)):
            _, joints = robot.joints(q_path[idx])
            ax.plot(joints[:, 0], joints[:, 1], "--", lw=0.8,
                    color=plt.cm.coolwarm(1 - k / max(1, snapshots - 1)))
        ax.set_xlim(extent[:2])
        ax.set_ylim(extent[2:])
        ax.set_aspect("equal")
        ax.grid(False)
        ax.set_title(name)
    return _save(fig, stem)


def survival(summary: dict, stem: Path) -> list[Path]:
    """Kaplan-Meier curves of time-to-touch (unfound trials censored at the budget), 95 % bands."""
    fig, ax = plt.subplots(figsize=(4.5, 3.2))
    budget = summary["budget_s"]
    for name, v in summary["variants"].items():
        t = np.concatenate([[0.0], v["km_times"], [budget]])
        s = np.concatenate([[1.0], v["km_survival"], [v["km_survival"][-1] if v["km_survival"] else 1.0]])
        (line,) = ax.step(t, s, where="post", label=f"{name} ({v['found']}/{v['trials']} found)")
        if v["km_times"]:
            lo = np.array([np.nan if x is None else x for x in v["km_lower"]], dtype=float)
            hi = np.array([np.nan if x is None else x for x in v["km_upper"]], dtype=float)
            ax.fill_between(v["km_times"], lo, hi, step="post", alpha=0.15, color=line.get_color())
    ax.set_xlabel("robot time [s]")
    ax.set_ylabel("P(ball not yet touched)")
    ax.set_xlim(0, budget)
    ax.set_ylim(0, 1.02)
    ax.set_title(f"{summary['scenario']}: time to touch ({summary['detector']} detector)")
    ax.legend(frameon=False)
    return _save(fig, stem)


def touch_times(records: list[dict], variants: list[str], budget: float, stem: Path) -> list[Path]:
    """Distribution of time-to-touch over found trials, one box and strip per variant."""
    fig, ax = plt.subplots(figsize=(4.5, 3.2))
    data = [[r["time_s"] for r in records if r["variant"] == v and r.get("found")] for v in variants]
    ax.boxplot([d if d else [np.nan] for d in data], showfliers=False)
    ax.set_xticks(range(1, len(variants) + 1), variants)
    rng = np.random.default_rng(0)
    for k, d in enumerate(data, start=1):
        ax.scatter(k + rng.uniform(-0.15, 0.15, len(d)), d, s=6, alpha=0.5)
    ax.set_ylabel("time to touch [s]")
    ax.set_yscale("log")
    ax.set_title(f"found trials (budget {budget:g} s)")
    return _save(fig, stem)
