"""Where trials run: inline, a pool of spawned worker processes on this machine, or a Dask cluster.

No worker outlives its batch. Pool workers leave SIGINT to the batch, exit by
themselves within :data:`PARENT_CHECK_S` once their parent is gone (even after
``kill -9`` of the parent), and are terminated when the batch stops early (an
interrupt, a full disk); a Dask batch that stops early cancels its futures on
the cluster. A pool worker that dies (``kill -9``, the kernel's OOM killer)
fails only the job it was running, with :class:`WorkerLost`, and is replaced;
the others run on. A Dask scheduler that does not answer within the timeout is
an input error, raised before anything is written.
"""

from __future__ import annotations

import asyncio
import logging
import multiprocessing
import os
import pickle
import queue
import resource
import signal
import threading
import time
import warnings
from concurrent.futures import CancelledError, Executor, Future, ThreadPoolExecutor
from contextlib import contextmanager
from functools import partial
from multiprocessing import resource_tracker
from multiprocessing.connection import Connection
from multiprocessing.process import BaseProcess
from typing import Any, Callable, Iterator, NamedTuple

from wbloc.errors import InputError

#: How often a pool worker checks that the process that started it is alive [s].
PARENT_CHECK_S = 0.25
#: How long a pool worker told to end (its pipe closed) may take before it is terminated [s].
STOP_TIMEOUT_S = 10.0
#: A pool worker whose peak memory has grown by this much since its first job is replaced [MiB]
#: (localization trials leave memory behind in their process).
RETIRE_GROWTH_MIB = 64
#: Starts of a worker that is killed while it starts, at most, before the pool gives up.
START_ATTEMPTS = 3
#: How long to wait for a Dask scheduler to answer [s] (``wbloc run --scheduler-timeout``).
SCHEDULER_TIMEOUT_S = 10.0


class WorkerLost(Exception):
    """The worker process running a job died before it answered (killed, out of memory): the job may run again."""


class Pool(NamedTuple):
    """An executor (None: trials run inline), how many trials it runs at once, and what a job's
    future raises when the executor itself found the job to kill every worker that ran it."""

    executor: Executor | None
    slots: int
    killers: tuple[type[BaseException], ...] = ()


def _watch_parent(parent: int) -> None:
    while os.getppid() == parent:
        time.sleep(PARENT_CHECK_S)
    os._exit(1)  # the batch is gone: nobody will read this worker's result


def _init_worker(parent: int) -> None:
    """Start of a pool worker: a terminal's Ctrl-C is for the batch to handle; exit when ``parent`` dies."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    threading.Thread(target=_watch_parent, args=(parent,), name="wbloc-parent-watch", daemon=True).start()


def _work(conn: Connection, parent: int) -> None:
    """A pool worker's life: say it is ready (an empty message), then run each call that comes down
    ``conn`` and send back (True, its result) or (False, what it raised), and whether it retires (its
    peak memory has grown by RETIRE_GROWTH_MIB since its first call), until the pool closes its end."""
    _init_worker(parent)
    conn.send_bytes(b"")
    first_peak = None
    while True:
        try:
            job = conn.recv_bytes()
        except (EOFError, OSError):
            return
        try:
            ok, value = True, pickle.loads(job)()
        except BaseException as exc:  # noqa: BLE001 - for the caller to judge
            ok, value = False, exc
        peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss  # KiB on Linux
        first_peak = first_peak or peak
        retire = peak - first_peak > RETIRE_GROWTH_MIB * 1024
        try:
            answer = pickle.dumps((ok, value, retire), pickle.HIGHEST_PROTOCOL)
        except Exception as exc:  # noqa: BLE001 - a result or an exception that cannot be pickled
            answer = pickle.dumps((False, RuntimeError(f"{type(exc).__name__}: {exc}"), retire))
        try:
            conn.send_bytes(answer)
        except OSError:
            return


def _end(process: BaseProcess) -> None:
    """Wait for a worker process that has been told to end (or has died); terminate it if it lingers."""
    process.join(STOP_TIMEOUT_S)
    if process.is_alive():
        process.terminate()
        process.join()


def _death(process: BaseProcess) -> str:
    """How a worker process ended, in words (it has been joined)."""
    code = process.exitcode
    if code is not None and code < 0:
        return f"was killed by {signal.Signals(-code).name}"
    return f"exited with status {code}"


class _Worker(NamedTuple):
    process: BaseProcess
    conn: Connection


class WorkerPool(Executor):
    """``workers`` spawned processes, each running one job at a time; a worker that dies, or whose
    memory has grown by RETIRE_GROWTH_MIB, is replaced.

    A thread of this process serves each worker: it hands it the next job
    through a pipe and waits for the answer, so the job of a worker that dies is
    known and only its future fails (:class:`WorkerLost`); the other workers go
    on. Pipes rather than multiprocessing queues: nothing is registered with
    multiprocessing's resource tracker, so a tracker that was killed (and is
    relaunched by the next spawn) has nothing to unregister and complain about.
    """

    def __init__(self, workers: int) -> None:
        self._context = multiprocessing.get_context("spawn")
        self._jobs: queue.SimpleQueue[tuple[Future, Callable[[], Any]] | None] = queue.SimpleQueue()
        self._processes: set[BaseProcess] = set()
        self._lock = threading.Lock()
        self._closed = False
        self._threads = [threading.Thread(target=self._serve, name=f"wbloc-pool-{i}", daemon=True)
                         for i in range(workers)]
        for thread in self._threads:
            thread.start()

    def submit(self, fn: Callable[..., Any], /, *args: Any, **kwargs: Any) -> Future:
        future: Future = Future()
        with self._lock:
            if self._closed:
                raise RuntimeError("cannot schedule new futures after shutdown")
            self._jobs.put((future, partial(fn, *args, **kwargs)))
        return future

    def shutdown(self, wait: bool = True, *, cancel_futures: bool = False) -> None:
        with self._lock:
            if not self._closed:
                self._closed = True
                if cancel_futures:
                    self._cancel_queued()
                for _ in self._threads:
                    self._jobs.put(None)
        if wait:
            for thread in self._threads:
                thread.join()

    def terminate(self) -> None:
        """Stop now: queued jobs cancelled, running ones killed (their futures fail)."""
        self.shutdown(wait=False, cancel_futures=True)
        with self._lock:
            for process in self._processes:
                process.terminate()

    def _cancel_queued(self) -> None:
        while True:
            try:
                job = self._jobs.get_nowait()
            except queue.Empty:
                return
            if job is not None:
                job[0].cancel()

    def _serve(self) -> None:
        """One worker's thread: the next job to the worker (a new one if it died), its answer to the job's future."""
        worker: _Worker | None = None
        try:
            while (job := self._jobs.get()) is not None:
                future, call = job
                if not future.set_running_or_notify_cancel():
                    continue
                if worker is not None and not worker.process.is_alive():  # one that died idle has lost nothing
                    self._stop(worker)
                    worker = None
                try:
                    worker = worker or self._start()
                    ok, value, retire = self._ask(worker, call) if worker else (False, CancelledError(), False)
                except Exception as exc:  # noqa: BLE001 - no worker could be started (out of processes, memory)
                    ok, value, retire = False, exc, False
                if worker is not None and (retire or isinstance(value, WorkerLost)):
                    self._stop(worker)  # the next job starts a new one
                    worker = None
                (future.set_result if ok else future.set_exception)(value)
        finally:
            if worker is not None:
                self._stop(worker)

    def _start(self) -> _Worker | None:
        """A new worker process, once it is ready (None once the pool is shut down); RuntimeError if it
        exits first (a script that starts a batch without ``if __name__ == "__main__":`` runs again in it),
        or is killed START_ATTEMPTS times running (a worker killed while it starts, as by the OOM killer or a
        user's ``kill -9``, is started again)."""
        for attempt in range(1, START_ATTEMPTS + 1):
            with self._lock:
                if self._closed:
                    return None
                mine, theirs = self._context.Pipe()
                process = self._context.Process(target=_work, args=(theirs, os.getpid()), name="wbloc-worker",
                                                daemon=True)
                with warnings.catch_warnings():  # a tracker that was killed is relaunched with a warning
                    warnings.filterwarnings("ignore", "resource_tracker: process died", UserWarning)
                    resource_tracker.ensure_running()
                process.start()
                theirs.close()
                self._processes.add(process)
            worker = _Worker(process, mine)
            try:
                mine.recv_bytes()
                return worker
            except (EOFError, OSError):
                self._stop(worker)
                killed = process.exitcode is not None and process.exitcode < 0
                if not killed or attempt == START_ATTEMPTS:
                    raise RuntimeError(f"a pool worker could not start: it {_death(process)}") from None
        return None

    def _stop(self, worker: _Worker) -> None:
        worker.conn.close()  # the worker's recv ends: it exits
        _end(worker.process)
        with self._lock:
            self._processes.discard(worker.process)

    @staticmethod
    def _ask(worker: _Worker, call: Callable[[], Any]) -> tuple[bool, Any, bool]:
        """Run ``call`` on ``worker``: (True, its result) or (False, the exception; WorkerLost if it
        died), and whether the worker retires."""
        try:
            job = pickle.dumps(call, pickle.HIGHEST_PROTOCOL)
        except Exception as exc:  # noqa: BLE001 - a call that cannot be pickled is the caller's error
            return False, exc, False
        try:
            worker.conn.send_bytes(job)
            answer = worker.conn.recv_bytes()
        except (EOFError, OSError):
            _end(worker.process)
            return False, WorkerLost(f"worker process {worker.process.pid} {_death(worker.process)}"), False
        try:
            return pickle.loads(answer)
        except Exception as exc:  # noqa: BLE001 - a result this process cannot read
            return False, exc, True


@contextmanager
def make_executor(kind: str, workers: int, scheduler: str | None = None,
                  scheduler_timeout: float = SCHEDULER_TIMEOUT_S) -> Iterator[Pool]:
    """Where trials run: inline (one process), a :class:`WorkerPool` of spawned processes, or a Dask cluster.

    Every worker builds its own PyBullet clients. ``dask`` without a scheduler
    address starts a LocalCluster of ``workers`` processes; its nanny's
    MALLOC_TRIM_THRESHOLD_ (which doubles a PyBullet trial's time) is unset.
    """
    if kind == "dask":
        with _dask(workers, scheduler, scheduler_timeout) as pool:
            yield pool
    elif workers <= 1:
        yield Pool(None, 1)
    else:
        pool = WorkerPool(workers)
        try:
            yield Pool(pool, workers)
        except BaseException:
            pool.terminate()
            raise
        finally:
            pool.shutdown(wait=True, cancel_futures=True)


async def _identity(address: str, timeout: float) -> object:
    """What the server at ``address`` says it is (a Dask scheduler answers a dict of type 'Scheduler')."""
    from distributed.comm import connect

    comm = await connect(address, timeout=timeout)
    try:
        await comm.write({"op": "identity", "reply": True})
        return await comm.read()
    finally:
        comm.abort()


def _check_scheduler(address: str, timeout: float) -> None:
    """Raise InputError unless a Dask scheduler answers at ``address`` within ``timeout`` seconds.

    Asked on a connection of its own (in a thread, so that a caller's event loop
    does not matter) before a Client is made: a Client that fails to connect
    leaves a traceback behind when it is collected.
    """
    with ThreadPoolExecutor(1) as thread:
        try:
            reply = thread.submit(asyncio.run, asyncio.wait_for(_identity(address, timeout), timeout)).result()
        except Exception as exc:  # noqa: BLE001 - OSError, TimeoutError, ValueError (bad address), garbage...
            reason = str(exc).splitlines()[0][:160] if str(exc) else type(exc).__name__
            raise InputError(f"--scheduler: no Dask scheduler answered at {address} within {timeout:g} s "
                             f"({reason})") from None
    if not (isinstance(reply, dict) and reply.get("type") == "Scheduler"):
        raise InputError(f"--scheduler: {address} answered, but not as a Dask scheduler")


@contextmanager
def _dask(workers: int, scheduler: str | None, timeout: float) -> Iterator[Pool]:
    import dask
    from distributed import Client, KilledWorker, LocalCluster

    with dask.config.set({"distributed.nanny.pre-spawn-environ.MALLOC_TRIM_THRESHOLD_": None}):
        cluster = None
        if scheduler:
            _check_scheduler(scheduler, timeout)
            client = Client(scheduler, timeout=timeout, set_as_default=False)
        else:
            cluster = LocalCluster(n_workers=workers, threads_per_worker=1, processes=True, dashboard_address=None,
                                   silence_logs=logging.ERROR)  # cancelled tasks are no news on a user's terminal
            client = Client(cluster, set_as_default=False)
        executor = client.get_executor(pure=False)
        try:
            yield Pool(executor, max(1, sum(client.nthreads().values())), (KilledWorker,))
        except BaseException:
            executor.shutdown(wait=False)  # cancels every future on the cluster
            raise
        finally:
            client.close()
            if cluster is not None:
                cluster.close()
