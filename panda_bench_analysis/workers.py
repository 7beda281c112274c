"""The report's worker processes (the runs' metrics, the bootstraps, the per-run figures): how many, the server
they fork from, and the pool that hands them jobs.

The report's fork server (``contract.fork_server``) imports the analysis and matplotlib once (:data:`PRELOAD`),
and every worker is a fork of it, ready to work: no worker imports them again (about 3 s of CPU each).
:func:`start_forkserver` starts it early (``panda-bench analyze`` before it imports the report's own modules),
so that its imports run beside the command's. A fresh interpreter, not a fork of the caller (which may hold DDS
threads, which fork would copy half-alive), and no process imports the caller's ``__main__`` (as
multiprocessing's forkserver did): a script calling ``analyze()`` at its top level needs no main guard.
:class:`JobPool` is a ``concurrent.futures`` executor on such workers. Importing this module loads nothing heavy.
"""
from __future__ import annotations

import collections
import itertools
import os
import subprocess
import sys
import threading
from concurrent.futures import Executor, Future
from concurrent.futures.process import BrokenProcessPool
from multiprocessing import Pipe
from multiprocessing.connection import Connection, wait
from pathlib import Path

from panda_bench_sim.contract.fork_server import ForkedProcess, ForkServer, ended_how, hang_up

__all__ = ["PRELOAD", "JobPool", "report_workers", "job_pool", "start_forkserver", "imported"]

#: What the report's fork server imports before it forks the first worker.
PRELOAD = ("panda_bench_analysis.analysis", "panda_bench_analysis.figures", "matplotlib.pyplot")


def report_workers(n_jobs: int) -> int:
    """Processes for the report's parallel parts (the runs' metrics, the per-run figures): one per available
    core, none beyond the work there is, at most 8; 1 means working in this process.
    ``PANDA_BENCH_FIGURE_WORKERS`` overrides the core count (e.g. 1 on a machine shared with other jobs)."""
    env = os.environ.get("PANDA_BENCH_FIGURE_WORKERS", "")
    if env.strip():
        try:
            return max(1, min(int(env), n_jobs))
        except ValueError:
            raise ValueError(f"PANDA_BENCH_FIGURE_WORKERS: expected a whole number, got {env!r}") from None
    try:
        cores = len(os.sched_getaffinity(0))
    except AttributeError:  # not Linux
        cores = os.cpu_count() or 1
    return max(1, min(cores, n_jobs, 8))


_SERVER: ForkServer | None = None  # the report's fork server, shared by the pools of one process
_SERVER_LOCK = threading.Lock()


def _server() -> ForkServer:
    """The report's fork server, started on first use (again if it died)."""
    global _SERVER
    with _SERVER_LOCK:
        if _SERVER is None or _SERVER.gone or _SERVER.proc.poll() is not None:
            _SERVER = ForkServer(PRELOAD, worker="panda_bench_analysis.workers:job_worker",
                                 title="panda-bench report fork server")
        return _SERVER


def job_pool(workers: int) -> JobPool | None:
    """A pool of ``workers`` report workers (None for 1: work in this process)."""
    return JobPool(workers) if workers > 1 else None


def start_forkserver(results) -> bool:
    """Start the report's fork server now, its imports in the background, when ``results`` may be analysed on workers (a
    folder rather than one bag, more than one worker allowed); returns whether it did."""
    root = Path(results)
    if not root.is_dir() or (root / "metadata.yaml").is_file() or any(root.glob("*.mcap")):
        return False
    try:
        if report_workers(2) < 2:
            return False
    except ValueError:  # a bad PANDA_BENCH_FIGURE_WORKERS: the report says so
        return False
    _server()
    return True


def imported() -> list[str]:
    """Which of :data:`PRELOAD`'s modules this process has imported (a worker's answer: all of them before its
    first job)."""
    return [name for name in PRELOAD if name in sys.modules]


def job_worker(fd: int) -> None:
    """Body of a report worker (a fork of the report's server): runs the ``(function, args)`` jobs arriving on
    the pipe ``fd``, one at a time, each answered with ``(True, result)`` or ``(False, exception)``, until the
    driver sends None or hangs up."""
    conn = Connection(fd)
    while True:
        try:
            job = conn.recv()
        except (EOFError, OSError, KeyboardInterrupt):
            return
        if job is None:
            return
        fn, args = job
        try:
            answer = (True, fn(*args))
        except BaseException as exc:  # the caller's future raises it, as concurrent.futures does
            answer = (False, exc)
        try:
            conn.send(answer)
        except (BrokenPipeError, OSError):
            return
        except Exception as exc:  # the result or the exception does not pickle: say so instead
            conn.send((False, RuntimeError(f"{getattr(fn, '__name__', fn)}: its answer cannot be sent back: "
                                           f"{type(exc).__name__}: {exc}")))


def _chunks(items, size: int):
    iterator = iter(items)
    while chunk := tuple(itertools.islice(iterator, size)):
        yield chunk


def _apply_chunk(fn, chunk) -> list:
    """A worker's job for :meth:`JobPool.map`: ``fn`` on each argument tuple of ``chunk``."""
    return [fn(*args) for args in chunk]


class _JobWorker:
    """One report worker, its pipe, and the job it is on (None: idle)."""

    def __init__(self, server: ForkServer):
        self.conn, child = Pipe(duplex=True)
        number = server.fork(child.fileno())
        child.close()
        self.proc = ForkedProcess(server, number)
        self.future: Future | None = None


class JobPool(Executor):
    """``concurrent.futures`` executor on ``workers`` forks of the report's server. Jobs go to idle workers in
    the order they were submitted; one not yet handed to a worker can be cancelled. A worker that dies breaks
    the pool as ProcessPoolExecutor's would: its job and every pending one raise BrokenProcessPool, naming how
    it ended."""

    def __init__(self, workers: int):
        server = _server()
        self._workers = [_JobWorker(server) for _ in range(workers)]
        self._queue: collections.deque = collections.deque()
        self._lock = threading.Lock()
        self._wake_r, self._wake_w = Pipe(duplex=False)
        self._closing = False
        self._broken = ""
        self._thread = threading.Thread(target=self._dispatch, name="panda-bench report jobs", daemon=True)
        self._thread.start()

    def submit(self, fn, /, *args, **kwargs) -> Future:
        if kwargs:
            raise TypeError("JobPool.submit takes positional arguments only")
        future: Future = Future()
        with self._lock:
            if self._broken:
                raise BrokenProcessPool(self._broken)
            if self._closing:
                raise RuntimeError("cannot submit a job after shutdown")
            self._queue.append((future, fn, args))
        self._wake_w.send(None)
        return future

    def map(self, fn, *iterables, timeout=None, chunksize: int = 1):
        """Executor.map, ``chunksize`` items a job (as ProcessPoolExecutor's: one pipe round trip per chunk)."""
        if chunksize < 1:
            raise ValueError("chunksize must be >= 1")
        chunks = super().map(_apply_chunk, itertools.repeat(fn), _chunks(zip(*iterables), chunksize),
                             timeout=timeout)
        return itertools.chain.from_iterable(chunks)

    def shutdown(self, wait: bool = True, *, cancel_futures: bool = False) -> None:
        with self._lock:
            self._closing = True
            if cancel_futures:
                while self._queue:
                    self._queue.popleft()[0].cancel()
        self._wake_w.send(None)
        if wait:
            self._thread.join()

    def _hand_out(self):
        """Give idle workers the next jobs; returns (worker, future) of a worker found dead on sending, else None."""
        with self._lock:
            for worker in self._workers:
                while worker.future is None and self._queue:
                    future, fn, args = self._queue.popleft()
                    if not future.set_running_or_notify_cancel():
                        continue  # cancelled while it waited
                    worker.future = future
                    try:
                        worker.conn.send((fn, args))
                    except (BrokenPipeError, OSError):
                        worker.future = None
                        return worker, future
                    except Exception as exc:  # the job does not pickle: that job fails, the pool goes on
                        worker.future = None
                        future.set_exception(exc)
        return None

    def _dispatch(self) -> None:
        try:
            while True:
                dead = self._hand_out()
                if dead is not None:
                    self._break(*dead)
                    return
                busy = {w.conn: w for w in self._workers if w.future is not None}
                with self._lock:
                    if self._closing and not busy and not self._queue:
                        return
                for ready in wait([*busy, self._wake_r]):
                    if ready is self._wake_r:
                        while self._wake_r.poll():
                            self._wake_r.recv()
                        continue
                    worker = busy[ready]
                    future, worker.future = worker.future, None
                    try:
                        ok, value = ready.recv()
                    except (EOFError, OSError):  # the worker died on its job
                        self._break(worker, future)
                        return
                    if ok:
                        future.set_result(value)
                    else:
                        future.set_exception(value)
        finally:
            self._stop_workers()

    def _stop_workers(self) -> None:
        """Tell every worker to stop and take their exits from the server (its answers must not pile up)."""
        for worker in self._workers:
            hang_up(worker.conn)
        for worker in self._workers:
            try:
                worker.proc.wait(10.0)
            except subprocess.TimeoutExpired:
                worker.proc.kill()
                worker.proc.wait(10.0)

    def _break(self, worker: _JobWorker, future: Future) -> None:
        try:
            code = worker.proc.wait(10.0)
        except subprocess.TimeoutExpired:  # it closed its pipe but lives on: stop it
            worker.proc.kill()
            code = worker.proc.wait(10.0)
        reason = f"a report worker (pid {worker.proc.pid}) {ended_how(code)} while on a job"
        with self._lock:
            self._broken = reason
            pending = [future] + [w.future for w in self._workers if w.future is not None]
            pending += [f for f, _, _ in self._queue]
            self._queue.clear()
        for f in pending:
            if not f.done():
                f.set_exception(BrokenProcessPool(reason))
