"""``panda-bench``: run one benchmark (the real node graph), a whole suite, analyse, replay.

``panda-bench run`` validates the whole configuration before any process
starts (exit 2 with one line on bad input), then starts recorder, sim,
controller and task node as separate processes on a private ROS_DOMAIN_ID with
localhost-only discovery, waits until the graph is wired, starts the sim,
shows progress, and exits 0 only if the run completed and the bag was closed.
"""
from __future__ import annotations

import argparse
import json
import os
import signal
import struct
import subprocess
import sys
import re
import time
from dataclasses import dataclass, field
from pathlib import Path

from panda_bench_sim.config import ConfigError

EXTERNAL = "external"  # --controller external: a node the user started answers joint_states
EXIT_CONFIG = 2
ENGINES = ("graph", "composed", "inprocess")
_ROS_NODE_NAME = re.compile(r"[A-Za-z][A-Za-z0-9_]*")
VERSION = "0.1.0"


@dataclass
class RunSpec:
    """Everything that defines one run; validated before any process starts."""

    controller: str
    task: str
    plant: str = "gaz2019"
    out: Path = Path("results")
    name: str | None = None
    duration: float | None = None
    mode: str = "lockstep"
    lockstep_timeout: float = 5.0
    gains_file: str | None = None
    seed: int = 0
    scenario: str = "ideal"  # config/scenarios/<name>.yaml or a YAML path
    engine: str = "graph"
    external_name: str | None = None   # --controller external: the user's node name
    external_timeout: float = 60.0     # wall-clock seconds to wait for it
    domain_id: int | None = None       # graph: ROS_DOMAIN_ID to run on (default: a free one, reserved)
    label: str | None = None           # what bag and report call the controller (a study entry's label)
    record: bool = True
    quiet: bool = False
    clock_rate: float = 100.0  # Hz of /clock in sim time (0 = every physics step); every stamp carries sim time
    config: dict = field(default_factory=dict)

    @property
    def run_name(self) -> str:
        if self.name:
            return self.name
        suffix = "" if self.plant == "gaz2019" else f"-{Path(self.plant).stem}"
        if self.scenario != "ideal":
            suffix += f"-{Path(self.scenario).stem}"
        if self.seed != 0:
            suffix += f"-s{self.seed}"
        return f"{self.controller_label}-{Path(self.task).stem}{suffix}"

    @property
    def controller_label(self) -> str:
        """What the bag and the report call the controller: name[.variant], or the external node's name."""
        if self.label:
            return self.label
        if self.controller == EXTERNAL:
            return self.external_name or EXTERNAL
        from panda_bench_controllers.registry import resolve_controller

        return resolve_controller(self.controller).label

    @property
    def bag_path(self) -> Path:
        return self.out / self.run_name


@dataclass
class RunResult:
    run: str
    controller: str
    task: str
    plant: str
    status: str
    reason: str = ""
    bag: str = ""
    sim_time_s: float = 0.0
    wall_time_s: float = 0.0
    engine: str = "graph"
    run_wall_s: float = 0.0  # wall time from the sim's start to the end of the run (no process start-up)
    scenario: str = "ideal"
    seed: int = 0
    run_cpu_s: float = 0.0  # in-process engine: CPU time of the stepping (a figure less sensitive to machine load)

    @property
    def rtf(self) -> float:
        """Sim time over the whole wall time, process start-up included."""
        return self.sim_time_s / self.wall_time_s if self.wall_time_s > 0 else 0.0

    @property
    def rtf_running(self) -> float:
        """Sim time over the wall time of the stepping itself: the real-time factor of the run."""
        return self.sim_time_s / self.run_wall_s if self.run_wall_s > 0 else 0.0

    def as_dict(self) -> dict:
        d = dict(self.__dict__)
        d["real_time_factor"] = round(self.rtf_running, 3)
        d["real_time_factor_with_startup"] = round(self.rtf, 3)
        return d


def prepare(spec: RunSpec) -> dict:
    """Validate controller, gains, plant, scenario, seed and task; returns the run configuration (bag metadata).

    Raises ConfigError (one line naming file, key and problem) for any bad input.
    """
    from panda_bench_controllers.gains import default_gains_file, load_gains
    from panda_bench_controllers.registry import resolve_controller
    from panda_bench_sim import scenario as sc
    from panda_bench_sim.config import clock_interval_steps
    from panda_bench_sim.core import load_preset, urdf_for_preset
    from panda_bench_tasks.task import load_task, task_summary

    if spec.engine not in ENGINES:
        raise ConfigError("--engine", spec.engine, f"unknown engine; known: {', '.join(ENGINES)}")
    if spec.domain_id is not None and not 0 <= spec.domain_id <= 232:
        raise ConfigError("--domain-id", str(spec.domain_id), "must be a ROS_DOMAIN_ID in 0..232")
    if spec.controller == EXTERNAL:
        if not spec.external_name or not _ROS_NODE_NAME.fullmatch(spec.external_name):
            raise ConfigError("--external-name", str(spec.external_name or ""), "--controller external needs "
                              "the name of the user's node (letters, digits, '_'), e.g. --external-name my_ctl")
        if spec.engine != "graph":
            raise ConfigError("--engine", spec.engine, "--controller external runs only with --engine graph "
                              "(the user's node is a separate process)")
        if not spec.external_timeout > 0:
            raise ConfigError("--external-timeout", str(spec.external_timeout), "must be a positive number of seconds")
        if spec.gains_file:
            raise ConfigError("--gains-file", spec.gains_file, "an external controller takes its own parameters")
        controller = {"name": spec.external_name, "law": EXTERNAL, "spec": EXTERNAL, "gains_file": "",
                      "params": {}, "external_node": spec.external_name}
    else:
        try:
            ref = resolve_controller(spec.controller)
        except ConfigError as exc:
            raise ConfigError("--controller", spec.controller, exc.problem) from None
        if spec.gains_file:
            gains_path = Path(spec.gains_file)
        else:
            gains_path = default_gains_file(spec.controller, spec.plant)
        gains = load_gains(gains_path, spec.controller)
        controller = {"name": spec.controller_label, "law": ref.name, "spec": spec.controller,
                      "class": f"{ref.cls.__module__}:{ref.cls.__qualname__}",
                      "gains_file": "" if gains_path is None else str(gains_path), "params": gains}
        if ref.variant:
            controller["variant"] = ref.variant
    if spec.mode not in ("lockstep", "free_run"):
        raise ConfigError("--mode", spec.mode, "expected lockstep or free_run")
    preset = load_preset(spec.plant)
    urdf_for_preset(preset)  # a malformed URDF fails here, before any process starts
    scenario = sc.load_scenario(spec.scenario)
    seed = sc.check_seed(spec.seed)
    draws = sc.draw(scenario, seed)
    task = load_task(spec.task)
    stop_time = task.duration_s if spec.duration is None else spec.duration
    if not stop_time > 0:
        raise ConfigError("--duration", str(spec.duration), "must be a positive number of seconds")
    clock_interval_steps(spec.clock_rate, 1_000_000, "--clock-rate", "")
    if spec.record and spec.bag_path.exists():
        raise ConfigError(str(spec.bag_path), "--out", "bag path exists; a run never overwrites a bag")
    return {
        "version": VERSION,
        "robot": "panda",
        "engine": spec.engine,
        "mode": spec.mode,
        "seed": seed,
        "scenario": sc.metadata(scenario, seed, draws),
        "plant": preset.as_dict(),
        "controller": controller,
        "task": {"name": task.name, "source": str(task.source), "text": task.text, "summary": task_summary(task)},
        "initial_pose": [float(v) for v in task.initial_pose],  # the task's; the scenario's offset is in draws
        "stop_time": float(stop_time),  # a float parameter of sim_node, also for an integer --duration
        "control_period_ns": 1_000_000,
        "physics_step_ns": 1_000_000,
        "clock_rate_hz": float(spec.clock_rate),
        "disturbance_messages": len(task.disturbances),
    }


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

    def __init__(self, spec: RunSpec, config: dict):
        self.spec, self.config = spec, config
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
               # controller + recorder on joint_states; task, recorder and this launcher on clock
               "-p", "required_state_subscribers:=2", "-p", "required_clock_subscribers:=3",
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
               "-p", f"wait_for_task:={'true' if self.config['stop_time'] >= self.config['task']['summary']['duration_s'] else 'false'}"]
        commands = {"recorder_node": rec, "sim_node": sim, "controller_node": ctl, "task_node": task}
        commands = {name: cmd for name, cmd in commands.items() if cmd is not None}
        if not self.composed:
            return commands
        # Composed: the same nodes with the same parameters, from one parameter file, in one process.
        from .container import parameter_file, parameters_from_command

        params_path = Path(config_file).with_name("container_params.yaml")
        params_path.write_text(parameter_file({n: parameters_from_command(c) for n, c in commands.items()}))
        return {self.CONTAINER: [py, "-m", "panda_bench_tasks.container", "--ros-args", "--params-file",
                                 str(params_path)]}

    def run(self) -> RunResult:
        import rclpy
        from rclpy.executors import SingleThreadedExecutor
        from rosgraph_msgs.msg import Clock
        from std_msgs.msg import String
        from std_srvs.srv import Trigger

        from rclpy.qos import HistoryPolicy, QoSProfile, ReliabilityPolicy

        from panda_bench_sim.ros_io import LATCHED_ALL_QOS, isolated_env, reserve_domain_id

        spec = self.spec
        lock = None
        if spec.domain_id is not None:
            domain = spec.domain_id
        elif self.external and os.environ.get("ROS_DOMAIN_ID", "").isdigit():
            domain = int(os.environ["ROS_DOMAIN_ID"])  # the user's node runs in the user's environment
        else:
            domain, lock = reserve_domain_id()
        env = isolated_env(domain)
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
                    lambda: node.count_subscribers("joint_states") >= (1 if self.external else 2),
                "effort_command subscribers (sim, recorder)": lambda: node.count_subscribers("effort_command") >= 2,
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
            # The user's node: found by name, speaking the topic contract (DESIGN.md) by its endpoints.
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
                raise _Abort(f"{self.recorder_process} exited with code {rec.returncode} "
                             f"(see {log_dir / (self.recorder_process + '.log')})")
            status = self.finished.get("status", "failed")
            reason = self.finished.get("reason", "")
        except _Abort as exc:
            progress.done()
            status, reason = "failed", str(exc)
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
        from std_msgs.msg import String

        from panda_bench_sim import events as ev
        from panda_bench_sim.ros_io import LATCHED_ALL_QOS

        pub = node.create_publisher(String, "events", LATCHED_ALL_QOS)
        pub.publish(String(data=ev.make_event("launcher", ev.ERROR, self.sim_ns, message=reason)))
        deadline = time.monotonic() + 0.5
        while time.monotonic() < deadline:
            executor.spin_once(timeout_sec=0.05)

    def _on_signal(self, signum, frame) -> None:
        self._stop_requested = f"interrupted by {signal.Signals(signum).name}"

    def _on_event(self, msg) -> None:
        from panda_bench_sim import events as ev

        event = ev.parse_event(msg.data)
        self.events.append(event)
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
            try:
                lines = [ln for ln in log.read_text().splitlines() if ln.strip() and "b3Warning" not in ln]
                tail = lines[-1] if lines else ""
            except OSError:
                pass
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


def run_one(spec: RunSpec) -> RunResult:
    """Validate (ConfigError on bad input), then run with the chosen engine."""
    config = prepare(spec)
    if spec.engine == "inprocess":
        from panda_bench_tasks.engine import run_inprocess

        result = run_inprocess(spec, config)
    else:
        result = GraphRun(spec, config).run()
    result.scenario, result.seed = spec.scenario, spec.seed
    return result


# -- command line ------------------------------------------------------------------------------
def _add_run_options(p: argparse.ArgumentParser, study: bool = False) -> None:
    if study:
        p.add_argument("--plant", default=None, help="plant preset name or YAML path (default: the study's)")
        p.add_argument("--scenario", default=None, help="run every run on this scenario instead of the study's: "
                       "a name (config/scenarios/<name>.yaml) or YAML path")
        p.add_argument("--seed", type=int, default=None, help="run every run with this seed instead of the study's")
    else:
        p.add_argument("--plant", default="gaz2019", help="plant preset name or YAML path (default: gaz2019)")
        p.add_argument("--scenario", default="ideal", help="scenario name (config/scenarios/<name>.yaml) or YAML "
                       "path: sensor noise, delay, mismatch, payload, pushes (default: ideal)")
        p.add_argument("--seed", type=int, default=0, help="seed of every random draw of the scenario (default: 0)")
    p.add_argument("--out", type=Path, default=Path("results"), required=study == "required",
                   help="results folder" + ("" if study == "required" else " (default: results)"))
    p.add_argument("--duration", type=float, default=None, help="stop after this many seconds of sim time "
                   "(default: the task's own length)")
    p.add_argument("--mode", choices=("lockstep", "free_run"), default="lockstep",
                   help="lockstep (deterministic, default) or free_run (wall clock, for latency studies)")
    p.add_argument("--lockstep-timeout", type=float, default=5.0,
                   help="wall-clock seconds the sim waits for a command before failing the run")
    p.add_argument("--engine", choices=ENGINES, default="graph",
                   help="graph: the real node graph, one process per node (default); composed: the same nodes in "
                   "one process on one executor, as a component container; inprocess: the same cores in one loop, "
                   "no DDS")
    p.add_argument("--quiet", action="store_true", help="no progress output")


def _add_study_options(p: argparse.ArgumentParser) -> None:
    from .executors import EXECUTORS

    p.add_argument("--jobs", type=int, default=None, help="runs at once (default: the number of cores; with ray: "
                   "the CPUs of the Ray instance it starts)")
    p.add_argument("--executor", choices=EXECUTORS, default="local",
                   help="local: worker processes on this machine (default); ray: a Ray cluster")
    p.add_argument("--address", default=None, help="Ray cluster address (ray start --head prints it); default: "
                   "start a Ray instance on this machine")
    p.add_argument("--no-report", action="store_true", help="skip the analysis report at the end")


def cmd_run(args) -> int:
    if args.external_name and args.controller != EXTERNAL:
        raise ConfigError("--external-name", args.external_name, "only with --controller external")
    spec = RunSpec(args.controller, args.task, args.plant, args.out, args.name, args.duration, args.mode,
                   args.lockstep_timeout, args.gains_file, seed=args.seed, scenario=args.scenario, engine=args.engine,
                   quiet=args.quiet, clock_rate=args.clock_rate, external_name=args.external_name,
                   external_timeout=args.external_timeout, domain_id=args.domain_id)
    result = run_one(spec)
    _print_results([result])
    return 0 if result.status == "completed" else 1


def cmd_suite(args) -> int:
    """The paper's study (config/studies/paper.yaml), with --controllers/--tasks/--plant/--scenario/--seed
    narrowing or changing it."""
    from .study import SUITE_STUDY, load_study, override

    study = override(load_study(SUITE_STUDY), controllers=args.controllers, tasks=args.tasks, plant=args.plant,
                     scenario=args.scenario, seed=args.seed)
    return _run_study(study, args)


def cmd_study(args) -> int:
    from .study import load_study, override

    return _run_study(override(load_study(args.study), plant=args.plant, scenario=args.scenario, seed=args.seed), args)


def _run_study(study, args) -> int:
    from .study import run_study

    outcome = run_study(study, args.out, jobs=args.jobs, executor=args.executor, address=args.address,
                        quiet=args.quiet, duration=args.duration, mode=args.mode,
                        lockstep_timeout=args.lockstep_timeout, engine=args.engine)
    _print_results(outcome.results)
    failed = sum(r.status != "completed" for r in outcome.results)
    print(f"study {study.name}: {len(outcome.results)} runs ({len(outcome.skipped)} complete before, {failed} failed), "
          f"wall time {outcome.wall_time_s:.1f} s with --executor {args.executor} --jobs {args.jobs or 'default'}; "
          f"summary: {args.out / 'summary.json'}")
    if not args.no_report:
        from panda_bench_analysis.report import analyze

        report = analyze(args.out)
        print(f"report: {report}")
    return 0 if outcome.ok else 1


def write_summary(out: Path, results: list[RunResult], wall: float) -> None:
    runs = []
    for r in results:
        d = r.as_dict()
        if d["bag"]:  # relative to the results folder, so the folder can move
            d["bag"] = os.path.relpath(Path(d["bag"]).resolve(), out.resolve())
        runs.append(d)
    data = {"version": VERSION, "wall_time_s": round(wall, 3), "runs": runs}
    (out / "summary.json").write_text(json.dumps(data, indent=1))
    lines = ["| run | scenario | seed | engine | status | sim time (s) | wall time (s) | real-time factor | reason |",
             "|---|---|---|---|---|---|---|---|---|"]
    for r in results:
        lines.append(f"| {r.run} | {r.scenario} | {r.seed} | {r.engine} | {r.status} | {r.sim_time_s:.2f} | "
                     f"{r.wall_time_s:.2f} | {r.rtf_running:.2f} | {r.reason} |")
    (out / "summary.md").write_text("\n".join(lines) + "\n")


def _print_results(results: list[RunResult]) -> None:
    for r in results:
        line = (f"{r.run}: {r.status}  sim {r.sim_time_s:.2f} s  wall {r.wall_time_s:.2f} s  "
                f"{r.rtf_running:.2f}x real time  bag {r.bag}")
        print(line + (f"  ({r.reason})" if r.reason else ""))


def cmd_tune(args) -> int:
    """Optuna over the controller's search space (panda_bench_tasks.tuning); all input checked first."""
    from .tuning import TuningError, prepare_tuning, tune

    settings = prepare_tuning(args.controller, args.objective, args.trials, args.out, storage=args.storage,
                              study_name=args.study_name, sampler=args.sampler, seed=args.seed, jobs=args.jobs,
                              executor=args.executor, address=args.address, space=args.space, start=args.start,
                              pruning=not args.no_pruning, keep_bags=args.keep_bags, quiet=args.quiet)
    try:
        r = tune(settings)
    except TuningError as exc:
        print(f"panda-bench tune: {exc}", file=sys.stderr)
        return 1
    c = r["validation"]["costs"]
    print(f"tune {r['study_name']}: {r['trials']['complete']} complete + {r['trials']['pruned']} pruned trials "
          f"of {r['budget']}, best trial {r['best_trial']}, wall time {r['wall_time_s_this_invocation']:.1f} s here")
    print("cost           training   held-out")
    print(f"start gains  {c['start_training']:10.5g} {c['start_held_out']:10.5g}   {r['start_file']}")
    print(f"tuned gains  {c['tuned_training']:10.5g} {c['tuned_held_out']:10.5g}   {r['gains_file']}")
    print(f"report: {r['report']}")
    return 0


def cmd_analyze(args) -> int:
    from panda_bench_analysis.report import main as analyze_main

    return analyze_main([str(args.results)] + (["--out", str(args.out)] if args.out else [])
                        + (["--params", str(args.params)] if args.params else []))


def cmd_export(args) -> int:
    from panda_bench_analysis.export import main as export_main

    return export_main([str(args.run), "--out", str(args.out), "--rate", repr(args.rate)])


def cmd_replay(args) -> int:
    from panda_bench_analysis.replay import replay

    return replay(args.bag, rate=args.rate, loop=args.loop, domain_id=args.domain_id)


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="panda-bench", description="Panda controller benchmark on ROS 2 Jazzy + PyBullet")
    sub = parser.add_subparsers(dest="command", required=True)
    p = sub.add_parser("run", help="one run: controller × task on a plant, recorded to a bag")
    p.add_argument("--controller", required=True, help="a built-in (joint_position_controller, "
                   "joint_velocity_controller, joint_effort_controller, computed_torque_controller, "
                   "joint_impedance_controller, aic, mrac), NAME.VARIANT for a gain set "
                   "(joint_effort_controller.open_loop), an entry point of panda_bench.controllers, "
                   "package.module:ClassName, or 'external' for a node you start yourself")
    p.add_argument("--external-name", default=None, help="with --controller external: the name of your node, "
                   "which must answer each joint_states with one effort_command of the same stamp")
    p.add_argument("--external-timeout", type=float, default=60.0, help="with --controller external: "
                   "wall-clock seconds to wait for that node (default 60)")
    p.add_argument("--domain-id", type=int, default=None, help="ROS_DOMAIN_ID of the graph (default: a free "
                   "one; with --controller external, ROS_DOMAIN_ID of the environment if set)")
    p.add_argument("--task", required=True, help="task name (config/tasks/<name>.yaml) or YAML path")
    p.add_argument("--name", default=None, help="run (bag) name; default <controller>-<task>[-<plant>]")
    p.add_argument("--gains-file", default=None, help="ROS 2 parameter file with the controller's gains")
    p.add_argument("--clock-rate", type=float, default=100.0, help="rate of /clock in sim time, Hz (default 100; "
                   "0 = every physics step); every stamp carries sim time, so no node needs a faster clock")
    _add_run_options(p)
    p.set_defaults(func=cmd_run)
    p = sub.add_parser("suite", help="the paper's study (config/studies/paper.yaml): every controller on its "
                                      "tasks, one results folder, then the report")
    p.add_argument("--controllers", nargs="*", default=None, help="subset of controllers (default: the study's)")
    p.add_argument("--tasks", nargs="*", default=None, help="tasks (default: the study's)")
    _add_study_options(p)
    _add_run_options(p, study=True)
    p.set_defaults(func=cmd_suite)
    p = sub.add_parser("study", help="a study file: controllers × tasks × scenarios × seeds, resumable, on worker "
                                      "processes or a Ray cluster, then the report")
    p.add_argument("study", help="study name (config/studies/<name>.yaml) or YAML path")
    _add_study_options(p)
    _add_run_options(p, study="required")
    p.set_defaults(func=cmd_study)
    p = sub.add_parser("tune", help="Optuna over a controller's search space against an objective file; writes "
                                     "DIR/<controller>.tuned.yaml, validated on held-out seeds, and a report")
    p.add_argument("--controller", required=True, help="controller to tune (built-in or plugin)")
    p.add_argument("--objective", required=True, help="objective name (config/tuning/<name>.yaml) or YAML path")
    p.add_argument("--trials", type=int, required=True, help="the study's budget: total trials (a rerun or another "
                   "machine on the same storage runs only the missing ones)")
    p.add_argument("--out", type=Path, required=True, help="output folder (gain file, report, trial gain files)")
    p.add_argument("--storage", default=None, help="Optuna storage, any SQLAlchemy URL (default: "
                   "sqlite:///OUT/tune.db; e.g. postgresql://user:password@host/db for several machines)")
    p.add_argument("--study-name", default=None, help="study in the storage (default: <controller>-<objective>)")
    p.add_argument("--sampler", choices=("tpe", "cmaes", "random"), default="tpe", help="Optuna sampler (default tpe)")
    p.add_argument("--seed", type=int, default=0, help="sampler seed (default 0)")
    p.add_argument("--space", default=None, help="search-space file (default: config/tuning/<controller>.yaml, "
                   "else the controller class's TUNING)")
    p.add_argument("--start", default=None, help="gain file to start from and to take untuned values from "
                   "(default: the shipped gains)")
    p.add_argument("--no-pruning", action="store_true", help="run every trial on all its training runs")
    p.add_argument("--keep-bags", action="store_true", help="keep every trial run's bag (default: removed once "
                   "its cost is recorded)")
    p.add_argument("--jobs", type=int, default=None, help="runs at once (default: the number of cores)")
    from .executors import EXECUTORS

    p.add_argument("--executor", choices=EXECUTORS, default="local", help="local worker processes (default) or ray")
    p.add_argument("--address", default=None, help="Ray cluster address (with --executor ray)")
    p.add_argument("--quiet", action="store_true", help="no progress output")
    p.set_defaults(func=cmd_tune)
    p = sub.add_parser("analyze", help="metrics, tables, figures and report of a results folder (or one bag)")
    p.add_argument("results", type=Path, help="results folder or bag directory")
    p.add_argument("--out", type=Path, default=None, help="where to write the report (default: RESULTS/report)")
    p.add_argument("--params", type=Path, default=None,
                   help="metric parameter file (default: config/analysis.yaml)")
    p.set_defaults(func=cmd_analyze)
    p = sub.add_parser("replay", help="republish a bag's messages on their topics with /clock, like ros2 bag play")
    p.add_argument("bag", type=Path, help="bag directory (or .mcap file)")
    p.add_argument("--rate", type=float, default=1.0, help="playback rate (default 1.0)")
    p.add_argument("--loop", action="store_true", help="start again at the end")
    p.add_argument("--domain-id", type=int, default=None, help="ROS_DOMAIN_ID to publish on (default: the environment's)")
    p.set_defaults(func=cmd_replay)
    p = sub.add_parser("export", help="copy a run bag with /tf, /robot_description and push markers for Foxglove/RViz")
    p.add_argument("run", type=Path, help="run bag directory")
    p.add_argument("--out", type=Path, required=True, help="folder for the exported bag (OUT/<run name>/)")
    p.add_argument("--rate", type=float, default=100.0, help="/tf rate in Hz (default 100)")
    p.set_defaults(func=cmd_export)
    return parser


def main(argv=None) -> int:
    args = build_parser().parse_args(argv)
    try:
        return args.func(args)
    except ConfigError as exc:
        print(f"panda-bench: {exc}", file=sys.stderr)
        return EXIT_CONFIG
    except KeyboardInterrupt:
        print("panda-bench: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
