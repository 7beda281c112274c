"""Admissibility (panda_bench_analysis.admissibility): every limit of config/robot/panda_limits.yaml trips its
check on a hand-built run, and nothing trips on a slow smooth one."""
import re
from pathlib import Path

import numpy as np
import pytest

from panda_bench_analysis.admissibility import first_violations, load_limits, verdict
from panda_bench_sim.contract.config import ConfigError, data_dir
from panda_bench_sim.contract.panda import READY_POSE
from panda_bench_sim.contract.trajectory import quintic_move
from panda_bench_sim.kinematics import Kinematics

DT = 0.001
T = np.arange(0, 3.0, DT)


@pytest.fixture(scope="module")
def limits():
    return load_limits()


def smooth_run():
    """A 2 s quintic move of 0.3 rad on every joint from the ready pose, gravity-like constant torques."""
    goal = READY_POSE + 0.3
    goal[3] = READY_POSE[3] + 0.3  # joint 4 stays below its −0.0698 rad maximum
    q, qd, _ = quintic_move(0.5, 2.0, READY_POSE, goal).sample_many(T)
    tau = np.tile([0.0, -20.0, 0.0, 15.0, 0.0, 2.0, 0.0], (T.size, 1)) + 0.5 * np.sin(T)[:, None]
    return q, qd, tau


def test_the_limits_file_gives_every_number_its_source(limits):
    text = (data_dir("config") / "robot" / "panda_limits.yaml").read_text()
    for name in ("joint_position", "joint_velocity", "joint_acceleration", "joint_jerk", "torque", "torque_rate",
                 "ee_translation_velocity", "ee_rotation_velocity"):
        assert re.search(rf"^{name}:\s+# \S", text, re.M), name  # the unit and source on the key's line
    assert limits["joint_velocity"].upper[0] == 2.175 and limits["torque"].upper[6] == 12.0
    assert not limits["joint_jerk"].in_torque_control and limits["torque_rate"].in_torque_control


def test_a_slow_smooth_run_trips_nothing(limits):
    q, qd, tau = smooth_run()
    kin = Kinematics.from_urdf(data_dir("urdf") / "panda.urdf")
    v, w = kin.velocities_many(q, qd), kin.angular_velocities_many(q, qd)
    found = first_violations(T, q, qd, tau, limits, tau_sent=tau, ee_v=v, ee_w=w)
    assert set(found) == set(limits) and not any(found.values()), found
    assert verdict(found, limits) is None


@pytest.mark.parametrize("limit, joint, value", [
    ("joint_position", 3, -0.05),        # joint 4's maximum is −0.0698 rad
    ("joint_velocity", 0, 2.3),
    ("joint_acceleration", 1, None),     # a 0.01 rad/s velocity step in 1 ms: 10 rad/s² > 7.5
    ("joint_jerk", 2, None),
    ("torque", 5, 12.5),
    ("torque_rate", 6, None),            # 2 N·m in one tick: 2000 N·m/s
])
def test_each_joint_limit_trips_its_check_first_where_and_when_it_is_broken(limits, limit, joint, value):
    q, qd, tau = smooth_run()
    k = 1500  # t = 1.5 s
    if limit == "joint_position":
        q[k:, joint] = value
    elif limit == "joint_velocity":
        qd[k:k + 5, joint] = value
    elif limit == "joint_acceleration":
        qd[k:, joint] += 0.01
    elif limit == "joint_jerk":
        ramp = 6.0 * DT * np.arange(T.size - k)  # an acceleration step of 6 rad/s² in 1 ms: 6000 rad/s³ > 5000,
        qd[k:, joint] += np.minimum(ramp, 0.3)  # held for 50 ms (a 0.3 rad/s rise stays below the velocity limit)
    elif limit == "torque":
        tau[k:, joint] = value
    else:
        tau[k:, joint] += 2.0
    found = first_violations(T, q, qd, tau, limits)
    v = found[limit]
    assert v is not None and v.where == f"panda_joint{joint + 1}", found
    assert v.t == pytest.approx(T[k] + (DT if limit == "joint_jerk" else 0.0), abs=0.5 * DT), v
    # a step in q̇ also makes an acceleration and a jerk, a step in τ a torque rate; nothing else trips
    side_effects = {"joint_acceleration", "joint_jerk"} | ({"torque_rate"} if limit == "torque" else set())
    others = [n for n, x in found.items() if x is not None and n != limit and n not in side_effects]
    assert not others, found
    expected = None if limit in ("joint_acceleration", "joint_jerk") else v
    assert verdict(found, limits) == expected  # acceleration and jerk bind motion generators: not counted
    assert str(v).startswith(f"{limit} on panda_joint{joint + 1}: ")


def test_the_rate_is_checked_on_what_the_robot_receives_and_flange_speeds(limits):
    q, qd, tau = smooth_run()
    sent = tau - 10.0  # e.g. fci: the command without gravity
    sent[2000:, 4] -= 1.5  # a 1.5 N·m step in one tick
    v = np.zeros((T.size, 3))
    v[1200:, 0] = 1.8
    w = np.zeros((T.size, 3))
    w[2500:, 2] = 2.6
    found = first_violations(T, q, qd, tau, limits, tau_sent=sent, ee_v=v, ee_w=w)
    assert (found["torque_rate"].where, found["torque_rate"].bound, found["torque_rate"].t) == ("panda_joint5",
                                                                                                -1000.0, 2.0)
    assert found["torque"] is None  # the joint torque itself stays in range
    assert found["ee_translation_velocity"].t == pytest.approx(1.2) and found["ee_translation_velocity"].where == \
        "flange"
    assert found["ee_rotation_velocity"].value == pytest.approx(2.6)
    assert verdict(found, limits).limit == "ee_translation_velocity"  # the earliest counted
    unchecked = first_violations(T, q, qd, tau, limits, tau_sent=sent, check_rate=False)
    assert "torque_rate" in unchecked and unchecked["torque_rate"] is None


def test_angular_velocity_is_the_frame_derivative():
    kin = Kinematics.from_urdf(data_dir("urdf") / "panda.urdf")
    rng = np.random.default_rng(1)
    q, qd = READY_POSE + rng.normal(0, 0.2, 7), rng.normal(0, 0.5, 7)
    h = 1e-6
    R0, R1 = kin.link_frames(q - qd * h)["panda_link8"][:3, :3], kin.link_frames(q + qd * h)["panda_link8"][:3, :3]
    W = (R1 - R0) / (2 * h) @ kin.link_frames(q)["panda_link8"][:3, :3].T  # [ω]×
    np.testing.assert_allclose(kin.angular_velocities_many(q[None], qd[None])[0], [W[2, 1], W[0, 2], W[1, 0]],
                               atol=1e-6)


def test_bad_limits_files_name_the_key(tmp_path):
    text = (data_dir("config") / "robot" / "panda_limits.yaml").read_text()
    for old, new, key in (("  max: 1.7\n", "  max: [1.7, 2]\n", "ee_translation_velocity.max"),
                          ("torque_rate:", "torque_rates:", "torque_rates"),
                          ("  max: [2.175, 2.175, 2.175, 2.175, 2.61, 2.61, 2.61]",
                           "  max: [2.175, 0.0, 2.175, 2.175, 2.61, 2.61, 2.61]", "joint_velocity.max")):
        path = tmp_path / "limits.yaml"
        path.write_text(text.replace(old, new))
        with pytest.raises(ConfigError, match=re.escape(key)):
            load_limits(path)


def test_the_analysis_says_per_run_whether_a_real_panda_would_accept_it(tmp_path):
    """Whole runs: the raw ideal Gazebo plant lets the position PID's command jump faster than 1000 N·m/s
    (not admissible, the rate named); on Franka's interface, rate-limited as by libfranka, the effort
    controller's run is admissible; both say so in the report's tables."""
    from frames import SHORT_TASK

    from panda_bench_analysis.analysis import analyze_run, load_parameters
    from panda_bench_analysis.bag import load_bag
    from panda_bench_tasks.run_model import RunSpec
    from panda_bench_tasks.runner import run_one

    task = tmp_path / "short.yaml"
    task.write_text(SHORT_TASK)
    params = load_parameters()
    cases = {("joint_position_controller", "gazebo_reference", "ideal"): False,
             ("joint_effort_controller", "gaz2019", "realistic"): True}
    for (controller, plant, scenario), admissible in cases.items():
        result = run_one(RunSpec(controller, str(task), plant=plant, scenario=scenario, out=tmp_path, quiet=True,
                                 engine="inprocess"))
        assert result.status == "completed", result.reason
        metrics = analyze_run(load_bag(result.bag), params).metrics
        adm = metrics["admissibility"]
        assert adm["admissible"] is admissible and metrics["summary"]["admissible"] is admissible, adm
        if admissible:
            assert adm["torque_rate_on"] == "not checked: rate-limited as by libfranka"
        else:
            assert adm["first_violation"].startswith("torque_rate on panda_joint") and adm["violations"][
                "torque_rate"]["t"] < 0.01, adm
            assert adm["torque_rate_on"] == "applied torque, from tick 1"


def test_reflexes_stop_a_run_at_the_first_violation_in_both_engines_with_the_reason(tmp_path):
    """franka_strict (realistic + reflexes: stop): the open-loop feedforward leaves joint 6's range at about
    1.7 s of pick and place; the plant stops the run there, in process and in the node graph alike, the reason
    in the bag; the analysis of the stopped bag finds the same violation. A controller within the limits
    completes the same scenario."""
    from test_launcher import payloads

    from panda_bench_analysis.analysis import analyze_run, load_parameters
    from panda_bench_analysis.bag import load_bag
    from panda_bench_tasks.run_model import RunSpec
    from panda_bench_tasks.runner import run_one

    stopped = {}
    for engine in ("inprocess", "graph"):
        result = run_one(RunSpec("joint_effort_controller.open_loop", "pick_and_place", scenario="franka_strict",
                                 out=tmp_path / engine, quiet=True, engine=engine, duration=2.5))
        assert result.status == "failed", result
        assert result.reason.startswith("reflex: joint_position on panda_joint6: "), result.reason
        stopped[engine] = result
    assert stopped["inprocess"].reason == stopped["graph"].reason  # the same violation at the same time
    # The node graph times each answer against the 1 ms slot (in process there is nothing to time).
    graph_run, inprocess_run = load_bag(Path(stopped["graph"].bag)), load_bag(Path(stopped["inprocess"].bag))
    latency = graph_run.status["answer_latency"]
    assert latency["answers"] == graph_run.t.size and latency["slot_us"] == 1000.0
    assert 0 < latency["p50_us"] <= latency["p99_us"] <= latency["max_us"]
    assert 0 <= latency["longest_miss_run"] <= latency["misses"] <= latency["answers"]
    assert "answer_latency" not in inprocess_run.status
    graph_adm = analyze_run(graph_run, load_parameters()).metrics
    assert graph_adm["admissibility"]["answer_latency"] == latency
    assert graph_adm["summary"]["answer_latency_p99_us"] == latency["p99_us"]
    assert "at t = 1.6" in stopped["inprocess"].reason, stopped["inprocess"].reason
    a, b = Path(stopped["inprocess"].bag), Path(stopped["graph"].bag)
    assert payloads(a, "/ground_truth/joint_states") == payloads(b, "/ground_truth/joint_states")
    run = load_bag(a)
    assert run.run_status == "failed" and run.failure_reason == stopped["inprocess"].reason
    adm = analyze_run(run, load_parameters()).metrics["admissibility"]
    assert "reflex: " + adm["first_violation"] == run.failure_reason  # the robot's check is the analysis'
    fine = run_one(RunSpec("joint_effort_controller", "pick_and_place", scenario="franka_strict", out=tmp_path,
                           quiet=True, engine="inprocess", duration=2.5))
    assert fine.status == "completed", fine.reason


def test_answer_latency_counts_the_answers_later_than_the_slot():
    """Percentiles as numpy's, the misses and the longest run of consecutive misses; empty input is an error."""
    from panda_bench_sim.limits import answer_latency

    waits = np.array([0.2, 1.5, 1.2, 0.9, 1.0, 3.0, 2.0, 1.1, 0.1]) * 1e-3
    lat = answer_latency(waits, 1e-3)
    assert lat["answers"] == 9 and lat["misses"] == 5 and lat["longest_miss_run"] == 3  # 1.0 ms is in the slot
    assert lat["p50_us"] == pytest.approx(np.percentile(waits, 50) * 1e6)
    assert lat["p99_us"] == pytest.approx(np.percentile(waits, 99) * 1e6) and lat["max_us"] == pytest.approx(3000.0)
    assert answer_latency(waits, 5e-3)["misses"] == 0
    with pytest.raises(ValueError, match="non-empty"):
        answer_latency([], 1e-3)
