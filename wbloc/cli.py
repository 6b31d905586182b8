"""Command line: ``wbloc run | sweep | check | plot | calibrate | bench``.

Bad input (a scenario, an argument, a run directory) ends in one line naming
the field and what is allowed, exit status 2, nothing written. A run that
cannot write its directory (disk full) ends in one line and exit status 1. An
interrupted run (SIGINT, SIGTERM) says how many trials are recorded and exits
with 128 + the signal's number (130, 143); ``--resume`` completes it.
"""

from __future__ import annotations

import argparse
import importlib.util
import math
import os
import signal
import sys
import tomllib
from contextlib import contextmanager
from dataclasses import replace
from pathlib import Path
from typing import TYPE_CHECKING, Any, Iterator

from wbloc.errors import ExecutorError, InputError, ScenarioError, StorageError
from wbloc.config import show_value
from wbloc.experiments.scenario import (DEFAULT_SCENARIO, MAX_BUDGET_S, POLICY_CODE_FLAG, Scenario, check_policy,
                                       read_scenario)

if TYPE_CHECKING:
    from wbloc.batch.rundir import RunDir

#: Upper bounds of the command line's counts.
MAX_WORKERS = 256
WORKERS_PER_CORE = 4
MAX_THREADS = 256
MAX_BENCH_REPEATS = 100
MAX_BENCH_STEPS = 100_000
MAX_BENCH_SECONDS = 3600.0
MAX_CALIBRATION_RUNS = 10_000


class _Parser(argparse.ArgumentParser):
    def error(self, message: str) -> None:  # one line, exit 2
        self.exit(2, f"wbloc: error: {message}\n")


def _scenario_from_args(args: argparse.Namespace) -> tuple[Scenario, str]:
    """The scenario file read once, with the command line's overrides; and the file's text.

    The code ``--policy`` names is imported (the user typed it); the scenario's own only with
    --allow-policy-code.
    """
    scenario, text, _ = read_scenario(args.scenario, args.allow_policy_code)
    scenario = with_settings(scenario, args.set)
    scenario = scenario.select(args.variant)  # an unknown one names --variant
    run = scenario.run
    for option, key in (("--trials", "trials"), ("--seed", "seed")):
        value = getattr(args, key)
        if value is not None:
            try:
                run = replace(run, **{key: value})
            except ScenarioError as exc:
                raise ScenarioError(exc.detail, option) from None
    try:
        scenario = replace(scenario, run=run)
    except ScenarioError as exc:  # e.g. trials x variants too many
        raise ScenarioError(exc.detail, "--trials" if args.trials is not None else exc.field) from None
    if args.policy:
        policy = args.policy
        module, sep, attr = policy.rpartition(":")
        if sep and module.endswith(".py"):  # a file: relative to where the command runs
            policy = f"{Path(module).resolve()}:{attr}"
        check_policy(policy, "--policy")
        scenario = replace(scenario.driven_by(policy), allow_policy_code=True)
    if args.gui:
        scenario = replace(scenario, world=replace(scenario.world, gui=True))
    return scenario, text


def setting(text: str) -> tuple[str, Any]:
    """``KEY=VALUE`` of ``--set``: a dotted key and a TOML value (``0.5``, ``false``, ``[1, 2]``, ``"franka"``;
    a bare word is a string)."""
    key, sep, value = text.partition("=")
    key, value = key.strip(), value.strip()
    if not sep or not key or not value or not text.isprintable():
        raise ScenarioError("expected KEY=VALUE on one line (KEY a dotted key such as sensing.stiction)",
                            f"--set {text if text.isprintable() else show_value(text)}")
    try:
        parsed = tomllib.loads(f"value = {value}")
    except tomllib.TOMLDecodeError:
        if not all(ch.isalnum() or ch in "-_." for ch in value):
            raise ScenarioError(f"not a TOML value: {show_value(value)}", f"--set {key}") from None
        return key, value
    if isinstance(parsed["value"], dict):
        raise ScenarioError("a table's keys are set one by one (--set TABLE.KEY=VALUE)", f"--set {key}")
    return key, parsed["value"]


def with_settings(scenario: Scenario, settings: list[str] | None) -> Scenario:
    """The scenario with the command line's ``--set KEY=VALUE`` applied together, then validated (a
    ScenarioError names the option and the key; a later setting of a key wins)."""
    values = dict(setting(text) for text in settings or ())
    if not values:
        return scenario
    try:
        return scenario.with_values(values)
    except ScenarioError as exc:
        if exc.field in values:  # the key itself
            raise ScenarioError(exc.detail, f"--set {exc.field}") from None
        only = f"--set {next(iter(values))}" if len(values) == 1 else "--set"
        raise ScenarioError(str(exc), only) from None


def _in_range(value: float, low: float, high: float, option: str) -> None:
    if not (math.isfinite(value) and low <= value <= high):
        raise ScenarioError(f"must be in [{low:g}, {high:g}], got {value}", option)


def usable_cores() -> int:
    """The cores this process may run on (its CPU affinity: a container's or taskset's share, not the machine's)."""
    try:
        return len(os.sched_getaffinity(0))
    except AttributeError:  # not on Linux
        return os.cpu_count() or 1


#: The environment variable that sets --workers' default (else: usable_cores()).
WORKERS_VARIABLE = "WBLOC_WORKERS"


def default_workers() -> int:
    """--workers when not given: $WBLOC_WORKERS if set, else the cores this process may use."""
    value = os.environ.get(WORKERS_VARIABLE)
    if value is None:
        return usable_cores()
    try:
        workers = int(value)
    except ValueError:
        raise ScenarioError(f"must be an integer, got {show_value(value)}", WORKERS_VARIABLE) from None
    _check_workers(workers, WORKERS_VARIABLE)
    return workers


def _check_workers(workers: int, option: str = "--workers") -> None:
    """At most MAX_WORKERS processes, and WORKERS_PER_CORE per core this process may use."""
    _in_range(workers, 1, MAX_WORKERS, option)
    cores = usable_cores()
    if workers > WORKERS_PER_CORE * cores:
        raise ScenarioError(f"{workers} workers is more than {WORKERS_PER_CORE} per core on this machine of "
                            f"{cores} (each holds a simulator and a field)", option)


@contextmanager
def _interruptible() -> Iterator[list[int]]:
    """SIGTERM stops the block as SIGINT does (KeyboardInterrupt); the list holds the signal that came.

    After the first signal both are ignored, so that stopping the workers and
    the message are not themselves interrupted.
    """
    received = [signal.SIGINT]

    def stop(signum: int, frame: object) -> None:
        received[0] = signum
        for s in (signal.SIGINT, signal.SIGTERM):
            signal.signal(s, signal.SIG_IGN)
        raise KeyboardInterrupt

    previous = {s: signal.signal(s, stop) for s in (signal.SIGINT, signal.SIGTERM)}
    try:
        yield received
    finally:
        for s, handler in previous.items():
            signal.signal(s, handler)


def _say_if_compiling(threads: int = 1) -> None:
    """One line on stderr when the compiled kernels for ``threads`` numba threads are not cached yet (the first
    run after installing, or the first with more threads)."""
    from wbloc.hedac import kernels_cached

    if not kernels_cached(threads):
        print("wbloc: compiling the kernels, once after installing (about a minute on 2 cores; they are cached "
              "for later runs)", file=sys.stderr, flush=True)


def cmd_check(args: argparse.Namespace) -> int:
    from wbloc.experiments.trial import rehearse

    s = with_settings(read_scenario(args.scenario, args.allow_policy_code).scenario, args.set)
    _say_if_compiling()
    left_out = rehearse(s)
    try:
        s.refuse_policy_code(POLICY_CODE_FLAG)
    except ScenarioError as exc:
        said = (f"not rehearsed: {', '.join(left_out)} (the other variants are)" if len(left_out) < len(s.variants)
                else "no variant is rehearsed")
        raise ScenarioError(f"{exc.detail}; {said}", exc.field) from None
    print(f"{args.scenario}: ok ({s.kind}, {s.run.trials} trials, variants: "
          f"{', '.join(v.name for v in s.variants)})")
    return 0


def _check_execution(args: argparse.Namespace) -> float:
    """--workers, --threads, --executor, --scheduler and --scheduler-timeout make sense together; the timeout."""
    from wbloc.batch.executors import SCHEDULER_TIMEOUT_S

    timeout = SCHEDULER_TIMEOUT_S if args.scheduler_timeout is None else args.scheduler_timeout
    if not args.scheduler and args.workers is not None:
        _check_workers(args.workers)
    _in_range(args.threads, 1, MAX_THREADS, "--threads")
    _in_range(timeout, 0.1, 3600, "--scheduler-timeout")
    if args.scheduler and args.executor != "dask":
        raise ScenarioError("needs --executor dask", "--scheduler")
    if args.executor == "dask" and importlib.util.find_spec("distributed") is None:
        raise ScenarioError("dask needs the extra: pip install 'wbloc[dask]'", "--executor")
    return timeout


def cmd_run(args: argparse.Namespace) -> int:
    from wbloc.batch import report
    from wbloc.batch.rundir import RunDir
    from wbloc.batch.runner import run_batch
    from wbloc.experiments.trial import rehearse

    timeout = _check_execution(args)
    scenario, text = _scenario_from_args(args)
    scenario.refuse_policy_code(POLICY_CODE_FLAG)
    if args.workers is None:
        args.workers = 1 if scenario.world.gui else default_workers()
    if scenario.world.gui and (args.workers > 1 or args.executor != "process"):
        raise ScenarioError("watch one trial at a time (no --workers, no --executor dask)", "--gui / world.gui")
    out = Path(args.out) if args.out else Path("runs") / scenario.name
    _say_if_compiling(args.threads)
    with _interruptible() as received:
        try:
            rehearse(scenario, threads=args.threads)
            records, failed = run_batch(scenario, out, workers=args.workers, resume=args.resume,
                                        progress=not args.quiet, threads=args.threads, executor=args.executor,
                                        scheduler=args.scheduler, scenario_text=text,
                                        scheduler_timeout=timeout)
        except KeyboardInterrupt:
            rundir = RunDir(out)
            where = (f"{len(rundir.done())} trials are recorded in {out}; continue with --resume" if rundir.is_run
                     else "no trial was run")
            print(f"interrupted: {where}", file=sys.stderr)
            return 128 + received[0]
    rundir = RunDir(out)
    try:
        written = report.write(scenario, rundir, records)
    except OSError as exc:
        raise StorageError(f"cannot write the summary and figures in {out} ({exc.strerror or exc}); all "
                           f"{len(records)} trial records are safe: make room and run 'wbloc plot {out}'") from None
    _warn_damage(rundir)
    print(report.text(scenario, str(out), records, written))
    if failed:
        print(f"{failed} trial(s) failed: see the 'error' field in {rundir.file('trials.jsonl')}", file=sys.stderr)
        return 1
    return 0


def _warn_damage(rundir: RunDir) -> None:
    """One line on stderr if trials.jsonl has lines that are not records or a trial's arrays are
    unreadable (both were left out)."""
    damage = [str(b) for b in rundir.read_records()[1]] + [f"{p}: unreadable" for p in rundir.unreadable]
    if damage:
        more = f" (and {len(damage) - 1} more)" if len(damage) > 1 else ""
        print(f"wbloc: warning: left out {damage[0]}{more}", file=sys.stderr)


def cmd_sweep(args: argparse.Namespace) -> int:
    from wbloc.batch import sweep
    from wbloc.batch.summaries import compared_pairs
    from wbloc.experiments.trial import rehearse

    timeout = _check_execution(args)
    args.workers = default_workers() if args.workers is None else args.workers
    scenario, _ = _scenario_from_args(args)
    params = [sweep.parse_param(text) for text in args.param]
    points = sweep.grid_points(scenario, params)
    pairs = [tuple(p.split(",")) for p in args.pair] if args.pair else compared_pairs(scenario)
    if any(len(p) != 2 for p in pairs):
        raise ScenarioError("expected two variants A,B", "--pair")
    steps = args.step or [scenario.run.steps]
    for point in points:
        point.scenario.refuse_policy_code(POLICY_CODE_FLAG)
        sweep.check_pairs(point.scenario, pairs, steps)
    out = Path(args.out)
    _say_if_compiling(args.threads)
    with _interruptible() as received:
        try:
            for point in points:
                rehearse(point.scenario, threads=args.threads)
            sweep.claim(out, scenario, params, args.resume)
            failed = sweep.run_points(out, points, workers=args.workers, threads=args.threads,
                                      executor=args.executor, scheduler=args.scheduler, progress=not args.quiet,
                                      scheduler_timeout=timeout)
        except KeyboardInterrupt:
            print(f"interrupted: continue with --resume (the finished trials are kept in {out})", file=sys.stderr)
            return 128 + received[0]
    rows = sweep.measure(out, points, pairs, steps)
    written = sweep.write_results(out, params, rows, scenario.report.significance)
    print(f"{len(points)} points in {out}/points; " + ", ".join(f"{out}/{name}" for name in written
                                                                  if not name.endswith(".pdf")))
    if failed:
        print(f"{failed} trial(s) failed: see the 'error' field of the points' trials.jsonl", file=sys.stderr)
        return 1
    return 0


def cmd_plot(args: argparse.Namespace) -> int:
    from wbloc.batch import figures, report
    from wbloc.batch.rundir import RunDir

    rundirs = [RunDir(Path(d)) for d in args.dir]
    for rundir in rundirs:
        if not rundir.is_run:
            raise ScenarioError(f"{rundir.path} is not a wbloc run directory (no run.json)", "DIR")
    if args.figure and Path(args.figure).suffix.lower() not in (".png", ".pdf", ".svg"):
        raise ScenarioError(f"the file's suffix names its format (.png, .pdf or .svg), got {args.figure!r}",
                            "--figure")
    panels = []
    for rundir in rundirs:
        scenario = rundir.stored_scenario()
        records = rundir.latest()
        try:
            written = report.write(scenario, rundir, records)
        except OSError as exc:
            raise StorageError(f"cannot write the summary and figures in {rundir.path} "
                               f"({exc.strerror or exc})") from None
        _warn_damage(rundir)
        print(report.text(scenario, str(rundir.path), records, written))
        if scenario.kind != "localization":
            panels.append(report.paper_panel(scenario, rundir.gather_curves(scenario)))
    if args.figure:
        if not panels:
            raise ScenarioError("the paper's form draws coverage runs (planar or kinematic)", "--figure")
        target = Path(args.figure)
        try:
            figures.save(figures.paper_figure(panels), lambda _: target.open("wb"), target.stem,
                         formats=(target.suffix[1:].lower(),))
        except OSError as exc:
            raise StorageError(f"cannot write {target} ({exc.strerror or exc})") from None
        print(f"paper figure: {target}")
    return 0


def cmd_calibrate(args: argparse.Namespace) -> int:
    import json

    from tqdm import tqdm

    from wbloc.batch.executors import make_executor
    from wbloc.batch.figures import calibration_figure, save
    from wbloc.batch.rundir import RunDir
    from wbloc.experiments.calibration import calibrate

    _in_range(args.runs, 1, MAX_CALIBRATION_RUNS, "--runs")
    _in_range(args.held_out, 0, MAX_CALIBRATION_RUNS, "--held-out")
    _in_range(args.seconds, 0.02, MAX_BUDGET_S, "--seconds")
    _in_range(args.rate, 0, 1e6, "--rate")
    _in_range(args.margin, 1, 100, "--margin")
    args.workers = default_workers() if args.workers is None else args.workers
    _check_workers(args.workers)
    scenario = read_scenario(args.scenario, args.allow_policy_code).scenario
    if scenario.kind != "localization":
        raise ScenarioError(f"calibration needs a localization scenario, got kind = {scenario.kind!r}", "kind")
    variant = scenario.variant(args.variant or scenario.variants[0].name).name
    scenario.refuse_policy_code(POLICY_CODE_FLAG, only=variant)
    out = RunDir(Path(args.out) if args.out else Path("runs") / f"{scenario.name}-calibration")
    try:
        if out.path.exists() and (not out.path.is_dir() or any(out.path.iterdir())):
            raise ScenarioError(f"{out.path} exists and is not empty (give a new directory)", "--out")
    except OSError as exc:
        raise ScenarioError(f"cannot use {show_value(str(out.path))} ({exc.strerror})", "--out") from None
    _say_if_compiling()
    bar = tqdm(total=args.runs + args.held_out, unit="run", disable=args.quiet, dynamic_ncols=True)
    with make_executor("process", args.workers) as pool:
        result, traces = calibrate(scenario, variant, args.runs, args.held_out, args.seconds, args.rate,
                                   args.margin, pool.executor, progress=lambda: bar.update(1))
    bar.close()
    out.path.mkdir(parents=True, exist_ok=True)
    report = {"scenario": scenario.name, "variant": variant, "sensing": scenario.sensing.preset,
              "gain": scenario.detector.gain, "limits": scenario.robot.limits, "seed": scenario.run.seed,
              "seeds": f"calibration runs 0..{args.runs + args.held_out - 1} of root seed {scenario.run.seed} "
                       f"(wbloc.experiments.seeds.calibration_seed; no wbloc run trial uses them)",
              "runs": args.runs, "held_out": args.held_out,
              "seconds_per_run": args.seconds, "rate_per_hour": args.rate, "margin": args.margin,
              "thresholds": [round(float(v), 3) for v in result.thresholds],
              "free_motion_peak": [round(float(v), 3) for v in result.peak],
              "calibration_s": result.calibration_s, "held_out_s": result.held_out_s,
              "held_out_false_alarms": result.held_out_false_alarms,
              "held_out_false_alarms_per_run": {str(args.runs + i): n for i, n in enumerate(result.held_out_per_run)
                                                if n},
              "false_alarms_per_hour": result.false_alarms_per_hour,
              "false_alarms_per_hour_upper95": result.false_alarms_upper_per_hour}
    out.write_text("calibration.json", json.dumps(report, indent=1) + "\n")
    save(calibration_figure(traces[:args.runs], traces[args.runs:], result.thresholds), out.open_binary, "calibration")
    print(f"{scenario.name}: {args.runs} x {args.seconds:g} s of free motion ({variant}, {scenario.sensing.preset} "
          f"sensing); {args.held_out} runs held out")
    print(f"{'joint':>6} {'peak |r|':>10} {'threshold':>10}")
    for j, (p, t) in enumerate(zip(result.peak, result.thresholds), start=1):
        print(f"{j:>6} {p:>10.3f} {t:>10.3f}")
    print(f"held out: {result.held_out_false_alarms} false alarms in {result.held_out_s:.0f} s of motion "
          f"({result.false_alarms_per_hour:.1f} per hour, at most {result.false_alarms_upper_per_hour:.2f} "
          f"at 95 %)")
    worst = sorted(enumerate(result.held_out_per_run), key=lambda p: -p[1])[:3]
    if result.held_out_false_alarms:
        print("  in the held-out runs: " + ", ".join(f"{n} in run {args.runs + i}" for i, n in worst if n)
              + (" (and others)" if sum(n for _, n in worst) < result.held_out_false_alarms else ""))
    print(f"[detector] thresholds = [{', '.join(f'{v:.3f}' for v in result.thresholds)}]")
    print(f"written: {out.file('calibration.json')}, {out.file('calibration.png')}")
    return 0


def cmd_bench(args: argparse.Namespace) -> int:
    from wbloc import bench

    _in_range(args.repeats, 1, MAX_BENCH_REPEATS, "--repeats")
    _in_range(args.steps, 1, MAX_BENCH_STEPS, "--steps")
    _in_range(args.threads, 1, MAX_THREADS, "--threads")
    if args.realtime is not None:
        _in_range(args.realtime, 0.02, MAX_BENCH_SECONDS, "--realtime")
    _say_if_compiling(args.threads)
    return bench.main(args)


def _settings(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--set", action="append", metavar="KEY=VALUE",
                        help="set a scenario's dotted key to a TOML value, e.g. sensing.stiction=false or "
                             "variants.ee.agents=2 (repeatable; kept in the run directory's run.json)")


def _allow_policy_code(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(POLICY_CODE_FLAG, action="store_true",
                        help="import and run the Python code the scenario's variants name (policy = "
                             "\"module:factory\" or \"file.py:factory\"); without it, such a scenario is refused")


def build_parser() -> argparse.ArgumentParser:
    from wbloc import __version__

    defaults = read_scenario(DEFAULT_SCENARIO).scenario
    workers_help = (f"worker processes (default: ${WORKERS_VARIABLE}, else the cores this process may use: "
                    f"{usable_cores()} here")
    p = _Parser(prog="wbloc", description="Whole-body ergodic exploration and contact localization testbed.")
    p.add_argument("--version", action="version", version=f"wbloc {__version__}")
    sub = p.add_subparsers(dest="command", required=True, parser_class=_Parser)

    run = sub.add_parser("run", help="run a scenario's trials and write records, summary and figures")
    run.add_argument("scenario", nargs="?", default=str(DEFAULT_SCENARIO),
                     help="scenario TOML file (default: the built-in localization experiment)")
    run.add_argument("--out", help="output directory (default: runs/<scenario name>)")
    run.add_argument("--trials", type=int, help="number of trials per variant (default: the scenario's [run] "
                                                "trials; the built-in one's: %s)" % defaults.run.trials)
    run.add_argument("--seed", type=int, help="root seed of the trials (default: the scenario's [run] seed; the "
                                              "built-in one's: %s)" % defaults.run.seed)
    run.add_argument("--variant", action="append", metavar="NAME", help="run only this variant (repeatable)")
    _settings(run)
    run.add_argument("--policy", metavar="MODULE:FACTORY",
                     help="drive the (selected) variants with this policy: package.module:factory or "
                          "file.py:factory")
    run.add_argument("--workers", type=int, help=workers_help + ", 1 with --gui)")
    run.add_argument("--threads", type=int, default=1, help="numba threads per worker (default 1)")
    run.add_argument("--executor", choices=["process", "dask"], default="process",
                     help="process pool on this machine (default) or a Dask cluster")
    run.add_argument("--scheduler", metavar="ADDRESS",
                     help="Dask scheduler, e.g. tcp://host:8786 (default: a local cluster of --workers)")
    run.add_argument("--scheduler-timeout", type=float, metavar="SECONDS",
                     help="how long to wait for the Dask scheduler to answer (default 10)")
    run.add_argument("--resume", action="store_true", help="run only the trials missing from --out")
    run.add_argument("--quiet", action="store_true", help="no progress bar")
    run.add_argument("--gui", action="store_true", help="watch the PyBullet scene (localization, one worker)")
    _allow_policy_code(run)
    run.set_defaults(func=cmd_run)

    sweep = sub.add_parser("sweep", help="run a coverage scenario over a grid of parameter values and map a "
                                         "paired difference over it")
    sweep.add_argument("scenario", help="scenario TOML file (planar or kinematic)")
    sweep.add_argument("--param", action="append", required=True, metavar="KEY=START:STOP:COUNT|KEY=V1,V2,...",
                       help="a dotted key (field.sigma, control.speed, variants.NAME.agents...) and its values; "
                            "repeat for a grid")
    sweep.add_argument("--pair", action="append", metavar="A,B",
                       help="map the paired difference A - B (repeatable; default: the report's pairs, else all)")
    sweep.add_argument("--step", action="append", type=int, metavar="TICK",
                       help="the tick at which to compare (repeatable; default: the last)")
    sweep.add_argument("--out", required=True, help="the sweep's directory (one run directory per point inside)")
    sweep.add_argument("--trials", type=int, help="number of trials per variant and point (default: the "
                                                  "scenario's [run] trials)")
    sweep.add_argument("--seed", type=int, help="root seed of the trials (default: the scenario's [run] seed)")
    sweep.add_argument("--variant", action="append", metavar="NAME", help="run only this variant (repeatable)")
    _settings(sweep)
    sweep.add_argument("--workers", type=int, help=workers_help + ")")
    sweep.add_argument("--threads", type=int, default=1, help="numba threads per worker (default 1)")
    sweep.add_argument("--executor", choices=["process", "dask"], default="process",
                       help="process pool on this machine (default) or a Dask cluster")
    sweep.add_argument("--scheduler", metavar="ADDRESS", help="Dask scheduler (default: a local cluster)")
    sweep.add_argument("--scheduler-timeout", type=float, metavar="SECONDS",
                       help="how long to wait for the Dask scheduler to answer (default 10)")
    sweep.add_argument("--resume", action="store_true", help="finish the points missing from --out")
    sweep.add_argument("--quiet", action="store_true", help="no progress")
    _allow_policy_code(sweep)
    sweep.set_defaults(func=cmd_sweep, policy=None, gui=False)

    check = sub.add_parser("check", help="validate a scenario file without running it")
    check.add_argument("scenario", nargs="?", default=str(DEFAULT_SCENARIO),
                       help="scenario TOML file (default: the built-in localization experiment)")
    _settings(check)
    _allow_policy_code(check)
    check.set_defaults(func=cmd_check)

    plot = sub.add_parser("plot", help="(re)write the summary and figures of run directories")
    plot.add_argument("dir", nargs="+", help="run directories")
    plot.add_argument("--figure", metavar="FILE",
                      help="also draw the runs side by side in the paper's form (Fig. 5: the GMM and X runs; "
                           "Fig. 6: the cube) into FILE (.png, .pdf or .svg)")
    plot.set_defaults(func=cmd_plot)

    cal = sub.add_parser("calibrate", help="per-joint detection thresholds from free-motion explorations")
    cal.add_argument("scenario", nargs="?", default=str(DEFAULT_SCENARIO),
                     help="localization scenario (default: the built-in one); its sensing and detector gain")
    cal.add_argument("--variant", help="whose exploration (default: the first variant)")
    cal.add_argument("--runs", type=int, default=40, help="calibration runs (0..runs-1; default 40)")
    cal.add_argument("--held-out", type=int, default=110,
                     help="runs that check the thresholds (default 110: 3.6 h of motion at 120 s, so that no false "
                          "alarm bounds the rate below 1 per hour at 95 %%)")
    cal.add_argument("--seconds", type=float, default=120.0, help="robot time per run [s] (default 120)")
    cal.add_argument("--rate", type=float, default=0.0,
                     help="false alarms per hour of motion allowed on the calibration runs (default 0)")
    cal.add_argument("--margin", type=float, default=1.5, help="thresholds = margin x that level (default 1.5)")
    cal.add_argument("--workers", type=int, help=workers_help + ")")
    cal.add_argument("--out", help="output directory (default: runs/<scenario name>-calibration)")
    cal.add_argument("--quiet", action="store_true", help="no progress bar")
    _allow_policy_code(cal)
    cal.set_defaults(func=cmd_calibrate)

    bench = sub.add_parser("bench", help="measure control-step rates against the reference path")
    bench.add_argument("--json", action="store_true", help="print one JSON object")
    bench.add_argument("--repeats", type=int, default=5, help="timed repeats, the median reported (default 5)")
    bench.add_argument("--steps", type=int, default=300, help="control steps per repeat (default 300)")
    bench.add_argument("--threads", type=int, default=2, help="numba threads of the second column (default 2)")
    instead = bench.add_mutually_exclusive_group()
    instead.add_argument("--realtime", type=float, metavar="SECONDS",
                         help="instead: the real-time factor of a localization run of SECONDS robot time "
                              "(--repeats runs per thread count)")
    instead.add_argument("--startup", action="store_true",
                         help="instead: the seconds a fresh process takes to its first trial (imports, the "
                              "default scenario's rehearsal, trial 0's scene), kernels cached (--repeats "
                              "processes, after one that fills the cache if need be)")
    bench.set_defaults(func=cmd_bench)
    return p


def main(argv: list[str] | None = None) -> int:
    try:
        args = build_parser().parse_args(argv)
    except SystemExit as exc:  # argparse: --help, or a bad argument (already printed)
        return int(exc.code or 0)
    try:
        status = args.func(args)
        sys.stdout.flush()
        return status
    except BrokenPipeError:  # whoever read stdout went away (wbloc ... | head): as a shell's pipeline ends
        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
        return 128 + signal.SIGPIPE
    except InputError as exc:
        print(f"wbloc: error: {exc}", file=sys.stderr)
        return 2
    except (StorageError, ExecutorError) as exc:
        print(f"wbloc: error: {exc}", file=sys.stderr)
        return 1
    except KeyboardInterrupt:
        print("wbloc: interrupted", file=sys.stderr)
        return 130
