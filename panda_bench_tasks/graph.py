"""The graph engine: one run as the real node graph, four processes (or, composed, one container
process holding the four nodes) on a private ROS_DOMAIN_ID with localhost-only discovery, supervised
by a small node of this process: wired, started, followed, stopped, and the bag closed."""
from __future__ import annotations

import json
import os
import signal
import struct
import subprocess
import sys
import time
from pathlib import Path

import rclpy
from rclpy.executors import SingleThreadedExecutor
from rclpy.qos import HistoryPolicy, QoSProfile, ReliabilityPolicy
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import JointState
from std_msgs.msg import String
from std_srvs.srv import Trigger

from panda_bench_sim.contract import events as ev
from panda_bench_sim.contract.bag_format import has_ground_truth
from panda_bench_sim.contract.cdr import stamp_from_cdr
from panda_bench_sim.contract.config import parameter_file, parameters_from_command
from panda_bench_sim.contract.physics import physics_of
from panda_bench_sim.contract.qos import LATCHED_ALL_QOS, LATCHED_QOS
from panda_bench_sim.contract.topics import EFFORT_COMMAND, GROUND_TRUTH, JOINT_STATES, ROBOT_DESCRIPTION
from panda_bench_sim.ros_io import LAUNCHER_PID_ENV, isolated_env, reserve_domain_id

from .run_model import EXTERNAL, RunResult, RunSpec


class _Progress:
    """One status line: sim time, real-time factor (a bar on a terminal, a line every few seconds otherwise)."""

    def __init__(self, name: str, total: float, quiet: bool):
        self.name, self.total, self.quiet = name, total, quiet
        self.tty = sys.stderr.isatty()
        self.t0 = time.monotonic()
        self.last = 0.0

    def update(self, sim_t: float, force: bool = False) -> None:
        if self.quiet:
            return
        now = time.monotonic()
        if not force and now - self.last < (0.25 if self.tty else 5.0):
            return
        self.last = now
        wall = now - self.t0
        rtf = sim_t / wall if wall > 0 else 0.0
        frac = min(1.0, sim_t / self.total) if self.total else 0.0
        if self.tty:
            bar = "#" * int(30 * frac) + "-" * (30 - int(30 * frac))
            sys.stderr.write(f"\r{self.name}: [{bar}] {sim_t:6.2f}/{self.total:.2f} s sim  {rtf:5.2f}x real time")
        else:
            sys.stderr.write(f"{self.name}: {sim_t:.2f}/{self.total:.2f} s sim, {rtf:.2f}x real time\n")
        sys.stderr.flush()

    def done(self) -> None:
        if self.tty and not self.quiet:
            sys.stderr.write("\n")


class GraphRun:
    """The real node graph of one run: four processes (or, composed, one container process holding the
    four nodes) and a small supervising node."""

    NODES = ("recorder_node", "sim_node", "controller_node", "task_node")
    CONTAINER = "container"

    def __init__(self, spec: RunSpec, config: dict, live=None):
        self.spec, self.config, self.live = spec, config, live
        # --live: the launcher reads joint_states and effort_command too, so the sim and the checks wait for one
        # more subscriber
        self._watchers = 1 if live is not None else 0
        self.external = spec.controller == EXTERNAL
        self.procs: dict[str, subprocess.Popen] = {}
        self.events: list[dict] = []
        self.finished: dict | None = None
        self.sim_ns = 0
        self._stop_requested: str | None = None
        self._unmet: list[str] = []
        self.composed = spec.engine == "composed"
        # The process whose clean exit says the bag is closed.
        self.recorder_process = self.CONTAINER if self.composed else "recorder_node"

    # -- processes -----------------------------------------------------------------------
    def _commands(self, config_file: str) -> dict[str, list[str]]:
        s, py = self.spec, sys.executable
        pose = "[" + ", ".join(repr(v) for v in self.config["initial_pose"]) + "]"
        scenario = self.config["scenario"]["source"]
        sim = [py, "-m", "panda_bench_sim.node", "--ros-args", "-p", f"plant:={s.plant}", "-p",
               f"scenario:={scenario}", "-p", f"seed:={self.config['seed']}", "-p",
               f"initial_pose:={pose}", "-p", f"stop_time:={self.config['stop_time']!r}", "-p", f"mode:={s.mode}",
               "-p", f"lockstep_timeout:={float(s.lockstep_timeout)!r}", "-p", f"clock_rate:={float(s.clock_rate)!r}",
               # no /tf: nobody outside the run's own domain would see it (--live draws the arm from joint_states)
               "-p", "tf_rate:=0.0", "-p", f"pace:={float(s.pace)!r}", "-p", f"physics:={physics_of(self.config)}",
               # controller + recorder on joint_states; task, recorder and this launcher on clock
               "-p", f"required_state_subscribers:={2 + self._watchers}", "-p", "required_clock_subscribers:=3",
               # and the nodes' own word that nothing they read or write can be lost any more (a user's
               # external node says nothing: the launcher waits for its endpoints instead)
               "-p", "required_ready:=[task_node, recorder_node]" if self.external
               else "required_ready:=[controller_node, task_node, recorder_node]"]
        ctl = [py, "-m", "panda_bench_controllers.node", "--ros-args", "-p", f"controller:={s.controller}",
               "-p", f"plant:={s.plant}", "-p", f"scenario:={scenario}",
               "-p", "required_command_subscribers:=2"]
        if self.config["controller"]["gains_file"]:
            ctl += ["-p", f"gains_file:={self.config['controller']['gains_file']}"]
        if self.external:
            ctl = None
        task = [py, "-m", "panda_bench_tasks.task_node", "--ros-args", "-p", f"task:={s.task}",
                "-p", "required_disturbance_subscribers:=2"]  # sim and recorder read the pushes
        rec = [py, "-m", "panda_bench_tasks.recorder", "--ros-args", "-p", f"output:={s.bag_path.resolve()}",
               "-p", f"controller:={self.config['controller']['law'] if not self.external else s.external_name}",
               "-p", f"config_file:={config_file}",
               # a run cut short (--duration) ends before the task's own task_finished event
               "-p", "wait_for_task:="
               f"{'true' if self.config['stop_time'] >= self.config['task']['summary']['duration_s'] else 'false'}"]
        commands = {"recorder_node": rec, "sim_node": sim, "controller_node": ctl, "task_node": task}
        commands = {name: cmd for name, cmd in commands.items() if cmd is not None}
        if not self.composed:
            return commands
        # Composed: the same nodes with the same parameters, from one parameter file, in one process.
        params_path = Path(config_file).with_name("container_params.yaml")
        params_path.write_text(parameter_file({n: parameters_from_command(c) for n, c in commands.items()}))
        return {self.CONTAINER: [py, "-m", "panda_bench_tasks.container", "--ros-args", "--params-file",
                                 str(params_path)]}

    def run(self) -> RunResult:
        spec = self.spec
        lock = None
        if spec.domain_id is not None:
            domain = spec.domain_id
        elif self.external and os.environ.get("ROS_DOMAIN_ID", "").isdigit():
            domain = int(os.environ["ROS_DOMAIN_ID"])  # the user's node runs in the user's environment
        else:
            domain, lock = reserve_domain_id()
        env = isolated_env(domain)
        env[LAUNCHER_PID_ENV] = str(os.getpid())  # the nodes stop should this process die (stop_with_launcher)
        env["PYTHONPATH"] = os.pathsep.join([str(Path(__file__).resolve().parent.parent),
                                             env.get("PYTHONPATH", "")]).rstrip(os.pathsep)
        log_dir = spec.out / "logs" / spec.run_name
        log_dir.mkdir(parents=True, exist_ok=True)
        config_file = log_dir / "config.json"
        config_file.write_text(json.dumps(self.config, indent=1, sort_keys=True))
        t_start = time.monotonic()
        status, reason = "failed", ""
        run_wall = 0.0
        context = rclpy.Context()
        rclpy.init(context=context, domain_id=domain, signal_handler_options=rclpy.SignalHandlerOptions.NO)
        node = rclpy.create_node("panda_bench_launcher", context=context)
        executor = SingleThreadedExecutor(context=context)
        executor.add_node(node)
        previous = {sig: signal.signal(sig, self._on_signal) for sig in (signal.SIGINT, signal.SIGTERM)}
        progress = _Progress(spec.run_name, self.config["stop_time"], spec.quiet)
        try:
            node.create_subscription(String, "events", self._on_event, LATCHED_ALL_QOS)
            clock_stamp = struct.Struct("<iI")

            def on_clock(data: bytes) -> None:
                sec, nsec = clock_stamp.unpack_from(data, 4)
                self.sim_ns = sec * 1_000_000_000 + nsec

            # Progress only: best effort, latest sample. A reliable keep-all reader here would make the
            # sim's clock writer hold every sample until this (slow, Python) launcher acknowledged it.
            progress_qos = QoSProfile(depth=1, history=HistoryPolicy.KEEP_LAST,
                                      reliability=ReliabilityPolicy.BEST_EFFORT)
            node.create_subscription(Clock, "clock", on_clock, progress_qos, raw=True)
            if self.live is not None:
                self._watch(node)
            for name, cmd in self._commands(str(config_file)).items():
                log = open(log_dir / f"{name}.log", "w")
                self.procs[name] = subprocess.Popen(cmd, env=env, stdout=log, stderr=subprocess.STDOUT,
                                                    stdin=subprocess.DEVNULL, start_new_session=True)
                log.close()
            start = node.create_client(Trigger, "sim_node/start")

            def spin_until(predicate, timeout: float, what: str) -> None:
                deadline = time.monotonic() + timeout
                while not predicate():
                    self._check_children(what)
                    if self._stop_requested:
                        raise _Abort(self._stop_requested)
                    if time.monotonic() > deadline:
                        unmet = f" (not yet: {', '.join(self._unmet)})" if self._unmet else ""
                        raise _Abort(f"timed out after {timeout:g} s waiting for {what}{unmet}")
                    executor.spin_once(timeout_sec=0.02)

            own = "recorder" if self.external else "controller, recorder"
            checks = {
                "sim_node/start service": lambda: start.service_is_ready(),
                f"joint_states subscribers ({own})":
                    lambda: node.count_subscribers("joint_states") >= (1 if self.external else 2) + self._watchers,
                "effort_command subscribers (sim, recorder)":
                    lambda: node.count_subscribers("effort_command") >= 2 + self._watchers,
                f"reference_trajectory subscribers ({own})":
                    lambda: node.count_subscribers("reference_trajectory") >= (1 if self.external else 2),
                "reference_trajectory publisher (task)": lambda: node.count_publishers("reference_trajectory") >= 1,
                "clock subscribers (task, recorder, launcher)": lambda: node.count_subscribers("clock") >= 3,
                "disturbances scheduled by the sim":
                    lambda: self._count("sim", "disturbance_scheduled") >= self.config["disturbance_messages"],
            }
            if not self.external:
                checks["effort_command publisher (controller)"] = lambda: node.count_publishers("effort_command") >= 1
                checks["controller ready (reference received, commands matched by sim and recorder)"] = \
                    lambda: self._seen("controller_node", "controller_ready")
            # The user's node: found by name, speaking the topic contract (docs/design.md, Topics) by its endpoints.
            ext = spec.external_name
            external_checks = {
                f"node '{ext}' publishing effort_command":
                    lambda: ext in _node_names(node.get_publishers_info_by_topic("effort_command")),
                f"node '{ext}' subscribed to joint_states":
                    lambda: ext in _node_names(node.get_subscriptions_info_by_topic("joint_states")),
            } if self.external else {}

            def wired(checks=checks) -> bool:
                self._unmet = [name for name, check in checks.items() if not check()]
                return not self._unmet

            self._unmet = list(checks)
            spin_until(wired, 60.0, "the node graph to be wired (sim, controller, task, recorder)"
                       if not self.external else "the node graph to be wired (sim, task, recorder)")
            if external_checks:
                if not spec.quiet:
                    print(f"{spec.run_name}: waiting up to {spec.external_timeout:g} s for the external controller "
                          f"node '{spec.external_name}' (answers each joint_states with one effort_command of the "
                          f"same stamp; ROS_DOMAIN_ID={domain}, ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST)",
                          file=sys.stderr, flush=True)
                self._unmet = list(external_checks)
                spin_until(lambda: wired(external_checks), spec.external_timeout,
                           f"the external controller node '{spec.external_name}' (start it on ROS_DOMAIN_ID="
                           f"{domain} with ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST)")
            self._unmet = []
            # The sim refuses to start until its own publishers are matched; ask until it agrees.
            deadline = time.monotonic() + 30.0
            while True:
                future = start.call_async(Trigger.Request())
                spin_until(future.done, 10.0, "the sim to answer ~/start")
                answer = future.result()
                if answer.success:
                    break
                if time.monotonic() > deadline:
                    raise _Abort(f"sim_node refused to start: {answer.message}")
                settle = time.monotonic() + 0.1
                spin_until(lambda: time.monotonic() > settle, 5.0, "the sim to be wired")
            progress.t0 = time.monotonic()
            total_s = self.config["stop_time"]

            def finished() -> bool:
                progress.update(self.sim_ns * 1e-9)
                return self.finished is not None

            # The run's own length at the slowest plausible rate, plus the lockstep timeout.
            try:
                spin_until(finished, total_s * 50 + spec.lockstep_timeout + 60, "the run to finish")
            except _Abort as exc:
                if self._stop_requested or self.finished is not None or f"{self.recorder_process} exited" in str(exc):
                    raise
                # A node died mid-run: the sim's lockstep timeout (or the recorder's absence) decides
                # how the run ends; wait for the sim's verdict so the bag records it, then stop.
                died = str(exc)
                deadline = time.monotonic() + spec.lockstep_timeout + 5.0
                while self.finished is None and time.monotonic() < deadline and not self._stop_requested:
                    executor.spin_once(timeout_sec=0.05)
                sim_reason = (self.finished or {}).get("reason", "")
                raise _Abort("; ".join(r for r in (sim_reason, died) if r)) from None
            run_wall = time.monotonic() - progress.t0
            progress.update(self.sim_ns * 1e-9, force=True)
            progress.done()
            rec = self.procs[self.recorder_process]
            deadline = time.monotonic() + 30.0
            while rec.poll() is None and time.monotonic() < deadline:
                executor.spin_once(timeout_sec=0.05)
            if rec.poll() is None:
                raise _Abort("recorder_node did not close the bag within 30 s of the end of the run")
            if rec.returncode != 0:
                log = log_dir / (self.recorder_process + ".log")
                tail = _last_line(log)
                raise _Abort(f"{self.recorder_process} exited with code {rec.returncode}"
                             + (f": {tail}" if tail else "") + f" (see {log})")
            status = self.finished.get("status", "failed")
            reason = self.finished.get("reason", "")
        except _Abort as exc:
            progress.done()
            status, reason = "failed", str(exc)
            if self.finished is None and "recorder_node exited" not in reason and "sim_node exited" not in reason:
                # Another node died: the sim notices within its lockstep timeout and ends the run itself; let
                # its run_finished reach the recorder before everything is stopped (under load the launcher
                # can see the exit first).
                deadline = time.monotonic() + float(spec.lockstep_timeout) + 2.0
                while self.finished is None and time.monotonic() < deadline:
                    executor.spin_once(timeout_sec=0.05)
            if self.finished is None and "recorder_node exited" not in reason:
                self._record_error(node, executor, reason)
        finally:
            self._stop_all()
            for sig, handler in previous.items():
                signal.signal(sig, handler)
            executor.shutdown()
            node.destroy_node()
            rclpy.shutdown(context=context)
            if lock is not None:
                lock.close()
        wall = time.monotonic() - t_start
        sim_time = self.sim_ns * 1e-9
        if status != "completed" and not reason:
            reason = "run did not complete"
        return RunResult(spec.run_name, spec.controller_label, Path(spec.task).stem, Path(spec.plant).stem, status,
                         reason, str(spec.bag_path), sim_time, wall, spec.engine, run_wall)

    def _record_error(self, node, executor, reason: str) -> None:
        """Put why the run failed into the bag (events) before the nodes are stopped."""
        pub = node.create_publisher(String, "events", LATCHED_ALL_QOS)
        pub.publish(String(data=ev.make_event("launcher", ev.ERROR, self.sim_ns, message=reason)))
        deadline = time.monotonic() + 0.5
        while time.monotonic() < deadline:
            executor.spin_once(timeout_sec=0.05)

    def _on_signal(self, signum, frame) -> None:
        self._stop_requested = f"interrupted by {signal.Signals(signum).name}"

    def _watch(self, node) -> None:
        """--live: the run's streams into the live view, from best-effort readers (the viewer takes what it
        can; a reliable one would hold the sim's writers back), and the URDF from the latched topic."""
        live = self.live
        qos = QoSProfile(depth=100, history=HistoryPolicy.KEEP_LAST, reliability=ReliabilityPolicy.BEST_EFFORT)
        streams = (JOINT_STATES, EFFORT_COMMAND) + ((GROUND_TRUTH,) if has_ground_truth(self.config) else ())
        for topic in streams:
            node.create_subscription(JointState, topic, lambda data, t=topic: live.message(t, stamp_from_cdr(data),
                                                                                          data), qos, raw=True)
        node.create_subscription(String, ROBOT_DESCRIPTION, lambda data: live.message(ROBOT_DESCRIPTION, 0, data),
                                 LATCHED_QOS, raw=True)

    def _on_event(self, msg) -> None:
        event = ev.parse_event(msg.data)
        self.events.append(event)
        if self.live is not None:
            self.live.event(event)
        if event.get("event") == ev.RUN_FINISHED and event.get("source") == "sim":
            self.finished = event

    def _seen(self, source: str, kind: str) -> bool:
        return any(e.get("source") == source and e.get("event") == kind for e in self.events)

    def _count(self, source: str, kind: str) -> int:
        return sum(1 for e in self.events if e.get("source") == source and e.get("event") == kind)

    def _check_children(self, waiting_for: str) -> None:
        for name, proc in self.procs.items():
            code = proc.poll()
            if code is None:
                continue
            if name == self.recorder_process and self.finished is not None and code == 0:
                continue  # the recorder ends by itself once the run is over and the bag is closed
            log = self.spec.out / "logs" / self.spec.run_name / f"{name}.log"
            tail = ""
            if code < 0:  # killed: its log's last line is not why
                try:
                    tail = f"killed by {signal.Signals(-code).name}"
                except ValueError:
                    tail = f"killed by signal {-code}"
                if name == self.recorder_process:
                    tail += ("; the bag was not closed (no metadata.yaml): its MCAP reads up to the last chunk "
                             "written, the chunk it was filling is lost")
            else:
                tail = _last_line(log)
            raise _Abort(f"{name} exited with code {code} while waiting for {waiting_for}"
                         + (f": {tail}" if tail else "") + f" (log: {log})")

    def _stop_all(self) -> None:
        # The recorder gets SIGINT first and time to close its bag; the others after it.
        order = ["controller_node", "task_node", "sim_node", "recorder_node", self.CONTAINER]
        for name in order:
            proc = self.procs.get(name)
            if proc is not None and proc.poll() is None:
                proc.send_signal(signal.SIGINT)
        for name in order:
            proc = self.procs.get(name)
            if proc is None:
                continue
            try:
                proc.wait(timeout=20 if name == self.recorder_process else 10)
            except subprocess.TimeoutExpired:
                proc.kill()
                proc.wait()


def _node_names(infos) -> set[str]:
    return {info.node_name for info in infos}


class _Abort(Exception):
    """The run cannot go on; the message says why."""


def _last_line(log: Path) -> str:
    """A node log's last line (PyBullet's b3Warning lines aside): for a crash, the exception's one line."""
    try:
        lines = [ln for ln in log.read_text().splitlines() if ln.strip() and "b3Warning" not in ln]
    except OSError:
        return ""
    return lines[-1].strip() if lines else ""
