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
