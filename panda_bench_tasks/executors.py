"""Where a study's runs execute: ``local`` worker processes or a ``ray`` cluster.

Both take RunSpecs and give back RunResults through the same callbacks, so the
study (:mod:`.study`) does not care which one ran a run, and both call the one
entry point :func:`panda_bench_tasks.launcher.run_one`, so a run's bag depends
on its configuration only, not on the executor (lockstep runs are
deterministic). A run that crashes its worker fails that run alone.

* ``local``: one fresh worker process per run (``spawn``: no state shared with
  the driver or with other runs), at most ``jobs`` at a time. A graph run in a
  worker reserves its own ROS domain, as every launcher run does.
* ``ray``: one Ray task per run (1 CPU each, no automatic retry, so a failure
  shows as a failed run and a rerun of the study resumes it). The task runs in
  a temporary folder on the worker's machine and returns the bag's files as
  bytes; the driver writes them into its own output folder, so workers need
  no shared file system.

``run`` takes any iterable of RunSpecs and draws from it only when a slot is
free, so a caller may produce runs lazily (the tuner asks Optuna for the next
trial only when a worker is idle, and drops the remaining runs of a pruned one).
"""
from __future__ import annotations

import multiprocessing
import os
import shutil
import signal
import socket
import tempfile
import threading
import time
from dataclasses import replace
from multiprocessing.connection import wait
from pathlib import Path

from panda_bench_sim.contract.config import ConfigError
from panda_bench_tasks.run_model import RunResult
from panda_bench_tasks.runner import run_one

from .choices import EXECUTORS


def default_jobs() -> int:
    """The number of cores this process may use."""
    try:
        return len(os.sched_getaffinity(0))
    except AttributeError:  # not Linux
        return os.cpu_count() or 1


def make_executor(name: str, *, jobs: int | None = None, address: str | None = None):
    if name == "local":
        if address:
            raise ConfigError("--address", address, "only the ray executor connects to an address")
        return LocalExecutor(jobs or default_jobs())
    if name == "ray":
        return RayExecutor(jobs, address)
    raise ConfigError("--executor", name, f"unknown executor; known: {', '.join(EXECUTORS)}")


def _failed(spec, reason: str):
    return RunResult(spec.run_name, spec.controller_label, Path(spec.task).stem, Path(spec.plant).stem, "failed",
                     reason, str(spec.bag_path) if spec.bag_path.exists() else "", engine=spec.engine,
                     scenario=spec.scenario, seed=spec.seed, twin_of=spec.twin_of or "")


def run_guarded(spec):
    """run_one, with every exception turned into a failed RunResult (the run's bag, if any, stays)."""
    try:
        return run_one(spec)
    except ConfigError as exc:
        return _failed(spec, str(exc))
    except KeyboardInterrupt:
        return _failed(spec, "interrupted")
    except Exception as exc:  # a bug in one run must not take the study down
        return _failed(spec, f"{type(exc).__name__}: {exc}")


class _Pending:
    """The runs not yet started, drawn one at a time from a list or a lazy iterable."""

    def __init__(self, specs):
        self._it = iter(specs)
        self._next = None
        self._done = False

    def __bool__(self) -> bool:
        if self._next is None and not self._done:
            try:
                self._next = next(self._it)
            except StopIteration:
                self._done = True
        return self._next is not None

    def pop(self):
        if not self:
            raise IndexError("no run pending")
        spec, self._next = self._next, None
        return spec


# ---------------------------------------------------------------------------------- local
def _local_worker(spec, conn) -> None:
    """Body of a local worker process: one run, its result sent back through ``conn``."""
    log_dir = spec.out / "logs" / spec.run_name
    log_dir.mkdir(parents=True, exist_ok=True)
    # Which process runs which run, for a user (or a test) who wants to stop one.
    (log_dir / "worker.pid").write_text(f"{os.getpid()}\n")
    conn.send(run_guarded(spec))
    conn.close()


def _exit_reason(pid: int, code: int | None) -> str:
    if code is not None and code < 0:
        try:
            name = signal.Signals(-code).name
        except ValueError:
            name = f"signal {-code}"
        return f"worker process {pid} was killed by {name} before the run finished"
    return f"worker process {pid} exited with code {code} before reporting a result"


class LocalExecutor:
    """At most ``jobs`` runs at once, each in a fresh worker process."""

    def __init__(self, jobs: int):
        if jobs < 1:
            raise ConfigError("--jobs", str(jobs), "need at least 1")
        self.jobs = jobs

    def __enter__(self):
        return self

    def __exit__(self, *exc) -> None:
        return None

    def run(self, specs, on_start, on_done, tick) -> None:

        ctx = multiprocessing.get_context("spawn")
        pending = _Pending(specs)
        running: dict = {}  # process sentinel → (process, receiving end, spec)

        def collect(sentinel) -> None:
            proc, recv, spec = running.pop(sentinel)
            result = None
            try:
                if recv.poll():
                    result = recv.recv()
            except (EOFError, OSError):
                result = None
            proc.join()
            recv.close()
            on_done(spec, result if result is not None else _failed(spec, _exit_reason(proc.pid, proc.exitcode)))

        def on_term(signum, frame):
            raise KeyboardInterrupt

        main_thread = threading.current_thread() is threading.main_thread()
        previous = signal.signal(signal.SIGTERM, on_term) if main_thread else None
        try:
            while running or pending:
                while len(running) < self.jobs and pending:
                    spec = pending.pop()
                    recv, send = ctx.Pipe(duplex=False)
                    proc = ctx.Process(target=_local_worker, args=(spec, send), name=f"panda-bench {spec.run_name}")
                    proc.start()
                    send.close()
                    running[proc.sentinel] = (proc, recv, spec)
                    on_start(spec)
                for sentinel in wait(list(running), timeout=1.0):
                    collect(sentinel)
                tick()
        except KeyboardInterrupt:
            # Ctrl-C reaches the workers too (one process group); anything else (SIGTERM, a signal to the
            # driver alone) is passed on after a moment. Each worker then closes its bag, marked failed.
            self._stop([proc for proc, _, _ in running.values()])
            for sentinel in list(running):
                collect(sentinel)
            raise
        finally:
            if main_thread:
                signal.signal(signal.SIGTERM, previous)

    @staticmethod
    def _stop(procs) -> None:
        for grace, action in ((2.0, "interrupt"), (30.0, "kill")):
            deadline = time.monotonic() + grace
            for proc in procs:
                proc.join(max(0.0, deadline - time.monotonic()))
            alive = [p for p in procs if p.is_alive()]
            for proc in alive:
                if action == "interrupt":
                    os.kill(proc.pid, signal.SIGINT)
                else:
                    proc.kill()
            procs = alive


# ---------------------------------------------------------------------------------- ray
def run_shipped(spec) -> tuple:
    """A Ray task's body: the run in a temporary folder on the worker, then its bag and logs as bytes.

    Returns (RunResult, {path relative to the output folder: bytes}, host name). metadata.yaml comes last,
    so a driver interrupted while writing leaves a bag without it, which a resumed study reruns.
    """
    tmp = Path(tempfile.mkdtemp(prefix="panda-bench-run-"))
    try:
        local = replace(spec, out=tmp)
        result = run_guarded(local)
        files: dict[str, bytes] = {}
        for root in (local.bag_path, tmp / "logs" / spec.run_name):
            paths = sorted(root.rglob("*")) if root.is_dir() else ([root] if root.is_file() else [])
            for p in sorted(paths, key=lambda p: p.name == "metadata.yaml"):
                if p.is_file():
                    files[p.relative_to(tmp).as_posix()] = p.read_bytes()
        return result, files, socket.gethostname()
    finally:
        shutil.rmtree(tmp, ignore_errors=True)


def write_shipped(out: Path, spec, result, files: dict[str, bytes]):
    """Write a shipped run's files into the driver's output folder; the result then points at them."""
    for rel, data in files.items():
        dest = out / rel
        dest.parent.mkdir(parents=True, exist_ok=True)
        dest.write_bytes(data)
    result.bag = str(spec.bag_path) if spec.bag_path.exists() else ""
    return result


class RayExecutor:
    """Runs as Ray tasks: on the cluster at ``address``, else on a Ray instance started here with ``jobs`` CPUs."""

    def __init__(self, jobs: int | None, address: str | None):
        try:
            import ray  # noqa: F401  # lazy: Ray is an optional extra, loaded only for --executor ray
        except ImportError:
            raise ConfigError("--executor", "ray", "Ray is not installed; install the extra: pip install "
                                                   "'panda-bench[ray]'") from None
        self.jobs, self.address = jobs, address
        self.started = False

    def __enter__(self):
        import ray  # lazy: Ray is an optional extra, loaded only for --executor ray

        if not ray.is_initialized():
            if self.address:
                ray.init(address=self.address, include_dashboard=False, log_to_driver=False)
            else:
                ray.init(num_cpus=self.jobs or default_jobs(), include_dashboard=False, log_to_driver=False)
            self.started = True
        return self

    def __exit__(self, *exc) -> None:
        if self.started:
            import ray  # lazy: Ray is an optional extra, loaded only for --executor ray

            ray.shutdown()

    def run(self, specs, on_start, on_done, tick) -> None:
        import ray  # lazy: Ray is an optional extra, loaded only for --executor ray

        task = ray.remote(num_cpus=1, max_retries=0)(run_shipped)
        slots = max(1, int(ray.cluster_resources().get("CPU", 1)))  # in flight: what the cluster can run at once
        pending = _Pending(specs)
        in_flight: dict = {}  # ObjectRef → spec
        while in_flight or pending:
            while len(in_flight) < slots and pending:
                spec = pending.pop()
                in_flight[task.remote(spec)] = spec
                on_start(spec)
            ready, _ = ray.wait(list(in_flight), num_returns=1, timeout=1.0)
            for ref in ready:
                spec = in_flight.pop(ref)
                try:
                    result, files, _host = ray.get(ref)
                    result = write_shipped(spec.out, spec, result, files)
                except ray.exceptions.RayError as exc:
                    lines = [ln for ln in str(exc).splitlines() if ln.strip()]
                    result = _failed(spec, f"Ray task failed: {lines[0] if lines else type(exc).__name__}")
                on_done(spec, result)
            tick()
