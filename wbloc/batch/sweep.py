"""A sweep: one coverage scenario over a grid of parameter values, and a paired difference over the grid.

Layout of a sweep directory:
  sweep.json          the sweep: the scenario as data, the parameters and their values
  points/<p>/         one normal run directory per grid point (``wbloc plot``-able, resumable)
  sweep.csv, sweep.md one row per point: its values, each variant's final metric, each paired
                      difference asked for (mean, 95 % CI, Wilcoxon p, pairs)
  map-<a>-<b>-<k>.png the difference a - b at tick k over the grid (and .pdf)

A parameter is any dotted key of the scenario's tables (``field.sigma``, ``control.speed``, or
``variants.<name>.<key>`` for one variant), given as ``KEY=START:STOP:COUNT`` (evenly spaced, both
ends included) or ``KEY=V1,V2,...``. Every point is validated before anything is written.
"""

from __future__ import annotations

import csv
import io
import itertools
import json
import re
import sys
from pathlib import Path
from typing import Any, NamedTuple

import numpy as np

from wbloc.batch import statistics as stats
from wbloc.batch.executors import SCHEDULER_TIMEOUT_S
from wbloc.batch.rundir import RunDir
from wbloc.batch.runner import run_batch
from wbloc.batch.summaries import paired_at
from wbloc.errors import RunDirError, ScenarioError
from wbloc.experiments.scenario import Scenario

SWEEP, POINTS, VERSION = "sweep.json", "points", 1
#: Most grid points a sweep may have.
MAX_POINTS = 400

_INT = re.compile(r"[+-]?\d+")


class Param(NamedTuple):
    """One swept key and its values."""

    key: str
    values: tuple[Any, ...]


class Point(NamedTuple):
    """A grid point: its values (one per parameter), its scenario and its run directory's name."""

    values: tuple[Any, ...]
    scenario: Scenario
    name: str


def _scalar(text: str) -> Any:
    """A value as TOML would read it: integer, number, boolean or (bare) string."""
    text = text.strip()
    if _INT.fullmatch(text):
        return int(text)
    try:
        return float(text)
    except ValueError:
        return {"true": True, "false": False}.get(text, text.strip("\"'"))


def parse_param(text: str) -> Param:
    """``KEY=START:STOP:COUNT`` or ``KEY=V1,V2,...`` (raises ScenarioError naming ``--param``)."""
    key, sep, spec = text.partition("=")
    key = key.strip()
    where = f"--param {text}"
    if not sep or not key or not spec.strip() or not all(part.isidentifier() or "-" in part
                                                         for part in key.split(".")):
        raise ScenarioError("expected KEY=START:STOP:COUNT or KEY=V1,V2,... (KEY a dotted key such as "
                            "field.sigma)", where)
    if ":" in spec:
        parts = spec.split(":")
        if len(parts) != 3 or not _INT.fullmatch(parts[2].strip()) or int(parts[2]) < 1:
            raise ScenarioError("a range is START:STOP:COUNT with an integer COUNT >= 1", where)
        start, stop = (_scalar(p) for p in parts[:2])
        if not all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in (start, stop)):
            raise ScenarioError("START and STOP of a range are numbers", where)
        values = np.linspace(start, stop, int(parts[2]))
        integral = isinstance(start, int) and isinstance(stop, int) and np.all(values == np.round(values))
        return Param(key, tuple(int(v) if integral else float(v) for v in values))
    values = tuple(_scalar(v) for v in spec.split(","))
    if any(v == "" for v in values):
        raise ScenarioError("an empty value in the list", where)
    return Param(key, values)


def _point_name(index: int, params: list[Param], values: tuple[Any, ...]) -> str:
    keys = "_".join(f"{p.key.split('.')[-1]}={v:g}" if isinstance(v, float) else f"{p.key.split('.')[-1]}={v}"
                    for p, v in zip(params, values))
    return f"{index:03d}_" + "".join(ch if ch.isalnum() or ch in "-_.=" else "-" for ch in keys)


def grid_points(scenario: Scenario, params: list[Param]) -> list[Point]:
    """Every combination of the parameters' values as a validated scenario (ScenarioError names the --param)."""
    if scenario.kind == "localization":
        raise ScenarioError("a sweep compares coverage runs (planar or kinematic scenarios)", "SCENARIO")
    keys = [p.key for p in params]
    if len(set(keys)) != len(keys):
        raise ScenarioError(f"{next(k for k in keys if keys.count(k) > 1)} is given twice", "--param")
    combos = list(itertools.product(*(p.values for p in params)))
    if len(combos) > MAX_POINTS:
        raise ScenarioError(f"{len(combos)} grid points is more than {MAX_POINTS}", "--param")
    points = []
    for index, values in enumerate(combos):
        try:
            point = scenario.with_values({p.key: v for p, v in zip(params, values)})
        except ScenarioError as exc:
            shown = ", ".join(f"{p.key}={v}" for p, v in zip(params, values))
            if exc.field in keys:
                raise ScenarioError(f"{exc.detail} (at {shown})", f"--param {exc.field}") from None
            raise ScenarioError(f"{exc} (at {shown})", "--param") from None
        points.append(Point(values, point, _point_name(index, params, values)))
    return points


def check_pairs(scenario: Scenario, pairs: list[tuple[str, str]], steps: list[int]) -> None:
    """The pairs name two different variants of the scenario, the ticks lie within the run."""
    names = [v.name for v in scenario.variants]
    for a, b in pairs:
        for n in (a, b):
            if n not in names:
                raise ScenarioError(f"unknown variant {n!r} (scenario has: {', '.join(names)})", "--pair")
        if a == b:
            raise ScenarioError("a pair compares two different variants", "--pair")
    bad = [k for k in steps if not 1 <= k <= scenario.run.steps]
    if bad:
        raise ScenarioError(f"tick {bad[0]} is outside the run (1 to {scenario.run.steps})", "--step")


def _definition(scenario: Scenario, params: list[Param]) -> dict[str, Any]:
    return {"version": VERSION, "base_dir": str(scenario.base_dir), "scenario": scenario.to_dict(),
            "params": [{"key": p.key, "values": list(p.values)} for p in params]}


def claim(out: Path, scenario: Scenario, params: list[Param], resume: bool) -> None:
    """Make ``out`` the directory of this sweep (a new or empty one), or continue it with ``resume``."""
    stored = out / SWEEP
    definition = _definition(scenario, params)
    if out.exists() and not out.is_dir():
        raise RunDirError(f"--out: {out} exists and is not a directory")
    if stored.is_symlink() or stored.exists():
        if not resume:
            raise RunDirError(f"--out: {out} already holds a sweep (use --resume, or another --out)")
        try:  # a regular file only, never through a link (as every run directory file)
            held = json.loads(RunDir(out).read_bytes(SWEEP))
        except (OSError, ValueError, RecursionError) as exc:
            raise RunDirError(f"--resume: cannot read {stored} ({exc})") from None
        if held != json.loads(json.dumps(definition)):
            raise RunDirError(f"--resume: {out} was made with a different scenario, trials, seed or parameters")
        return
    if out.is_dir() and any(out.iterdir()):
        raise RunDirError(f"--out: {out} holds files but no sweep (give a new directory)")
    out.mkdir(parents=True, exist_ok=True)
    RunDir(out).write_text(SWEEP, json.dumps(definition, indent=1) + "\n")


def run_points(out: Path, points: list[Point], *, workers: int, threads: int, executor: str,
               scheduler: str | None, progress: bool, scheduler_timeout: float = SCHEDULER_TIMEOUT_S) -> int:
    """Run (or finish) every point's batch into out/points/<name>, writing its report; failed trials now."""
    from wbloc.batch import report

    failed = 0
    for i, point in enumerate(points, start=1):
        rundir = RunDir(out / POINTS / point.name)
        jobs = {(v.name, t) for v in point.scenario.variants for t in range(point.scenario.run.trials)}
        if rundir.file("summary.json").is_file() and rundir.stored_scenario() == point.scenario \
                and jobs <= rundir.done():
            continue  # finished and reported by an earlier call
        if progress:
            print(f"point {i}/{len(points)}: {point.name}", file=sys.stderr)
        records, bad = run_batch(point.scenario, rundir.path, workers=workers, resume=True, progress=progress,
                                 threads=threads, executor=executor, scheduler=scheduler,
                                 scheduler_timeout=scheduler_timeout)
        failed += bad
        report.write(point.scenario, rundir, records)
    return failed


class Cell(NamedTuple):
    """The paired difference a - b at tick ``step`` at one grid point."""

    a: str
    b: str
    step: int
    difference: stats.PairedDifference


class Row(NamedTuple):
    """What one grid point measured: each variant's final metrics (trials,), each paired difference."""

    point: Point
    finals: dict[str, np.ndarray]
    cells: list[Cell]


def measure(out: Path, points: list[Point], pairs: list[tuple[str, str]], steps: list[int]) -> list[Row]:
    """One row per point, from its run directory's curves."""
    rows = []
    for point in points:
        curves = RunDir(out / POINTS / point.name).gather_curves(point.scenario)
        finals = {v.name: curves[v.name][:, -1] for v in point.scenario.variants if v.name in curves}
        cells = [Cell(a, b, k, paired_at(curves, a, b, k))
                 for (a, b), k in itertools.product(pairs, steps)]
        rows.append(Row(point, finals, cells))
    return rows


def _fmt(v: Any) -> str:
    return f"{v:g}" if isinstance(v, float) else str(v)


def table(params: list[Param], rows: list[Row], variants: list[str]) -> tuple[str, str]:
    """The sweep as CSV (every number) and as markdown (means and p-values)."""
    tags = [f"{c.a}-{c.b}@{c.step}" for c in rows[0].cells] if rows else []
    header = [p.key for p in params] + [f"{v} final {m}" for v in variants for m in ("mean", "std")]
    header += [f"{t} {m}" for t in tags for m in ("mean", "ci low", "ci high", "p", "n")]
    buf = io.StringIO()
    writer = csv.writer(buf, lineterminator="\n")
    writer.writerow(header)
    md = ["| " + " | ".join([p.key for p in params] + [f"{v} final" for v in variants]
                            + [t.replace("@", " @ ") for t in tags]) + " |",
          "|" + "---|" * (len(params) + len(variants) + len(tags))]
    for row in rows:
        finals = [(float(row.finals[v].mean()), float(row.finals[v].std())) if v in row.finals else (None, None)
                  for v in variants]
        numbers = [x for pair in finals for x in pair]
        numbers += [x for c in row.cells for x in (c.difference.mean, c.difference.ci_low, c.difference.ci_high,
                                                   c.difference.pvalue, c.difference.n)]
        writer.writerow([_fmt(v) for v in row.point.values]
                        + ["" if x is None or (isinstance(x, float) and np.isnan(x)) else
                           f"{x:.6g}" if isinstance(x, float) else x for x in numbers])
        md.append("| " + " | ".join(
            [_fmt(v) for v in row.point.values]
            + [f"{m:.4f} +- {s:.4f}" if m is not None else "-" for m, s in finals]
            + [f"{c.difference.mean:+.4f} (p={c.difference.pvalue:.2g})" if c.difference.n else "-"
               for c in row.cells]) + " |")
    return buf.getvalue(), "\n".join(md) + "\n"


def write_results(out: Path, params: list[Param], rows: list[Row], level: float) -> list[str]:
    """sweep.csv, sweep.md and one map per (pair, tick) into ``out``; the files written."""
    from wbloc.batch import figures

    variants = [v.name for v in rows[0].point.scenario.variants] if rows else []
    text_csv, text_md = table(params, rows, variants)
    sweep_dir = RunDir(out)
    sweep_dir.write_text("sweep.csv", text_csv)
    trials = rows[0].point.scenario.run.trials if rows else 0
    sweep_dir.write_text("sweep.md", f"# Sweep of {rows[0].point.scenario.name if rows else ''}: "
                                     f"{', '.join(p.key for p in params)} ({trials} trials per variant)\n\n"
                                     f"Final metric mean +- std per variant; a - b @ k: mean paired difference at "
                                     f"tick k and its Wilcoxon signed-rank p-value.\n\n" + text_md)
    written = ["sweep.csv", "sweep.md"]
    for c, cell in enumerate(rows[0].cells if rows else []):
        d = [row.cells[c].difference for row in rows]
        title = f"{cell.a} - {cell.b} at tick {cell.step} (negative: {cell.a} lower)"
        fig = figures.sweep_map([p.key for p in params], [row.point.values for row in rows],
                                [(x.mean, x.ci_low, x.ci_high, x.pvalue) for x in d], title, level)
        written += figures.save(fig, sweep_dir.open_binary, f"map-{cell.a}-{cell.b}-{cell.step}")
    return written
