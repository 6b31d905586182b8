"""Many trials: seeded jobs on an executor, results written as they finish, resumable.

Layout of an output directory:
  trials.jsonl   one JSON record per finished (variant, trial), appended and flushed at once
  .parts/        per-trial arrays (metric curve, joint path) written atomically
  curves.npz     the metric curves gathered per variant (trials x steps)
  summary.json   statistics per variant
"""

from __future__ import annotations

import json
import multiprocessing
import os
import traceback
from contextlib import contextmanager
from concurrent.futures import Executor, Future, ProcessPoolExecutor, as_completed
from dataclasses import dataclass
from pathlib import Path
from typing import Iterator

import numpy as np
from tqdm import tqdm

from wbloc import kernels
from wbloc.scenario import Scenario
from wbloc.trial import TrialResult, run_coverage_trial

Job = tuple[str, int]  # (variant, trial)


def run_job(scenario: Scenario, variant: str, trial: int) -> TrialResult:
    """One trial of the scenario's kind; runs in a worker process. Trial 0 of a
    localization variant also renders the scene at its end."""
    if scenario.kind == "localization":
        from wbloc.localization import run_localization_trial

        return run_localization_trial(scenario, variant, trial, snapshot=trial == 0)
    return run_coverage_trial(scenario, variant, trial)


def _safe_job(scenario: Scenario, variant: str, trial: int, threads: int = 1) -> TrialResult | dict:
    """A trial that raises becomes a record carrying its error; the batch goes on.

    ``threads``: numba threads of the trial's kernels (the records do not depend on it).
    """
    kernels.set_threads(threads)
    try:
        return run_job(scenario, variant, trial)
    except Exception as exc:  # noqa: BLE001 - any failure of one trial is data
        return {"variant": variant, "trial": trial, "error": f"{type(exc).__name__}: {exc}",
                "traceback": traceback.format_exc(limit=5)}


@dataclass
class Results:
    """What is on disk in an output directory."""

    out: Path

    @property
    def records_path(self) -> Path:
        return self.out / "trials.jsonl"

    @property
    def parts(self) -> Path:
        return self.out / ".parts"

    def records(self) -> list[dict]:
        """Complete lines of trials.jsonl; a torn last line (killed mid-write) is skipped."""
        if not self.records_path.exists():
            return []
        out = []
        for line in self.records_path.read_text().splitlines():
            try:
                out.append(json.loads(line))
            except json.JSONDecodeError:
                continue
        return out

    def repair(self) -> None:
        """Cut a torn last line (the batch was killed mid-write) so that appends start clean."""
        if not self.records_path.exists():
            return
        data = self.records_path.read_bytes()
        if data and not data.endswith(b"\n"):
            with self.records_path.open("r+b") as f:
                f.truncate(data.rfind(b"\n") + 1)

    def latest(self) -> list[dict]:
        """One record per (variant, trial): the last written (a rerun supersedes an error)."""
        by_job = {(r["variant"], r["trial"]): r for r in self.records()}
        return sorted(by_job.values(), key=lambda r: (r["variant"], r["trial"]))

    def done(self) -> set[Job]:
        return {(r["variant"], r["trial"]) for r in self.latest() if "error" not in r}

    def save_arrays(self, result: TrialResult) -> None:
        self.parts.mkdir(exist_ok=True)
        name = f"{result.record['variant']}--{result.record['trial']}"
        tmp = self.parts / f"{name}.tmp.npz"
        arrays = {"curve": result.curve}
        if result.record["trial"] == 0:
            arrays["path"] = result.path
        np.savez(tmp, **arrays)
        os.replace(tmp, self.parts / f"{name}.npz")
        if result.image is not None:
            from wbloc.render import save_image

            save_image(result.image, self.out / f"touch-{name}.png")

    def gather_curves(self, scenario: Scenario) -> dict[str, np.ndarray]:
        """curves.npz: per variant a (trials x steps) array in trial order, and trial 0's path."""
        out: dict[str, np.ndarray] = {}
        for v in scenario.variants:
            rows, trials = [], []
            for t in range(scenario.run.trials):
                part = self.parts / f"{v.name}--{t}.npz"
                if part.exists():
                    with np.load(part) as z:
                        rows.append(z["curve"])
                        if "path" in z:
                            out[f"path/{v.name}"] = z["path"]
                    trials.append(t)
            if rows:
                width = max(len(r) for r in rows)  # localization trials stop at the touch
                out[v.name] = np.stack([np.pad(r, (0, width - len(r)), constant_values=np.nan) for r in rows])
                out[f"trials/{v.name}"] = np.array(trials)
        np.savez(self.out / "curves.npz", **out)
        return out


@contextmanager
def make_executor(kind: str, workers: int, scheduler: str | None = None) -> Iterator[Executor | None]:
    """Where trials run: None (inline, one process), a spawn process pool, or a Dask cluster.

    Every worker builds its own PyBullet clients. ``dask`` without a scheduler
    address starts a LocalCluster of ``workers`` processes; its nanny's
    MALLOC_TRIM_THRESHOLD_ (which doubles a PyBullet trial's time) is unset.
    """
    if kind == "dask":
        import dask
        from distributed import Client, LocalCluster

        with dask.config.set({"distributed.nanny.pre-spawn-environ.MALLOC_TRIM_THRESHOLD_": None}):
            if scheduler:
                client = Client(scheduler)
                cluster = None
            else:
                cluster = LocalCluster(n_workers=workers, threads_per_worker=1, processes=True,
                                       dashboard_address=None)
                client = Client(cluster)
            try:
                yield client.get_executor(pure=False)
            finally:
                client.close()
                if cluster is not None:
                    cluster.close()
    elif workers <= 1:
        yield None
    else:
        pool = ProcessPoolExecutor(max_workers=workers, mp_context=multiprocessing.get_context("spawn"))
        try:
            yield pool
        finally:
            pool.shutdown(wait=True, cancel_futures=True)


def _results(scenario: Scenario, jobs: list[Job], executor: Executor | None,
             threads: int) -> Iterator[TrialResult | dict]:
    if executor is None:
        for variant, trial in jobs:
            yield _safe_job(scenario, variant, trial, threads)
        return
    futures: dict[Future, Job] = {executor.submit(_safe_job, scenario, v, t, threads): (v, t) for v, t in jobs}
    try:
        for fut in as_completed(futures):
            try:
                yield fut.result()
            except Exception as exc:  # noqa: BLE001 - the worker itself died (crash, OOM, lost node)
                variant, trial = futures[fut]
                yield {"variant": variant, "trial": trial, "error": f"worker lost: {type(exc).__name__}: {exc}"}
    finally:
        for fut in futures:
            fut.cancel()


def run_batch(scenario: Scenario, out: Path, *, workers: int = 1, resume: bool = False, progress: bool = True,
              threads: int = 1, executor: str = "process", scheduler: str | None = None) -> tuple[list[dict], int]:
    """Run every missing (variant, trial); returns all records on disk and the number that failed now.

    Each finished trial is appended to trials.jsonl and flushed at once, so a
    killed batch loses only the trials in flight; ``resume`` skips the
    (variant, trial) pairs already recorded without error.
    """
    res = Results(out)
    out.mkdir(parents=True, exist_ok=True)
    res.repair()
    done = res.done() if resume else set()
    jobs = [(v.name, t) for v in scenario.variants for t in range(scenario.run.trials) if (v.name, t) not in done]
    failed = found = 0
    bar = tqdm(total=len(jobs), disable=not progress, unit="trial", dynamic_ncols=True)
    try:
        with make_executor(executor, workers, scheduler) as pool, res.records_path.open("a") as sink:
            for result in _results(scenario, jobs, pool, threads):
                if isinstance(result, dict):
                    record = result
                    failed += 1
                else:
                    res.save_arrays(result)
                    record = result.record
                found += bool(record.get("found"))
                sink.write(json.dumps(record) + "\n")
                sink.flush()
                bar.update(1)
                bar.set_postfix({"found": found, "failed": failed} if scenario.kind == "localization"
                                else {"failed": failed}, refresh=False)
    finally:
        bar.close()
    return res.latest(), failed
