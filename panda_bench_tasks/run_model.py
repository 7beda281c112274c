"""The run model, at the bottom of the orchestration: what defines one run (:class:`RunSpec`), its
validation into the run configuration the bag records (:func:`prepare`), what came of it
(:class:`RunResult`) and a results folder's summary files. No engine, no CLI."""
from __future__ import annotations

import json
import os
import platform
import re
from dataclasses import dataclass, field
from pathlib import Path

from panda_bench_controllers.gains import check_interface, default_gains_file, load_gains
from panda_bench_controllers.registry import resolve_controller
from panda_bench_sim import scenario as sc
from panda_bench_sim.contract.config import ConfigError, clock_interval_steps
from panda_bench_sim.contract.physics import MUJOCO, check_physics, physics_metadata
from panda_bench_sim.core import load_preset, urdf_for_preset
from panda_bench_sim.pacing import check_pace

from .choices import ENGINES, EXTERNAL
from .task import load_task, task_summary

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
    live_port: int | None = None  # --live: serve a Foxglove WebSocket connection on this port (0 = any free one)
    pace: float = 0.0  # --pace: hold the run to this multiple of real time (0 = as fast as it goes)
    twin_of: str | None = None  # the pushed run this one is the undisturbed twin of (panda_bench_tasks.twins)
    physics: str | None = None  # --physics: pybullet or mujoco (None or "": the plant preset's, PyBullet by default)
    analyze: bool = False  # the run's metrics computed where it ran, returned in RunResult.metrics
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
        if self.physics == MUJOCO:
            suffix += f"-{MUJOCO}"
        return f"{self.controller_label}-{Path(self.task).stem}{suffix}"

    @property
    def controller_label(self) -> str:
        """What the bag and the report call the controller: name[.variant], or the external node's name."""
        if self.label:
            return self.label
        if self.controller == EXTERNAL:
            return self.external_name or EXTERNAL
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
    twin_of: str = ""  # the pushed run this one is the undisturbed twin of
    compiled_ticks: int = 0  # in-process engine: the control ticks its compiled tick ran (the rest: the general loop)
    # RunSpec.analyze: analysis.result_metrics of the completed run, or {"error": why it could not be analysed}
    metrics: dict | None = None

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
        if d["metrics"] is None:  # only analysed runs carry metrics: every other summary stays as it was
            del d["metrics"]
        d["real_time_factor"] = round(self.rtf_running, 3)
        d["real_time_factor_with_startup"] = round(self.rtf, 3)
        return d


def prepare(spec: RunSpec) -> dict:
    """Validate controller, gains, plant, scenario, seed and task; returns the run configuration (bag metadata).

    Raises ConfigError (one line naming file, key and problem) for any bad input.
    """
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
    try:
        check_pace(spec.pace, "--pace")
    except ValueError:
        raise ConfigError("--pace", str(spec.pace), "must be a finite number >= 0 (1 = real time, 0 = unpaced)") \
            from None
    if spec.pace > 0 and spec.mode == "free_run":
        raise ConfigError("--pace", str(spec.pace), "free_run already runs at the wall clock's rate; pace is for "
                          "lockstep")
    if spec.live_port is not None and (isinstance(spec.live_port, bool) or not isinstance(spec.live_port, int)
                                       or not 0 <= spec.live_port <= 65535):
        raise ConfigError("--live-port", str(spec.live_port), "expected a TCP port 0..65535 (0 = any free port)")
    preset = load_preset(spec.plant)
    urdf_for_preset(preset)  # a malformed URDF fails here, before any process starts
    physics = check_physics(spec.physics, "--physics") if spec.physics else preset.physics
    scenario = sc.load_scenario(spec.scenario)
    if spec.controller != EXTERNAL:
        check_interface(ref, scenario, "--scenario")
    seed = sc.check_seed(spec.seed)
    draws = sc.draw(scenario, seed)
    task = load_task(spec.task)
    stop_time = task.duration_s if spec.duration is None else spec.duration
    if not stop_time > 0:
        raise ConfigError("--duration", str(spec.duration), "must be a positive number of seconds")
    clock_interval_steps(spec.clock_rate, 1_000_000, "--clock-rate", "")
    if spec.record and spec.bag_path.exists():
        raise ConfigError(str(spec.bag_path), "--out", "bag path exists; a run never overwrites a bag")
    config = {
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
    if spec.twin_of:  # only twins carry the key, so every other bag's configuration is as it was
        config["twin_of"] = spec.twin_of
    engine = physics_metadata(physics)  # None on PyBullet: its bags stay as they were (contract.physics)
    if engine is not None:
        config["physics"] = engine
    return config


def cpu_model() -> str:
    """The CPU's model name (``/proc/cpuinfo``), for the figures that say which machine measured them."""
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or "unknown CPU"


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
