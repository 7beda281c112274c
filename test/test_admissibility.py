"""Admissibility (panda_bench_analysis.admissibility): every limit of config/robot/panda_limits.yaml trips its
check on a hand-built run, and nothing trips on a slow smooth one."""
import re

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
    found = first_violations(T, q, qd, tau, limits, tau_command=tau, ee_v=v, ee_w=w)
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


def test_commanded_torque_and_flange_speeds_are_checked(limits):
    q, qd, tau = smooth_run()
    cmd = tau.copy()
    cmd[2000:, 4] = -12.5
    v = np.zeros((T.size, 3))
    v[1200:, 0] = 1.8
    w = np.zeros((T.size, 3))
    w[2500:, 2] = 2.6
    found = first_violations(T, q, qd, tau, limits, tau_command=cmd, ee_v=v, ee_w=w)
    assert (found["torque"].where, found["torque"].bound, found["torque"].t) == ("panda_joint5", -12.0, 2.0)
    assert found["ee_translation_velocity"].t == pytest.approx(1.2) and found["ee_translation_velocity"].where == \
        "flange"
    assert found["ee_rotation_velocity"].value == pytest.approx(2.6)
    assert verdict(found, limits).limit == "ee_translation_velocity"  # the earliest counted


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
