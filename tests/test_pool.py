"""A process-pool batch survives the death of its own workers: real batches whose workers, resource
tracker or trials are killed with SIGKILL, as the kernel's OOM killer or a user's ``kill -9`` does."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import psutil
import pytest

from wbloc import RunDir
from wbloc.batch import runner
from wbloc.batch.executors import WorkerLost, make_executor
from wbloc.batch.runner import LOSSES_TO_FAIL, MIN_AHEAD, run_batch
from wbloc.cli import main
from wbloc.errors import ExecutorError
from wbloc.experiments.records import FailedTrial
from wbloc.experiments.scenario import read_scenario
from wbloc.experiments.seeds import trial_seed

def _start(path: Path, out: Path, *extra: str) -> subprocess.Popen:
    return subprocess.Popen([sys.executable, "-m", "wbloc", "run", str(path), "--out", str(out), "--quiet",
                             "--workers", "2", *extra], stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)


def _jobs(out: Path) -> list[tuple[str, int]]:
    """The (variant, trial) of every line of trials.jsonl, in order."""
    records = out / "trials.jsonl"
    if not records.exists():
        return []
    return [(r["variant"], r["trial"]) for r in map(json.loads, records.read_text().splitlines())]


def _wait(condition, timeout: float = 300) -> None:  # noqa: ANN001 - a callable returning a truth value
    deadline = time.time() + timeout
    while time.time() < deadline and not condition():
        time.sleep(0.05)
    assert condition()


def _wait_for_holder(batch: subprocess.Popen, folder: Path, exclude: int, timeout: float = 300) -> psutil.Process:
    """A live pool worker of ``batch`` (not ``exclude``) that holds a trial (its ``holding-<pid>`` file in
    ``folder``, which the policy writes)."""
    deadline = time.time() + timeout
    while time.time() < deadline:
        if batch.poll() is not None:
            raise AssertionError(f"the batch ended ({batch.returncode}): {batch.stderr.read()}")
        for worker in _children(batch.pid, "spawn_main"):
            if worker.pid != exclude and (folder / f"holding-{worker.pid}").exists():
                return worker
        time.sleep(0.05)
    raise AssertionError("no worker of the batch came to hold a trial")


def _children(parent: int, name: str) -> list[psutil.Process]:
    """The child processes of ``parent`` whose command line holds ``name`` (spawn_main: a pool worker)."""
    found = []
    for child in psutil.Process(parent).children():
        try:
            if name in " ".join(child.cmdline()):
                found.append(child)
        except psutil.Error:  # gone
            pass
    return found


def _lines(out: Path) -> list[str]:
    return sorted((out / "trials.jsonl").read_text().splitlines())


#: What the records name variant 'active' driven by the policy file (policy.py): by the policy that drove it.
DRIVEN = "policy-active"


POLICY = """\
import os
import signal
import time
from pathlib import Path

from wbloc import Explorer

HERE = Path(__file__).parent


def make_policy(context):
    \"\"\"HEDAC; a trial whose seed is in {kill} kills its own process while the file 'kill' exists, one
    in {hold} waits while the file 'hold' exists.\"\"\"
    seed = context.rng.bit_generator.seed_seq.entropy
    if seed in {kill} and (HERE / "kill").exists():
        os.kill(os.getpid(), signal.SIGKILL)
    if seed in {hold} and (HERE / "hold").exists():
        (HERE / f"holding-{{os.getpid()}}").touch()  # this worker now holds
    while seed in {hold} and (HERE / "hold").exists():
        time.sleep(0.05)
    KEPT.append(b"\\1" * ({leak_mib} << 20))  # what a leaky trial leaves behind in its process
    return Explorer.from_context(context)


KEPT = []
"""


def _policy(path: Path, kill: range = range(0), hold: range = range(0), leak_mib: int = 0) -> tuple[str, ...]:
    """Arguments that drive variant 'active' of ``path`` by POLICY, killing trials ``kill``, holding
    ``hold`` and leaving ``leak_mib`` behind in the worker at every trial."""
    seed = read_scenario(path).scenario.run.seed
    policy = path.with_name("policy.py")
    policy.write_text(POLICY.format(kill={trial_seed(seed, t) for t in kill} or "()",
                                    hold={trial_seed(seed, t) for t in hold} or "()", leak_mib=leak_mib))
    return "--variant", "active", "--policy", f"{policy}:make_policy"


def test_killing_the_resource_tracker_then_one_worker_then_the_other_loses_nothing(small_scenario, tmp_path) -> None:
    trials, free = 44, 40
    path = small_scenario("planar_x_global", steps=20, trials=trials)
    extra = _policy(path, hold=range(free, trials))
    (tmp_path / "hold").touch()  # trials from `free` on wait: the batch is still running at the second kill
    out = tmp_path / "run"
    batch = _start(path, out, *extra)
    _wait(lambda: len(_jobs(out)) >= 2 and len(_children(batch.pid, "spawn_main")) == 2)
    first, other = _children(batch.pid, "spawn_main")
    (tracker,) = _children(batch.pid, "resource_tracker")
    tracker.kill()
    first.kill()
    # the first worker's trial is submitted again behind those submitted (a few per worker ahead): so
    # it is one that does not wait, and it runs again before the other worker waits in another
    assert len(_jobs(out)) + MIN_AHEAD + 2 < free
    # then a worker of the batch other than the killed one holds a trial (held trials come last, so every free
    # trial has been handed out): kill it while it holds
    holding = _wait_for_holder(batch, tmp_path, exclude=first.pid)
    holding.kill()
    (tmp_path / "hold").unlink()
    _, err = batch.communicate(timeout=300)
    assert batch.returncode == 0 and err == "", err
    assert sorted(_jobs(out)) == [(DRIVEN, t) for t in range(trials)]  # every trial, once
    assert main(["run", str(path), "--out", str(tmp_path / "reference"), "--quiet", *extra]) == 0
    assert _lines(out) == _lines(tmp_path / "reference")


def _dies_every_time(path, out, extra, resume: bool) -> None:  # noqa: ANN001 - paths and arguments
    """A batch whose trial 3 kills its worker each time: it fails once, after LOSSES_TO_FAIL losses; the others
    are recorded."""
    batch = _start(path, out, *extra, *(("--resume",) if resume else ()))
    _, err = batch.communicate(timeout=300)
    assert batch.returncode == 1
    assert err.splitlines() == [f"1 trial(s) failed: see the 'error' field in {out / 'trials.jsonl'}"], err
    lines = [json.loads(line) for line in (out / "trials.jsonl").read_text().splitlines()]
    assert sorted((r["variant"], r["trial"]) for r in lines) == [(DRIVEN, t) for t in range(5)]
    (failed,) = [r for r in lines if "error" in r]
    assert failed["trial"] == 3 and "SIGKILL" in failed["error"] and f"{LOSSES_TO_FAIL} times" in failed["error"]


def test_a_trial_that_kills_its_worker_every_time_fails_once(small_scenario, tmp_path) -> None:
    path = small_scenario("planar_x_global", steps=30, trials=5)
    extra = _policy(path, kill=range(3, 4))
    (tmp_path / "kill").touch()
    _dies_every_time(path, tmp_path / "run", extra, resume=False)


@pytest.mark.slow  # 25 s of respawned workers; the default suite has the first run alone (the test above)
def test_a_trial_that_kills_its_worker_every_time_fails_once_and_a_rerun_replaces_it(small_scenario,
                                                                                     tmp_path) -> None:
    path = small_scenario("planar_x_global", steps=30, trials=5)
    extra = _policy(path, kill=range(3, 4))
    (tmp_path / "kill").touch()
    out = tmp_path / "run"
    for attempt in range(2):  # the run, then a resume that meets the same death
        _dies_every_time(path, out, extra, resume=bool(attempt))
    (tmp_path / "kill").unlink()
    batch = _start(path, out, *extra, "--resume")
    _, err = batch.communicate(timeout=300)
    assert batch.returncode == 0 and err == "", err
    assert main(["run", str(path), "--out", str(tmp_path / "reference"), "--quiet", *extra]) == 0
    assert _lines(out) == _lines(tmp_path / "reference")  # the success replaced the failure, in place
    assert len(RunDir(out).read_records()[0]) == 5


def _rss(process: psutil.Process) -> int:
    """The resident set of a process [bytes] (0 if it is gone)."""
    try:
        return process.memory_info().rss
    except psutil.Error:
        return 0


def _peaks_stay_flat(small_scenario, tmp_path, trials: int) -> None:  # noqa: ANN001 - the fixture
    """A batch of 3 x ``trials`` short trials on two workers (run in a thread of this process, whose
    children they are): the workers' peak resident memory over the last half of the trials is that
    of the second quarter (the first quarter has loaded everything)."""
    scenario = read_scenario(small_scenario("planar_x_global", steps=5, trials=trials)).scenario
    out = tmp_path / "run"
    with ThreadPoolExecutor(1) as thread:
        batch = thread.submit(run_batch, scenario, out, workers=2, progress=False)
        samples = []  # (trials recorded, the largest resident set of a worker [bytes])
        while not batch.done():
            time.sleep(0.01)  # a quarter of the short trials can pass within a tenth of a second
            rss = [_rss(p) for p in _children(os.getpid(), "spawn_main")]
            if (out / "trials.jsonl").exists():
                samples.append(((out / "trials.jsonl").read_bytes().count(b"\n"), max(rss, default=0)))
        assert batch.result()[1] == 0
    total = 3 * trials
    quarters = [max((rss for n, rss in samples if q * total <= 4 * n < (q + 1) * total), default=0) for q in range(4)]
    print(f"\n{total} trials, {len(samples)} samples: workers' peak RSS per quarter of the trials [MiB]:",
          " ".join(f"{q / 2**20:.1f}" for q in quarters))
    assert all(quarters[1:])
    assert max(quarters[2:]) <= quarters[1] * 1.02


def test_the_workers_memory_stays_flat_over_a_batch(small_scenario, tmp_path) -> None:
    _peaks_stay_flat(small_scenario, tmp_path, 60)


@pytest.mark.slow
def test_the_workers_memory_stays_flat_over_thousands_of_trials(small_scenario, tmp_path) -> None:
    _peaks_stay_flat(small_scenario, tmp_path, 1000)


def test_a_worker_that_dies_fails_only_its_own_job_and_is_replaced() -> None:
    with make_executor("process", 2) as pool:
        slow = pool.executor.submit(time.sleep, 0.5)  # on one worker while the other dies
        dead = pool.executor.submit(signal.raise_signal, signal.SIGKILL)
        with pytest.raises(WorkerLost, match="killed by SIGKILL") as lost:
            dead.result(timeout=300)
        assert slow.result(timeout=300) is None
        gone = int(str(lost.value).split()[2])  # "worker process PID was killed by SIGKILL"
        pids = [job.result(timeout=300) for job in [pool.executor.submit(os.getpid) for _ in range(4)]]
        assert gone not in pids and all(psutil.pid_exists(pid) for pid in pids)


def test_an_executor_that_takes_no_more_trials_is_an_error_not_a_failed_trial() -> None:
    with make_executor("process", 2) as pool:
        pool.executor.shutdown()
        with pytest.raises(ExecutorError, match="takes no more trials"):
            next(runner._records(None, iter([("single", 0)]), pool, 1))


def test_compaction_keeps_the_last_line_of_each_trial_and_every_damaged_line(tmp_path) -> None:
    rundir = RunDir(tmp_path)
    lines = [json.dumps(FailedTrial(variant="v", trial=0, error="first").to_dict()),
             json.dumps(FailedTrial(variant="v", trial=1, error="only").to_dict()),
             "not a record",
             json.dumps(FailedTrial(variant="v", trial=0, error="rerun").to_dict())]
    (tmp_path / "trials.jsonl").write_text("\n".join(lines) + "\n")
    assert [r.error for r in rundir.latest()] == ["rerun", "only"]
    rundir.compact()
    assert (tmp_path / "trials.jsonl").read_text().splitlines() == lines[1:]
    assert [r.error for r in rundir.latest()] == ["rerun", "only"] and len(rundir.read_records()[1]) == 1


def test_a_worker_whose_memory_grows_is_replaced(small_scenario, tmp_path) -> None:
    leak, trials = 40, 16  # MiB per trial: a worker that ran all its 8 trials would hold 320 MiB more
    path = small_scenario("planar_x_global", steps=5, trials=trials)
    out = tmp_path / "run"
    batch = _start(path, out, *_policy(path, leak_mib=leak))
    workers = set()
    while batch.poll() is None:
        workers |= {p.pid for p in _children(batch.pid, "spawn_main")}
        time.sleep(0.05)
    assert batch.returncode == 0 and batch.stderr.read() == ""
    assert sorted(_jobs(out)) == [(DRIVEN, t) for t in range(trials)]
    assert len(workers) > 2  # some retired once their peak had grown by RETIRE_GROWTH_MIB (after 2-5 trials)
