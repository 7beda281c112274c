"""Where a study's runs execute: ``local`` worker processes or a ``ray`` cluster.

Both take RunSpecs and give back RunResults through the same callbacks, so the
study (:mod:`.study`) does not care which one ran a run, and both call the one
entry point :func:`panda_bench_tasks.launcher.run_one`, so a run's bag depends
on its configuration only, not on the executor (lockstep runs are
deterministic). A run that crashes its worker fails that run alone.

* ``local``: a pool of ``jobs`` warm worker processes, each running one run after
  another. The pool boots one fresh interpreter, its fork server (no state shared
  with the driver, and unlike multiprocessing's ``spawn`` it does not import the
  driver's ``__main__``: a script needs no ``if __name__`` guard), which imports
  what runs need and loads numba's target and the typestore once, then forks the
  workers: a second worker, or one replacing a dead one, costs a fork, not a boot
  (~1.2 s of CPU). Every run still builds its plant, controller and bag afresh, so
  a run's bag is the one a fresh process would write. A worker that dies fails only
  the run it was on and is replaced. A worker whose driver dies (even by SIGKILL)
  interrupts its run and exits (:func:`_stop_with_driver`: the fork server exits
  with its driver, the workers with their parent), so a rerun of the study never
  shares its folder with an orphan. A graph run in a worker reserves its own
  ROS domain, as every launcher run does.
* ``ray``: one Ray actor of 1 CPU per slot of the cluster, warm as the local
  workers. A run that fails by itself (its RunResult says failed, or its task
  raised) is a failed run, not retried. A run whose actor died under it (its
  node was lost or its worker process killed: ``RayActorError``/``ActorDiedError``,
  ``NodeDiedError``, or its result lost with the node: ``ObjectLostError``) is
  retried on a new actor, at most :data:`RAY_RETRIES` times, then failed with
  the reason; the actor is replaced. Nothing of a lost attempt reaches the
  output folder, so a retried run is written once. The slots follow the
  cluster's CPUs as nodes leave or join. The run goes into a temporary folder
  on the worker's machine and the actor returns the bag's files as bytes; the
  driver writes them into its own output folder, so workers need no shared
  file system.

``run`` takes any iterable of RunSpecs and draws from it only when a slot is
free, so a caller may produce runs lazily (the tuner asks Optuna for the next
trial only when a worker is idle, and drops the remaining runs of a pruned one).
"""
from __future__ import annotations

import importlib
import os
import shutil
import signal
import socket
import subprocess
import sys
import tempfile
import threading
import time
from dataclasses import replace
from multiprocessing import Pipe
from multiprocessing.connection import Connection, wait
from pathlib import Path

from panda_bench_sim.contract.cdr import typestore
from panda_bench_sim.contract.compiled import warm_up
from panda_bench_sim.contract.config import ConfigError
from panda_bench_sim.contract.fork_server import DRIVER_POLL_S, ForkedProcess, ForkServer, ended_how, hang_up
from panda_bench_tasks.run_model import RunResult
from panda_bench_tasks.runner import run_one

from .choices import EXECUTORS


def default_jobs() -> int:
    """The number of cores this process may use."""
    try:
        return len(os.sched_getaffinity(0))
    except AttributeError:  # not Linux
        return os.cpu_count() or 1


def make_executor(name: str, *, jobs: int | None = None, address: str | None = None, preload: tuple = ()):
    """The executor ``name``; ``preload``: modules its workers import on starting, before their first run
    (what the runs will need besides the engine, e.g. the analysis for analysed runs)."""
    if name == "local":
        if address:
            raise ConfigError("--address", address, "only the ray executor connects to an address")
        return LocalExecutor(jobs or default_jobs(), preload)
    if name == "ray":
        return RayExecutor(jobs, address, preload)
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
def _warm_worker(conn) -> None:
    """Body of a warm local worker (a fork of the pool's server, which imported what runs need): runs the specs
    that arrive on ``conn``, one at a time, each result sent back, until the driver sends None or hangs up.
    Imports, the compiled code and the model caches are loaded once for all of them; every run builds its
    plant, controller and bag afresh (a run's bag is the same as in a fresh process: test_study). A worker
    whose driver dies (even by SIGKILL, which tells no one) stops with it: :func:`_stop_with_driver`."""
    driver = os.getppid()
    _stop_with_driver(driver)
    while True:
        try:
            spec = conn.recv()
        except (EOFError, OSError, KeyboardInterrupt):  # the driver is gone, or Ctrl-C while idle
            return
        if spec is None:
            return
        log_dir = spec.out / "logs" / spec.run_name
        log_dir.mkdir(parents=True, exist_ok=True)
        # Which process runs which run, for a user (or a test) who wants to stop one.
        (log_dir / "worker.pid").write_text(f"{os.getpid()}\n")
        result = run_guarded(spec)
        if os.getppid() != driver:  # interrupted because the driver died: no one to tell
            return
        try:
            conn.send(result)
        except (BrokenPipeError, OSError):
            return


DRIVER_GONE_GRACE_S = 30.0  # after its driver died, how long a worker's run may take to close its bag


def _stop_with_driver(driver: int) -> None:
    """Watch the driver from a daemon thread: once it is gone (this process was reparented), interrupt the run
    here as Ctrl-C would (the bag closes marked failed, a graph run's nodes stop; a rerun of the study redoes
    it), and exit for good after DRIVER_GONE_GRACE_S. Without it, an orphaned worker would finish its run,
    unseen, and might write into the folder a rerun of the study is using."""

    def watch() -> None:
        while os.getppid() == driver:
            time.sleep(DRIVER_POLL_S)
        os.kill(os.getpid(), signal.SIGINT)
        time.sleep(DRIVER_GONE_GRACE_S)
        os.kill(os.getpid(), signal.SIGKILL)  # the run did not close in time: as a killed worker

    threading.Thread(target=watch, name="panda-bench driver watch", daemon=True).start()


def _exit_reason(pid: int, code: int | None) -> str:
    when = "before the run finished" if code is not None and code < 0 else "before reporting a result"
    return f"worker process {pid} {ended_how(code)} {when}"


def worker_main(fd: int) -> None:
    """Body of a local worker process, forked by the pool's fork server: the driver's end of its pipe is ``fd``."""
    _warm_worker(Connection(fd))


def warm_up_runs() -> None:
    """What every run loads on first use and a forked worker inherits: numba's compiler target (~0.5 s of
    imports) and rosbags' Jazzy typestore (~0.1 s)."""
    warm_up()
    typestore()


class _Worker:
    """One warm worker process and the run it is on (None: idle). The process is forked by the pool's fork
    server (``contract.fork_server``); it dies with its end of the pipe closed, so the pipe alone tells the
    driver that it is gone."""

    def __init__(self, server: ForkServer):
        self.conn, child = Pipe(duplex=True)
        number = server.fork(child.fileno())
        child.close()
        self.proc = ForkedProcess(server, number)
        self.spec = None

    def give(self, spec) -> None:
        self.spec = spec
        self.conn.send(spec)

    def take(self):
        """The finished run's result, or None when the process died first (then it is reaped)."""
        result = None
        try:
            if self.conn.poll():
                result = self.conn.recv()
        except (EOFError, OSError):
            result = None
        if result is None:
            self.proc.wait()
        return result

    def stop(self) -> None:
        hang_up(self.conn)


class LocalExecutor:
    """At most ``jobs`` runs at once, on a pool of ``jobs`` warm worker processes (forks of one fresh
    interpreter, ``contract.fork_server``: nothing shared with the driver). The pool starts on entering the
    context, so the workers load while the driver still checks the runs, and serves every ``run`` call until
    the context ends. A worker that dies fails only the run it was on and is replaced."""

    def __init__(self, jobs: int, preload: tuple = ()):
        if jobs < 1:
            raise ConfigError("--jobs", str(jobs), "need at least 1")
        self.jobs, self.preload = jobs, tuple(preload)
        self._workers: list[_Worker] = []
        self._server: ForkServer | None = None

    def __enter__(self):
        while len(self._workers) < self.jobs:
            self._start_worker()
        return self

    def __exit__(self, exc_type=None, *exc) -> None:
        workers, self._workers = self._workers, []
        for worker in workers:
            worker.stop()
            if exc_type is not None and worker.spec is None:  # leaving on an error: an idle worker holds nothing
                worker.proc.kill()
        self._stop([w.proc for w in workers])
        server, self._server = self._server, None
        if server is not None:
            server.stop()

    def _start_worker(self) -> _Worker:
        if self._server is None or self._server.gone:  # the first, or the last one died: a new one
            self._server = ForkServer(self.preload, warm_up="panda_bench_tasks.executors:warm_up_runs",
                                      worker="panda_bench_tasks.executors:worker_main")
        worker = _Worker(self._server)
        self._workers.append(worker)
        return worker

    def run(self, specs, on_start, on_done, tick) -> None:
        pending = _Pending(specs)
        workers = self._workers

        def finish(worker: _Worker) -> None:
            spec, worker.spec = worker.spec, None
            result = worker.take()
            if result is None:  # died on its run: that run fails, the worker goes (a new one replaces it)
                workers.remove(worker)
                worker.conn.close()
                result = _failed(spec, _exit_reason(worker.proc.pid, worker.proc.returncode))
            on_done(spec, result)

        def on_term(signum, frame):
            raise KeyboardInterrupt

        main_thread = threading.current_thread() is threading.main_thread()
        previous = signal.signal(signal.SIGTERM, on_term) if main_thread else None
        try:
            while pending or any(w.spec is not None for w in workers):
                while pending:
                    idle = next((w for w in workers if w.spec is None), None)
                    if idle is None and len(workers) < self.jobs:
                        idle = self._start_worker()
                    if idle is None:
                        break
                    spec = pending.pop()
                    idle.give(spec)
                    on_start(spec)
                busy = {w.conn: w for w in workers if w.spec is not None}
                for ready in wait(list(busy), timeout=1.0):  # a result, or the end of a worker that died
                    finish(busy[ready])
                tick()
        except KeyboardInterrupt:
            # Ctrl-C reaches the workers too (one process group); anything else (SIGTERM, a signal to the
            # driver alone) is passed on after a moment. Each worker then closes its bag, marked failed.
            self._interrupt([w for w in workers if w.spec is not None])
            for worker in [w for w in workers if w.spec is not None]:
                finish(worker)
            self.__exit__()
            raise
        finally:
            if main_thread:
                signal.signal(signal.SIGTERM, previous)

    @staticmethod
    def _interrupt(busy: list[_Worker]) -> None:
        """Wait for the busy workers' results; a worker still running after 2 s is interrupted (SIGINT)."""
        deadline = time.monotonic() + 2.0
        waiting = list(busy)
        while waiting and time.monotonic() < deadline:
            ready = wait([w.conn for w in waiting], timeout=0.1)
            waiting = [w for w in waiting if w.conn not in ready]
        for worker in waiting:
            if worker.proc.poll() is None:
                os.kill(worker.proc.pid, signal.SIGINT)
        deadline = time.monotonic() + 30.0
        while waiting and time.monotonic() < deadline:
            ready = wait([w.conn for w in waiting], timeout=0.5)
            waiting = [w for w in waiting if w.conn not in ready]
        for worker in waiting:
            worker.proc.kill()

    @staticmethod
    def _stop(procs) -> None:
        """Let stopped workers exit (they were told), then kill what is left after 30 s."""
        deadline = time.monotonic() + 30.0
        for proc in procs:
            try:
                proc.wait(max(0.0, deadline - time.monotonic()))
            except subprocess.TimeoutExpired:
                proc.kill()
                proc.wait()


# ---------------------------------------------------------------------------------- ray
def run_shipped(spec) -> tuple:
    """A Ray task's body: the run in a temporary folder on the worker, then its bag and logs as bytes.

    Returns (RunResult, {path relative to the output folder: bytes}, host name). metadata.yaml comes last,
    so a driver interrupted while writing leaves a bag without it, which a resumed study reruns.
    """
    tmp = Path(tempfile.mkdtemp(prefix="panda-bench-run-"))
    try:
        local = replace(spec, out=tmp)
        log_dir = tmp / "logs" / spec.run_name
        log_dir.mkdir(parents=True)
        (log_dir / "worker.pid").write_text(f"{os.getpid()}\n")  # as a local worker's: which process ran it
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

    def __init__(self, jobs: int | None, address: str | None, preload: tuple = ()):
        try:
            import ray  # noqa: F401  # lazy: Ray is an optional extra, loaded only for --executor ray
        except ImportError:
            raise ConfigError("--executor", "ray", "Ray is not installed; install the extra: pip install "
                                                   "'panda-bench[ray]'") from None
        self.jobs, self.address, self.preload = jobs, address, tuple(preload)
        self.started = False

    def __enter__(self):
        import ray  # lazy: Ray is an optional extra, loaded only for --executor ray

        if not ray.is_initialized():
            if self.address:
                ray.init(address=self.address, include_dashboard=False, log_to_driver=False)
            else:
                # "local": a Ray instance of its own, as --help says, even where another cluster runs on the
                # machine (ray.init() would join that one, and refuses num_cpus then)
                ray.init(address="local", num_cpus=self.jobs or default_jobs(), include_dashboard=False,
                         log_to_driver=False)
            self.started = True
        return self

    def __exit__(self, *exc) -> None:
        if self.started:
            import ray  # lazy: Ray is an optional extra, loaded only for --executor ray

            ray.shutdown()

    def run(self, specs, on_start, on_done, tick) -> None:
        import ray  # lazy: Ray is an optional extra, loaded only for --executor ray

        actor_class = ray.remote(num_cpus=1, max_restarts=0, max_task_retries=0)(RunActor)
        lost_errors = _lost_with_actor_errors(ray)
        pending = _Pending(specs)
        retry: list = []  # (spec, attempts so far): runs lost with their actor, given out before new ones
        attempts: dict[str, int] = {}
        idle: list = []
        in_flight: dict = {}  # ObjectRef → (actor, spec)
        try:
            while in_flight or pending or retry:
                slots = _ray_slots(ray)  # what the cluster can run at once, as nodes leave or join
                while len(in_flight) < slots and (retry or pending):
                    actor = idle.pop() if idle else actor_class.remote(self.preload)
                    if retry:
                        spec = retry.pop(0)
                    else:
                        spec = pending.pop()
                        on_start(spec)
                    in_flight[actor.run.remote(spec)] = (actor, spec)
                ready, _ = ray.wait(list(in_flight), num_returns=1, timeout=1.0)
                for ref in ready:
                    actor, spec = in_flight.pop(ref)
                    try:
                        result, files, _host = ray.get(ref)
                    except lost_errors as exc:  # the actor (its node, its process) died under the run
                        ray.kill(actor, no_restart=True)
                        n = attempts[spec.run_name] = attempts.get(spec.run_name, 0) + 1
                        if n <= RAY_RETRIES:
                            print(f"run {spec.run_name}: lost with its Ray actor ({_first_line(exc)}); "
                                  f"retried on another ({n} of {RAY_RETRIES})", file=sys.stderr, flush=True)
                            retry.append(spec)
                            continue
                        result = _failed(spec, f"Ray actor died {n} times under the run, last: {_first_line(exc)}")
                    except ray.exceptions.RayError as exc:  # the run's task raised: a failure of its own
                        result = _failed(spec, f"Ray task failed: {_first_line(exc)}")
                        ray.kill(actor, no_restart=True)
                    else:
                        result = write_shipped(spec.out, spec, result, files)
                        idle.append(actor)
                    on_done(spec, result)
                if not (pending or retry):  # an idle actor holds its CPU: free it for an actor still waiting
                    for actor in idle:
                        ray.kill(actor, no_restart=True)
                    idle.clear()
                tick()
        finally:
            for actor in idle + [a for a, _ in in_flight.values()]:
                ray.kill(actor, no_restart=True)


RAY_RETRIES = 2  # attempts after the first for a run whose Ray actor died under it (a lost node, a killed worker)


def _lost_with_actor_errors(ray) -> tuple:
    """The Ray errors that mean a run was lost with its actor or node, not that it failed by itself."""
    names = ("RayActorError", "ActorDiedError", "ActorUnavailableError", "NodeDiedError", "ObjectLostError",
             "WorkerCrashedError")
    return tuple(getattr(ray.exceptions, n) for n in names if hasattr(ray.exceptions, n))


def _ray_slots(ray) -> int:
    try:
        return max(1, int(ray.cluster_resources().get("CPU", 1)))
    except Exception:  # the GCS busy with a node that left: keep going on one slot until it answers
        return 1


def _first_line(exc) -> str:
    lines = [ln for ln in str(exc).splitlines() if ln.strip()]
    return lines[0].strip() if lines else type(exc).__name__


class RunActor:
    """A warm Ray worker (one CPU): imports ``preload``, then runs one shipped run after another
    (:func:`run_shipped`)."""

    def __init__(self, preload=()):
        for name in preload:
            importlib.import_module(name)

    def run(self, spec) -> tuple:
        return run_shipped(spec)
