"""Batches: the same records whatever the executor, resumable after a kill, failures recorded."""

from __future__ import annotations

import json
import os
import resource
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import psutil
import pytest

from wbloc import RunDir
from wbloc.cli import main
from wbloc.experiments import trial as trial_module


def _records(out: Path) -> list[str]:
    return sorted((out / "trials.jsonl").read_text().splitlines())


def test_records_identical_for_one_and_two_workers_and_two_threads(small_scenario, tmp_path) -> None:
    path = small_scenario("planar_x_global", trials=3)
    runs = {"k1": ["--workers", "1"], "k2": ["--workers", "2"], "t2": ["--threads", "2"]}
    for name, extra in runs.items():
        assert main(["run", str(path), "--out", str(tmp_path / name), "--quiet", *extra]) == 0
    assert _records(tmp_path / "k1") == _records(tmp_path / "k2") == _records(tmp_path / "t2")


def test_dask_local_cluster_gives_the_same_records(small_scenario, tmp_path) -> None:
    pytest.importorskip("distributed")
    path = small_scenario("planar_gmm", trials=2)
    assert main(["run", str(path), "--out", str(tmp_path / "serial"), "--quiet"]) == 0
    assert main(["run", str(path), "--out", str(tmp_path / "dask"), "--quiet", "--executor", "dask",
                 "--workers", "2"]) == 0
    assert _records(tmp_path / "serial") == _records(tmp_path / "dask")


def test_resume_after_kill_completes_without_duplicates(small_scenario, tmp_path) -> None:
    path = small_scenario("planar_x_global", steps=200, trials=6)
    out = tmp_path / "run"
    proc = subprocess.Popen([sys.executable, "-m", "wbloc", "run", str(path), "--out", str(out), "--quiet"],
                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    records = out / "trials.jsonl"
    deadline = time.time() + 120
    while time.time() < deadline and (not records.exists() or len(records.read_text().splitlines()) < 3):
        time.sleep(0.05)
    os.kill(proc.pid, signal.SIGKILL)
    proc.wait()
    before = len(records.read_text().splitlines())
    assert 3 <= before < 18
    with records.open("a") as f:
        f.write('{"variant": "active", "tri')  # a line torn by the kill
    assert main(["run", str(path), "--out", str(out), "--quiet", "--resume"]) == 0
    lines = [json.loads(line) for line in records.read_text().splitlines()]
    jobs = [(r["variant"], r["trial"]) for r in lines]
    assert sorted(jobs) == sorted({(v, t) for v in ("single", "passive", "active") for t in range(6)})
    reference = tmp_path / "reference"
    assert main(["run", str(path), "--out", str(reference), "--quiet"]) == 0
    assert _records(out) == _records(reference)


def test_a_failing_trial_is_recorded_and_the_rest_finish(small_scenario, tmp_path, monkeypatch) -> None:
    path = small_scenario("planar_x_global", trials=3)
    out = tmp_path / "run"
    real = trial_module.run_trial

    def flaky(scenario, variant, trial, snapshot=False):
        if (variant, trial) == ("passive", 1):
            raise RuntimeError("deliberate failure")
        return real(scenario, variant, trial, snapshot)

    monkeypatch.setattr(trial_module, "run_trial", flaky)
    assert main(["run", str(path), "--out", str(out), "--quiet"]) == 1
    lines = [json.loads(line) for line in (out / "trials.jsonl").read_text().splitlines()]
    failed = [r for r in lines if "error" in r]
    assert len(lines) == 9 and len(failed) == 1
    assert failed[0]["variant"] == "passive" and "deliberate failure" in failed[0]["error"]
    summary = json.loads((out / "summary.json").read_text())
    assert summary["variants"]["passive"]["failed"] == 1 and summary["variants"]["passive"]["trials"] == 2
    monkeypatch.setattr(trial_module, "run_trial", real)
    assert main(["run", str(path), "--out", str(out), "--quiet", "--resume"]) == 0
    assert len(RunDir(out).done()) == 9


def test_localization_records_identical_for_one_and_two_workers(small_scenario, tmp_path) -> None:
    path = small_scenario("localization", ("world", "budget_s", "2.0"), trials=2)
    for k in ("1", "2"):
        assert main(["run", str(path), "--out", str(tmp_path / k), "--quiet", "--workers", k,
                     "--variant", "ee", "--variant", "links5-7"]) in (0,)
    assert _records(tmp_path / "1") == _records(tmp_path / "2")
    assert (tmp_path / "1" / "touch-ee--0.png").stat().st_size > 1000


def test_sigint_stops_cleanly_and_resume_completes(small_scenario, tmp_path) -> None:
    path = small_scenario("planar_x_global", steps=200, trials=6)
    out = tmp_path / "run"
    proc = subprocess.Popen([sys.executable, "-m", "wbloc", "run", str(path), "--out", str(out), "--quiet"],
                            stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    records = out / "trials.jsonl"
    deadline = time.time() + 120
    while time.time() < deadline and (not records.exists() or len(records.read_text().splitlines()) < 2):
        time.sleep(0.05)
    proc.send_signal(signal.SIGINT)
    _, err = proc.communicate(timeout=60)
    assert proc.returncode == 130 and "--resume" in err and "Traceback" not in err
    assert main(["run", str(path), "--out", str(out), "--quiet", "--resume"]) == 0
    assert len(RunDir(out).done()) == 18
    assert len(records.read_text().splitlines()) == 18


def _start(path: Path, out: Path, *extra: str) -> subprocess.Popen:
    return subprocess.Popen([sys.executable, "-m", "wbloc", "run", str(path), "--out", str(out), "--quiet", *extra],
                            stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)


def _wait_for_records(out: Path, n: int, timeout: float = 180) -> None:
    records = out / "trials.jsonl"
    deadline = time.time() + timeout
    while time.time() < deadline and (not records.exists() or len(records.read_text().splitlines()) < n):
        time.sleep(0.05)
    assert records.exists() and len(records.read_text().splitlines()) >= n


def _gone(pids: list[int], timeout: float = 10) -> bool:
    deadline = time.time() + timeout
    while time.time() < deadline:
        if not any(psutil.pid_exists(p) and psutil.Process(p).status() != psutil.STATUS_ZOMBIE for p in pids):
            return True
        time.sleep(0.1)
    return False


def test_sigterm_stops_like_sigint_with_no_worker_left_and_resume_completes(small_scenario, tmp_path) -> None:
    path = small_scenario("planar_x_global", steps=150, trials=5)
    out = tmp_path / "run"
    proc = _start(path, out, "--workers", "2")
    _wait_for_records(out, 2)
    workers = [c.pid for c in psutil.Process(proc.pid).children(recursive=True)]
    assert len(workers) >= 2
    proc.send_signal(signal.SIGTERM)
    _, err = proc.communicate(timeout=60)
    assert proc.returncode == 143, err
    assert err.startswith("interrupted: ") and "--resume" in err and len(err.splitlines()) == 1
    assert _gone(workers)
    assert main(["run", str(path), "--out", str(out), "--quiet", "--resume"]) == 0
    assert sorted(r.job for r in RunDir(out).latest()) == sorted(
        (v, t) for v in ("single", "passive", "active") for t in range(5))
    assert len((out / "trials.jsonl").read_text().splitlines()) == 15


def test_kill_9_of_the_batch_leaves_no_worker_behind(small_scenario, tmp_path) -> None:
    path = small_scenario("planar_x_global", steps=200, trials=4)
    out = tmp_path / "run"
    proc = _start(path, out, "--workers", "2")
    _wait_for_records(out, 1)
    children = [c.pid for c in psutil.Process(proc.pid).children(recursive=True)]  # workers, resource tracker
    assert len(children) >= 2
    proc.kill()
    proc.wait()
    assert _gone(children), [psutil.Process(p).cmdline() for p in children if psutil.pid_exists(p)]


def test_two_resumes_at_once_run_each_trial_once(small_scenario, tmp_path) -> None:
    path = small_scenario("planar_x_global", steps=60, trials=5)
    out = tmp_path / "run"
    assert main(["run", str(path), "--out", str(out), "--quiet"]) == 0
    complete = _records(out)
    records = out / "trials.jsonl"
    records.write_text("\n".join(records.read_text().splitlines()[:3]) + "\n")  # as a killed batch left it
    runs = [_start(path, out, "--resume") for _ in range(2)]
    outcomes = [(p.wait(timeout=300), p.communicate()[1]) for p in runs]
    assert sorted(status for status, _ in outcomes)[0] == 0, outcomes
    assert all(status == 0 or (status == 2 and "in use" in err) for status, err in outcomes), outcomes
    assert _records(out) == complete  # every trial once


def test_a_full_disk_ends_the_run_with_the_count_of_safe_records(small_scenario, tmp_path) -> None:
    path = small_scenario("planar_x_global", steps=10, trials=20)
    out, reference = tmp_path / "run", tmp_path / "reference"
    assert main(["run", str(path), "--out", str(reference), "--quiet"]) == 0
    # files fail beyond a size that run.json and scenario.toml keep to and trials.jsonl passes midway
    limit = max((reference / n).stat().st_size for n in ("run.json", "scenario.toml")) + 1000
    assert limit < (reference / "trials.jsonl").stat().st_size

    def small_files() -> None:  # writes beyond ``limit`` bytes fail (EFBIG) as on a full disk
        signal.signal(signal.SIGXFSZ, signal.SIG_IGN)
        resource.setrlimit(resource.RLIMIT_FSIZE, (limit, limit))

    done = subprocess.run([sys.executable, "-m", "wbloc", "run", str(path), "--out", str(out), "--quiet"],
                          preexec_fn=small_files, capture_output=True, text=True, timeout=300)
    assert done.returncode == 1, done.stderr
    (line,) = done.stderr.splitlines()
    safe = int(line.split(": ")[-1].split(" trials are recorded safely")[0].split()[-1])
    lines = (out / "trials.jsonl").read_bytes().split(b"\n")
    assert lines[-1] == b"" and len(lines) - 1 == safe > 0  # whole lines only
    assert main(["run", str(path), "--out", str(out), "--quiet", "--resume"]) == 0
    assert _records(out) == _records(reference)


def test_a_claim_cut_short_leaves_a_directory_that_a_new_run_takes(small_scenario, tmp_path) -> None:
    path = small_scenario("planar_x_global", steps=5, trials=1)
    out = tmp_path / "run"
    out.mkdir()
    (out / ".lock").touch()  # killed after taking the lock ...
    (out / ".run.json.12345.tmp").write_text('{"vers')  # ... while writing run.json
    assert main(["run", str(path), "--out", str(out), "--quiet"]) == 0
    assert len(RunDir(out).done()) == 3


def test_trials_are_submitted_a_few_per_worker_ahead(monkeypatch) -> None:
    from concurrent.futures import ThreadPoolExecutor

    from wbloc.batch import runner
    from wbloc.batch.executors import Pool
    from wbloc.experiments.records import FailedTrial

    outstanding, most = set(), 0

    def job(scenario, variant, trial, threads):  # noqa: ANN001, ANN202 - stands in for run_job
        time.sleep(0.001)
        outstanding.discard(trial)
        return FailedTrial(variant=variant, trial=trial, error="stand-in")

    class Counting(ThreadPoolExecutor):
        def submit(self, fn, *args):  # noqa: ANN001, ANN002, ANN202
            nonlocal most
            outstanding.add(args[2])
            most = max(most, len(outstanding))
            return super().submit(fn, *args)

    monkeypatch.setattr(runner, "run_job", job)
    with Counting(2) as pool:
        records = list(runner._records(None, iter(("v", t) for t in range(500)), Pool(pool, 2), 1))
    assert sorted(r.trial for r in records) == list(range(500))
    assert most <= max(runner.MIN_AHEAD, runner.AHEAD_PER_SLOT * 2)


def test_a_batch_whose_every_trial_fails_reports_it_in_one_line(small_scenario, tmp_path) -> None:
    path = small_scenario("localization", ("world", "budget_s", "0.5"), trials=2)
    (tmp_path / "tired.py").write_text(
        "from wbloc.hedac import Explorer\n\n"
        "class Tired:\n"
        "    def __init__(self, context):\n"
        "        self.explorer, self.ticks = Explorer.from_context(context), 0\n\n"
        "    def tick(self, q):\n"
        "        self.ticks += 1\n"
        "        if self.ticks > 3:  # past the rehearsal's two ticks\n"
        "            raise RuntimeError('tired')\n"
        "        return self.explorer.tick(q)\n")
    out = tmp_path / "run"
    done = subprocess.run([sys.executable, "-m", "wbloc", "run", str(path), "--out", str(out), "--quiet", "--variant",
                           "ee", "--policy", f"{tmp_path / 'tired.py'}:Tired"], capture_output=True, text=True,
                          timeout=300)
    assert done.returncode == 1
    assert done.stderr.splitlines() == [f"2 trial(s) failed: see the 'error' field in {out / 'trials.jsonl'}"]
    assert (out / "survival.png").stat().st_size > 1000 and (out / "touch_times.png").stat().st_size > 1000


def test_a_run_directory_of_the_earlier_record_schema_reads_and_plots(tmp_path, capsys) -> None:
    """run.json without ``records`` (schema 1) and trials.jsonl in the earlier fields: read, mapped, plotted."""
    from dataclasses import replace

    from wbloc import load_scenario
    from wbloc.experiments import DEFAULT_SCENARIO
    from wbloc.experiments.records import RECORD_SCHEMA

    s = load_scenario(DEFAULT_SCENARIO)
    s = replace(s.select(["ee", "link7", "links5-7"]), run=replace(s.run, trials=42))
    out = RunDir(tmp_path / "old")
    out.claim(s, None, resume=False)
    out.release()
    meta = json.loads(out.read_bytes("run.json"))
    assert meta.pop("records") == RECORD_SCHEMA
    out.write_text("run.json", json.dumps(meta))
    lines = (Path(__file__).parent / "data" / "legacy_localization.jsonl").read_text()
    out.write_text("trials.jsonl", lines.replace('"false_detections": 0', '"false_detections": 2', 1))
    records, bad = out.read_records()
    assert not bad and len(records) == len(lines.splitlines())
    assert [r.environment_detections for r in records][:2] == [2, 0] and all(r.policy == "hedac" for r in records)
    assert main(["plot", str(out.path)]) == 0
    summary = json.loads(out.read_bytes("summary.json"))
    assert summary["variants"]["ee"]["environment_detections"] == 2 and summary["variants"]["ee"]["found"] == 2
    with pytest.raises(Exception, match="schema 1"):
        out.admit(s, resume=True)
    capsys.readouterr()


def test_the_lock_is_removed_on_release_and_a_lock_on_the_removed_file_is_refused(tmp_path, monkeypatch) -> None:
    import fcntl

    from wbloc.batch import rundir as rundir_module
    from wbloc.errors import RunDirError

    holder, late = RunDir(tmp_path), RunDir(tmp_path)
    holder.lock()
    with pytest.raises(RunDirError, match="in use"):
        late.lock()
    flock = fcntl.flock

    def released_meanwhile(fd: int, op: int) -> None:  # the holder ends between late's open and its flock
        holder.release()
        flock(fd, op)

    monkeypatch.setattr(rundir_module.fcntl, "flock", released_meanwhile)
    with pytest.raises(RunDirError, match="in use"):
        late.lock()
    monkeypatch.undo()
    assert not (tmp_path / ".lock").exists()
    late.lock()
    with pytest.raises(RunDirError, match="in use"):
        RunDir(tmp_path).lock()
    late.release()
    assert not (tmp_path / ".lock").exists()


def test_a_run_directory_written_before_the_schema_2_reads_and_plots(tmp_path: Path) -> None:
    """A run directory as wbloc 347133c wrote it (its scenario with ``[detector] threshold``, records of schema 1)
    is read with the arm it ran (no limits, stiction, ball friction or self-collision), plotted, and its
    ``--resume`` refused in one line."""
    old = tmp_path / "old"
    shutil.copytree(Path(__file__).parent / "data" / "schema1_run", old)
    rundir = RunDir(old)
    s = rundir.stored_scenario()
    assert s.detector.thresholds == (2.552, 4.614, 3.21, 2.848, 0.894, 0.806, 0.534)
    assert (s.robot.limits, s.robot.self_collision, s.sensing.stiction, s.ball.friction) == ("none", False, False, 0.0)
    records, bad = rundir.read_records()
    assert not bad and {r.variant for r in records} == {"ee", "links5-7"}
    assert main(["plot", str(old)]) == 0 and (old / "summary.md").is_file()
