"""sim_node on topics: a real sim_node subprocess, the test's probe node acting as an echo controller.

Several sim_node processes start once per module, each in its own namespace of one private domain
(their startup overlaps, which keeps the suite fast); runs are repeated on them with ~/reset.
"""
import math
import time

import numpy as np
import pytest
from geometry_msgs.msg import WrenchStamped
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import JointState
from std_msgs.msg import String
from std_srvs.srv import Trigger

from panda_bench_sim.contract import events as ev
from panda_bench_sim.contract.messages import float_array, set_stamp, stamp_ns, wrench_msg
from panda_bench_sim.contract.panda import JOINT_NAMES, READY_POSE
from panda_bench_sim.contract.qos import LATCHED_ALL_QOS, LATCHED_QOS, STREAM_QOS

MS = 1_000_000  # ns


class SimProbe:
    """Echo controller and listener for one namespaced sim_node.

    Answers every ``joint_states`` with an ``effort_command`` of the same stamp (effort = ``effort``),
    unless ``stop_after`` states have been seen; ``bad_at`` / ``bad`` replace one answer with a
    malformed command; ``on_state`` runs extra test code per state. A state equal to the one before
    (the paused sim's repeats, then its first tick) is a repeat, as the topic contract says: it is
    counted in ``repeats``, not in ``states``, and answered with the same command again.
    """

    def __init__(self, graph, ns: str, proc):
        self.graph, self.ns, self.proc = graph, ns, proc
        node = graph.node
        self.states: list[tuple[int, np.ndarray, np.ndarray, np.ndarray]] = []
        self.clocks: list[int] = []
        self.events: list[dict] = []
        self.effort = np.zeros(7)
        self.stop_after: int | None = None
        self.bad_at: int | None = None
        self.bad = None
        self.on_state = None
        self.commands = 0
        self.repeats = 0
        self._answered: int | None = None  # stamp of the last command sent
        self._cmd = JointState()
        self._cmd.name = list(JOINT_NAMES)
        self.cmd_pub = node.create_publisher(JointState, f"{ns}/effort_command", STREAM_QOS)
        self.dist_pub = node.create_publisher(WrenchStamped, f"{ns}/disturbance", LATCHED_ALL_QOS)
        self.state_sub = node.create_subscription(JointState, f"{ns}/joint_states", self._on_state, STREAM_QOS)
        self.clock_sub = node.create_subscription(Clock, f"{ns}/clock", self._on_clock, STREAM_QOS)
        self.events_sub = node.create_subscription(String, f"{ns}/events", lambda m: self.events.append(
            ev.parse_event(m.data)), LATCHED_ALL_QOS)

    def _on_clock(self, msg) -> None:
        # A paused sim repeats its time with its state: each stamp is counted once, as the recorder writes it.
        stamp = stamp_ns(msg.clock)
        if not self.clocks or self.clocks[-1] != stamp:
            self.clocks.append(stamp)

    # -- wiring ------------------------------------------------------------------------------------
    def matched(self) -> bool:
        """Discovery in both directions: the sim reads our commands and wrenches, we read its streams."""
        return (self.cmd_pub.get_subscription_count() >= 1 and self.dist_pub.get_subscription_count() >= 1
                and self.state_sub.get_publisher_count() >= 1 and self.clock_sub.get_publisher_count() >= 1
                and self.events_sub.get_publisher_count() >= 1
                and self.graph.node.count_publishers(f"{self.ns}/joint_states") >= 1)

    # -- echo --------------------------------------------------------------------------------------
    def _on_state(self, msg: JointState) -> None:
        stamp = stamp_ns(msg.header.stamp)
        state = (stamp, np.array(msg.position), np.array(msg.velocity), np.array(msg.effort))
        if self.states and stamp == self.states[-1][0] and all(
                np.array_equal(a, b) for a, b in zip(state[1:], self.states[-1][1:])):
            self.repeats += 1
            if self._answered == stamp:
                self.cmd_pub.publish(self._cmd)
            return
        self.states.append(state)
        if self.on_state is not None:
            self.on_state(len(self.states), stamp)
        if self.stop_after is not None and len(self.states) >= self.stop_after:
            return
        if self.bad_at is not None and len(self.states) == self.bad_at:
            self.cmd_pub.publish(self.bad(stamp))
            return
        self.answer(stamp)

    def answer(self, stamp: int) -> None:
        set_stamp(self._cmd.header.stamp, stamp)
        self._cmd.effort = float_array(self.effort)
        self.cmd_pub.publish(self._cmd)
        self.commands += 1
        self._answered = stamp

    # -- runs --------------------------------------------------------------------------------------
    def call(self, service: str):
        return self.graph.call(Trigger, f"{self.ns}/sim_node/{service}")

    def start_run(self, paused_repeats: int = 0) -> int:
        """Reset, clear what was seen, wait for ``paused_repeats`` repeats of the paused state, start;
        returns the index of this run's first event."""
        assert self.call("reset").success
        self.clear()
        self.graph.spin_until(lambda: self.repeats >= paused_repeats, 20.0, f"{self.ns} repeats of the paused state")
        first = len(self.events)
        reply = self.call("start")
        assert reply.success, reply.message
        return first

    def clear(self) -> None:
        """Forget what was seen (after a reset: the paused sim's repeats until then are answered already)."""
        self.states.clear()
        self.clocks.clear()
        self.commands = self.repeats = 0
        self._answered = None

    def finished(self, first: int) -> dict | None:
        return next((e for e in self.events[first:] if e.get("event") == ev.RUN_FINISHED), None)

    def run(self, timeout: float = 60.0, paused_repeats: int = 0) -> tuple[dict, list[dict]]:
        """One whole run; returns its run_finished event and all of its events."""
        first = self.start_run(paused_repeats)
        self.graph.spin_until(lambda: self.finished(first) is not None, timeout, f"{self.ns} run_finished")
        done = self.finished(first)
        # clock and events are separate topics: the last clock messages may still be on their way.
        self.graph.spin_until(lambda: len(self.clocks) >= done["physics_steps"] + 1, 10.0, f"{self.ns} clock")
        return done, self.events[first:]

    def configure(self, effort=None) -> None:
        self.effort = np.zeros(7) if effort is None else np.asarray(effort, dtype=float)
        self.stop_after = self.bad_at = self.bad = self.on_state = None


SIMS = {
    # ns: sim_node parameters. Gravity compensation keeps the arm still unless a test drives it.
    "/main": ["stop_time:=0.3", "gravity_compensation:=true"],
    "/fast": ["stop_time:=0.2", "control_period:=0.002", "physics_step:=0.001"],
    "/push": ["stop_time:=0.3", "gravity_compensation:=true"],  # only for the disturbance tests
    # use_sim_time: the node clock stands still while the sim waits; the watchdog runs on wall time anyway
    "/timeout": ["stop_time:=0.5", "lockstep_timeout:=0.5", "use_sim_time:=true"],
    # /main's configuration without the paused sim's repeats of its state
    "/quiet": ["stop_time:=0.3", "gravity_compensation:=true", "paused_state_rate:=0.0"],
}


@pytest.fixture(scope="module")
def sims():
    from rosgraph import Graph

    graph = Graph()
    try:
        probes = {}
        for ns, params in SIMS.items():
            args = ["-r", f"__ns:={ns}"]
            for p in params:
                args += ["-p", p]
            probes[ns] = SimProbe(graph, ns, graph.spawn("panda_bench_sim.node", *args))
        graph.spin_until(lambda: all(p.matched() for p in probes.values()), 60.0, "sim_node discovery")
        for p in probes.values():  # services up too, before any test runs
            graph.call(Trigger, f"{p.ns}/sim_node/reset")
        yield probes
    finally:
        graph.close()


@pytest.fixture
def sim(sims, request):
    probe = sims[request.param]
    probe.configure()
    assert probe.proc.poll() is None, f"sim_node {probe.ns} died"
    yield probe
    probe.configure()


def spin_for(graph, seconds: float) -> None:
    """Process callbacks for a fixed wall-clock time (to show that nothing arrives meanwhile)."""
    deadline = time.monotonic() + seconds
    while time.monotonic() < deadline:
        graph.executor.spin_once(timeout_sec=0.01)


def errors(events):
    return [e["message"] for e in events if e.get("event") == ev.ERROR]


# ------------------------------------------------------------------------------------- timing
@pytest.mark.parametrize("sim", ["/main"], indirect=True)
def test_joint_states_advance_one_period_per_command(sim):
    done, events = sim.run()
    assert done["status"] == "completed", done
    stamps = np.array([s[0] for s in sim.states])
    # stop_time 0.3 s at 1 ms: ticks 0 .. 299, each state answered once.
    np.testing.assert_array_equal(stamps, np.arange(300) * MS)
    assert done["ticks"] == 300 and done["physics_steps"] == 300 and sim.commands == 300
    np.testing.assert_array_equal(np.array(sim.clocks), np.arange(301) * MS)
    started = [e for e in events if e["event"] == ev.RUN_STARTED]
    assert len(started) == 1 and started[0]["period_ns"] == MS and started[0]["physics_ns"] == MS
    assert errors(events) == []
    # Gravity compensated, zero command: the arm stays at the initial pose and reports zero effort.
    np.testing.assert_allclose(sim.states[-1][1], READY_POSE, atol=1e-9)
    assert all(np.array_equal(s[3], np.zeros(7)) for s in sim.states)


@pytest.mark.parametrize("sim", ["/fast"], indirect=True)
def test_clock_per_physics_step_joint_states_per_control_period(sim):
    done, events = sim.run()
    assert done["status"] == "completed", done
    # 2 ms control period over 1 ms physics: states at 0, 2, .. 198 ms, clock at every 1 ms step.
    np.testing.assert_array_equal([s[0] for s in sim.states], np.arange(100) * 2 * MS)
    np.testing.assert_array_equal(sim.clocks, np.arange(201) * MS)
    assert done["ticks"] == 100 and done["physics_steps"] == 200
    started = next(e for e in events if e["event"] == ev.RUN_STARTED)
    assert started["period_ns"] == 2 * MS and started["physics_ns"] == MS


@pytest.mark.parametrize("sim", ["/main"], indirect=True)
def test_lockstep_no_step_without_command(sim):
    sim.stop_after = 100
    first = sim.start_run()
    sim.graph.spin_until(lambda: len(sim.states) >= 100, 30.0, "100 joint_states")
    pending = sim.states[-1][0]
    assert pending == 99 * MS and sim.commands == 99
    # No answer to tick 99: nothing may move for a whole second of wall clock (timeout is 5 s).
    sim.graph.spin_until(lambda: len(sim.clocks) >= 100, 10.0, "clock up to tick 99")
    spin_for(sim.graph, 1.0)
    assert len(sim.states) == 100 and sim.finished(first) is None
    np.testing.assert_array_equal(sim.clocks, np.arange(100) * MS)
    # Resume: answering the pending tick continues the run where it stood.
    sim.stop_after = None
    sim.answer(pending)
    sim.graph.spin_until(lambda: sim.finished(first) is not None, 30.0, "run_finished")
    assert sim.finished(first)["status"] == "completed"
    np.testing.assert_array_equal([s[0] for s in sim.states], np.arange(300) * MS)
    assert sim.commands == 300


# ------------------------------------------------------------------------------------- effort
@pytest.mark.parametrize("sim", ["/main"], indirect=True)
@pytest.mark.parametrize("torque", [3.0, -3.0])
def test_effort_command_moves_joint4_its_way(sim, torque):
    effort = np.zeros(7)
    effort[3] = torque
    sim.effort = effort
    done, _ = sim.run()
    assert done["status"] == "completed"
    q_end = sim.states[-1][1]
    assert (q_end[3] - READY_POSE[3]) * math.copysign(1.0, torque) > 0.05
    # The state reports the torque applied (inside the limits, so the command itself) from tick 1 on.
    assert all(np.array_equal(s[3], effort) for s in sim.states[1:])


# ------------------------------------------------------------------------------------- disturbance
PUSH_NS = 200 * MS
PUSH_FORCE = (0.0, 30.0, 0.0)


def _moving_effort():
    effort = np.zeros(7)
    effort[3] = 2.0  # the arm moves, so "identical until the stamp" is not trivially true at rest
    return effort


@pytest.fixture(scope="module")
def pushed_run(sims):
    """One run of /push with a wrench stamped 0.2 s, and the unpushed baseline from /main.

    /push and /main run the same configuration; /main never receives a valid wrench, so its run
    is the baseline (lockstep runs are deterministic across processes and resets).
    """
    pushed, plain = sims["/push"], sims["/main"]
    try:
        pushed.configure(_moving_effort())
        plain.configure(_moving_effort())
        # Published before start with a future stamp; the baseline run gives it time to arrive
        # (waiting for the DDS acknowledgement would cost a 3 s heartbeat period).
        pushed.dist_pub.publish(wrench_msg(PUSH_NS, "panda_link7", PUSH_FORCE))
        base_done, _ = plain.run()
        baseline = list(plain.states)
        done, events = pushed.run()
        return {"baseline_done": base_done, "baseline": baseline, "done": done, "events": events,
                "states": list(pushed.states)}
    finally:
        pushed.configure()
        plain.configure()


def test_stamped_disturbance_takes_effect_at_its_stamp(pushed_run):
    done, events, states, baseline = (pushed_run[k] for k in ("done", "events", "states", "baseline"))
    assert pushed_run["baseline_done"]["status"] == "completed"
    assert done["status"] == "completed" and errors(events) == []
    starts = [e for e in events if e["event"] == ev.DISTURBANCE_START]
    assert len(starts) == 1
    assert starts[0]["stamp_ns"] == PUSH_NS and starts[0]["scheduled_ns"] == PUSH_NS
    assert starts[0]["link"] == "panda_link7" and starts[0]["force"] == list(PUSH_FORCE)

    assert [s[0] for s in states] == [s[0] for s in baseline] == [k * MS for k in range(300)]
    k_push = 200
    for (t, q, qd, _), (_, q0, qd0, _) in zip(states[:k_push + 1], baseline[:k_push + 1]):
        assert np.array_equal(q, q0) and np.array_equal(qd, qd0), f"differs before the push at t = {t}"
    assert np.abs(baseline[k_push][1] - READY_POSE).max() > 1e-3  # the baseline arm did move
    # Right after the stamp the pushed arm moves differently, and keeps doing so.
    assert not np.array_equal(states[k_push + 1][2], baseline[k_push + 1][2])
    assert np.abs(states[-1][1] - baseline[-1][1]).max() > 1e-3


def test_disturbance_schedule_replays_after_reset_and_zero_wrench_ends_it(sims, pushed_run):
    # /push's run finished at t = 0.3 s with the 0.2 s push latched. A zero wrench stamped 0.25 s,
    # sent between runs, belongs to the next run (which starts from t = 0 after the reset).
    pushed = sims["/push"]
    try:
        pushed.configure(_moving_effort())
        pushed.dist_pub.publish(wrench_msg(250 * MS, "panda_link7", (0.0, 0.0, 0.0)))
        sims["/main"].run()  # gives the message time to arrive (see pushed_run)
        done, events = pushed.run()
    finally:
        pushed.configure()
    assert done["status"] == "completed" and errors(events) == []
    kinds = [(e["event"], e["stamp_ns"]) for e in events if e["event"] in (ev.DISTURBANCE_START, ev.DISTURBANCE_END)]
    assert kinds == [(ev.DISTURBANCE_START, PUSH_NS), (ev.DISTURBANCE_END, 250 * MS)]
    run1 = pushed_run["states"]
    for (t, q, qd, _), (_, q1, qd1, _) in zip(pushed.states[:251], run1[:251]):
        assert np.array_equal(q, q1) and np.array_equal(qd, qd1), f"replayed push differs at t = {t}"
    assert not np.array_equal(pushed.states[251][2], run1[251][2])


@pytest.mark.parametrize("sim", ["/main"], indirect=True)
def test_disturbance_on_unknown_link_is_an_error_but_run_goes_on(sim):
    def push_bad_link(n, stamp):
        if n == 50:
            sim.dist_pub.publish(wrench_msg(stamp + 10 * MS, "panda_link42", (5.0, 0.0, 0.0)))

    sim.on_state = push_bad_link
    done, events = sim.run()
    assert done["status"] == "completed", done
    msgs = errors(events)
    assert len(msgs) == 1 and "panda_link42" in msgs[0] and "panda_link7" in msgs[0]  # names bad and known
    assert not any(e["event"] == ev.DISTURBANCE_START for e in events)


# ------------------------------------------------------------------------------------- bad commands
def _cmd(stamp, names, effort):
    msg = JointState()
    set_stamp(msg.header.stamp, stamp)
    msg.name = list(names)
    msg.effort = [float(v) for v in effort]
    return msg


BAD_COMMANDS = {
    "wrong_names": (lambda s: _cmd(s, [f"joint{i}" for i in range(1, 8)], np.zeros(7)), ["joint1", "panda_joint1"]),
    "wrong_count": (lambda s: _cmd(s, [], np.zeros(6)), ["6 effort values", "expected 7"]),
    "names_count": (lambda s: _cmd(s, JOINT_NAMES[:6], np.zeros(6)), ["missing", "panda_joint7"]),
    "nan": (lambda s: _cmd(s, JOINT_NAMES, [0, 0, math.nan, 0, 0, 0, 0]), ["NaN", "panda_joint3"]),
}


@pytest.mark.parametrize("sim", ["/main"], indirect=True)
@pytest.mark.parametrize("kind", BAD_COMMANDS)
def test_bad_command_fails_run_node_survives(sim, kind):
    make, words = BAD_COMMANDS[kind]
    sim.bad_at, sim.bad = 10, make
    done, events = sim.run()
    assert done["status"] == "failed" and done["ticks"] == 9
    msgs = errors(events)
    assert len(msgs) == 1 and all(w in msgs[0] for w in words), msgs
    assert "effort_command" in msgs[0] and "\n" not in msgs[0]
    assert [s[0] for s in sim.states] == [k * MS for k in range(10)]  # nothing stepped after the bad one
    assert sim.proc.poll() is None
    reply = sim.call("reset")
    assert reply.success


@pytest.mark.parametrize("sim", ["/main"], indirect=True)
def test_good_run_after_failed_run_and_reset(sim):
    sim.bad_at, sim.bad = 3, BAD_COMMANDS["nan"][0]
    failed, _ = sim.run()
    assert failed["status"] == "failed"
    sim.configure()
    done, events = sim.run()  # run() resets first
    assert done["status"] == "completed" and errors(events) == []
    np.testing.assert_array_equal([s[0] for s in sim.states], np.arange(300) * MS)


@pytest.mark.parametrize("sim", ["/main"], indirect=True)
def test_stale_stamp_is_rejected(sim):
    sim.bad_at, sim.bad = 5, (lambda s: _cmd(s - MS, JOINT_NAMES, np.zeros(7)))
    done, events = sim.run()
    assert done["status"] == "failed"
    msgs = errors(events)
    assert len(msgs) == 1 and "stale" in msgs[0]


# ------------------------------------------------------------------------------------- robot_description
@pytest.mark.parametrize("sim", ["/main"], indirect=True)
def test_robot_description_is_latched_for_late_subscribers(sim):
    """A subscriber that joins long after sim_node published still gets the plant's URDF (transient local)."""
    from panda_bench_sim.core import load_preset, robot_description

    got = []
    sub = sim.graph.node.create_subscription(String, f"{sim.ns}/robot_description", lambda m: got.append(m.data),
                                             LATCHED_QOS)
    try:
        sim.graph.spin_until(lambda: got, 30.0, "robot_description")
        spin_for(sim.graph, 0.2)
        assert got == [robot_description(load_preset("gaz2019"))]
        assert '<robot name="panda">' in got[0] and 'name="panda_link8"' in got[0]
    finally:
        sim.graph.node.destroy_subscription(sub)


# ------------------------------------------------------------------------------------- timeout
@pytest.mark.parametrize("sim", ["/timeout"], indirect=True)
def test_lockstep_timeout_without_controller(sim):
    sim.stop_after = 0  # a controller that never answers (the paused state's repeats neither: the probe's answers
    done, events = sim.run(paused_repeats=2)  # from before are delivered, or they would be tick 0's command)
    assert done["status"] == "failed" and done["ticks"] == 0
    msgs = errors(events)
    assert len(msgs) == 1 and msgs[0].startswith("no command from controller for t = 0.000 s")
    assert "lockstep_timeout 0.5" in msgs[0]
    assert len(sim.states) == 1 and sim.commands == 0


# ------------------------------------------------------------------------------------- startup errors
def test_startup_errors_exit_2_with_one_line(graph):
    cases = {
        "plant": (["-p", "plant:=nope"], ["plant", "nope", "gaz2019"]),
        "pose": (["-p", "initial_pose:=[0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0]"], ["initial_pose", "panda_joint4"]),
        "period": (["-p", "control_period:=0.0015"], ["control_period", "physics_step"]),
    }
    procs = {k: graph.spawn("panda_bench_sim.node", *args) for k, (args, _) in cases.items()}
    for key, proc in procs.items():
        out, _ = proc.communicate(timeout=60)
        assert proc.returncode == 2, (key, out)
        # PyBullet's C library prints its build banner on import; everything else is our one line.
        lines = [ln for ln in out.splitlines() if ln.strip() and not ln.startswith("pybullet build time")]
        assert len(lines) == 1, (key, out)
        assert lines[0].startswith("sim_node: ") and all(w in lines[0] for w in cases[key][1]), lines
        assert "Traceback" not in out


# ------------------------------------------------------------------------------------- strangers
@pytest.mark.parametrize("sim", ["/main"], indirect=True)
@pytest.mark.parametrize("kind", ["wrong_count", "nan"])
def test_a_strangers_bad_command_is_rejected_and_the_run_goes_on(sim, kind):
    """Another node publishing on effort_command: its malformed command is reported, the run completes."""
    import rclpy

    stranger = rclpy.create_node("stranger", context=sim.graph.context)
    pub = stranger.create_publisher(JointState, f"{sim.ns}/effort_command", STREAM_QOS)
    make, words = BAD_COMMANDS[kind]
    try:
        sim.graph.spin_until(lambda: sim.graph.node.count_publishers(f"{sim.ns}/effort_command") >= 2, 20,
                             "the stranger's publisher")

        def stray(n, stamp):
            if n == 100:
                pub.publish(make(0))  # stamped t = 0 while the run is at 0.099 s

        sim.on_state = stray
        done, events = sim.run()
    finally:
        stranger.destroy_node()
    assert done["status"] == "completed" and done["ticks"] == 300, done
    assert errors(events) == []
    rejected = [e for e in events if e["event"] == "command_rejected"]
    assert len(rejected) == 1 and all(w in rejected[0]["message"] for w in words), rejected
    assert rejected[0]["stamp_ns"] >= 99 * MS  # sim time now, not the message's stamp
    assert (f"at t = {rejected[0]['t']:.3f} s" in rejected[0]["message"]
            and "stamped t = 0.000 s" in rejected[0]["message"])
    assert sorted(rejected[0]["publishers"]) == ["/stranger", "/test_probe"]
    np.testing.assert_array_equal([s[0] for s in sim.states], np.arange(300) * MS)


def test_services_are_the_sim_nodes_own(sims):
    graph = next(iter(sims.values())).graph
    names = {f"{ns.rstrip('/')}/{n}" for n, ns in graph.node.get_node_names_and_namespaces()}
    assert {"/main/sim_node", "/fast/sim_node"} <= names and not any(n.endswith("_services") for n in names)
    services = dict(graph.node.get_service_names_and_types_by_node("sim_node", "/main"))
    assert services["/main/sim_node/start"] == ["std_srvs/srv/Trigger"] and "/main/sim_node/reset" in services


# ------------------------------------------------------------------------------------- paused
def _paused_messages(sim, seconds: float) -> tuple[list, list]:
    """Every joint_states message (raw, repeats included) and event over ``seconds`` of wall clock."""
    got, first = [], len(sim.events)
    sub = sim.graph.node.create_subscription(JointState, f"{sim.ns}/joint_states", got.append, STREAM_QOS, raw=True)
    try:
        sim.graph.spin_until(lambda: sub.get_publisher_count() >= 1, 20.0, "joint_states publisher")
        got.clear()
        spin_for(sim.graph, seconds)
    finally:
        sim.graph.node.destroy_subscription(sub)
    return got, sim.events[first:]


@pytest.mark.parametrize("sim", ["/main"], indirect=True)
def test_paused_sim_repeats_its_state_at_the_rate_and_its_first_tick_is_those_bytes(sim):
    from panda_bench_sim.contract.cdr import JointStateEncoder

    done, _ = sim.run()  # finished: nothing is repeated until ~/reset
    assert done["status"] == "completed"
    after_run, _ = _paused_messages(sim, 0.5)
    assert after_run == []
    assert sim.call("reset").success
    sim.clear()
    # paused_state_rate 10 Hz (the default) of wall clock; the probe answers every repeat, as a controller may
    paused, events = _paused_messages(sim, 2.0)
    assert 10 <= len(paused) <= 31, len(paused)  # about 20; a loaded machine fires wall timers late
    expected = JointStateEncoder(JOINT_NAMES).encode(0, READY_POSE, np.zeros(7), np.zeros(7))
    assert all(m == expected for m in paused)  # stamp 0, the initial pose, at rest, no effort: canonical bytes
    # Answers to the paused state are no faults, and nothing stepped.
    assert not [e for e in events if e["event"] in (ev.ERROR, "command_rejected")], events
    assert len(sim.states) == 1 and sim.repeats >= 5
    assert sim.clocks and set(sim.clocks) == {0}  # the paused sim's time, repeated with its state
    # The run then starts from those very bytes, each tick once.
    received = []
    sub = sim.graph.node.create_subscription(JointState, f"{sim.ns}/joint_states", received.append, STREAM_QOS,
                                             raw=True)
    try:
        sim.graph.spin_until(lambda: sub.get_publisher_count() >= 1, 20.0, "joint_states publisher")
        done, events = sim.run()
    finally:
        sim.graph.node.destroy_subscription(sub)
    assert done["status"] == "completed" and errors(events) == []
    started = next(i for i, m in enumerate(received) if m != expected)  # repeats until the start, then the run
    assert started >= 1 and len(received) - started == 299  # tick 0 was the repeated bytes, ticks 1 .. 299 follow
    np.testing.assert_array_equal([s[0] for s in sim.states], np.arange(300) * MS)
    assert sim.commands == 300


@pytest.mark.parametrize("sim", ["/quiet"], indirect=True)
def test_paused_state_rate_0_publishes_nothing_while_paused(sim):
    assert sim.call("reset").success
    paused, _ = _paused_messages(sim, 1.0)
    assert paused == []
    done, events = sim.run()
    assert done["status"] == "completed" and errors(events) == []
    np.testing.assert_array_equal([s[0] for s in sim.states], np.arange(300) * MS)
    assert sim.repeats == 0
