"""The README's results, from the runs that produce them.

    python tools/results.py run [--only NAME ...] [--workers K]   # rerun the README's runs and collect them
    python tools/results.py readme                                # write the README's tables from docs/results
    python tools/results.py check                                 # exit 1 if the README's tables are not those

``run`` runs each of ``RUNS`` with the ``wbloc`` command it names (into ``runs/readme/<name>``), then copies what
the tables read into ``docs/results/<name>/`` (``summary.json``; a sweep's ``sweep.json`` and ``sweep.csv``; the
bench's JSON), trial 0's record of every variant (``trial0.jsonl``, which ``tests/test_results.py`` reruns to
show that the stored runs are today's code's), a localization run's per-trial fields for paired tables
(``trials.csv``), the paper-form and sweep figures into ``docs/``, and the command,
its duration, the commit and the date into ``docs/results/runs.json``. ``readme`` replaces the text between
``<!-- results:NAME -->`` and ``<!-- /results:NAME -->`` in README.md by the table ``TABLES[NAME]`` renders.
"""

from __future__ import annotations

import argparse
import csv
import datetime
import hashlib
import json
import math
import os
import re
import shutil
import statistics
import subprocess
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable

ROOT = Path(__file__).resolve().parent.parent
RESULTS = ROOT / "docs" / "results"
README = ROOT / "README.md"
RUNS_DIR = ROOT / "runs" / "readme"

_OFF = ["--variant", "links5-7", "--trials", "50"]
#: The belief's runs: 100 trials of each belief variant (the issue's sample), the same seeds as every run.
_BELIEF = ["--variant", "links5-7-belief", "--variant", "ee-belief", "--trials", "100"]


@dataclass(frozen=True)
class Run:
    """A run the README quotes: the ``wbloc`` arguments (``{out}`` is the run's directory) and what to keep."""

    argv: tuple[str, ...]
    kind: str = "run"  # run | sweep | bench | calibrate
    figures: dict[str, str] = field(default_factory=dict)  # docs/<name> <- a file of the run directory

    def command(self, out: str) -> str:
        return "wbloc " + " ".join(a.replace("{out}", out) for a in self.argv)


#: The runs, in the order they run (the paper-form figures read gmm and x).
RUNS: dict[str, Run] = {
    "gmm": Run(("run", "scenarios/planar_gmm.toml", "--out", "{out}")),
    "x": Run(("run", "scenarios/planar_x.toml", "--out", "{out}")),
    "cube": Run(("run", "scenarios/cube_kinematic.toml", "--out", "{out}")),
    "localization": Run(("run", "--trials", "50", "--out", "{out}")),
    "belief": Run(("run", "--variant", "links5-7", *_BELIEF, "--out", "{out}"), figures={
        "belief-calibration.png": "belief_calibration.png", "belief-touches.png": "belief_touches.png"}),
    "belief-spread": Run(("run", *_BELIEF, "--set", 'belief.probe_rule="spread"', "--out", "{out}")),
    "belief-99": Run(("run", *_BELIEF, "--set", "belief.claim_level=0.99", "--out", "{out}")),
    "belief-isolation": Run(("run", *_BELIEF, "--set", 'belief.touch_model="isolation"', "--set",
                             "belief.point_std_m=0.00185", "--set", "belief.point_dof=1.4", "--set",
                             "belief.point_offset_m=-0.001", "--set", "belief.outlier=0.17", "--set",
                             'belief.probe_rule="spread"', "--set", "belief.min_effective=0", "--set",
                             "belief.probe_speed_m_s=0.2", "--set", "belief.probe_pass_m=0", "--out", "{out}")),
    "belief-reach": Run(("run", *_BELIEF, "--set", "belief.probe_speed_m_s=0.2", "--set", "belief.probe_pass_m=0",
                         "--out", "{out}")),
    "table": Run(("run", "scenarios/table.toml", "--out", "{out}")),
    "table-seed4": Run(("run", "scenarios/table.toml", "--variant", "links5-7-belief", "--trials", "100", "--seed",
                        "4", "--out", "{out}")),
    "shelf": Run(("run", "scenarios/shelf.toml", "--out", "{out}")),
    "parts": Run(("run", "scenarios/parts.toml", "--out", "{out}"), figures={"parts-scene.png": "scene.png"}),
    "no-stiction": Run(("run", *_OFF, "--set", "sensing.stiction=false", "--out", "{out}")),
    "no-ball-friction": Run(("run", *_OFF, "--set", "ball.friction=0", "--out", "{out}")),
    "no-self-collision": Run(("run", *_OFF, "--set", "robot.self_collision=false", "--out", "{out}")),
    "no-limits": Run(("run", *_OFF, "--set", "robot.limits=none", "--out", "{out}")),
    "all-off": Run(("run", *_OFF, "--set", "sensing.stiction=false", "--set", "ball.friction=0", "--set",
                    "robot.self_collision=false", "--set", "robot.limits=none", "--out", "{out}")),
    "franka": Run(("run", "--variant", "links5-7", "--variant", "ee", "--trials", "50", "--set",
                   'detector.thresholds="franka"', "--out", "{out}")),
    "sweep-x": Run(("sweep", "scenarios/planar_x.toml", "--param", "field.sigma=0.005,0.01,0.015,0.02,0.03",
                    "--param", "field.alpha=0.0005,0.00125,0.005", "--pair", "single,active", "--pair",
                    "single,passive", "--step", "800", "--trials", "20", "--variant", "single", "--variant",
                    "passive", "--variant", "active", "--out", "{out}"), "sweep",
                   {"sweep-x-single-active.png": "map-single-active-800.png",
                    "sweep-x-single-passive.png": "map-single-passive-800.png"}),
    "sweep-cube": Run(("sweep", "scenarios/cube_kinematic.toml", "--param", "control.speed=0.15,0.25,0.4",
                       "--param", "control.moment_scale=3,10,30", "--pair", "links5-7,ee", "--pair",
                       "links5-7,link7", "--trials", "10", "--variant", "ee", "--variant", "link7", "--variant",
                       "links5-7", "--out", "{out}"), "sweep",
                      {"sweep-cube-links5-7-link7.png": "map-links5-7-link7-1500.png"}),
    "calibration": Run(("calibrate", "--out", "{out}"), "calibrate"),
    "bench": Run(("bench", "--repeats", "5", "--json"), "bench"),
    "bench-realtime": Run(("bench", "--realtime", "30", "--repeats", "3", "--json"), "bench"),
}

#: The files of a run directory the tables read, by the kind of run.
KEPT = {"run": ("summary.json", "run.json"), "sweep": ("sweep.json", "sweep.csv"), "calibrate": ("calibration.json",),
        "bench": ("bench.json",)}

#: Paper-form figures: docs/<file> <- ``wbloc plot`` of these runs.
PAPER_FIGURES = {"fig5.png": ("gmm", "x"), "fig6.png": ("cube",)}


# ---------------------------------------------------------------- running and collecting


def _wbloc() -> list[str]:
    return [sys.executable, "-m", "wbloc"]


def _commit() -> str:
    """HEAD's short hash, with ``+changes`` when the package's files differ from it."""
    try:
        git = ["git", "-C", str(ROOT)]
        head = subprocess.run([*git, "rev-parse", "--short", "HEAD"], capture_output=True, text=True,
                              check=True).stdout.strip()
        changed = subprocess.run([*git, "status", "--porcelain", "wbloc"], capture_output=True, text=True,
                                 check=True).stdout.strip()
        return head + ("+changes" if changed else "")
    except (OSError, subprocess.CalledProcessError):
        return "unknown"


def collect(name: str, out: Path, results: Path, seconds: float, command: str) -> None:
    """Copy what the tables read from run directory ``out`` into ``results/<name>`` and note the run."""
    run = RUNS[name]
    keep = results / name
    if keep.exists():
        shutil.rmtree(keep)
    keep.mkdir(parents=True)
    for f in KEPT[run.kind]:
        shutil.copy(out / f, keep / f)
    digest = None
    if run.kind == "run":
        from wbloc import RunDir
        from wbloc.experiments.records import LocalizationRecord

        latest = RunDir(out).latest()
        first = [r for r in latest if r.trial == 0]
        (keep / "trial0.jsonl").write_text("".join(json.dumps(r.to_dict()) + "\n" for r in first))
        touched = [r for r in latest if isinstance(r, LocalizationRecord)]
        if touched:
            with open(keep / "trials.csv", "w", newline="") as f:
                writer = csv.writer(f)
                writer.writerow(TRIAL_FIELDS)
                writer.writerows([getattr(r, k) for k in TRIAL_FIELDS]
                                 for r in sorted(touched, key=lambda r: (r.variant, r.trial)))
        digest = hashlib.sha256((out / "trials.jsonl").read_bytes()).hexdigest()
    for target, source in run.figures.items():
        shutil.copy(out / source, results.parent / target)
    manifest_path = results / "runs.json"
    manifest = json.loads(manifest_path.read_text()) if manifest_path.exists() else {}
    manifest[name] = {"command": command, "seconds": round(seconds, 1), "commit": _commit(),
                      "date": datetime.date.today().isoformat(), "cores": len(os.sched_getaffinity(0)),
                      "trials_sha256": digest}
    manifest_path.write_text(json.dumps(dict(sorted(manifest.items())), indent=1) + "\n")


def run_all(names: list[str], runs_dir: Path, results: Path, extra: list[str]) -> None:
    """Run each named run afresh (its old directory removed) and collect it; then the paper-form figures."""
    for name in names:
        run = RUNS[name]
        out = runs_dir / name
        if out.exists():
            shutil.rmtree(out)
        argv = [a.replace("{out}", str(out)) for a in run.argv]
        more = extra if run.kind != "bench" else []
        print(f"results: {name}: {run.command(str(out))}", file=sys.stderr, flush=True)
        start = time.perf_counter()
        if run.kind == "bench":
            out.mkdir(parents=True)
            done = subprocess.run([*_wbloc(), *argv], cwd=ROOT, capture_output=True, text=True)
            if done.returncode != 0:
                raise SystemExit(f"results: {name} exited with {done.returncode}: {done.stderr.strip()[-300:]}")
            (out / "bench.json").write_text(done.stdout)
        else:
            done = subprocess.run([*_wbloc(), *argv, *more], cwd=ROOT)
        if done.returncode != 0:
            raise SystemExit(f"results: {name} exited with {done.returncode} (failed trials or an error: nothing "
                             f"is collected from a run the README cannot quote)")
        shown = " ".join([run.command(f"runs/{name}"), *(a for a in more if a != "--quiet")])
        collect(name, out, results, time.perf_counter() - start, shown)
    for figure, sources in PAPER_FIGURES.items():
        dirs = [runs_dir / s for s in sources]
        if all(name in names for name in sources) and all(d.exists() for d in dirs):
            subprocess.run([*_wbloc(), "plot", *map(str, dirs), "--figure", str(results.parent / figure)],
                           cwd=ROOT, check=True, stdout=subprocess.DEVNULL)


# ---------------------------------------------------------------- rendering


def _load(results: Path, name: str, file: str = "summary.json") -> dict:
    return json.loads((results / name / file).read_text())


def _f(value: float | None, digits: int = 3) -> str:
    return "-" if value is None or (isinstance(value, float) and math.isnan(value)) else f"{value:.{digits}f}"


def _p(value: float | None) -> str:
    if value is None:
        return "-"
    return f"{value:.2g}" if value >= 0.001 else f"{value:.0e}"


def _interval(ci: list | None, digits: int = 2, cap: float | None = None) -> str:
    if not ci:
        return "[-]"
    hi = f">{cap:g}" if ci[1] is None and cap is not None else _f(ci[1], digits)
    return f"[{_f(ci[0], digits)}, {hi}]"


def _km(median: float | None, ci: list | None, budget: float) -> str:
    shown = f">{budget:g}" if median is None else f"{median:.2f}"
    return f"{shown} {_interval(ci, 2, budget)}"


def _duration(seconds: float) -> str:
    minutes, rest = divmod(int(round(seconds)), 60)
    return f"{minutes} min {rest:02d} s" if minutes else f"{rest} s"


def _source(results: Path, *names: str) -> str:
    """The line under a table: the commands, how long each took, where, on which commit."""
    manifest = json.loads((results / "runs.json").read_text())
    parts = [f"`{manifest[n]['command']}` ({_duration(manifest[n]['seconds'])})" for n in names]
    m = manifest[names[0]]
    commits = ", ".join(dict.fromkeys(manifest[n]["commit"] for n in names))
    return (f"From {', '.join(parts)}, on {m['cores']} cores at commit {commits} ({m['date']}); "
            f"`python tools/results.py run --only {' '.join(names)}` reruns it and rewrites this table.")


def coverage_table(results: Path, name: str) -> str:
    """Final ergodic metric per variant, and every paired difference at the compared ticks."""
    s = _load(results, name)
    rows = ["| variant | trials | metric at tick " + str(s["steps"]) + ", mean +- std | median |", "|---|---|---|---|"]
    for v, e in s["variants"].items():
        rows.append(f"| {v} | {e['trials']} | {_f(e['ergodic_final_mean'])} +- {_f(e['ergodic_final_std'])} "
                    f"| {_f(e['ergodic_final_median'])} |")
    rows += ["", "| paired difference | tick | mean [95 % CI] | signed-rank p | pairs |", "|---|---|---|---|---|"]
    for pair in s.get("paired", {}).get("pairs", []):
        for at in pair["at"]:
            rows.append(f"| {pair['a']} - {pair['b']} | {at['step']} | {at['mean_difference']:+.3f} "
                        f"{_interval(at['ci'], 3)} | {_p(at['pvalue'])} | {at['n']} |")
    return "\n".join(rows) + "\n\n" + _source(results, name)


def _mm(value: float | None) -> str:
    return "-" if value is None else f"{value * 1000:.1f}"


def _rate(e: dict) -> str:
    rate, upper = e.get("false_alarms_per_hour"), e.get("false_alarms_per_hour_upper95")
    return f"{e['false_alarms']} ({_f(rate, 1)}/h, <= {_f(upper, 1)})"


def localization_table(results: Path, name: str = "localization", variants: list[str] | None = None) -> str:
    """Time to touch, and what the robot sensed against the simulator, per variant."""
    s = _load(results, name)
    budget = s["budget_s"]
    rows = ["| variant | found | time to touch, KM median [95 %] | of found | link right | contact point "
            "mm (p90) | centre mm (p90) | delay ms | force N (peak, p95) | stop mm | false alarms (per h, <= 95 %) "
            "| environment | misclassified |", "|" + "---|" * 13]
    for v, e in s["variants"].items():
        if variants and v not in variants:
            continue
        rows.append(
            f"| {v} | {e['found']}/{e['trials']} | {_km(e['km_median_time_s'], e['km_median_time_ci'], budget)} "
            f"| {_f(e['median_time_s_of_found'], 2)} | {_f(e['link_accuracy'] and 100 * e['link_accuracy'], 0)} % "
            f"| {_mm(e['contact_point_error_m_median'])} ({_mm(e['contact_point_error_m_p90'])}) "
            f"| {_mm(e['estimate_error_m_median'])} ({_mm(e['estimate_error_m_p90'])}) "
            f"| {_f(e['detection_delay_s_median'] and 1000 * e['detection_delay_s_median'], 1)} "
            f"| {_f(e['force_at_detection_n_median'], 1)} ({_f(e['peak_force_n_median'], 1)}, "
            f"{_f(e['peak_force_n_p95'], 1)}) | {_mm(e['stop_distance_m_median'])} | {_rate(e)} "
            f"| {e['environment_detections']} | {e['misclassified']} |")
    return "\n".join(rows) + "\n\n" + _source(results, name)


def _belief_cells(e: dict, budget: float) -> dict[str, str]:
    """A belief variant's summary, formatted for the belief tables' cells."""
    return {"first": _km(e["km_median_time_s"], e["km_median_time_ci"], budget),
            "localized": f"{e['localized']}/{e['trials']}",
            "to_localize": _km(e["km_time_localized_s_median"], e["km_time_localized_ci"], budget),
            "touches": _f(e["touches_median"], 0),
            "centre": f"{_mm(e['estimate_error_m_median'])} ({_mm(e['estimate_error_m_p90'])})",
            "coverage": " / ".join(_share(c) for c in e["coverage"].values()),
            "wrong": _wrong(e["wrong_localizations"])}


def belief_table(results: Path, name: str = "belief") -> str:
    """Localizing with the belief: the first touch, the claim, the error and the calibration."""
    s = _load(results, name)
    rows = ["| variant | first touch, KM median [95 %] | localized to "
            f"{s['belief_tolerance_m'] * 1000:g} mm | time to localize, KM median [95 %] | of localized | touches "
            "| centre error mm (p90) | truth in the 95 % region | of the localized: coverage at 50 / 80 / 90 / 95 % "
            "| wrong (error > tolerance) [95 %] |", "|" + "---|" * 10]
    for v, e in s["variants"].items():
        if "localized" not in e:
            continue
        c = _belief_cells(e, s["budget_s"])
        rows.append(f"| {v} | {c['first']} | {c['localized']} | {c['to_localize']} "
                    f"| {_f(e['time_localized_s_median_of_localized'], 2)} | {c['touches']} | {c['centre']} "
                    f"| {_f(e['calibration'] and 100 * e['calibration'], 0)} % | {c['coverage']} | {c['wrong']} |")
    return "\n".join(rows) + "\n\n" + _source(results, name)


def pose_table(results: Path) -> str:
    """Localizing a resting object's pose on the table, the shelf and among parts: the belief variants' claims and
    errors."""
    first = _load(results, "table")
    rows = ["| scenario | variant | first touch, KM median [95 %] | localized to "
            f"{first['belief_tolerance_m'] * 1000:g} mm / {first['belief_tolerance_deg']:g} deg | time to localize, "
            "KM median [95 %] | touches | centre error mm (p90) | yaw error deg (p90) | of the localized: coverage at "
            "50 / 80 / 90 / 95 % | wrong [95 %] |", "|" + "---|" * 10]
    for name, label in POSE_RUNS.items():
        s = _load(results, name)
        for v, e in s["variants"].items():
            if "localized" not in e:
                continue
            c = _belief_cells(e, s["budget_s"])
            rows.append(f"| {label} | {v} | {c['first']} | {c['localized']} | {c['to_localize']} | {c['touches']} "
                        f"| {c['centre']} | {_f(e['angle_error_deg_median'], 1)} ({_f(e['angle_error_deg_p90'], 1)}) "
                        f"| {c['coverage']} | {c['wrong']} |")
    return "\n".join(rows) + "\n\n" + _source(results, *POSE_RUNS)


#: The runs of a belief over an object's pose, and how the table names each in its first column.
POSE_RUNS = {"table": "table", "table-seed4": "table, root seed 4 (100 trials)", "shelf": "shelf", "parts": "parts"}


def _share(share: dict) -> str:
    return "-" if share["rate"] is None else f"{100 * share['rate']:.0f} %"


def _wrong(share: dict) -> str:
    ci = share["ci"] and [100 * x for x in share["ci"]]
    return f"{share['count']}/{share['of']} ({_share(share)}, {_interval(ci, 0)} %)"


EFFECTS = {"localization": "all on (default)", "no-stiction": "stiction off", "no-ball-friction": "ball friction off",
           "no-self-collision": "self-collision off", "no-limits": "motion limits off", "all-off": "all four off"}


def effects_table(results: Path) -> str:
    """links5-7 with each of the real arm's effects switched off in turn (the same seeds and trials)."""
    rows = ["| links5-7 | found | KM median s | link right | contact point mm (p90) | centre mm | delay ms "
            "| peak force N | false alarms | floor or self | misclassified | self contacts |", "|" + "---|" * 12]
    for name, label in EFFECTS.items():
        e = _load(results, name)["variants"]["links5-7"]
        rows.append(
            f"| {label} | {e['found']}/{e['trials']} | {_f(e['km_median_time_s'], 2)} "
            f"| {_f(e['link_accuracy'] and 100 * e['link_accuracy'], 0)} % "
            f"| {_mm(e['contact_point_error_m_median'])} ({_mm(e['contact_point_error_m_p90'])}) "
            f"| {_mm(e['estimate_error_m_median'])} "
            f"| {_f(e['detection_delay_s_median'] and 1000 * e['detection_delay_s_median'], 1)} "
            f"| {_f(e['peak_force_n_median'], 1)} | {e['false_alarms']} | {e['environment_detections']} "
            f"| {e['misclassified']} | {e['other_collisions'].get('self', 0)} |")
    return "\n".join(rows) + "\n\n" + _source(results, *EFFECTS)


#: The fields of every localization trial that ``trials.csv`` keeps (for paired comparisons between stored runs).
TRIAL_FIELDS = ("variant", "trial", "found", "time_s", "force_at_detection_n", "peak_force_n", "link_correct",
                "contact_point_error_m", "time_localized_s", "touches", "estimate_error_m")


def _trials(results: Path, name: str) -> dict[tuple[str, int], dict]:
    with open(results / name / "trials.csv", newline="") as f:
        return {(r["variant"], int(r["trial"])): r for r in csv.DictReader(f)}


def _paired(results: Path, name: str, other: str, variant: str, key: str) -> str:
    """The median paired difference ``name`` - ``other`` of a field over the trials both found, with the
    Wilcoxon signed-rank p (``wbloc.batch.statistics.signed_rank``, as the sweeps' paired tests)."""
    from wbloc.batch.statistics import signed_rank

    a, b = _trials(results, name), _trials(results, other)
    diff = [float(a[k][key]) - float(b[k][key]) for k in a if k[0] == variant and k in b
            and a[k][key] not in ("", "None") and b[k][key] not in ("", "None")]
    if not diff:
        return "- (no pairs)"
    p = float(signed_rank([[d] for d in diff])[1][0])
    return f"{statistics.median(diff):+.2f} ({len(diff)} pairs, p {_p(p)})"


def _number(row: dict, key: str) -> float | None:
    return None if row[key] in ("", "None") else float(row[key])


def _after_first(row: dict) -> float | None:
    """From the first touch to the claim [s] (None if never localized)."""
    done, first = _number(row, "time_localized_s"), _number(row, "time_s")
    return None if done is None or first is None else done - first


def _found_time(row: dict) -> float | None:
    return _number(row, "time_s") if row["found"] == "True" else None


def _paired_rows(a: dict, b: dict, value: Callable[[dict], float | None]) -> str:
    """The median paired difference a - b of ``value`` over the trials where both have one, with the
    Wilcoxon signed-rank p."""
    from wbloc.batch.statistics import signed_rank

    diff = []
    for k in a:
        if k in b and (x := value(a[k])) is not None and (y := value(b[k])) is not None:
            diff.append(x - y)
    if not diff:
        return "- (no pairs)"
    p = float(signed_rank([[d] for d in diff])[1][0]) if any(diff) else 1.0
    return f"{statistics.median(diff):+.2f} ({len(diff)} pairs, p {_p(p)})"


#: The belief's variants side by side on the same trials: the bundled belief, claimed at the 99 % level, with
#: its earlier probe motion, with its earlier probe rule, and the earlier belief (the isolated point alone).
BELIEF_RUNS = {"belief": "manifold, information (bundled)", "belief-99": "the same, claimed at 99 %",
               "belief-reach": "the same, probes reaching each waypoint at 0.2 m/s",
               "belief-spread": "manifold, spread",
               "belief-isolation": "isolation, spread, probes reaching each waypoint (earlier)"}


def belief_rules_table(results: Path) -> str:
    """The bundled belief against its earlier probe rule and touch likelihood, paired on the same trials."""
    rows = ["| variant | touch, probe rule | localized | wrong [95 %] | coverage at 50 / 80 / 90 / 95 % | touches "
            "| first touch to localized s (median of localized) | paired - bundled: touches | paired - bundled: "
            "first touch to localized s |", "|" + "---|" * 9]
    bundled = _trials(results, "belief")
    for v in ("links5-7-belief", "ee-belief"):
        for name, label in BELIEF_RUNS.items():
            e = _load(results, name)["variants"][v]
            trials = {k: r for k, r in _trials(results, name).items() if k[0] == v}
            after = [x for r in trials.values() if (x := _after_first(r)) is not None]
            same = name == "belief"
            rows.append(
                f"| {v} | {label} | {e['localized']}/{e['trials']} | {_wrong(e['wrong_localizations'])} "
                f"| {' / '.join(_share(c) for c in e['coverage'].values())} | {_f(e['touches_median'], 0)} "
                f"| {_f(statistics.median(after) if after else None, 1)} "
                f"| {'' if same else _paired_rows(trials, bundled, lambda r: _number(r, 'touches'))} "
                f"| {'' if same else _paired_rows(trials, bundled, _after_first)} |")
    plain = {(v, t): r for (v, t), r in bundled.items() if v == "links5-7"}
    first = {("links5-7", t): r for (v, t), r in bundled.items() if v == "links5-7-belief"}
    rows += ["", "| first touch, paired on the same trials | time to touch s, median difference |", "|---|---|",
             f"| links5-7-belief - links5-7 (trials both found) | {_paired_rows(first, plain, _found_time)} |"]
    return "\n".join(rows) + "\n\n" + _source(results, *BELIEF_RUNS)


def franka_table(results: Path) -> str:
    """The default thresholds against Franka's (the same trials): what the robot senses, and paired changes."""
    rows = ["| variant, thresholds | found | KM median s | link right | contact point mm (p90) | delay ms "
            "| force at detection N (p95) | peak force N (p95) | false alarms |", "|" + "---|" * 9]
    for name, label in (("localization", "calibrated"), ("franka", "franka")):
        variants = _load(results, name)["variants"]
        for v in ("links5-7", "ee"):
            e = variants[v]
            rows.append(
                f"| {v}, {label} | {e['found']}/{e['trials']} | {_f(e['km_median_time_s'], 2)} "
                f"| {_f(e['link_accuracy'] and 100 * e['link_accuracy'], 0)} % "
                f"| {_mm(e['contact_point_error_m_median'])} ({_mm(e['contact_point_error_m_p90'])}) "
                f"| {_f(e['detection_delay_s_median'] and 1000 * e['detection_delay_s_median'], 1)} "
                f"| {_f(e['force_at_detection_n_median'], 1)} ({_f(e['force_at_detection_n_p95'], 1)}) "
                f"| {_f(e['peak_force_n_median'], 1)} ({_f(e['peak_force_n_p95'], 1)}) | {_rate(e)} |")
    rows += ["", "| paired, franka - calibrated (trials both found) | time to touch s, median | force at detection N, "
             "median |", "|---|---|---|"]
    rows += [f"| {v} | {_paired(results, 'franka', 'localization', v, 'time_s')} "
             f"| {_paired(results, 'franka', 'localization', v, 'force_at_detection_n')} |" for v in ("links5-7", "ee")]
    return "\n".join(rows) + "\n\n" + _source(results, "localization", "franka")


def sweep_table(results: Path, name: str) -> str:
    """Each paired difference over the sweep's grid: rows the first parameter, columns the second."""
    import io

    spec = _load(results, name, "sweep.json")
    keys = [p["key"] for p in spec["params"]]
    rows = list(csv.DictReader(io.StringIO((results / name / "sweep.csv").read_text())))
    diffs = [c[: -len(" mean")] for c in rows[0] if c.endswith(" mean") and "@" in c]
    out = []
    for diff in diffs:
        first = list(dict.fromkeys(r[keys[0]] for r in rows))
        second = list(dict.fromkeys(r[keys[1]] for r in rows))
        out += [f"{diff} (mean paired difference, signed-rank p; negative: the first covers better)", "",
                f"| {keys[0]} \\ {keys[1]} | " + " | ".join(second) + " |", "|" + "---|" * (len(second) + 1)]
        for a in first:
            cells = []
            for b in second:
                r = next(r for r in rows if r[keys[0]] == a and r[keys[1]] == b)
                cells.append(f"{float(r[f'{diff} mean']):+.3f} (p {_p(float(r[f'{diff} p']))})")
            out.append(f"| {a} | " + " | ".join(cells) + " |")
        out.append("")
    return "\n".join(out) + "\n" + _source(results, name)


def bench_table(results: Path) -> str:
    """The control step's rates against the numpy reference, and the localization trial's real-time factor."""
    b = _load(results, "bench", "bench.json")
    r = _load(results, "bench-realtime", "bench.json")
    one, n = b["single_thread"], b["threads"]
    one_r = r["single_thread"]
    rows = [f"| `wbloc bench` | 1 thread | {n} threads |", "|---|---|---|",
            f"| whole body, {b['agents']} agents, steps/s | {one['wholebody_steps_per_s']:.0f} "
            f"| {b['wholebody_steps_per_s']:.0f} |",
            f"| end-effector, one agent, steps/s | {one['ee_steps_per_s']:.0f} | {b['ee_steps_per_s']:.0f} |",
            f"| numpy reference (whole body), steps/s | {b['reference_wholebody_steps_per_s']:.1f} | |",
            f"| fast / reference | {one['speedup_vs_reference']}x | {b['speedup_vs_reference']}x |",
            f"| numpy, eq. 7 vectorised (an independent numpy step), whole body / end-effector, steps/s "
            f"| {b['independent']['wholebody_steps_per_s']:.0f} / {b['independent']['ee_steps_per_s']:.0f} | |",
            f"| fast / independent numpy, whole body / end-effector | {b['independent']['wholebody_speedup']}x / "
            f"{b['independent']['ee_speedup']}x | |",
            *(f"| {label}: the field's memory floor, steps/s (MB a step at GB/s) | {f['floor_steps_per_s']:.0f} "
              f"({f['bytes_per_step'] / 1e6:.2f} at {f['bandwidth_gb_s']:g}); the step runs at 1/{f['ratio']:.1f} "
              f"of it | |"
              for label, f in (("whole body", b["floor"]["wholebody"]), ("end-effector", b["floor"]["ee"]))),
            f"| SMC whole body / ee, steps/s | {one['smc_wholebody_steps_per_s']:.0f} / "
            f"{one['smc_ee_steps_per_s']:.0f} | {b['smc_wholebody_steps_per_s']:.0f} / {b['smc_ee_steps_per_s']:.0f} |",
            f"| localization trial (links5-7), real-time factor | {one_r['realtime_factor']:.1f}x "
            f"| {r['realtime_factor']:.1f}x |",
            f"| per tick: explorer / observer / physics and the rest, us | {one_r['explorer_us_per_tick']:.0f} / "
            f"{one_r['detector_us_per_tick']:.0f} / {one_r['rest_us_per_tick']:.0f} | {r['explorer_us_per_tick']:.0f} "
            f"/ {r['detector_us_per_tick']:.0f} / {r['rest_us_per_tick']:.0f} |",
            f"| of the rest: PyBullet's steps, us | {one_r['physics_us_per_tick']:.0f} "
            f"| {r['physics_us_per_tick']:.0f} |",
            f"| physics floor (PyBullet alone along the same commands): real-time factor, us per tick "
            f"| {one_r['floor_realtime_factor']:.0f}x, {one_r['floor_us_per_tick']:.0f} "
            f"| {r['floor_realtime_factor']:.0f}x, {r['floor_us_per_tick']:.0f} |",
            f"| the trial's time over the floor's | {one_r['ratio_to_floor']:.2f}x | {r['ratio_to_floor']:.2f}x |",
            f"| {r['belief_single_thread'].get('variant', 'links5-7-belief')}, real-time factor (of links5-7's; "
            f"the belief's us per tick) | {r['belief_single_thread']['realtime_factor']:.1f}x "
            f"({r['belief_single_thread']['realtime_factor'] / one_r['realtime_factor']:.2f}; "
            f"{r['belief_single_thread']['belief_us_per_tick']:.0f} us) | |",
            *(f"| {what}: real-time factor; the belief's, the margins' us per tick | {p['realtime_factor']:.1f}x; "
              f"{p['belief_us_per_tick']:.0f}, {p['clearance_us_per_tick']:.0f} | |"
              for key, what in (("pose_belief_single_thread", "links5-7-belief of table.toml (the can's pose)"),
                                ("mesh_belief_single_thread", "links5-7-belief of parts.toml (the bracket's pose; "
                                                              "the arch a mesh)"))
              if (p := r.get(key)) is not None)]
    return "\n".join(rows) + "\n\n" + _source(results, "bench", "bench-realtime")


def calibration_table(results: Path) -> str:
    """The bundled thresholds (the file's own held-out check) beside what ``wbloc calibrate`` gives today."""
    bundled = json.loads((ROOT / "wbloc" / "scenarios" / "calibration.json").read_text())
    today = _load(results, "calibration", "calibration.json")
    rows = ["| | thresholds, joints 1-7 [N m] | held-out motion | false alarms (per h, <= 95 %) "
            "| the runs they fell in |", "|---|---|---|---|---|"]
    for label, c in (("bundled (`wbloc/scenarios/calibration.json`)", bundled), ("`wbloc calibrate` today", today)):
        per_run = c.get("held_out_false_alarms_per_run")
        where = "-" if per_run is None else ", ".join(f"{n} in run {r}" for r, n in
                                                       sorted(per_run.items(), key=lambda p: -p[1])) or "none"
        rows.append(f"| {label} | {', '.join(f'{t:.2f}' for t in c['thresholds'])} | {c['held_out_s'] / 60:.0f} min "
                    f"({c['held_out']} runs) | {c['held_out_false_alarms']} ({c['false_alarms_per_hour']:.1f}/h, <= "
                    f"{c['false_alarms_per_hour_upper95']:.1f}) | {where} |")
    return "\n".join(rows) + "\n\n" + _source(results, "calibration")


def runs_table(results: Path) -> str:
    """Every stored run: its command, how long it took, where and when."""
    manifest = json.loads((results / "runs.json").read_text())
    rows = ["| run | command | took |", "|---|---|---|"]
    rows += [f"| {name} | `{m['command']}` | {_duration(m['seconds'])} |" for name, m in manifest.items()]
    total = sum(m["seconds"] for m in manifest.values())
    cores = {m["cores"] for m in manifest.values()}
    return "\n".join(rows) + (f"\n\nAll {len(manifest)} runs: {_duration(total)} on {'/'.join(map(str, cores))} cores, "
                              f"one after the other (`python tools/results.py run`).")


TABLES: dict[str, Callable[[Path], str]] = {
    "runs": runs_table,
    "gmm": lambda r: coverage_table(r, "gmm"),
    "x": lambda r: coverage_table(r, "x"),
    "cube": lambda r: coverage_table(r, "cube"),
    "localization": lambda r: localization_table(r),
    "table": lambda r: localization_table(r, "table"),
    "shelf": lambda r: localization_table(r, "shelf"),
    "parts": lambda r: localization_table(r, "parts"),
    "pose": pose_table,
    "belief": belief_table,
    "belief-rules": belief_rules_table,
    "effects": effects_table,
    "franka": franka_table,
    "calibration": calibration_table,
    "sweep-x": lambda r: sweep_table(r, "sweep-x"),
    "sweep-cube": lambda r: sweep_table(r, "sweep-cube"),
    "bench": bench_table,
}

_SECTION = re.compile(r"(<!-- results:(?P<name>[\w-]+) -->\n)(?P<body>.*?)(<!-- /results:(?P=name) -->)", re.S)


def render(text: str, results: Path) -> str:
    """``text`` with every results section rewritten from ``results``."""
    def table(m: re.Match) -> str:
        name = m.group("name")
        if name not in TABLES:
            raise SystemExit(f"results: unknown table {name!r} in the README (known: {', '.join(TABLES)})")
        return m.group(1) + TABLES[name](results) + "\n" + m.group(4)

    return _SECTION.sub(table, text)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="tools/results.py", description=__doc__.splitlines()[0])
    p.add_argument("action", choices=["run", "readme", "check"])
    p.add_argument("--only", nargs="+", choices=list(RUNS), help="these runs only (run)")
    p.add_argument("--results", type=Path, default=RESULTS, help="where the collected results are")
    p.add_argument("--readme", type=Path, default=README, help="the file whose tables are written or checked")
    p.add_argument("--runs", type=Path, default=RUNS_DIR, help="where the run directories go (run)")
    p.add_argument("--trials", help="override every run's trials (a quick look; never for the README)")
    p.add_argument("--workers", help="worker processes of each run")
    args = p.parse_args(argv)
    if args.action == "run":
        extra = [*(["--trials", args.trials] if args.trials else []), *(["--workers", args.workers] if args.workers
                                                                         else []), "--quiet"]
        run_all(args.only or list(RUNS), args.runs, args.results, extra)
        return 0
    text = args.readme.read_text()
    new = render(text, args.results)
    if args.action == "check":
        if new != text:
            stale = [m.group("name") for m, n in zip(_SECTION.finditer(text), _SECTION.finditer(new))
                     if m.group(0) != n.group(0)]
            print(f"results: the README's tables differ from {args.results}: {', '.join(stale)} "
                  f"(python tools/results.py readme)", file=sys.stderr)
            return 1
        return 0
    args.readme.write_text(new)
    return 0


if __name__ == "__main__":
    sys.exit(main())
