"""The shared trajectory sampler: JTC spline rule, holds, builders, validation."""
import numpy as np
import pytest

from panda_bench_sim.contract.panda import JOINT_NAMES, P1_LEFT_BIN, P2_PLACE, P3_RIGHT_BIN, READY_POSE, JointNameError
from panda_bench_sim.contract.trajectory import Trajectory, quintic_move, quintic_schedule, step_schedule

RNG = np.random.default_rng(7)
T_PTS = np.array([1.0, 1.7, 3.2, 3.5])  # absolute times of the points


def _poly(coef, t, t0=0.0):
    """Value, first and second derivative of sum_p coef[p] (t - t0)^p (coef: (deg+1, 7))."""
    s = np.asarray(t, dtype=float)[..., None] - t0
    deg = coef.shape[0] - 1
    q = sum(coef[p] * s**p for p in range(deg + 1))
    qd = sum(p * coef[p] * s ** (p - 1) for p in range(1, deg + 1))
    qdd = sum(p * (p - 1) * coef[p] * s ** (p - 2) for p in range(2, deg + 1)) if deg >= 2 else 0.0 * s
    return q, qd + 0.0 * s, qdd + 0.0 * s


def _inner_times():
    ts = np.linspace(T_PTS[0], T_PTS[-1], 401)[:-1]  # the last point is a hold
    return np.concatenate([ts, T_PTS[:-1], T_PTS[1:-1] - 1e-9])


@pytest.mark.parametrize("degree", [1, 3, 5])
def test_segments_reproduce_a_global_polynomial(degree):
    """Points sampled from one polynomial of the rule's degree: every segment must reproduce it exactly."""
    coef = RNG.uniform(-1, 1, size=(degree + 1, 7))
    q, qd, qdd = _poly(coef, T_PTS, t0=2.0)
    vel = qd if degree >= 3 else None
    acc = qdd if degree == 5 else None
    traj = Trajectory.from_points(JOINT_NAMES, 0.5, T_PTS - 0.5, q, vel, acc)
    assert traj.interpolation == {1: "linear", 3: "cubic", 5: "quintic"}[degree]
    ts = _inner_times()
    Q, QD, QDD = traj.sample_many(ts)
    eq, eqd, eqdd = _poly(coef, ts, t0=2.0)
    if degree == 1:  # linear rule: piecewise, through the points, velocity = slope, no acceleration
        np.testing.assert_allclose(Q, eq, atol=1e-12)
        np.testing.assert_allclose(QD, np.broadcast_to(coef[1], QD.shape), atol=1e-9)
        np.testing.assert_array_equal(QDD, 0.0)
    else:
        np.testing.assert_allclose(Q, eq, atol=1e-11)
        np.testing.assert_allclose(QD, eqd, atol=1e-10)
        np.testing.assert_allclose(QDD, eqdd, atol=1e-9)
    for t, a, b, c in zip(ts[::17], Q[::17], QD[::17], QDD[::17]):
        q1, qd1, qdd1 = traj.sample(t)
        np.testing.assert_allclose(q1, a, rtol=1e-13, atol=1e-13)
        np.testing.assert_allclose(qd1, b, rtol=1e-13, atol=1e-12)
        np.testing.assert_allclose(qdd1, c, rtol=1e-13, atol=1e-11)


def test_linear_segments_between_distinct_points():
    pos = RNG.uniform(-1, 1, size=(3, 7))
    traj = Trajectory(JOINT_NAMES, [0.0, 2.0, 2.5], pos)
    for t in np.linspace(0.0, 2.0, 21)[:-1]:
        q, qd, qdd = traj.sample(t)
        np.testing.assert_allclose(q, pos[0] + (pos[1] - pos[0]) * t / 2.0, atol=1e-14)
        np.testing.assert_allclose(qd, (pos[1] - pos[0]) / 2.0, atol=1e-14)
        np.testing.assert_array_equal(qdd, 0.0)
    q, qd, _ = traj.sample(2.25)
    np.testing.assert_allclose(q, 0.5 * (pos[1] + pos[2]))
    np.testing.assert_allclose(qd, (pos[2] - pos[1]) / 0.5)


def test_hold_before_first_and_after_last_point():
    pos = RNG.uniform(-1, 1, size=(2, 7))
    vel = RNG.uniform(-1, 1, size=(2, 7))
    traj = Trajectory.from_points(JOINT_NAMES, 10.0, [1.0, 2.0], pos, vel)
    for t in (-5.0, 0.0, 10.999):
        q, qd, qdd = traj.sample(t)
        np.testing.assert_array_equal(q, pos[0])
        np.testing.assert_array_equal(qd, 0.0)
        np.testing.assert_array_equal(qdd, 0.0)
    q, qd, _ = traj.sample(11.0)  # at the first point: its own velocity
    np.testing.assert_allclose(q, pos[0])
    np.testing.assert_allclose(qd, vel[0])
    for t in (12.0, 12.5, 1e6):
        q, qd, qdd = traj.sample(t)
        np.testing.assert_array_equal(q, pos[1])
        np.testing.assert_array_equal(qd, 0.0)
        np.testing.assert_array_equal(qdd, 0.0)
    single = Trajectory.hold(READY_POSE, t0=3.0)
    for t in (0.0, 3.0, 9.0):
        q, qd, qdd = single.sample(t)
        np.testing.assert_array_equal(q, READY_POSE)
        np.testing.assert_array_equal(qd, 0.0)


def test_step_schedule_ramps_in_one_millisecond():
    traj = step_schedule([0.5, 2.0, 5.0], [P1_LEFT_BIN, P2_PLACE, P3_RIGHT_BIN])
    for t in (0.0, 0.5, 1.0, 1.9999):
        np.testing.assert_array_equal(traj.sample(t)[0], P1_LEFT_BIN)
    q, qd, _ = traj.sample(2.0005)
    np.testing.assert_allclose(q, 0.5 * (P1_LEFT_BIN + P2_PLACE), atol=1e-9)
    np.testing.assert_allclose(qd, (P2_PLACE - P1_LEFT_BIN) / 0.001, rtol=1e-9)
    for t in (2.001, 3.0, 4.999):
        np.testing.assert_allclose(traj.sample(t)[0], P2_PLACE, atol=1e-12)
    np.testing.assert_allclose(traj.sample(5.001)[0], P3_RIGHT_BIN)
    np.testing.assert_array_equal(traj.sample(100.0)[0], P3_RIGHT_BIN)
    np.testing.assert_allclose(traj.segment_starts(), [0.5, 2.0, 5.0])
    assert traj.interpolation == "linear"
    started = step_schedule([0.0, 6.0], [P1_LEFT_BIN, P2_PLACE], q_start=READY_POSE, ramp=0.002)
    np.testing.assert_array_equal(started.sample(-1.0)[0], READY_POSE)
    np.testing.assert_allclose(started.sample(0.001)[0], 0.5 * (READY_POSE + P1_LEFT_BIN))
    np.testing.assert_allclose(started.sample(0.002)[0], P1_LEFT_BIN)
    np.testing.assert_allclose(started.segment_starts(), [0.0, 6.0])


def test_quintic_move_is_minimum_jerk():
    t0, T = 1.5, 2.0
    traj = quintic_move(t0, T, READY_POSE, P1_LEFT_BIN)
    dq = P1_LEFT_BIN - READY_POSE
    for tau in np.linspace(0.0, 1.0, 41)[:-1]:
        q, qd, qdd = traj.sample(t0 + tau * T)
        np.testing.assert_allclose(q, READY_POSE + dq * (10 * tau**3 - 15 * tau**4 + 6 * tau**5), atol=1e-12)
        np.testing.assert_allclose(qd, dq * (30 * tau**2 - 60 * tau**3 + 30 * tau**4) / T, atol=1e-12)
        np.testing.assert_allclose(qdd, dq * (60 * tau - 180 * tau**2 + 120 * tau**3) / T**2, atol=1e-11)
    np.testing.assert_array_equal(traj.sample(t0 + T)[0], P1_LEFT_BIN)
    sched = quintic_schedule([0.0, 6.0], [P1_LEFT_BIN, P2_PLACE], 2.0, q_start=READY_POSE)
    np.testing.assert_allclose(sched.sample(4.0)[0], P1_LEFT_BIN)  # between arrival and next switch
    np.testing.assert_array_equal(sched.sample(4.0)[1], 0.0)
    np.testing.assert_allclose(sched.sample(7.0)[0], 0.5 * (P1_LEFT_BIN + P2_PLACE), atol=1e-12)


def test_from_points_reorders_joint_columns():
    perm = [3, 0, 6, 1, 5, 2, 4]
    names = [JOINT_NAMES[k] for k in perm]
    pos = RNG.uniform(-1, 1, size=(2, 7))      # canonical order
    vel = RNG.uniform(-1, 1, size=(2, 7))
    traj = Trajectory.from_points(names, 2.0, [0.0, 1.0], pos[:, perm].tolist(), vel[:, perm].tolist())
    assert traj.joint_names == JOINT_NAMES
    np.testing.assert_array_equal(traj.positions, pos)
    np.testing.assert_array_equal(traj.velocities, vel)
    np.testing.assert_array_equal(traj.times, [2.0, 3.0])
    np.testing.assert_allclose(traj.sample(2.0)[1], vel[0])


def test_empty_velocity_lists_mean_not_given():
    pos = RNG.uniform(-1, 1, size=(2, 7))
    traj = Trajectory.from_points(JOINT_NAMES, 0.0, [0.0, 1.0], pos, [[], []], [[], []])
    assert traj.velocities is None and traj.interpolation == "linear"


def test_bad_input_errors():
    pos = np.zeros((3, 7))
    with pytest.raises(ValueError, match="point 2"):
        Trajectory.from_points(JOINT_NAMES, 0.0, [0.0, 1.0, 1.0], pos)
    with pytest.raises(ValueError, match="point 1"):
        Trajectory.from_points(JOINT_NAMES, 0.0, [0.0, 1.0, 2.0], [[0.0] * 7, [0.0] * 6, [0.0] * 7])
    bad = pos.copy()
    bad[2, 3] = np.nan
    with pytest.raises(ValueError, match="point 2"):
        Trajectory.from_points(JOINT_NAMES, 0.0, [0.0, 1.0, 2.0], bad)
    with pytest.raises(ValueError, match="point 1"):
        Trajectory.from_points(JOINT_NAMES, 0.0, [0.0, 1.0, 2.0], pos, [[0.0] * 7, [0.0] * 3, [0.0] * 7])
    with pytest.raises(JointNameError, match="panda_joint7"):
        Trajectory.from_points(JOINT_NAMES[:6] + ("elbow",), 0.0, [0.0, 1.0, 2.0], pos)
    with pytest.raises(ValueError, match="accelerations given without velocities"):
        Trajectory.from_points(JOINT_NAMES, 0.0, [0.0, 1.0, 2.0], pos, None, pos)
    with pytest.raises(ValueError, match="no points"):
        Trajectory.from_points(JOINT_NAMES, 0.0, [], np.zeros((0, 7)))
    with pytest.raises(ValueError, match="switch 2"):
        step_schedule([0.0, 0.001, 0.0015], [P1_LEFT_BIN, P2_PLACE, P3_RIGHT_BIN])
    with pytest.raises(ValueError, match="switch 1"):
        step_schedule([0.0, 0.001], [P1_LEFT_BIN, P2_PLACE], q_start=READY_POSE)
    with pytest.raises(ValueError, match=r"poses\[1\]"):
        step_schedule([0.0, 1.0], [P1_LEFT_BIN, P2_PLACE[:6]])


def test_arrays_are_read_only():
    traj = step_schedule([0.0, 1.0], [P1_LEFT_BIN, P2_PLACE])
    with pytest.raises(ValueError):
        traj.positions[0, 0] = 1.0


def test_sample_equals_sample_many_in_any_order():
    traj = quintic_schedule([0.0, 3.0, 6.0], [P1_LEFT_BIN, P2_PLACE, P3_RIGHT_BIN], 1.5, q_start=READY_POSE)
    ts = np.concatenate([RNG.uniform(-1.0, 9.0, 300), traj.times, np.arange(0.0, 8.0, 0.001)[::13]])
    Q, QD, QDD = traj.sample_many(ts)
    for k, t in enumerate(ts):  # random order first exercises the segment cache misses
        q, qd, qdd = traj.sample(float(t))
        # The compiled sampler and the vectorised one form the same sums in the same order: same bits.
        np.testing.assert_array_equal(q, Q[k])
        np.testing.assert_array_equal(qd, QD[k])
        np.testing.assert_array_equal(qdd, QDD[k])
