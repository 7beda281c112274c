"""A user's controller in the benchmark: the examples/ plugin package (pip-installed, entry point and
package.module:ClassName) through both engines, and `--controller external` with a node started
outside the launcher."""
from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
import time
from pathlib import Path

import pytest
from rosbags.highlevel import AnyReader

from panda_bench_sim.contract.bag_format import parse_metadata_json
from panda_bench_sim.contract.cdr import string_from_cdr
from panda_bench_sim.ros_io import isolated_env, reserve_domain_id

REPO = Path(__file__).resolve().parent.parent
EXAMPLE = REPO / "examples" / "panda_bench_example"
# Hold, a 0.4 s move with a push in it, a short hold: 0.7 s of sim time.
SHORT_TASK = """
description: short plugin test task
profile: quintic
poses:
  initial: [0.0, -0.7853981633974483, 0.0, -2.356194490192345, 0.0, 1.5707963267948966, 0.7853981633974483]
  place: [0.2, -0.5, 0.0, -2.2, 0.0, 1.7, 0.7853981633974483]
sequence: [initial, place]
move_time: 0.4
dwell: 0.15
disturbances:
  - {link: panda_link7, start: 0.3, duration: 0.05, force: [0.0, 30.0, 0.0]}
"""
TICKS = 700


@pytest.fixture(scope="module")
def plugin_env(tmp_path_factory) -> dict:
    """The example package pip-installed (a copy, built without network) into a target on PYTHONPATH."""
    root = tmp_path_factory.mktemp("plugin")
    src = root / "src"
    shutil.copytree(EXAMPLE, src, ignore=shutil.ignore_patterns("build", "*.egg-info", "__pycache__"))
    target = root / "site"
    result = subprocess.run([sys.executable, "-m", "pip", "install", "--quiet", "--no-deps", "--no-build-isolation",
                             "--target", str(target), str(src)], capture_output=True, text=True, timeout=300)
    assert result.returncode == 0, result.stdout + result.stderr
    assert list(target.glob("panda_bench_example-*.dist-info/entry_points.txt"))
    return dict(os.environ, PYTHONPATH=os.pathsep.join([str(target), str(REPO)]))


@pytest.fixture(scope="module")
def short_task(tmp_path_factory) -> Path:
    path = tmp_path_factory.mktemp("task") / "short.yaml"
    path.write_text(SHORT_TASK)
    return path


def panda_bench(*args, env=None, timeout=300):
    return subprocess.run([sys.executable, "-m", "panda_bench_tasks.cli", *args], cwd=REPO,
                          env=env or dict(os.environ, PYTHONPATH=str(REPO)), capture_output=True, text=True,
                          timeout=timeout)


def bag_config(bag: Path) -> tuple[dict, dict]:
    import yaml

    custom = yaml.safe_load((bag / "metadata.yaml").read_text())["rosbag2_bagfile_information"]["custom_data"]
    return parse_metadata_json(custom["panda_bench"]), parse_metadata_json(custom["panda_bench_status"])


def topic_counts(bag: Path) -> dict[str, int]:
    with AnyReader([bag]) as reader:
        return {c.topic: c.msgcount for c in reader.connections}


def effort_payloads(bag: Path) -> list[bytes]:
    with AnyReader([bag]) as reader:
        conns = [c for c in reader.connections if c.topic == "/effort_command"]
        return [bytes(raw) for _, _, raw in sorted(reader.messages(connections=conns), key=lambda m: m[1])]


@pytest.fixture(scope="module")
def plugin_bags(plugin_env, short_task, tmp_path_factory) -> dict[str, Path]:
    out = tmp_path_factory.mktemp("runs")
    bags = {}
    for engine in ("graph", "inprocess"):
        result = panda_bench("run", "--controller", "example_pd", "--task", str(short_task), "--engine", engine,
                             "--out", str(out / engine), "--quiet", env=plugin_env)
        assert result.returncode == 0, result.stdout + result.stderr
        bags[engine] = out / engine / "example_pd-short"
    return bags


def test_entry_point_plugin_runs_in_both_engines(plugin_bags):
    for engine, bag in plugin_bags.items():
        config, status = bag_config(bag)
        assert status["status"] == "completed" and status["ticks"] == TICKS, engine
        assert config["controller"]["name"] == "example_pd"
        assert config["controller"]["class"] == "panda_bench_example.pd:GravityCompensatedPd"
        assert config["controller"]["gains_file"].endswith("panda_bench_example/example_pd.yaml")
        assert config["controller"]["params"]["kp"][0] == 400.0
        counts = topic_counts(bag)
        assert counts["/effort_command"] == TICKS and counts["/example_pd/state"] == TICKS // 10
    # lockstep: the graph (controller_node -p controller:=example_pd) and the engine give the same commands
    assert effort_payloads(plugin_bags["graph"]) == effort_payloads(plugin_bags["inprocess"])


def test_plugin_is_in_the_report(plugin_bags, plugin_env):
    root = plugin_bags["inprocess"].parent
    result = panda_bench("analyze", str(root), env=plugin_env)
    assert result.returncode == 0, result.stdout + result.stderr
    report = (root / "report" / "report.md").read_text()
    assert "example_pd" in report


def test_class_path_plugin_and_its_errors(plugin_env, short_task, tmp_path):
    result = panda_bench("run", "--controller", "panda_bench_example.pd:GravityCompensatedPd", "--task",
                         str(short_task), "--engine", "inprocess", "--duration", "0.2", "--out", str(tmp_path),
                         "--quiet", env=plugin_env)
    assert result.returncode == 0, result.stdout + result.stderr
    config, _ = bag_config(tmp_path / "example_pd-short")
    assert config["controller"]["spec"] == "panda_bench_example.pd:GravityCompensatedPd"
    result = panda_bench("run", "--controller", "panda_bench_example.pd:Missing", "--task", str(short_task),
                         "--out", str(tmp_path), env=plugin_env)
    assert result.returncode == 2
    assert result.stderr.strip().splitlines() == [
        "panda-bench: --controller: panda_bench_example.pd:Missing: module 'panda_bench_example.pd' has no "
        "attribute 'Missing'"]


# ---------------------------------------------------------------------------- --controller external
USER_NODE = '''
"""A user's controller node, written against the topic contract (docs/design.md, Topics) only: a joint PD."""
import sys

import numpy as np
import rclpy
from rclpy.node import Node
from rclpy.qos import HistoryPolicy, QoSProfile, ReliabilityPolicy
from sensor_msgs.msg import JointState

# The topic contract's QoS (README, "Add a controller"): reliable and keep-all, so no command is dropped
# before the recorder has taken it (a keep-last-10 writer lost 15 of 700 on a quiet machine).
CONTRACT_QOS = QoSProfile(depth=1, history=HistoryPolicy.KEEP_ALL, reliability=ReliabilityPolicy.RELIABLE)
K = np.array([600.0, 600.0, 600.0, 600.0, 250.0, 150.0, 50.0])
D = np.array([30.0, 30.0, 30.0, 30.0, 10.0, 10.0, 5.0])


class UserController(Node):
    def __init__(self, name):
        super().__init__(name)
        self.pub = self.create_publisher(JointState, "effort_command", CONTRACT_QOS)
        self.create_subscription(JointState, "joint_states", self.on_state, CONTRACT_QOS)
        self.hold = None

    def on_state(self, msg):
        q, qd = np.array(msg.position), np.array(msg.velocity)
        if self.hold is None:
            self.hold = q
        out = JointState()
        out.header.stamp = msg.header.stamp      # the stamp of the joint_states it answers
        out.name = list(msg.name)
        out.effort = (K * (self.hold - q) - D * qd).tolist()
        self.pub.publish(out)


rclpy.init()
try:
    rclpy.spin(UserController(sys.argv[1]))
except (KeyboardInterrupt, rclpy.executors.ExternalShutdownException):
    pass
'''


def test_external_controller_node_completes_a_run(short_task, tmp_path):
    domain, lock = reserve_domain_id()
    script = tmp_path / "user_node.py"
    script.write_text(USER_NODE)
    launcher = subprocess.Popen(
        [sys.executable, "-m", "panda_bench_tasks.cli", "run", "--controller", "external", "--external-name",
         "my_ctl", "--task", str(short_task), "--domain-id", str(domain), "--external-timeout", "60",
         "--out", str(tmp_path)], cwd=REPO, env=dict(os.environ, PYTHONPATH=str(REPO)),
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    user = None
    try:
        time.sleep(2.0)  # the launcher is already waiting: the node may come later
        user = subprocess.Popen([sys.executable, str(script), "my_ctl"], env=isolated_env(domain),
                                stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
        out, err = launcher.communicate(timeout=240)
    finally:
        for proc in (launcher, user):
            if proc is not None and proc.poll() is None:
                proc.terminate()
                proc.wait(timeout=10)
        lock.close()
    assert launcher.returncode == 0, out + err
    assert "waiting up to 60 s for the external controller node 'my_ctl'" in err
    bag = tmp_path / "my_ctl-short"
    config, status = bag_config(bag)
    assert status["status"] == "completed" and status["ticks"] == TICKS
    assert config["controller"]["name"] == "my_ctl" and config["controller"]["law"] == "external"
    counts = topic_counts(bag)
    assert counts["/effort_command"] == counts["/joint_states"] == TICKS


def test_missing_external_node_fails_after_the_timeout_with_one_line_and_a_readable_bag(short_task, tmp_path):
    t0 = time.monotonic()
    result = panda_bench("run", "--controller", "external", "--external-name", "nobody", "--task", str(short_task),
                         "--external-timeout", "3", "--out", str(tmp_path), "--quiet", timeout=120)
    assert time.monotonic() - t0 >= 3.0
    assert result.returncode == 1
    lines = result.stdout.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("nobody-short: failed")
    assert "timed out after 3 s waiting for the external controller node 'nobody'" in lines[0]
    bag = tmp_path / "nobody-short"
    _, status = bag_config(bag)
    assert status["status"] == "failed"
    with AnyReader([bag]) as reader:  # readable, and it says why
        conns = [c for c in reader.connections if c.topic == "/events"]
        events = [json.loads(string_from_cdr(raw)) for _, _, raw in reader.messages(connections=conns)]
    errors = [e for e in events if e["source"] == "launcher" and e["event"] == "error"]
    assert errors and "external controller node 'nobody'" in errors[0]["message"]


def test_external_needs_a_name_and_the_graph(short_task, tmp_path):
    result = panda_bench("run", "--controller", "external", "--task", str(short_task), "--out", str(tmp_path))
    assert result.returncode == 2 and result.stderr.count("\n") == 1
    assert "--external-name" in result.stderr
    result = panda_bench("run", "--controller", "external", "--external-name", "x", "--engine", "inprocess",
                         "--task", str(short_task), "--out", str(tmp_path))
    assert result.returncode == 2 and "runs only with --engine graph" in result.stderr
