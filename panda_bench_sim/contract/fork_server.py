"""Worker processes forked from one preloaded server: the study's run pool and the report's job pool.

A :class:`ForkServer` boots one fresh interpreter on the driver's ``sys.path`` (nothing shared with the driver,
whose DDS or pool threads a plain fork would copy half-alive). The server imports ``preload``, calls
``warm_up``, then forks one worker per request; each worker runs ``worker`` with the file descriptor of its own
pipe to the driver, which came with the request (SCM_RIGHTS). So a second worker, or one replacing a dead one,
costs a fork, not a boot. Unlike multiprocessing's ``spawn`` and ``forkserver``, no process imports the
driver's ``__main__``: a user's script needs no ``if __name__ == "__main__"`` guard.

The server runs no thread (forking is safe), ignores Ctrl-C (that reaches the workers and the driver: one process
group), reaps its workers and tells the driver each one's pid and exit code (so "killed by SIGKILL" can name the
signal), and exits when the driver hangs up or dies; workers that watch their parent stop then too.
``warm_up`` and ``worker`` are ``"module:function"`` names, resolved in the server after ``preload``.
"""
from __future__ import annotations

import importlib
import json
import os
import signal
import subprocess
import sys
import threading
import time
from multiprocessing import Pipe
from multiprocessing.connection import Connection
from multiprocessing.reduction import recv_handle, send_handle

__all__ = ["DRIVER_POLL_S", "REAP_POLL_S", "ForkServer", "ForkedProcess", "ended_how", "hang_up", "serve"]

DRIVER_POLL_S = 0.5  # how often an idle server (or a worker) checks that its driver is alive
REAP_POLL_S = 0.02  # how often a server with workers looks for one that ended


def _resolve(name: str):
    module, _, function = name.partition(":")
    return getattr(importlib.import_module(module), function)


def serve(fd: int, preload=(), warm_up: str = "", worker: str = "") -> None:
    """Body of a fork server: imports ``preload``, runs ``warm_up``, then forks one ``worker`` per request on
    its control pipe ``fd`` until the driver hangs up or dies (see the module's docstring)."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    ctl = Connection(fd)
    driver = os.getppid()
    for name in preload:
        importlib.import_module(name)
    if warm_up:
        _resolve(warm_up)()
    body = _resolve(worker)
    children: set[int] = set()
    while os.getppid() == driver:
        try:
            # while it has workers, often: a worker's exit reaches the driver within REAP_POLL_S
            request = ctl.recv() if ctl.poll(REAP_POLL_S if children else DRIVER_POLL_S) else ()
        except (EOFError, OSError):
            break
        if request is None:
            break
        if request:
            child_fd = recv_handle(ctl)
            pid = os.fork()
            if pid == 0:  # the worker
                code = 1
                try:
                    ctl.close()
                    signal.signal(signal.SIGINT, signal.default_int_handler)
                    os.set_inheritable(child_fd, False)  # a worker's own processes must not hold the driver's pipe
                    body(child_fd)
                    code = 0
                finally:
                    sys.stdout.flush()
                    sys.stderr.flush()
                    os._exit(code)
            os.close(child_fd)
            children.add(pid)
            ctl.send(("forked", request[1], pid))
        while children:
            pid, status = os.waitpid(-1, os.WNOHANG)
            if pid == 0:
                break
            children.discard(pid)
            try:
                ctl.send(("exited", pid, os.waitstatus_to_exitcode(status)))
            except (BrokenPipeError, OSError):
                return


def ended_how(code: int | None) -> str:
    """How a worker ended, from its exit code (negative: the signal): "was killed by SIGKILL", "exited with
    code 1"."""
    if code is not None and code < 0:
        try:
            return f"was killed by {signal.Signals(-code).name}"
        except ValueError:
            return f"was killed by signal {-code}"
    return f"exited with code {code}"


def hang_up(conn) -> None:
    """Tell the process at the other end of ``conn`` to stop (None), if it still listens, and close it."""
    try:
        conn.send(None)
    except (BrokenPipeError, OSError):
        pass
    conn.close()


class ForkServer:
    """The driver's side of a fork server. Requests go out at once and the answers are read when needed, so a
    pool starts without waiting for the server to boot (its workers' jobs queue in their pipes meanwhile).
    Several pools (threads) may share one server: requests and reads are serialised, worker numbers unique."""

    def __init__(self, preload=(), warm_up: str = "", worker: str = "", title: str = "panda-bench fork server"):
        self.ctl, child = Pipe(duplex=True)
        boot = (f"import sys; sys.path[:] = {json.dumps(sys.path)}; "
                f"from panda_bench_sim.contract.fork_server import serve; "
                f"serve({child.fileno()}, {tuple(preload)!r}, {warm_up!r}, {worker!r})")
        # The title says what it is in ps/top, as a multiprocessing process's name would.
        self.proc = subprocess.Popen([sys.executable, "-c", boot, title], pass_fds=(child.fileno(),))
        child.close()
        self.pids: dict[int, int] = {}   # worker number → pid
        self.exits: dict[int, int | None] = {}  # pid → exit code (negative: the signal), None: unknown
        self.gone = False
        self._lock = threading.RLock()
        self._numbers = 0

    def fork(self, child_fd: int) -> int:
        """Ask for a worker on the pipe end ``child_fd`` (the caller closes its copy); returns its number."""
        with self._lock:
            self._numbers += 1
            self.ctl.send(("fork", self._numbers))
            send_handle(self.ctl, child_fd, self.proc.pid)
            return self._numbers

    def read(self, timeout: float | None) -> bool:
        """Take one answer, waiting up to ``timeout`` s (None: until one comes); False when none came."""
        with self._lock:
            if self.gone:
                return False
            try:
                if not self.ctl.poll(timeout):
                    return False
                kind, a, b = self.ctl.recv()
            except (EOFError, OSError):  # the server died: the fate of its workers is unknown
                self.gone = True
                return False
            if kind == "forked":
                self.pids[a] = b
            else:
                self.exits[a] = b
            return True

    def stop(self) -> None:
        with self._lock:
            hang_up(self.ctl)
            self.gone = True
        try:
            self.proc.wait(30.0)
        except subprocess.TimeoutExpired:
            self.proc.kill()
            self.proc.wait()


class ForkedProcess:
    """A forked worker as its pool sees it (the calls of subprocess.Popen a pool uses): its pid and exit code
    come from the fork server, its parent."""

    def __init__(self, server: ForkServer, number: int):
        self.server, self.number = server, number

    @property
    def pid(self) -> int | None:
        while self.number not in self.server.pids and self.server.read(None):
            pass
        return self.server.pids.get(self.number)

    @property
    def returncode(self) -> int | None:
        pid = self.pid
        return self.server.exits.get(pid)

    def poll(self) -> int | None:
        while self.server.read(0):
            pass
        return self.returncode

    def wait(self, timeout: float | None = None) -> int | None:
        pid = self.pid
        deadline = None if timeout is None else time.monotonic() + timeout
        while pid is not None and pid not in self.server.exits and not self.server.gone:
            left = None if deadline is None else deadline - time.monotonic()
            if left is not None and left <= 0:
                raise subprocess.TimeoutExpired(f"worker {self.number}", timeout)
            self.server.read(left)
        return self.returncode

    def kill(self) -> None:
        pid = self.pid
        if pid is not None and pid not in self.server.exits:
            try:
                os.kill(pid, signal.SIGKILL)
            except ProcessLookupError:
                pass
