"""One numba cache for the project's compiled code: ``njit`` here is numba's, pointed at that cache.

numba's ``cache=True`` checks only the file of the function it caches, not the files of the compiled
functions it calls (an engine tick calls the laws, a law the PID and the sampler): a cache left from
an edited callee would run the old code. Every compiled function of the four packages therefore caches
under one directory named by a digest of all their sources' paths, sizes and modification times, so any
change of any of them starts a fresh cache. The digest is taken when the first compiled function is
defined (not on import of a package); ``NUMBA_CACHE_DIR`` set by the user wins.

The cache lives in ``$XDG_CACHE_HOME/panda_bench/numba/<digest>`` (``~/.cache`` by default). Only
folders this module made (they hold :data:`MARKER`) and that went unused for a day are ever removed,
and only inside that ``numba`` folder.
"""
from __future__ import annotations

import hashlib
import importlib.util
import os
import shutil
import sys
import tempfile
import time
from pathlib import Path

import numba

PACKAGES = ("panda_bench_sim", "panda_bench_controllers", "panda_bench_tasks", "panda_bench_analysis")
MARKER = ".panda_bench_numba_cache"
STALE_AFTER_S = 86400.0
_configured = False
_cache_dir: str | None = None  # what configure_cache chose, for every later call


def source_digest(root: Path | None = None) -> str:
    """16 hex digits naming the project's sources as they are now (paths, sizes, modification times)."""
    root = Path(__file__).resolve().parents[2] if root is None else root
    digest = hashlib.sha256()
    for package in PACKAGES:
        for path in sorted((root / package).rglob("*.py")):
            st = path.stat()
            digest.update(f"{path}:{st.st_size}:{st.st_mtime_ns};".encode())
    return digest.hexdigest()[:16]


def cache_base() -> Path:
    return Path(os.environ.get("XDG_CACHE_HOME") or Path.home() / ".cache") / "panda_bench" / "numba"


def prune_stale(base: Path, keep: Path, now: float | None = None) -> list[Path]:
    """Remove this module's cache folders under ``base`` other than ``keep`` unused for a day; returns them."""
    now = time.time() if now is None else now
    removed = []
    for old in base.iterdir():
        if old == keep or not old.is_dir() or not (old / MARKER).is_file():
            continue
        if now - old.stat().st_mtime > STALE_AFTER_S:
            shutil.rmtree(old, ignore_errors=True)
            removed.append(old)
    return removed


def configure_cache() -> str | None:
    """Point numba's cache at this source tree's folder (once per process); returns it, or None when the
    user's ``NUMBA_CACHE_DIR`` decides or the home is not writable (numba's default: next to the sources)."""
    global _configured, _cache_dir
    if _configured or os.environ.get("NUMBA_CACHE_DIR"):
        _configured = True
        return _cache_dir
    _configured = True
    base = cache_base()
    here = base / source_digest()
    try:
        here.mkdir(parents=True, exist_ok=True)
        (here / MARKER).touch()
        os.utime(here)
        prune_stale(base, here)
    except OSError:
        return None
    numba.config.CACHE_DIR = _cache_dir = str(here)
    return _cache_dir


def njit(*args, **options):
    """numba's ``njit``, after :func:`configure_cache` (use ``cache=True`` as with numba's)."""
    configure_cache()
    return numba.njit(*args, **options)


def generated_dir() -> Path:
    """Where generated compiled modules live: beside the cache of these sources (a digest of its own when
    the user's ``NUMBA_CACHE_DIR`` decides where numba caches, the temp directory when nothing is writable)."""
    here = configure_cache()
    if here is None:
        root = Path(os.environ.get("NUMBA_CACHE_DIR") or tempfile.gettempdir()) / "panda_bench_generated"
        return root / source_digest()
    return Path(here) / "generated"


def generated_module(name: str, source: str):
    """Import ``source`` as module ``name`` from a file of :func:`generated_dir`: numba caches only functions
    with a source file. The file is written only when its text changes (its time stamp keys the cache),
    atomically, so parallel processes never read half of it."""
    path = generated_dir() / f"{name}.py"
    try:
        current = path.read_text()
    except OSError:
        current = None
    if current != source:
        path.parent.mkdir(parents=True, exist_ok=True)
        fd, tmp = tempfile.mkstemp(dir=path.parent, suffix=".tmp")
        with os.fdopen(fd, "w") as f:
            f.write(source)
        os.replace(tmp, path)
    module_name = f"panda_bench_generated.{name}"
    if module_name in sys.modules:
        return sys.modules[module_name]
    spec = importlib.util.spec_from_file_location(module_name, path)
    module = importlib.util.module_from_spec(spec)
    sys.modules[module_name] = module
    spec.loader.exec_module(module)
    return module


def _identity(x):
    return x


_warm = None


def warm_up() -> None:
    """Load numba's compiler target now: the first compiled call of a process costs ~0.5 s of imports (a cached
    function's too), so a process that forks workers pays it once for all of them."""
    global _warm
    if _warm is None:
        _warm = njit(cache=True)(_identity)
    _warm(0.0)
