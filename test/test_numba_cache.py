"""The numba cache (panda_bench_sim.contract.compiled): no import with side effects, a folder per state of
the sources, nothing removed that is not its own."""
from __future__ import annotations

import os
import subprocess
import sys
import time
from pathlib import Path

from panda_bench_sim.contract import compiled

REPO = Path(__file__).resolve().parent.parent


def test_importing_the_packages_touches_no_cache(tmp_path):
    """Importing the four packages (and the contract) neither creates nor removes anything under the cache."""
    env = {**os.environ, "XDG_CACHE_HOME": str(tmp_path / "cache")}
    env.pop("NUMBA_CACHE_DIR", None)
    code = ("import panda_bench_sim, panda_bench_controllers, panda_bench_analysis, panda_bench_tasks, "
            "panda_bench_sim.contract; import numba; print(numba.config.CACHE_DIR)")
    out = subprocess.run([sys.executable, "-c", code], cwd=REPO, env=env, capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr
    assert not (tmp_path / "cache").exists()
    assert "panda_bench" not in out.stdout


def test_the_first_compiled_function_picks_the_folder_of_these_sources(tmp_path):
    env = {**os.environ, "XDG_CACHE_HOME": str(tmp_path / "cache")}
    env.pop("NUMBA_CACHE_DIR", None)
    code = "import numba; from panda_bench_sim.contract import trajectory; print(numba.config.CACHE_DIR)"
    out = subprocess.run([sys.executable, "-c", code], cwd=REPO, env=env, capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr
    folder = tmp_path / "cache" / "panda_bench" / "numba" / compiled.source_digest(REPO)
    assert out.stdout.strip() == str(folder)
    assert (folder / compiled.MARKER).is_file()


def test_a_source_change_gives_another_digest(tmp_path):
    for pkg in compiled.PACKAGES:
        (tmp_path / pkg).mkdir()
        (tmp_path / pkg / "m.py").write_text("x = 1\n")
    before = compiled.source_digest(tmp_path)
    (tmp_path / "panda_bench_sim" / "m.py").write_text("x = 22\n")
    assert compiled.source_digest(tmp_path) != before


def test_pruning_removes_only_its_own_stale_folders(tmp_path):
    base = tmp_path / "numba"
    keep, stale, fresh, foreign = (base / n for n in ("keep", "stale", "fresh", "foreign"))
    for folder in (keep, stale, fresh, foreign):
        folder.mkdir(parents=True)
    for folder in (keep, stale, fresh):
        (folder / compiled.MARKER).touch()
    old = time.time() - 2 * compiled.STALE_AFTER_S
    for folder in (keep, stale, foreign):
        os.utime(folder, (old, old))
    removed = compiled.prune_stale(base, keep)
    assert removed == [stale]
    assert keep.is_dir() and fresh.is_dir() and foreign.is_dir() and not stale.exists()


def test_generated_modules_live_in_the_cache_folder_of_these_sources(tmp_path):
    """After the first compiled function chose the folder, generated modules (the engine's per-law ticks) go
    into its ``generated/``, also on every later call."""
    env = {**os.environ, "XDG_CACHE_HOME": str(tmp_path / "cache")}
    env.pop("NUMBA_CACHE_DIR", None)
    code = ("from panda_bench_sim.contract import trajectory, compiled; "
            "print(compiled.generated_dir()); print(compiled.generated_dir())")
    out = subprocess.run([sys.executable, "-c", code], cwd=REPO, env=env, capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr
    folder = tmp_path / "cache" / "panda_bench" / "numba" / compiled.source_digest(REPO) / "generated"
    assert out.stdout.split() == [str(folder)] * 2
