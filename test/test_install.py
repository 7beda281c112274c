"""The install prefix (the venv `make` installs into) is a ROS 2 overlay: `ros2 run` finds our executables."""
import os
import subprocess
import sys
from pathlib import Path

PREFIX = Path(sys.prefix)
EXECUTABLES = {"panda_bench_sim": ["sim_node"], "panda_bench_controllers": ["controller_node"],
               "panda_bench_tasks": ["task_node", "recorder_node"], "panda_bench_analysis": []}


def test_ament_index_registers_every_package():
    index = PREFIX / "share" / "ament_index" / "resource_index" / "packages"
    for package, executables in EXECUTABLES.items():
        assert (index / package).is_file(), f"{index / package} missing: install with `make install`"
        assert "<name>" + package + "</name>" in (PREFIX / "share" / package / "package.xml").read_text()
        for exe in executables:
            path = PREFIX / "lib" / package / exe
            assert path.is_file() and os.access(path, os.X_OK), path


def test_lib_executable_starts_the_real_node():
    # What `ros2 run panda_bench_sim sim_node` executes; a bad preset proves the node itself ran.
    env = dict(os.environ, ROS_DOMAIN_ID="0", ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST")
    result = subprocess.run([str(PREFIX / "lib" / "panda_bench_sim" / "sim_node"), "--ros-args", "-p",
                             "plant:=no_such_preset"], capture_output=True, text=True, timeout=60, env=env)
    assert result.returncode == 2
    assert "sim_node: " in result.stderr and "no_such_preset" in result.stderr


def test_every_shipped_config_file_is_installed():
    """A user of the installed package names configs (`panda-bench leaderboard fair`) without the source tree."""
    repo = Path(__file__).resolve().parent.parent / "config"
    shipped = {p.relative_to(repo) for p in repo.rglob("*") if p.is_file() and p.suffix in (".yaml", ".json")}
    installed = PREFIX / "share" / "panda_bench" / "config"
    missing = sorted(str(p) for p in shipped if not (installed / p).is_file())
    assert not missing, f"not installed (pyproject.toml [tool.setuptools.data-files]): {missing}"
