"""panda bench's simulator package; importing it points numba's cache at this install's sources.

numba's ``cache=True`` checks only the file of the function it caches, not the files of the compiled
functions it calls (an engine tick calls the laws, a law the PID and the sampler): a cache left from
an edited callee would run the old code. Every compiled function of the four packages therefore
caches under one directory named by a digest of all their sources' paths, sizes and modification
times, so any change of any of them starts a fresh cache. ``NUMBA_CACHE_DIR`` set by the user wins.
"""
from __future__ import annotations

import os


def _numba_cache_dir() -> str | None:
    import hashlib
    import time
    from pathlib import Path

    root = Path(__file__).resolve().parent.parent
    digest = hashlib.sha256()
    for package in ("panda_bench_sim", "panda_bench_controllers", "panda_bench_tasks", "panda_bench_analysis"):
        for path in sorted((root / package).glob("*.py")):
            st = path.stat()
            digest.update(f"{path}:{st.st_size}:{st.st_mtime_ns};".encode())
    base = Path(os.environ.get("XDG_CACHE_HOME") or Path.home() / ".cache") / "panda_bench" / "numba"
    here = base / digest.hexdigest()[:16]
    try:
        here.mkdir(parents=True, exist_ok=True)
        os.utime(here)
        # Caches of sources that no longer exist, unused for a day, go (another checkout may use the rest).
        for old in base.iterdir():
            if old != here and time.time() - old.stat().st_mtime > 86400:
                import shutil

                shutil.rmtree(old, ignore_errors=True)
    except OSError:
        return None  # an unwritable home: numba's default place (next to the sources)
    return str(here)


if not os.environ.get("NUMBA_CACHE_DIR"):
    _dir = _numba_cache_dir()
    if _dir is not None:
        import numba

        numba.config.CACHE_DIR = _dir
