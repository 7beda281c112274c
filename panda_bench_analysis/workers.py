"""The report's worker processes (the runs' metrics, the bootstraps, the per-run figures): how many, and the
forkserver they fork from.

The forkserver imports the analysis and matplotlib once (:data:`PRELOAD`), and every worker is a fork of it,
ready to work: no worker imports them again (about 3 s of CPU each). :func:`start_forkserver` starts it early
(``panda-bench analyze`` before it imports the report's own modules), so that its imports run beside the
command's. forkserver, not fork: the workers start clean (the caller may hold DDS threads, which fork would
copy half-alive). Importing this module loads nothing heavy.
"""
from __future__ import annotations

import multiprocessing
import os
import sys
from multiprocessing import forkserver
from pathlib import Path

__all__ = ["PRELOAD", "report_workers", "forkserver_context", "start_forkserver", "imported"]

#: What the forkserver imports before it forks the first worker ("__main__": the command's own module, as
#: multiprocessing preloads by default).
PRELOAD = ("__main__", "panda_bench_analysis.analysis", "panda_bench_analysis.figures", "matplotlib.pyplot")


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


def forkserver_context():
    """The forkserver context, its server preloading :data:`PRELOAD` (when this call is the one that starts it:
    a server already running keeps what it imported)."""
    ctx = multiprocessing.get_context("forkserver")
    ctx.set_forkserver_preload(list(PRELOAD))
    return ctx


def start_forkserver(results) -> bool:
    """Start the forkserver now, its imports in the background, when ``results`` may be analysed on workers (a
    folder rather than one bag, more than one worker allowed); returns whether it did."""
    root = Path(results)
    if not root.is_dir() or (root / "metadata.yaml").is_file() or any(root.glob("*.mcap")):
        return False
    try:
        if report_workers(2) < 2:
            return False
    except ValueError:  # a bad PANDA_BENCH_FIGURE_WORKERS: the report says so
        return False
    forkserver_context()
    forkserver.ensure_running()
    return True


def imported() -> list[str]:
    """Which of :data:`PRELOAD`'s modules this process has imported (a worker's answer: all of them before its
    first job)."""
    return [name for name in PRELOAD[1:] if name in sys.modules]
