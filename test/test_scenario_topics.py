"""Scenarios at topic level: sim_node with a scenario, the test's probe as controller; graph vs in-process bags.

sim_node processes start once per module (in parallel, one namespace each, one private domain). The probe
reads ``joint_states`` (the measurement) and ``ground_truth/joint_states`` and answers every tick.
"""
from __future__ import annotations

import numpy as np
import pytest
from sensor_msgs.msg import JointState
from std_srvs.srv import Trigger
from test_sim_node import SimProbe

from panda_bench_sim.contract.messages import stamp_ns
from panda_bench_sim.contract.panda import READY_POSE
from panda_bench_sim.contract.qos import STREAM_QOS

SIGMA_Q = np.array([1e-3, 2e-3, 1e-3, 2e-3, 1e-3, 2e-3, 1e-3])  # rad, different per joint on purpose
SIGMA_QD = 0.02  # rad/s
RESOLUTION = 1e-4  # rad; its error (variance res²/12) is 0.04 % of σ²: invisible in the σ check
DELAY = 3  # ticks
SCENARIOS = {
    "sensor": f"""
sensors:
  position_noise_std: {SIGMA_Q.tolist()}
  velocity_noise_std: {SIGMA_QD}
  position_resolution: {RESOLUTION}
actuation:
  delay_ticks: {DELAY}
""",
    "rate": "actuation:\n  torque_rate_limit: 1000.0\n",
    "payload": """
payload:
  mass: 1.0
  com: [0.0, 0.0, 0.1]
  inertia: {ixx: 1.667e-3, iyy: 1.667e-3, izz: 1.667e-3}
""",
}
SENSOR = ["stop_time:=2.0", "gravity_compensation:=true", "seed:=5"]
SIMS = {  # ns: (scenario, sim_node parameters)
    "/sensor": ("sensor", SENSOR),
    "/sensor_quiet": ("sensor", SENSOR + ["paused_state_rate:=0.0"]),  # no repeats of the paused state
    "/rate": ("rate", ["stop_time:=0.3", "gravity_compensation:=true"]),
    "/payload": ("payload", ["stop_time:=1.5"]),
}


class TruthProbe(SimProbe):
    """SimProbe that also records ``ground_truth/joint_states`` and every command it sent."""

    def __init__(self, graph, ns, proc):
        super().__init__(graph, ns, proc)
        self.truth: list[tuple[int, np.ndarray, np.ndarray, np.ndarray]] = []
        self.sent: list[np.ndarray] = []
        self.truth_sub = graph.node.create_subscription(
            JointState, f"{ns}/ground_truth/joint_states", self._on_truth, STREAM_QOS)

    def _on_truth(self, m: JointState) -> None:
        stamp = stamp_ns(m.header.stamp)
        if not (self.truth and self.truth[-1][0] == stamp):  # the paused sim repeats its state
            self.truth.append((stamp, np.array(m.position), np.array(m.velocity), np.array(m.effort)))

    def answer(self, stamp: int) -> None:
        self.sent.append(np.array(self.effort))
        super().answer(stamp)

    def clear(self) -> None:
        super().clear()
        self.truth.clear()
        self.sent.clear()

    def run(self, timeout: float = 120.0, paused_repeats: int = 0):
        done, events = super().run(timeout, paused_repeats)
        if self.truth_sub.get_publisher_count():  # only a sim whose sensors are not exact publishes the truth
            self.graph.spin_until(lambda: len(self.truth) >= len(self.states), 10.0, f"{self.ns} ground truth")
        return done, events


@pytest.fixture(scope="module")
def sims(tmp_path_factory):
    from rosgraph import Graph

    folder = tmp_path_factory.mktemp("scenarios")
    graph = Graph()
    try:
        probes = {}
        for ns, (scenario, params) in SIMS.items():
            args = ["-r", f"__ns:={ns}"]
            if scenario is not None:
                path = folder / f"{scenario}.yaml"
                path.write_text(SCENARIOS[scenario])
                args += ["-p", f"scenario:={path}"]
            for p in params:
                args += ["-p", p]
            probes[ns] = TruthProbe(graph, ns, graph.spawn("panda_bench_sim.node", *args))
        graph.spin_until(lambda: all(p.matched() for p in probes.values())
                         and probes["/sensor"].truth_sub.get_publisher_count() >= 1, 60.0, "sim_node discovery")
        for p in probes.values():
            graph.call(Trigger, f"{p.ns}/sim_node/reset")
        yield probes
    finally:
        graph.close()


@pytest.fixture(scope="module")
def sensor_run(sims):
    """/sensor: small random commands around gravity compensation, so the arm moves a little; started
    after the paused sim has repeated its state (and the probe answered) a few times."""
    return _noisy_run(sims["/sensor"], paused_repeats=3)


def _noisy_run(sim, paused_repeats: int):
    rng = np.random.default_rng(0)
    commands = rng.uniform(-0.3, 0.3, size=(2000, 7))
    sim.configure()
    sim.on_state = lambda n, stamp: setattr(sim, "effort", commands[n - 1])
    done, _ = sim.run(paused_repeats=paused_repeats)
    sim.configure()
    assert done["status"] == "completed", done
    return sim


def test_repeats_of_the_paused_state_leave_the_noise_stream_alone(sensor_run, sims):
    """The paused sim repeats tick 0's measurement; the run's measurements are those of a sim that never did."""
    quiet = _noisy_run(sims["/sensor_quiet"], paused_repeats=0)
    assert sensor_run.repeats >= 3 and quiet.repeats == 0
    assert len(sensor_run.states) == len(quiet.states) == 2000
    for a, b in zip(sensor_run.states, quiet.states):
        assert a[0] == b[0] and all(np.array_equal(x, y) for x, y in zip(a[1:], b[1:])), f"differs at t = {a[0]}"
    assert all(a[0] == b[0] and np.array_equal(a[1], b[1]) for a, b in zip(sensor_run.truth, quiet.truth))


def test_measurement_minus_truth_has_the_configured_sigma(sensor_run):
    sim = sensor_run
    assert [s[0] for s in sim.states] == [t[0] for t in sim.truth]  # same stamps
    q_err = np.array([s[1] for s in sim.states]) - np.array([t[1] for t in sim.truth])
    qd_err = np.array([s[2] for s in sim.states]) - np.array([t[2] for t in sim.truth])
    n = q_err.shape[0]
    assert n == 2000
    # Sample σ of 2000 Gaussian draws: relative standard error 1/sqrt(2n) = 1.6 %; allow 5 of them.
    np.testing.assert_allclose(q_err.std(axis=0), SIGMA_Q, rtol=0.08)
    np.testing.assert_allclose(qd_err.std(axis=0), SIGMA_QD, rtol=0.08)
    assert np.all(np.abs(q_err.mean(axis=0)) < 5 * SIGMA_Q / np.sqrt(n))
    assert np.all(np.abs(qd_err.mean(axis=0)) < 5 * SIGMA_QD / np.sqrt(n))
    # The truth moved (the commands act), and the applied effort is the same in both messages.
    truth_q = np.array([t[1] for t in sim.truth])
    assert np.ptp(truth_q, axis=0).max() > 1e-3
    assert all(np.array_equal(s[3], t[3]) for s, t in zip(sim.states, sim.truth))


def test_quantization_steps_are_the_resolution(sensor_run):
    q = np.array([s[1] for s in sensor_run.states])
    steps = q / RESOLUTION
    np.testing.assert_allclose(steps, np.round(steps), atol=1e-6)  # every measurement on the grid
    diffs = np.abs(np.diff(np.round(steps), axis=0))
    assert diffs[diffs > 0].min() == 1.0  # the smallest change is one step of the resolution


def test_delay_shifts_the_applied_torque_by_d_ticks(sensor_run):
    sim = sensor_run
    applied = np.array([s[3] for s in sim.states])  # joint_states k: the torque held over step k-1 -> k
    sent = np.array(sim.sent)  # command stamped k
    assert np.all(applied[:DELAY + 1] == 0.0)  # nothing commanded yet reaches the motors
    # Command k is applied at tick k + d, so it is reported in joint_states k + d + 1.
    np.testing.assert_array_equal(applied[DELAY + 1:], sent[:len(applied) - DELAY - 1])
    assert not np.array_equal(applied[1:], sent[:len(applied) - 1])


def test_torque_rate_limit_holds_on_every_tick(sims):
    sim = sims["/rate"]
    square = np.where((np.arange(300) // 30) % 2 == 0, 5.0, -5.0)
    sim.configure()
    sim.on_state = lambda n, stamp: setattr(sim, "effort", np.full(7, square[n - 1]))
    done, _ = sim.run()
    sim.configure()
    assert done["status"] == "completed", done
    applied = np.array([s[3] for s in sim.states])
    steps = np.abs(np.diff(applied, axis=0))
    assert steps.max() <= 1.0 + 1e-12  # 1000 N·m/s at 1 ms
    assert steps.max() == pytest.approx(1.0)  # the limit acts: the command jumps by 10 N·m
    assert applied.max() == pytest.approx(5.0) and applied.min() == pytest.approx(-5.0)  # and is reached


def _pd_hold(sim, model):
    """Hold READY_POSE with nominal gravity feedforward plus a stiff PD; returns the last state.
    The PD takes up the unknown payload's torque with a small pose error, then the arm is at rest."""
    g0 = model.gravity(READY_POSE)
    kp = np.array([600.0, 600.0, 600.0, 600.0, 250.0, 150.0, 50.0])
    kd = np.array([30.0, 30.0, 30.0, 30.0, 10.0, 10.0, 5.0])
    sim.configure()

    def on_state(n, stamp):
        _, q, qd, _ = sim.states[-1]
        sim.effort = g0 + kp * (READY_POSE - q) - kd * qd

    sim.on_state = on_state
    done, _ = sim.run()
    sim.configure()
    assert done["status"] == "completed", done
    return sim.states[-1]


def test_payload_changes_the_held_gravity_torque_by_m_g_lever_arm(sims):
    from panda_bench_sim.core import nominal_model
    from panda_bench_sim.kinematics import Kinematics

    model = nominal_model("gaz2019")
    try:
        _, q_end, qd_end, tau_end = _pd_hold(sims["/payload"], model)
        assert np.abs(qd_end).max() < 1e-3  # at rest: the applied torque is the plant's gravity torque
        # Lever arm of each joint axis to the payload's CoM (0.1 m along the flange's z): the torque
        # that holds 1 kg there is m g (a_j × (p − o_j))_z.
        kin = Kinematics.from_urdf(model.preset.urdf_path)
        lever = np.array([kin.velocities_many(q_end[None], np.eye(7)[j][None], "panda_link8", offset=[0, 0, 0.1])[0]
                          for j in range(7)])
        expected = 1.0 * 9.81 * lever[:, 2]
        assert np.abs(expected).max() > 0.5
        # The held torque minus the arm's own gravity (nominal model, same pose) is the payload's.
        np.testing.assert_allclose(tau_end - model.gravity(q_end), expected, atol=2e-3)
    finally:
        model.close()


# ------------------------------------------------------------------------------------ whole runs
SHORT_TASK = """
description: short test task
poses:
  initial: [0.0, -0.7853981633974483, 0.0, -2.356194490192345, 0.0, 1.5707963267948966, 0.7853981633974483]
  place: [0.2, -0.5, 0.0, -2.2, 0.0, 1.7, 0.7853981633974483]
sequence: [initial, place]
move_time: 0.4
dwell: 0.1
"""


# The realistic plant (fci) with libfranka's default command filter, plus everything else that is drawn:
# torque noise, two random pushes, a start offset.
DRAWN = """
actuation:
  command_filter_hz: 100.0
  torque_rate_limit: 1000.0
  torque_noise_std: 0.01
pushes:
  count: 2
  links: [panda_link5, panda_link7]
  force: [10.0, 30.0]
  duration: [0.02, 0.05]
  window: [0.1, 0.5]
initial_offset: 0.02
"""


@pytest.fixture(scope="module")
def realistic_bags(tmp_path_factory):
    from test_launcher import panda_bench

    from panda_bench_sim.scenario import load_scenario

    folder = tmp_path_factory.mktemp("realistic")
    task = folder / "short.yaml"
    task.write_text(SHORT_TASK)
    text = load_scenario("realistic").text
    scenario = folder / "drawn.yaml"
    scenario.write_text(text[:text.index("actuation:")] + text[text.index("mismatch:"):] + DRAWN)
    bags = {}
    for engine, seed, name in (("graph", 3, "drawn"), ("inprocess", 3, "drawn"), ("inprocess", 3, "realistic"),
                               ("inprocess", 4, "realistic")):
        out = folder / f"{engine}{seed}{name}"
        result = panda_bench("run", "--controller", "joint_position_controller", "--task", str(task), "--scenario",
                             str(scenario) if name == "drawn" else name, "--seed", str(seed), "--engine", engine,
                             "--out", str(out), "--quiet")
        assert result.returncode == 0, result.stdout + result.stderr
        bags[engine, seed, name] = out / f"joint_position_controller-short-{name}-s{seed}"
    return bags


def test_same_seed_gives_the_same_bag_in_both_engines(realistic_bags):
    from test_launcher import payloads

    graph, engine = realistic_bags["graph", 3, "drawn"], realistic_bags["inprocess", 3, "drawn"]
    for topic in ("/joint_states", "/ground_truth/joint_states", "/effort_command", "/clock",
                  "/joint_position_controller/state", "/robot_description"):
        assert payloads(graph, topic) == payloads(engine, topic), topic
    assert len(payloads(graph, "/ground_truth/joint_states")) == 600
    assert b"panda_link1" in payloads(graph, "/robot_description")[0][1]  # the plant's (mismatched) URDF


def test_drawn_pushes_and_start_offset_are_applied_and_recorded(realistic_bags):
    from panda_bench_analysis.bag import load_bag
    from panda_bench_tasks.task import load_task

    for key in (("graph", 3, "drawn"), ("inprocess", 3, "drawn")):
        run = load_bag(realistic_bags[key])
        draws = run.config["scenario"]["draws"]
        assert len(draws["pushes"]) == 2
        # The sim applied each drawn push at its stamp, on its link, with its force; the analysis sees them.
        assert [(d.link, round(d.t_on * 1e9), round(d.t_off * 1e9), d.force) for d in run.disturbances] == [
            (p["link"], p["start_ns"], p["end_ns"], tuple(p["force"])) for p in draws["pushes"]]
        offset = np.array(draws["initial_offset"])
        assert 0 < np.abs(offset).max() <= 0.02
        task_pose = load_task(run.config["task"]["source"]).initial_pose
        np.testing.assert_array_equal(run.q[0], task_pose + offset)  # the truth starts at the offset pose


def test_two_seeds_differ_in_measurement_and_share_the_truth_until_a_command_differs(realistic_bags):
    from test_launcher import payloads

    from panda_bench_analysis.bag import load_bag

    # The realistic plant (no drawn start offset: both seeds start from the same true state).
    a, b = load_bag(realistic_bags["inprocess", 3, "realistic"]), load_bag(realistic_bags["inprocess", 4, "realistic"])
    assert not np.array_equal(a.q_measured[0], b.q_measured[0])  # other noise from the first sample on
    assert np.array_equal(a.q[0], b.q[0]) and a.truth and b.truth
    # joint_states k reports the torque applied over step k-1 -> k: the first tick whose torque
    # differs is the first whose truth may differ; before it the truths are bit-identical.
    first = int(np.flatnonzero(np.any(a.tau != b.tau, axis=1))[0])
    assert first >= 1
    assert np.array_equal(a.q[:first], b.q[:first]) and np.array_equal(a.qd[:first], b.qd[:first])
    assert not np.array_equal(a.q[first], b.q[first])
    assert payloads(a.path, "/joint_states") != payloads(b.path, "/joint_states")
