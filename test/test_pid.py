"""Vectorised PID: terms, ROS 1 legacy clamp, anti-windup strategies, derivative kick
(docs/reference.md, PID and Anti-windup)."""
import numpy as np
import pytest

from panda_bench_controllers.pid import Pid

P = np.array([1.0, 2.0, 3.0, 4.0, 5.0, 6.0, 7.0])
I = np.array([0.5, 1.0, 1.5, 2.0, 2.5, 3.0, 3.5])
D = np.array([0.1, 0.2, 0.3, 0.4, 0.5, 0.6, 0.7])
E1 = np.array([0.3, -0.2, 0.1, 0.0, 1.5, -2.0, 0.25])
E2 = np.array([0.1, 0.4, -0.3, 0.2, 1.0, -1.0, 0.5])
DT = 0.002


def test_terms_none_strategy_integrates_after_the_command():
    pid = Pid(P, I, D, antiwindup="none")
    u1 = pid.compute(E1, DT)
    p, i, d = pid.terms()
    np.testing.assert_allclose(p, P * E1)
    np.testing.assert_array_equal(i, 0.0)  # control_toolbox >= 5: this tick's error enters next tick
    np.testing.assert_array_equal(d, 0.0)  # first call after reset: no derivative
    np.testing.assert_allclose(u1, P * E1)
    u2 = pid.compute(E2, DT)
    p, i, d = pid.terms()
    np.testing.assert_allclose(p, P * E2)
    np.testing.assert_allclose(i, I * E1 * DT)
    np.testing.assert_allclose(d, D * (E2 - E1) / DT)
    np.testing.assert_allclose(u2, p + i + d)


def test_terms_legacy_integrates_before_the_command():
    pid = Pid(P, I, D, antiwindup="legacy")  # clamps default to ±inf in the constructor
    pid.compute(E1, DT)
    np.testing.assert_allclose(pid.terms()[1], I * E1 * DT)
    u = pid.compute(E2, DT)
    p, i, d = pid.terms()
    np.testing.assert_allclose(i, I * (E1 + E2) * DT)
    np.testing.assert_allclose(u, P * E2 + I * (E1 + E2) * DT + D * (E2 - E1) / DT)


def test_legacy_clamps_the_contribution_but_not_the_hidden_accumulator():
    pid = Pid(1.0, 10.0, 0.0, i_clamp_min=-0.5, i_clamp_max=0.5, antiwindup="legacy")
    e = np.ones(7)
    for k in range(1, 21):
        u = pid.compute(e, 0.01)
        expected_acc = 10.0 * 0.01 * k
        np.testing.assert_allclose(pid.integral, expected_acc)
        np.testing.assert_allclose(pid.terms()[1], min(expected_acc, 0.5))
        np.testing.assert_allclose(u, 1.0 + min(expected_acc, 0.5))
    # The accumulator sits at 2.0: after the error reverses, the contribution stays at the clamp
    # until the accumulator has come back below 0.5 (15 ticks of -0.1), as in ROS 1.
    for _ in range(14):
        pid.compute(-e, 0.01)
        np.testing.assert_allclose(pid.terms()[1], 0.5)
    pid.compute(-e, 0.01)
    np.testing.assert_allclose(pid.terms()[1], 0.5)
    pid.compute(-e, 0.01)
    np.testing.assert_allclose(pid.terms()[1], 0.4)


def test_ros1_default_clamp_disables_the_integral():
    pid = Pid.ros1(2.0, 100.0, 0.0)
    e = np.full(7, 0.7)
    for _ in range(50):
        u = pid.compute(e, 0.001)
    np.testing.assert_array_equal(pid.terms()[1], 0.0)
    np.testing.assert_allclose(u, 2.0 * 0.7)
    assert pid.integral[0] == pytest.approx(100.0 * 0.7 * 0.001 * 50)  # it winds up unseen


def _saturate(strategy, n_ticks, e_value=2.0, dt=0.01):
    pid = Pid(1.0, 10.0, 0.0, u_clamp_min=-1.0, u_clamp_max=1.0, antiwindup=strategy)
    e = np.full(7, e_value)
    for _ in range(n_ticks):
        u = pid.compute(e, dt)
    return pid, u


def test_none_winds_up_under_saturation():
    pid, u = _saturate("none", 200)
    np.testing.assert_allclose(pid.integral, 200 * 10.0 * 2.0 * 0.01)  # 40: grows without bound
    np.testing.assert_array_equal(u, 1.0)


def test_back_calculation_bleeds_the_integral_to_its_fixed_point():
    # T_t defaults to p/i = 0.1 (d = 0). acc_{k+1} = acc + dt (i e + (1 - (p e + acc))/T_t)
    #                                     = 0.9 acc + 0.1 -> fixed point 1 (u_unsat = 1 + T_t i e = 3).
    pid, u = _saturate("back_calculation", 1)
    np.testing.assert_allclose(pid.integral, 0.1)
    pid, u = _saturate("back_calculation", 200)
    np.testing.assert_allclose(pid.tracking_time_constant, 0.1)
    np.testing.assert_allclose(pid.integral, 1.0 - 0.9**200, rtol=1e-12)
    none, _ = _saturate("none", 200)
    assert (pid.integral < none.integral / 30).all()
    np.testing.assert_array_equal(u, 1.0)


def test_back_calculation_uses_a_given_tracking_time_constant():
    pid = Pid(1.0, 10.0, 0.0, u_clamp_min=-1.0, u_clamp_max=1.0, antiwindup="back_calculation",
              tracking_time_constant=0.5)
    pid.compute(np.full(7, 2.0), 0.01)
    # dt (i e + (u_sat - u_unsat)/T_t) = 0.01 (20 + (1 - 2)/0.5) = 0.18
    np.testing.assert_allclose(pid.integral, 0.18)


def test_conditional_integration_stops_while_saturated_in_the_error_direction():
    pid, u = _saturate("conditional_integration", 200)
    np.testing.assert_array_equal(pid.integral, 0.0)
    np.testing.assert_array_equal(u, 1.0)
    # Not saturated: integrates normally.
    pid, _ = _saturate("conditional_integration", 3, e_value=0.5)
    np.testing.assert_allclose(pid.integral, 3 * 10.0 * 0.5 * 0.01)


def test_conditional_integration_integrates_when_error_opposes_the_saturated_output():
    pid = Pid(1.0, 10.0, 1.0, u_clamp_min=-1.0, u_clamp_max=1.0, antiwindup="conditional_integration")
    e = np.full(7, -0.5)
    u = pid.compute(e, 0.01, e_dot=np.full(7, 5.0))  # u_unsat = -0.5 + 5 = 4.5, e·u < 0
    np.testing.assert_array_equal(u, 1.0)
    np.testing.assert_allclose(pid.integral, 10.0 * -0.5 * 0.01)


def test_finite_difference_kick_on_a_step():
    pid = Pid(0.0, 0.0, D)
    e0 = np.full(7, 0.2)
    pid.compute(e0, DT)
    np.testing.assert_array_equal(pid.terms()[2], 0.0)  # first call after reset
    pid.compute(e0, DT)
    np.testing.assert_array_equal(pid.terms()[2], 0.0)
    u = pid.compute(E2, DT)  # step
    np.testing.assert_allclose(pid.terms()[2], D * (E2 - e0) / DT)
    np.testing.assert_allclose(u, D * (E2 - e0) / DT)
    pid.compute(E2, DT)
    np.testing.assert_array_equal(pid.terms()[2], 0.0)  # one tick only
    pid.reset()
    pid.compute(E1, DT)
    np.testing.assert_array_equal(pid.terms()[2], 0.0)  # reset forgets the previous error


def test_supplied_error_derivative_is_used():
    pid = Pid(P, 0.0, D)
    edot = np.array([1.0, -1.0, 2.0, 0.0, 0.5, -3.0, 4.0])
    u = pid.compute(E1, DT, e_dot=edot)
    np.testing.assert_allclose(pid.terms()[2], D * edot)
    np.testing.assert_allclose(u, P * E1 + D * edot)
    pid.compute(E2, DT, e_dot=edot)  # a step in e does not kick when e_dot is given
    np.testing.assert_allclose(pid.terms()[2], D * edot)


def test_output_clamp_and_zero_or_negative_dt():
    pid = Pid(P, 0.0, 0.0, u_clamp_min=-2.0, u_clamp_max=3.0)
    u = pid.compute(np.ones(7), DT)
    np.testing.assert_allclose(u, np.minimum(P, 3.0))
    np.testing.assert_allclose(pid.compute(-np.ones(7), DT), np.maximum(-P, -2.0))
    np.testing.assert_allclose(pid.compute(np.zeros(7), 0.0), np.maximum(-P, -2.0))  # dt 0: unchanged
    with pytest.raises(ValueError):
        pid.compute(np.zeros(7), -0.001)


def test_bad_construction():
    with pytest.raises(ValueError, match="antiwindup"):
        Pid(1.0, antiwindup="clamp")
    with pytest.raises(ValueError, match="i_clamp_min > i_clamp_max"):
        Pid(1.0, 1.0, i_clamp_min=1.0, i_clamp_max=0.0)
    with pytest.raises(ValueError, match="p"):
        Pid(np.ones(6))
