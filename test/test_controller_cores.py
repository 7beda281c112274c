"""Controller cores: laws against hand arithmetic, lifecycle, commands, configuration errors."""
import math

import numpy as np
import pytest

from panda_bench_controllers.aic import ActiveInferenceController, aic_step
from panda_bench_controllers.base import ParamSpec
from panda_bench_controllers.computed_torque import ComputedTorqueController
from panda_bench_controllers.effort import JointEffortController
from panda_bench_controllers.impedance import JointImpedanceController
from panda_bench_controllers.mrac import ModelReferenceAdaptiveController
from panda_bench_controllers.pid_controllers import JointPositionController, JointVelocityController
from panda_bench_controllers.registry import CONTROLLERS, make_controller, resolve_controller
from panda_bench_sim.contract.config import ConfigError
from panda_bench_sim.contract.panda import JOINT_NAMES, P1_LEFT_BIN, P2_PLACE, Q_MAX, READY_POSE
from panda_bench_sim.contract.trajectory import Trajectory, quintic_move, step_schedule

Q0 = READY_POSE + np.array([0.01, -0.02, 0.03, 0.015, -0.01, 0.02, -0.03])
QD0 = np.array([0.1, -0.05, 0.02, 0.0, 0.3, -0.2, 0.05])


class FakeModel:
    """Decoupled test dynamics: τ = m q̈ + b q̇ + g sin(q) per joint; records its calls."""

    m = np.array([3.0, 2.5, 2.0, 1.5, 1.0, 0.5, 0.25])
    b = np.full(7, 0.4)
    g = np.array([0.0, 20.0, 1.0, 15.0, 0.5, 2.0, 0.1])

    def __init__(self):
        self.calls = []

    def inverse_dynamics(self, q, qd, qdd):
        self.calls.append((np.array(q), np.array(qd), np.array(qdd)))
        return self.m * qdd + self.b * qd + self.g * np.sin(q)

    def rigid_body_inverse_dynamics(self, q, qd, qdd):
        """Without the joint losses (b): what c(q, q̇) + g(q) means for the impedance law."""
        self.calls.append((np.array(q), np.array(qd), np.array(qdd)))
        return self.m * qdd + self.g * np.sin(q)


# ---------------------------------------------------------------------------- AIC
AIC_PARAMS = dict(sigma_q=[1.0, 0.8, 1.2, 0.9, 1.1, 1.3, 0.7], sigma_qdot=[1.0, 1.5, 0.5, 2.0, 1.0, 0.9, 1.1],
                  sigma_mu=[5.0, 4.0, 6.0, 5.5, 4.5, 5.0, 3.0], sigma_mudot=10.0, k_mu=11.67, k_a=700.0,
                  period=0.001)


def aic_by_hand(mu, mu_p, mu_pp, u, q, qd, mu_d, p):
    """docs/reference.md, AIC, one joint at a time with plain floats. Returns new state, F and errors.

    With ``p["beta"]`` (attractor rate; absent = 1, the reference code) the state prediction errors
    are μ' + β(μ − μ_d) and μ'' + β μ', and β enters the μ and μ' updates as their derivatives.
    """
    sq, sqd, smu = p["sigma_q"], p["sigma_qdot"], p["sigma_mu"]
    smud = [p["sigma_mudot"]] * 7
    k_mu, k_a, h = p["k_mu"], p["k_a"], p["period"]
    beta = p.get("beta", [1.0] * 7)
    new = {"mu": [], "mu_p": [], "mu_pp": [], "u": [], "e_q": [], "e_qdot": []}
    F = 0.0
    for j in range(7):
        m, mp, mpp, uj = float(mu[j]), float(mu_p[j]), float(mu_pp[j]), float(u[j])
        qj, qdj, mdj, b = float(q[j]), float(qd[j]), float(mu_d[j]), float(beta[j])
        e_q, e_qd = qj - m, qdj - mp
        e_mu, e_mud = mp + b * (m - mdj), mpp + b * mp
        F += e_q**2 / sq[j] + e_qd**2 / sqd[j] + e_mu**2 / smu[j] + e_mud**2 / smud[j]
        dm = mp - k_mu * (-e_q / sq[j] + b * e_mu / smu[j])
        dmp = mpp - k_mu * (-e_qd / sqd[j] + e_mu / smu[j] + b * e_mud / smud[j])
        dmpp = -k_mu * e_mud / smud[j]
        m2, mp2, mpp2 = m + h * dm, mp + h * dmp, mpp + h * dmpp
        u2 = uj - h * k_a * ((qdj - mp2) / sqd[j] + (qj - m2) / sq[j])
        for key, val in zip(new, (m2, mp2, mpp2, u2, e_q, e_qd)):
            new[key].append(val)
    return {k: np.array(v) for k, v in new.items()}, F


def _aic():
    c = ActiveInferenceController()
    c.configure(AIC_PARAMS)
    return c


def test_aic_activation_then_two_ticks_match_hand_computation():
    c = _aic()
    c.activate(0.0, Q0, QD0)
    np.testing.assert_array_equal(c.mu, Q0)
    np.testing.assert_array_equal(c.mu_p, QD0)
    np.testing.assert_array_equal(c.mu_pp, 0.0)
    np.testing.assert_array_equal(c.u, 0.0)
    goal = P2_PLACE
    c.set_reference(Trajectory.hold(goal))
    state = dict(mu=Q0, mu_p=QD0, mu_pp=np.zeros(7), u=np.zeros(7))
    q, qd = Q0, QD0
    for k in range(2):
        tau = c.update(0.001 * (k + 1), q, qd)
        new, F = aic_by_hand(state["mu"], state["mu_p"], state["mu_pp"], state["u"], q, qd, goal, AIC_PARAMS)
        for key in ("mu", "mu_p", "mu_pp", "u"):
            np.testing.assert_allclose(getattr(c, key), new[key], rtol=1e-10, atol=1e-13)
        np.testing.assert_allclose(tau, new["u"], rtol=1e-10, atol=1e-13)
        assert c.free_energy() == pytest.approx(F, rel=1e-12)
        state = {key: new[key] for key in ("mu", "mu_p", "mu_pp", "u")}
        q, qd = q + 0.002, qd - 0.01


def test_aic_tick_from_a_nontrivial_state():
    c = _aic()
    c.activate(0.0, Q0, QD0)
    rng = np.random.default_rng(3)
    mu, mu_p, mu_pp, u = (Q0 + rng.normal(0, 0.05, 7), rng.normal(0, 0.2, 7), rng.normal(0, 0.5, 7),
                          rng.normal(0, 5.0, 7))
    c.set_beliefs(mu, mu_p, mu_pp, u)
    traj = quintic_move(0.0, 1.0, Q0, P1_LEFT_BIN)
    t = 0.4
    q = Q0 + 0.1
    qd = QD0 + 0.3
    tau = c.update(t, q, qd)
    mu_d = traj.sample(t)[0]
    c.set_reference(traj)  # set after: the first update must have used the hold pose Q0 ...
    new_hold, _ = aic_by_hand(mu, mu_p, mu_pp, u, q, qd, Q0, AIC_PARAMS)
    np.testing.assert_allclose(tau, new_hold["u"], rtol=1e-10, atol=1e-12)
    # ... and the next update follows the trajectory sample.
    state = [getattr(c, k).copy() for k in ("mu", "mu_p", "mu_pp", "u")]
    tau = c.update(t, q, qd)
    new, F = aic_by_hand(*state, q, qd, mu_d, AIC_PARAMS)
    np.testing.assert_allclose(tau, new["u"], rtol=1e-10, atol=1e-12)
    np.testing.assert_allclose(c.mu_pp, new["mu_pp"], rtol=1e-10, atol=1e-13)
    labels, values = c.state_labels(), c.state_values()
    assert len(labels) == len(values)
    assert values[labels.index("free_energy")] == pytest.approx(F, rel=1e-12)
    np.testing.assert_allclose(values[labels.index("e_q/panda_joint1"):][:7], new["e_q"], atol=1e-14)
    np.testing.assert_allclose(values[labels.index("mu_d/panda_joint1"):][:7], mu_d)


AIC_BETA_PARAMS = dict(AIC_PARAMS, beta=[1.3, 2.0, 0.5, 1.0, 3.0, 1.7, 0.8])


def test_aic_attractor_rate_ticks_match_hand_computation():
    c = ActiveInferenceController()
    c.configure(AIC_BETA_PARAMS)
    c.activate(0.0, Q0, QD0)
    rng = np.random.default_rng(7)
    state = dict(mu=Q0 + rng.normal(0, 0.05, 7), mu_p=rng.normal(0, 0.2, 7), mu_pp=rng.normal(0, 0.5, 7),
                 u=rng.normal(0, 5.0, 7))
    c.set_beliefs(**state)
    c.set_reference(Trajectory.hold(P2_PLACE))
    q, qd = Q0 + 0.05, QD0
    for k in range(2):
        tau = c.update(0.001 * (k + 1), q, qd)
        new, F = aic_by_hand(state["mu"], state["mu_p"], state["mu_pp"], state["u"], q, qd, P2_PLACE,
                             AIC_BETA_PARAMS)
        for key in ("mu", "mu_p", "mu_pp", "u"):
            np.testing.assert_allclose(getattr(c, key), new[key], rtol=1e-10, atol=1e-13)
        np.testing.assert_allclose(tau, new["u"], rtol=1e-10, atol=1e-13)
        assert c.free_energy() == pytest.approx(F, rel=1e-12)
        state = {key: new[key] for key in ("mu", "mu_p", "mu_pp", "u")}
        q, qd = q - 0.003, qd + 0.02
    # The same tick with β = 1 (the reference code) is a different law.
    ref = _aic()
    ref.activate(0.0, Q0, QD0)
    ref.set_beliefs(**state)
    ref.set_command(P2_PLACE)
    c.set_command(P2_PLACE)
    assert np.abs(ref.update(1.0, q, qd) - c.update(1.0, q, qd)).max() > 1e-3


def _free_energy(mu, mu_p, mu_pp, q, qd, mu_d, p):
    """The generalised F of the AIC docstring, written independently of aic_step."""
    beta = np.asarray(p["beta"])
    return float(np.sum((q - mu) ** 2 / np.asarray(p["sigma_q"]) + (qd - mu_p) ** 2 / np.asarray(p["sigma_qdot"])
                        + (mu_p + beta * (mu - mu_d)) ** 2 / np.asarray(p["sigma_mu"])
                        + (mu_pp + beta * mu_p) ** 2 / p["sigma_mudot"]))


def test_aic_belief_update_descends_the_generalised_free_energy():
    # aic_step must be μ̇ = μ' − k_μ ½∂F/∂μ, μ̇' = μ'' − k_μ ½∂F/∂μ', μ̇'' = −k_μ ½∂F/∂μ'' for the F with β.
    p = AIC_BETA_PARAMS
    gains = dict(sigma_q=np.asarray(p["sigma_q"]), sigma_qdot=np.asarray(p["sigma_qdot"]),
                 sigma_mu=np.asarray(p["sigma_mu"]), sigma_mudot=p["sigma_mudot"], k_mu=p["k_mu"], k_a=p["k_a"],
                 h=p["period"], beta=np.asarray(p["beta"]))
    rng = np.random.default_rng(11)
    mu, mu_p, mu_pp, u, qd = (rng.normal(0, 0.3, 7) for _ in range(5))
    q, mu_d = Q0, P1_LEFT_BIN
    mu2, mu_p2, mu_pp2, _ = aic_step(mu, mu_p, mu_pp, u, q, qd, mu_d, **gains)
    k_mu, h = p["k_mu"], p["period"]
    grads = ((mu_p - (mu2 - mu) / h) / k_mu, (mu_pp - (mu_p2 - mu_p) / h) / k_mu, -(mu_pp2 - mu_pp) / h / k_mu)
    beliefs = [mu, mu_p, mu_pp]
    eps = 1e-6
    for b, grad in enumerate(grads):
        fd = np.empty(7)
        for j in range(7):
            hi = [x.copy() for x in beliefs]
            lo = [x.copy() for x in beliefs]
            hi[b][j] += eps
            lo[b][j] -= eps
            fd[j] = (_free_energy(*hi, q, qd, mu_d, p) - _free_energy(*lo, q, qd, mu_d, p)) / (2 * eps)
        np.testing.assert_allclose(grad, 0.5 * fd, rtol=1e-5, atol=1e-6, err_msg=("mu", "mu_p", "mu_pp")[b])


def test_aic_compiled_tick_equals_the_numpy_law_over_random_ticks():
    """The compiled tick (reference sampling, aic_step per joint, F, diagnostics) against aic_step on arrays."""
    p = AIC_BETA_PARAMS
    gains = dict(sigma_q=np.asarray(p["sigma_q"]), sigma_qdot=np.asarray(p["sigma_qdot"]),
                 sigma_mu=np.asarray(p["sigma_mu"]), sigma_mudot=np.full(7, p["sigma_mudot"]), k_mu=p["k_mu"],
                 k_a=p["k_a"], h=p["period"], beta=np.asarray(p["beta"]))
    sig = np.stack([gains[k] for k in ("sigma_q", "sigma_qdot", "sigma_mu", "sigma_mudot")])
    c = ActiveInferenceController()
    c.configure(p)
    rng = np.random.default_rng(5)
    q, qd = Q0.copy(), QD0.copy()
    c.activate(0.0, q, qd)
    traj = quintic_move(0.05, 0.2, Q0, P1_LEFT_BIN)
    c.set_reference(traj)
    mu, mu_p, mu_pp, u = Q0.copy(), QD0.copy(), np.zeros(7), np.zeros(7)
    for k in range(1, 400):
        t = 0.001 * k
        q = q + rng.normal(0, 0.01, 7)
        qd = rng.normal(0, 0.5, 7)
        if k == 150:  # a live gain change keeps the beliefs; the law goes on with the new k_a
            c.set_parameters({"k_a": 250.0})
            gains["k_a"] = 250.0
        if k == 300:
            c.set_command(P2_PLACE)
        mu_d = P2_PLACE if k >= 300 else traj.sample(t)[0]
        errors = np.stack([q - mu, qd - mu_p, mu_p + gains["beta"] * (mu - mu_d), mu_pp + gains["beta"] * mu_p])
        mu, mu_p, mu_pp, u = aic_step(mu, mu_p, mu_pp, u, q, qd, mu_d, **gains)
        tau = c.update(t, q, qd)
        for key, want in (("mu", mu), ("mu_p", mu_p), ("mu_pp", mu_pp), ("u", u)):
            np.testing.assert_allclose(getattr(c, key), want, rtol=1e-12, atol=1e-12, err_msg=f"{key}, tick {k}")
        np.testing.assert_array_equal(tau, c.u)
        assert c.free_energy() == pytest.approx(float(np.sum(errors * errors / sig)), rel=1e-12, abs=1e-15)
        for got, want in zip(c.prediction_errors(), errors):
            np.testing.assert_allclose(got, want, rtol=1e-12, atol=1e-12)
    values = dict(zip(c.state_labels(), c.state_values()))
    assert values["free_energy"] == c.free_energy()
    assert values["mu_d/panda_joint4"] == P2_PLACE[3] and values["u/panda_joint7"] == tau[6]
    assert values["e_qdot/panda_joint2"] == c.prediction_errors()[1][1]
    tau[:] = 0.0  # the returned effort is the caller's: the controller's state is not touched
    assert np.any(c.u != 0.0)


# ---------------------------------------------------------------------------- MRAC
MRAC_DEFAULTS = dict(alpha1=[40, 200, 40, 200, 200, 200, 40], alpha2=[4.0] * 7, e01=[20, 40, 20, 40, 20, 40, 20],
                     e02=[2, 4, 2, 4, 2, 4, 2], e11=[10, 20, 10, 20, 10, 20, 10], e12=[1, 2, 1, 2, 1, 2, 1],
                     f01=[10, 10, 10, 10, 50, 50, 50], f02=[1.0] * 7, h=0.001, p2=0.125, p3=0.15625)


def mrac_by_hand(ticks, quirk, p=MRAC_DEFAULTS):
    """docs/reference.md, MRAC with nested loops over plain floats; returns τ, K0, K1, Q0, f, x of the last tick."""
    n = 7
    x = [0.0] * n
    S_q = [[0.0] * n for _ in range(n)]
    S_qd = [[0.0] * n for _ in range(n)]
    S_qr = [[0.0] * n for _ in range(n)]
    for q, qd, qr in ticks:
        q, qd, qr = [list(map(float, a)) for a in (q, qd, qr)]
        qe = [p["p2"] * (qr[i] - q[i]) + p["p3"] * (0.0 - qd[i]) for i in range(n)]
        f = [p["alpha1"][i] * qe[i] + p["alpha2"][i] * x[i] for i in range(n)]
        x = [x[i] + p["h"] * qe[i] for i in range(n)]
        K0 = [[p["e01"][i] * qe[i] * q[j] + p["e02"][i] * S_q[i][j] for j in range(n)] for i in range(n)]
        if quirk:
            K1 = [[p["e11"][i] * qe[i] * qd[j] + p["e12"][i] * (S_q[i][j] + qe[i] * q[j]) for j in range(n)]
                  for i in range(n)]
        else:
            K1 = [[p["e11"][i] * qe[i] * qd[j] + p["e12"][i] * S_qd[i][j] for j in range(n)] for i in range(n)]
        Q0 = [[p["f01"][i] * qe[i] * qr[j] + p["f02"][i] * S_qr[i][j] for j in range(n)] for i in range(n)]
        tau = [sum(K0[i][j] * q[j] + K1[i][j] * qd[j] + Q0[i][j] * qr[j] for j in range(n)) + f[i]
               for i in range(n)]
        for i in range(n):
            for j in range(n):
                S_q[i][j] += qe[i] * q[j]
                S_qd[i][j] += qe[i] * qd[j]
                S_qr[i][j] += qe[i] * qr[j]
    return (np.array(tau), np.array(K0), np.array(K1), np.array(Q0), np.array(f), np.array(x))


MRAC_TICKS = [
    (Q0, QD0, P1_LEFT_BIN),
    (Q0 + 0.01, QD0 * 0.5 + 0.02, P1_LEFT_BIN),
    (Q0 + 0.03, QD0 * 0.2 - 0.01, P2_PLACE),
]


@pytest.mark.parametrize("k1_sum", ["position_quirk", "velocity"])
@pytest.mark.parametrize("n_ticks", [1, 2, 3])
def test_mrac_ticks_match_hand_computation(k1_sum, n_ticks):
    c = ModelReferenceAdaptiveController()
    c.configure({"k1_sum": k1_sum})
    c.activate(0.0, Q0, QD0)
    for k, (q, qd, qr) in enumerate(MRAC_TICKS[:n_ticks]):
        c.set_command(qr)
        tau = c.update(0.001 * (k + 1), q, qd)
    e_tau, e_K0, e_K1, e_Q0, e_f, e_x = mrac_by_hand(MRAC_TICKS[:n_ticks], quirk=(k1_sum == "position_quirk"))
    np.testing.assert_allclose(tau, e_tau, rtol=1e-10, atol=1e-10)
    K0, K1, Qr0 = c.gains()
    np.testing.assert_allclose(K0, e_K0, rtol=1e-10, atol=1e-12)
    np.testing.assert_allclose(K1, e_K1, rtol=1e-10, atol=1e-12)
    np.testing.assert_allclose(Qr0, e_Q0, rtol=1e-10, atol=1e-12)
    np.testing.assert_allclose(c.f, e_f, rtol=1e-12, atol=1e-14)
    np.testing.assert_allclose(c.x, e_x, rtol=1e-12, atol=1e-16)
    q, qd, qr = MRAC_TICKS[n_ticks - 1]
    np.testing.assert_allclose(tau, K0 @ q + K1 @ qd + Qr0 @ qr + c.f, rtol=1e-10, atol=1e-10)


def mrac_numpy_tick(state, q, qd, qr, quirk, p):
    """One tick of docs/reference.md, MRAC vectorised with numpy outer products; ``state`` (x and the three sums)
    is updated. Returns τ, K0, K1, Q0, q_e, f and the new x."""
    g = {k: np.asarray(v, dtype=float) for k, v in p.items()}
    col = {k: g[k][:, None] for k in ("e01", "e02", "e11", "e12", "f01", "f02")}
    x, S_q, S_qd, S_qr = state["x"], state["S_q"], state["S_qd"], state["S_qr"]
    qe = g["p2"] * (qr - q) + g["p3"] * (0.0 - qd)
    f = g["alpha1"] * qe + g["alpha2"] * x
    x = x + g["h"] * qe
    P_q, P_qd, P_qr = np.outer(qe, q), np.outer(qe, qd), np.outer(qe, qr)
    K0 = col["e01"] * P_q + col["e02"] * S_q
    K1 = col["e11"] * P_qd + col["e12"] * ((S_q + P_q) if quirk else S_qd)
    Q0 = col["f01"] * P_qr + col["f02"] * S_qr
    state.update(x=x, S_q=S_q + P_q, S_qd=S_qd + P_qd, S_qr=S_qr + P_qr)
    return K0 @ q + K1 @ qd + Q0 @ qr + f, K0, K1, Q0, qe, f, x


@pytest.mark.parametrize("k1_sum", ["position_quirk", "velocity"])
def test_mrac_compiled_tick_equals_the_numpy_law_over_random_ticks(k1_sum):
    """The compiled tick against the law with numpy matrices: τ, gains, diagnostics, over 300 random ticks."""
    rng = np.random.default_rng(13)
    traj = quintic_move(0.02, 0.2, Q0, P1_LEFT_BIN)
    p = dict(MRAC_DEFAULTS)
    c = ModelReferenceAdaptiveController()
    c.configure({"k1_sum": k1_sum})
    c.activate(0.0, Q0, QD0)
    c.set_reference(traj)
    state = dict(x=np.zeros(7), S_q=np.zeros((7, 7)), S_qd=np.zeros((7, 7)), S_qr=np.zeros((7, 7)))
    for k in range(1, 301):
        t = 0.001 * k
        q, qd = Q0 + rng.normal(0, 0.05, 7), rng.normal(0, 0.5, 7)
        if k == 120:  # a live gain change keeps x and the sums; the law goes on with the new e11
            c.set_parameters({"e11": 3.0})
            p["e11"] = [3.0] * 7
        tau = c.update(t, q, qd)
        e_tau, e_K0, e_K1, e_Q0, e_qe, e_f, e_x = mrac_numpy_tick(state, q, qd, traj.sample(t)[0],
                                                                  k1_sum == "position_quirk", p)
        np.testing.assert_allclose(tau, e_tau, rtol=1e-12, atol=1e-12 * np.abs(e_tau).max(), err_msg=f"tick {k}")
        for got, want in zip(c.gains(), (e_K0, e_K1, e_Q0)):
            np.testing.assert_allclose(got, want, rtol=1e-12, atol=1e-12 * np.abs(want).max(), err_msg=f"tick {k}")
        for got, want in ((c.q_e, e_qe), (c.f, e_f), (c.x, e_x)):
            np.testing.assert_allclose(got, want, rtol=1e-12, atol=1e-15, err_msg=f"tick {k}")
    values = dict(zip(c.state_labels(), c.state_values()))
    K0, K1, Qr0 = c.gains()
    for name, m in (("K0", K0), ("K1", K1), ("Q0", Qr0)):
        assert values[f"{name}_norm"] == pytest.approx(np.linalg.norm(m), rel=1e-12)
        np.testing.assert_array_equal([values[f"{name}_diag/{j}"] for j in JOINT_NAMES], np.diag(m))
    np.testing.assert_array_equal([values[f"x/{j}"] for j in JOINT_NAMES], c.x)


def test_mrac_k1_quirk_versus_velocity_sum():
    taus = {}
    for mode in ("position_quirk", "velocity"):
        c = make_controller("mrac")
        c.configure({"k1_sum": mode})
        c.activate(0.0, Q0, QD0)
        c.set_command(P1_LEFT_BIN)
        taus[mode] = c.update(0.001, Q0, QD0)
    # Tick 1: the velocity sum is still empty, the quirk's position sum already holds q_e qᵀ,
    # so the difference is E12 (q_e qᵀ) q̇ = e12 q_e (q·q̇).
    qe = 0.125 * (P1_LEFT_BIN - Q0) - 0.15625 * QD0
    e12 = np.array(MRAC_DEFAULTS["e12"], dtype=float)
    np.testing.assert_allclose(taus["position_quirk"] - taus["velocity"], e12 * qe * float(Q0 @ QD0), rtol=1e-9)
    assert np.abs(taus["position_quirk"] - taus["velocity"]).max() > 1e-3


def test_mrac_reference_model_weights():
    c = ModelReferenceAdaptiveController()
    c.configure({})
    assert (c.p2, c.p3) == (0.125, 0.15625)
    c.configure({"omega": 3.0, "zeta": 0.7})
    assert c.p2 == pytest.approx(1 / 18)
    assert c.p3 == pytest.approx(1 / (4 * 0.7 * 3) + 1 / (4 * 0.7 * 27))
    c.activate(0.0, Q0, QD0)
    c.update(0.001, Q0, QD0)  # hold: q_r = activation pose
    np.testing.assert_allclose(c.q_e, -c.p3 * QD0)
    labels, values = c.state_labels(), c.state_values()
    assert len(labels) == len(values) and "K1_norm" in labels


# ---------------------------------------------------------------------------- PID controllers
P_DEF = np.array([600, 600, 600, 600, 250, 150, 50], dtype=float)
D_DEF = np.array([30, 30, 30, 30, 10, 10, 5], dtype=float)


def test_lifecycle_zero_effort_and_hold_on_activation():
    c = make_controller("joint_position_controller")
    np.testing.assert_array_equal(c.update(0.0, Q0, QD0), 0.0)  # unconfigured
    with pytest.raises(RuntimeError):
        c.activate(0.0, Q0, QD0)
    c.configure({})
    assert c.lifecycle_state == "inactive"
    np.testing.assert_array_equal(c.update(0.0, Q0, QD0), 0.0)  # inactive
    c.activate(1.0, Q0, np.zeros(7))
    assert c.is_active and c.reference_mode == "hold"
    delta = np.array([0.05, -0.02, 0.01, 0.03, -0.04, 0.02, 0.1])
    tau = c.update(1.001, Q0 + delta, np.zeros(7))
    np.testing.assert_allclose(tau, -P_DEF * delta)  # restoring, toward the activation pose; no kick on tick 1
    tau = c.update(1.002, Q0 + delta, np.zeros(7))
    np.testing.assert_allclose(tau, -P_DEF * delta)
    with pytest.raises(RuntimeError):
        c.configure({})
    c.deactivate()
    assert c.lifecycle_state == "inactive"
    np.testing.assert_array_equal(c.update(1.003, Q0 + delta, np.zeros(7)), 0.0)
    # Re-activation resets the hold pose to the new measurement.
    c.activate(2.0, Q0 + delta, np.zeros(7))
    np.testing.assert_allclose(c.update(2.001, Q0 + delta, np.zeros(7)), 0.0, atol=1e-12)


def test_position_controller_derivative_kick_and_velocity_reference():
    c = JointPositionController()
    c.configure({})
    c.activate(0.0, Q0, np.zeros(7))
    c.update(0.001, Q0, np.zeros(7))
    c.set_command(P2_PLACE)  # a position command: finite-difference derivative -> kick
    tau = c.update(0.002, Q0, np.zeros(7))
    e = P2_PLACE - Q0
    np.testing.assert_allclose(tau, P_DEF * e + D_DEF * e / 0.001, rtol=1e-6)
    tau = c.update(0.003, Q0, np.zeros(7))
    np.testing.assert_allclose(tau, P_DEF * e, rtol=1e-9)
    # A trajectory with velocities: ė = q̇_d − q̇, no kick.
    vel = np.full((2, 7), 0.3)
    traj = Trajectory.from_points(JOINT_NAMES, 0.0, [0.0, 1.0], [Q0, Q0 + 0.3], vel)
    c.set_reference(traj)
    assert c.reference_mode == "trajectory"
    qd = np.full(7, 0.1)
    tau = c.update(0.5, Q0, qd)
    q_d, qd_d, _ = traj.sample(0.5)
    np.testing.assert_allclose(tau, P_DEF * (q_d - Q0) + D_DEF * (qd_d - qd), rtol=1e-9)


def test_position_target_is_clamped_to_joint_limits():
    c = JointPositionController()
    c.configure({"d": 0.0})
    c.activate(0.0, Q0, np.zeros(7))
    c.set_command(Q_MAX + 1.0)
    np.testing.assert_allclose(c.update(0.001, Q0, np.zeros(7)), P_DEF * (Q_MAX - Q0))


def test_velocity_controller_outer_loop_and_command():
    c = JointVelocityController()
    c.configure({"k_pos": [5.0] * 7})
    p = np.array([30, 30, 30, 30, 10, 10, 5], dtype=float)
    c.activate(0.0, Q0, np.zeros(7))
    q = Q0 + 0.02
    tau = c.update(0.001, q, QD0)
    np.testing.assert_allclose(tau, p * (5.0 * (Q0 - q) - QD0))
    traj = Trajectory.from_points(JOINT_NAMES, 0.0, [0.0, 1.0], [Q0, Q0 + 0.5], np.full((2, 7), 0.2))
    c.set_reference(traj)
    q_d, qd_d, _ = traj.sample(0.25)
    tau = c.update(0.25, q, QD0)
    np.testing.assert_allclose(tau, p * (qd_d + 5.0 * (q_d - q) - QD0), rtol=1e-9)
    v = np.linspace(-0.5, 0.5, 7)
    c.set_command(v)  # velocity setpoints, used directly
    assert c.reference_mode == "command"
    c.deactivate()
    c.activate(1.0, Q0, np.zeros(7))
    np.testing.assert_allclose(c.update(1.001, q, QD0), p * (v - QD0))


def test_command_replaces_trajectory_and_vice_versa():
    c = JointPositionController()
    c.configure({"d": 0.0})
    c.activate(0.0, Q0, np.zeros(7))
    traj = step_schedule([0.0], [P1_LEFT_BIN])
    c.set_reference(traj)
    c.set_command(P2_PLACE)
    assert c.reference_mode == "command" and c.trajectory is None
    np.testing.assert_allclose(c.update(0.001, Q0, np.zeros(7)), P_DEF * (P2_PLACE - Q0))
    c.set_reference(traj)
    np.testing.assert_allclose(c.update(0.002, Q0, np.zeros(7)), P_DEF * (P1_LEFT_BIN - Q0))
    c.set_reference(None)  # back to holding the last measured position
    np.testing.assert_allclose(c.update(0.003, Q0, np.zeros(7)), 0.0, atol=1e-12)
    with pytest.raises(ValueError):
        c.set_command(np.zeros(6))
    with pytest.raises(ValueError):
        c.set_command([math.nan] * 7)


def test_position_controller_closes_the_loop_on_a_unit_inertia_plant():
    for name in ("joint_position_controller", "joint_velocity_controller"):
        c = make_controller(name)
        c.configure({})
        q, qd = READY_POSE.copy(), np.zeros(7)
        c.activate(0.0, q, qd)
        c.set_reference(step_schedule([0.0, 0.01], [READY_POSE, P2_PLACE]))
        for k in range(1, 3001):
            tau = c.update(k * 0.001, q, qd)
            qd = qd + 0.001 * tau  # unit inertia, semi-implicit Euler
            q = q + 0.001 * qd
        np.testing.assert_allclose(q, P2_PLACE, atol=1e-3, err_msg=name)


# ---------------------------------------------------------------------------- effort
def test_effort_controller_feeds_forward_inverse_dynamics_of_the_reference():
    model = FakeModel()
    c = make_controller("joint_effort_controller", model=model)
    c.configure({"feedforward": "continuous"})
    c.activate(0.0, Q0, QD0)
    tau = c.update(0.001, Q0 + 0.3, QD0)  # holding: gravity of the activation pose, not of the measurement
    np.testing.assert_allclose(tau, FakeModel.g * np.sin(Q0))
    traj = quintic_move(0.0, 2.0, Q0, P1_LEFT_BIN)
    c.set_reference(traj)
    for t in (0.3, 1.0, 1.7):
        tau = c.update(t, np.full(7, 9.0), np.full(7, -9.0))  # measurement must not matter
        q_d, qd_d, qdd_d = traj.sample(t)
        np.testing.assert_allclose(tau, FakeModel.m * qdd_d + FakeModel.b * qd_d + FakeModel.g * np.sin(q_d))
        np.testing.assert_allclose(model.calls[-1][0], q_d)
    # Default "discrete": backward / central differences of the reference at the control period.
    c.deactivate()
    c.configure({})
    c.activate(2.0, Q0, QD0)
    c.set_reference(traj)
    h = 0.001
    for t in (0.3, 1.0):
        tau = c.update(t, Q0, QD0)
        q_prev, q_d, q_next = (traj.sample(t + dt)[0] for dt in (-h, 0.0, h))
        qd_fd, qdd_fd = (q_d - q_prev) / h, (q_next - 2 * q_d + q_prev) / h**2
        np.testing.assert_allclose(tau, FakeModel.m * qdd_fd + FakeModel.b * qd_fd + FakeModel.g * np.sin(q_d))
        np.testing.assert_allclose(qdd_fd, traj.sample(t)[2], rtol=1e-3, atol=1e-4)  # close to the analytic one
    c.set_command(np.arange(7.0))
    np.testing.assert_array_equal(c.update(2.0, Q0, QD0), np.arange(7.0))


def test_effort_controller_without_model():
    c = JointEffortController()
    c.configure({}, source="effort.yaml")
    c.activate(0.0, Q0, QD0)
    np.testing.assert_array_equal(c.update(0.001, Q0, QD0), 0.0)
    c.set_command([1.0, 2.0, 3.0, 4.0, 5.0, 6.0, 7.0])
    np.testing.assert_array_equal(c.update(0.002, Q0, QD0), [1.0, 2.0, 3.0, 4.0, 5.0, 6.0, 7.0])
    with pytest.raises(ConfigError, match="effort.yaml: model: .*needs a dynamics model"):
        c.set_reference(quintic_move(0.0, 1.0, Q0, P2_PLACE))
    with pytest.raises(TypeError):
        JointEffortController(model=object())


def test_effort_controller_pd_on_the_trajectory_error():
    model = FakeModel()
    p, d = np.array([600, 600, 600, 600, 250, 150, 50.0]), np.array([30, 30, 30, 30, 10, 10, 5.0])
    c = make_controller("joint_effort_controller", model=model)
    c.configure({"feedforward": "continuous", "p": p.tolist(), "d": d.tolist()})
    c.activate(0.0, Q0, QD0)
    q, qd = Q0 + 0.01, QD0 * 0.5
    tau = c.update(0.001, q, qd)  # holding the activation pose: gravity there + PD towards it
    np.testing.assert_allclose(tau, FakeModel.g * np.sin(Q0) + p * (Q0 - q) - d * qd)
    traj = quintic_move(0.0, 2.0, Q0, P1_LEFT_BIN)
    c.set_reference(traj)
    tau = c.update(0.7, q, qd)
    q_d, qd_d, qdd_d = traj.sample(0.7)
    ff = FakeModel.m * qdd_d + FakeModel.b * qd_d + FakeModel.g * np.sin(q_d)
    np.testing.assert_allclose(tau, ff + p * (q_d - q) + d * (qd_d - qd))
    labels = c.state_labels()
    values = dict(zip(labels, c.state_values()))
    assert values["feedforward/panda_joint2"] == pytest.approx(ff[1])
    assert values["error/panda_joint4"] == pytest.approx(q_d[3] - q[3])
    # A positions-only (step) schedule is a setpoint: no ramp velocity or acceleration feedforward.
    step = step_schedule([0.5], [P2_PLACE], q_start=Q0)
    c.set_reference(step)
    tau = c.update(0.5005, q, qd)  # inside the 1 ms ramp
    q_d = step.sample(0.5005)[0]
    np.testing.assert_allclose(tau, FakeModel.g * np.sin(q_d) + p * (q_d - q) - d * qd)
    # forward command: the command and nothing else
    c.set_command(np.arange(7.0))
    np.testing.assert_array_equal(c.update(0.8, q, qd), np.arange(7.0))


def test_computed_torque_law():
    model = FakeModel()
    c = ComputedTorqueController(model=model)
    kp, kd = np.arange(1.0, 8.0) * 50, np.arange(1.0, 8.0) * 5
    c.configure({"kp": kp.tolist(), "kd": kd.tolist()})
    c.activate(0.0, Q0, QD0)
    traj = quintic_move(0.0, 2.0, Q0, P1_LEFT_BIN)
    c.set_reference(traj)
    q, qd = Q0 + 0.02, QD0
    tau = c.update(0.9, q, qd)
    q_d, qd_d, qdd_d = traj.sample(0.9)
    a = qdd_d + kd * (qd_d - qd) + kp * (q_d - q)
    # M(q) a + c(q, q̇) + g(q) (+ the model's losses) of the MEASURED state
    np.testing.assert_allclose(tau, FakeModel.m * a + FakeModel.b * qd + FakeModel.g * np.sin(q))
    np.testing.assert_allclose(model.calls[-1][0], q)
    assert dict(zip(c.state_labels(), c.state_values()))["acceleration_command/panda_joint7"] == pytest.approx(a[6])
    with pytest.raises(ConfigError, match="ct.yaml: model: computed_torque_controller needs the nominal model"):
        ComputedTorqueController().configure({}, source="ct.yaml")


def test_joint_impedance_law_with_franka_gains():
    model = FakeModel()
    c = JointImpedanceController(model=model)
    c.configure({})
    K = np.array([600, 600, 600, 600, 250, 150, 50.0])
    D = np.array([30, 30, 30, 30, 10, 10, 5.0])
    # Franka's published values, docs/reference.md, Published gains
    np.testing.assert_array_equal(c.params["stiffness"], K)
    np.testing.assert_array_equal(c.params["damping"], D)
    c.activate(0.0, Q0, QD0)
    traj = quintic_move(0.0, 2.0, Q0, P1_LEFT_BIN)
    c.set_reference(traj)
    q, qd = Q0 - 0.03, QD0
    tau = c.update(1.1, q, qd)
    q_d, qd_d, _ = traj.sample(1.1)
    # spring + damper + c(q, q̇) + g(q): rigid body at the measured state, no inertia feedforward, no friction
    np.testing.assert_allclose(tau, K * (q_d - q) + D * (qd_d - qd) + FakeModel.g * np.sin(q))
    np.testing.assert_array_equal(model.calls[-1][2], 0.0)


# ---------------------------------------------------------------------------- compiled model-based laws
# With the nominal PandaModel the three model-based laws run as one compiled call each; with a model that
# has only methods they run the same operations in Python. Both must give the hand arithmetic, and the
# same bits as each other.
class MethodsOnly:
    """The nominal model through its methods alone (no kernel_arrays): what a user's own model offers."""

    def __init__(self, model):
        self._model = model

    def inverse_dynamics(self, q, qd, qdd):
        return self._model.inverse_dynamics(q, qd, qdd)

    def rigid_body_inverse_dynamics(self, q, qd, qdd):
        return self._model.rigid_body_inverse_dynamics(q, qd, qdd)


@pytest.fixture(scope="module")
def panda_model():
    from panda_bench_sim.core import nominal_model

    model = nominal_model("gaz2019")
    yield model
    model.close()


def _compiled(name, model, overrides=None):
    from panda_bench_controllers.gains import build_controller

    core, _, _ = build_controller(name, model=model, overrides=overrides)
    assert (core.compiled_law() is not None) == hasattr(model, "kernel_arrays")
    return core


def test_compiled_effort_law_by_hand(panda_model):
    ID = panda_model.inverse_dynamics
    c = _compiled("joint_effort_controller", panda_model)  # the shipped PD gains
    p, d = c.params["p"], c.params["d"]
    assert np.all(p > 0) and np.all(d > 0)
    c.activate(0.0, Q0, QD0)
    q, qd = Q0 + 0.01, QD0 * 0.5
    tol = dict(rtol=0, atol=1e-12)
    # holding the activation pose: its inverse dynamics at rest + the PD towards it
    np.testing.assert_allclose(c.update(0.001, q, qd), ID(Q0, np.zeros(7), np.zeros(7)) + p * (Q0 - q) - d * qd,
                               **tol)
    traj = quintic_move(0.0, 2.0, Q0, P1_LEFT_BIN)
    c.set_reference(traj)
    h = 0.001
    for t in (0.3, 0.7, 1.9):
        tau = c.update(t, q, qd)
        q_prev, q_d, q_next = (traj.sample(t + dt)[0] for dt in (-h, 0.0, h))
        qd_fd, qdd_fd = (q_d - q_prev) / h, (q_next - 2 * q_d + q_prev) / h**2
        ff = ID(q_d, qd_fd, qdd_fd)
        np.testing.assert_allclose(tau, ff + p * (q_d - q) + d * (qd_fd - qd), **tol)
        values = dict(zip(c.state_labels(), c.state_values()))
        assert values["feedforward/panda_joint2"] == pytest.approx(ff[1], abs=1e-12)
        assert values["error/panda_joint4"] == pytest.approx(q_d[3] - q[3], abs=1e-15)
        assert values["effort/panda_joint6"] == tau[5]
    step = step_schedule([2.5], [P2_PLACE], q_start=P1_LEFT_BIN)
    c.set_reference(step)  # a setpoint schedule: no ramp feedforward, ė = −q̇
    q_d = step.sample(2.5005)[0]
    np.testing.assert_allclose(c.update(2.5005, q, qd), ID(q_d, np.zeros(7), np.zeros(7)) + p * (q_d - q) - d * qd,
                               **tol)
    c.set_command(np.arange(7.0))
    np.testing.assert_array_equal(c.update(2.6, q, qd), np.arange(7.0))
    assert dict(zip(c.state_labels(), c.state_values()))["effort/panda_joint7"] == 6.0
    cont = _compiled("joint_effort_controller", panda_model, {"feedforward": "continuous", "p": 0.0, "d": 0.0})
    cont.activate(0.0, Q0, QD0)
    cont.set_reference(traj)
    np.testing.assert_array_equal(cont.update(0.8, q, qd), ID(*traj.sample(0.8)))  # open loop: ID alone, exactly


def test_compiled_computed_torque_and_impedance_laws_by_hand(panda_model):
    traj = quintic_move(0.0, 2.0, Q0, P1_LEFT_BIN)
    q, qd = Q0 + 0.02, QD0
    q_d, qd_d, qdd_d = traj.sample(0.9)
    ct = _compiled("computed_torque_controller", panda_model, {"kp": (np.arange(1.0, 8.0) * 50).tolist()})
    kp, kd = ct.params["kp"], ct.params["kd"]
    ct.activate(0.0, Q0, QD0)
    ct.set_reference(traj)
    a = qdd_d + kd * (qd_d - qd) + kp * (q_d - q)
    np.testing.assert_allclose(ct.update(0.9, q, qd), panda_model.inverse_dynamics(q, qd, a), rtol=0, atol=1e-12)
    np.testing.assert_allclose(ct.state_values(), np.concatenate((q_d - q, a)), rtol=0, atol=1e-12)
    ct.set_command(P2_PLACE)  # a position setpoint: q̇_d = q̈_d = 0
    a = kd * -qd + kp * (P2_PLACE - q)
    np.testing.assert_allclose(ct.update(1.0, q, qd), panda_model.inverse_dynamics(q, qd, a), rtol=0, atol=1e-12)

    imp = _compiled("joint_impedance_controller", panda_model)
    K, D = imp.params["stiffness"], imp.params["damping"]
    imp.activate(0.0, Q0, QD0)
    imp.set_reference(traj)
    cg = panda_model.rigid_body_inverse_dynamics(q, qd, np.zeros(7))
    assert np.abs(cg - panda_model.gravity(q)).max() > 1e-3  # Coriolis terms are in it, friction is not
    np.testing.assert_allclose(imp.update(0.9, q, qd), K * (q_d - q) + D * (qd_d - qd) + cg, rtol=0, atol=1e-12)
    np.testing.assert_allclose(imp.state_values(), np.concatenate((q_d - q, K * (q_d - q), D * (qd_d - qd), cg)),
                               rtol=0, atol=1e-12)
    imp.set_reference(None)  # hold the last measured pose, at rest
    np.testing.assert_allclose(imp.update(1.0, q + 0.01, qd), -K * 0.01 - D * qd
                               + panda_model.rigid_body_inverse_dynamics(q + 0.01, qd, np.zeros(7)), rtol=0, atol=1e-12)


@pytest.mark.parametrize("name, overrides", [
    ("joint_effort_controller", {}), ("joint_effort_controller", {"feedforward": "continuous"}),
    ("joint_effort_controller.open_loop", {}), ("computed_torque_controller", {}), ("joint_impedance_controller", {})])
def test_compiled_law_gives_the_python_paths_bits(panda_model, name, overrides):
    """Every reference mode in turn (hold, quintic, step schedule, command, hold again), noisy states."""
    compiled, python = _compiled(name, panda_model, overrides), _compiled(name, MethodsOnly(panda_model), overrides)
    rng = np.random.default_rng(5)
    switches = {100: quintic_move(0.2, 1.0, P1_LEFT_BIN, P2_PLACE),
                1500: step_schedule([1.6], [P1_LEFT_BIN], q_start=P2_PLACE), 2000: "command", 2500: None}
    for c in (compiled, python):
        c.activate(0.0, P1_LEFT_BIN, np.zeros(7))
    for k in range(3000):
        if k in switches:
            for c in (compiled, python):
                if switches[k] == "command":
                    c.set_command(P2_PLACE if c.COMMAND_INTERFACE == "position" else np.arange(7.0))
                else:
                    c.set_reference(switches[k])
        q, qd = P1_LEFT_BIN + rng.normal(0, 0.01, 7), rng.normal(0, 0.1, 7)
        tau = compiled.update(k * 1e-3, q, qd)
        np.testing.assert_array_equal(tau, python.update(k * 1e-3, q, qd), err_msg=f"tick {k}")
        if k % 10 == 0:
            np.testing.assert_array_equal(compiled.state_values(), python.state_values(), err_msg=f"tick {k}")
    assert np.abs(tau).max() > 1.0


def test_names_resolve_to_classes_variants_and_class_paths():
    ref = resolve_controller("joint_effort_controller.open_loop")
    assert (ref.cls, ref.variant, ref.label, ref.name) == (JointEffortController, "open_loop",
                                                           "joint_effort_controller.open_loop",
                                                           "joint_effort_controller")
    ref = resolve_controller("panda_bench_controllers.aic:ActiveInferenceController")
    assert ref.cls is ActiveInferenceController and ref.plugin and ref.label == "aic"
    with pytest.raises(ConfigError, match="cannot import module 'no_such_pkg.mod': No module named 'no_such_pkg'"):
        resolve_controller("no_such_pkg.mod:Ctl")
    with pytest.raises(ConfigError, match="has no attribute 'Nope'"):
        resolve_controller("panda_bench_controllers.aic:Nope")
    with pytest.raises(ConfigError, match="is not a subclass of panda_bench_controllers.base.Controller"):
        resolve_controller("panda_bench_controllers.aic:aic_step")
    from panda_bench_controllers.gains import build_controller, default_gains_file
    assert default_gains_file("joint_effort_controller.open_loop").name == "joint_effort_controller.open_loop.yaml"
    with pytest.raises(ConfigError, match="no gain set 'fast'.*known: gazebo_reference, open_loop"):
        default_gains_file("joint_effort_controller.fast")
    core, params, _ = build_controller("joint_effort_controller.open_loop", model=FakeModel())
    assert not np.any(core.params["p"]) and not np.any(core.params["d"])


# ---------------------------------------------------------------------------- configuration
@pytest.mark.parametrize("name, params, key, problem", [
    ("joint_position_controller", {"bogus": 1.0}, "bogus", "unknown key"),
    ("joint_position_controller", {"p": [1.0] * 6}, "p", "expected a list of 7 numbers, got 6"),
    ("joint_position_controller", {"d": "stiff"}, "d", "expected a list of 7 numbers"),
    ("joint_position_controller", {"p": [1, 2, 3, -4, 5, 6, 7]}, "p[3]", "must be >= 0.0"),
    ("joint_position_controller", {"antiwindup": "clamp"}, "antiwindup", "expected one of"),
    ("joint_position_controller", {"i_clamp_min": 1.0, "i_clamp_max": -1.0}, "i_clamp_min[0]", "must be <="),
    ("joint_velocity_controller", {"k_pos": [1.0] * 8}, "k_pos", "got 8"),
    ("aic", {"sigma_q": [1, 1, -1, 1, 1, 1, 1]}, "sigma_q[2]", "must be > 0.0"),
    ("aic", {"sigma_mu": 0.0}, "sigma_mu[0]", "must be > 0.0"),
    ("aic", {"k_mu": "fast"}, "k_mu", "expected a number"),
    ("aic", {"k_a": True}, "k_a", "expected a number"),
    ("aic", {"period": 0.0}, "period", "must be > 0.0"),
    ("aic", {"beta": [1, 1, 1, 1, 1, 1, 0]}, "beta[6]", "must be > 0.0"),
    ("mrac", {"k1_sum": "textbook"}, "k1_sum", "expected one of position_quirk, velocity"),
    ("mrac", {"e01": [1.0] * 3}, "e01", "got 3"),
    ("mrac", {"omega": -2.0}, "omega", "must be > 0.0"),
    ("joint_effort_controller", {"i": 1.0}, "i", "unknown key"),
    ("joint_effort_controller", {"d": [1, 1, 1, 1, 1, 1, -1]}, "d[6]", "must be >= 0.0"),
    ("computed_torque_controller", {"kp": -1.0}, "kp[0]", "must be >= 0.0"),
    ("joint_impedance_controller", {"stiffness": [1.0] * 6}, "stiffness", "got 6"),
])
def test_configure_errors_name_the_key(name, params, key, problem):
    c = make_controller(name, model=FakeModel())
    with pytest.raises(ConfigError) as info:
        c.configure(params, source="gains.yaml")
    assert info.value.key == key
    assert str(info.value).startswith(f"gains.yaml: {key}: ")
    assert problem in str(info.value)
    assert c.lifecycle_state == "unconfigured"


def test_scalars_broadcast_and_infinite_clamps_allowed():
    c = JointPositionController()
    c.configure({"p": 10, "i_clamp_min": -math.inf, "i_clamp_max": 2.0, "u_clamp_max": [math.inf] * 7})
    np.testing.assert_array_equal(c.params["p"], np.full(7, 10.0))
    assert c.params["i_clamp_min"][0] == -math.inf
    with pytest.raises(ConfigError, match="p"):
        c.configure({"p": math.inf})
    import array  # rclpy hands double arrays over as array.array; numpy arrays come from the engine
    c.configure({"p": array.array("d", [1.0] * 7), "d": np.arange(7)})
    np.testing.assert_array_equal(c.params["d"], np.arange(7.0))


def test_unknown_controller():
    with pytest.raises(ConfigError) as info:
        make_controller("lqr")
    assert str(info.value).startswith("controller: lqr: unknown controller; known: joint_position_controller")


def test_parameters_declare_default_description_range_and_published_gains():
    assert set(CONTROLLERS) == {"joint_position_controller", "joint_velocity_controller",
                                "joint_effort_controller", "computed_torque_controller",
                                "joint_impedance_controller", "aic", "mrac"}
    for name, cls in CONTROLLERS.items():
        for key, spec in cls.PARAMETERS.items():
            assert isinstance(spec, ParamSpec) and len(spec) == 3
            default, description, _ = spec
            assert description, f"{name}.{key} has no description"
        c = cls(model=FakeModel())
        c.configure({})  # the defaults validate
        c.activate(0.0, Q0, QD0)
        c.set_reference(quintic_move(0.0, 1.0, Q0, P2_PLACE))
        tau = c.update(0.5, Q0, QD0)
        assert tau.shape == (7,) and tau.dtype == np.float64
        assert len(c.state_labels()) == len(c.state_values())
        assert c.name == name
    pos = JointPositionController.PARAMETERS
    assert pos["p"].default == (600.0, 600.0, 600.0, 600.0, 250.0, 150.0, 50.0)
    assert pos["d"].default == (30.0, 30.0, 30.0, 30.0, 10.0, 10.0, 5.0)
    assert pos["i"].default == (0.0,) * 7
    assert JointVelocityController.PARAMETERS["p"].default == (30.0, 30.0, 30.0, 30.0, 10.0, 10.0, 5.0)
    aic = ActiveInferenceController.PARAMETERS
    assert [aic[k].default[0] for k in ("sigma_q", "sigma_qdot", "sigma_mu", "sigma_mudot")] == [1, 1, 5, 10]
    assert (aic["k_mu"].default, aic["k_a"].default, aic["period"].default) == (11.67, 700.0, 0.001)
    assert aic["beta"].default == (1.0,) * 7  # the reference code's unit attractor rate
    mrac = ModelReferenceAdaptiveController.PARAMETERS
    for key in ("alpha1", "alpha2", "e01", "e02", "e11", "e12", "f01", "f02"):
        assert list(mrac[key].default) == [float(v) for v in MRAC_DEFAULTS[key]], key
    assert mrac["k1_sum"].default == "position_quirk"


# ---------------------------------------------------------------------------- live parameters
LIVE_GAIN = {"joint_position_controller": "p", "joint_velocity_controller": "k_pos", "aic": "k_mu", "mrac": "e01",
             "joint_effort_controller": "p", "computed_torque_controller": "kp",
             "joint_impedance_controller": "stiffness"}


@pytest.mark.parametrize("name", sorted(LIVE_GAIN))
def test_live_gain_change_keeps_the_run_state_and_changes_the_law(name):
    """set_parameters while active: same state as an unchanged twin until the change, a new law after it."""
    from panda_bench_controllers.gains import build_controller

    gain = LIVE_GAIN[name]
    live, _, _ = build_controller(name)
    twin, _, _ = build_controller(name)
    traj = quintic_move(0.0, 1.0, READY_POSE, P2_PLACE)
    q, qd = READY_POSE.copy(), np.zeros(7)
    for c in (live, twin):
        c.set_reference(traj)
        c.activate(0.0, q, qd)
    for k in range(1, 200):  # both run the same history: integrators, beliefs, adaptive gains build up
        q = q + 1e-4 * np.sin(np.arange(7) + k)
        np.testing.assert_array_equal(live.update(k * 1e-3, q, qd), twin.update(k * 1e-3, q, qd))
    def state(c):  # the run state; PID controllers keep theirs in the Pid too
        out = {name: np.array(getattr(c, name)) for name in c.RUN_STATE}
        if hasattr(c, "pid"):
            out["integral"] = c.pid.integral
        return out

    assert live.RUN_STATE
    before = state(live)
    assert live.set_parameters({gain: live.params[gain]}) == {}  # the same value: nothing changes
    old = np.array(live.params[gain], dtype=float)
    changed = live.set_parameters({gain: (old * 2 + 1).tolist()})
    assert list(changed) == [gain]
    np.testing.assert_array_equal(changed[gain][0], old)
    after = state(live)
    for key, value in before.items():  # the state survived the re-build
        np.testing.assert_array_equal(after[key], value, err_msg=key)
    assert live.is_active
    tau_live, tau_twin = live.update(0.2, q, qd), twin.update(0.2, q, qd)
    assert not np.array_equal(tau_live, tau_twin)


@pytest.mark.parametrize("value, words", [("abc", "expected a list of 7 numbers, got 'abc'"), ([1.0, 2.0], "got 2"),
                                          (-1.0, "must be >= 0.0")])
def test_live_gain_change_is_validated_and_refused_whole(value, words):
    core = make_controller("joint_position_controller")
    core.configure({})
    core.activate(0.0, READY_POSE, np.zeros(7))
    p = core.params["p"].copy()
    with pytest.raises(ConfigError, match=words):
        core.set_parameters({"d": [5.0] * 7, "p": value})
    np.testing.assert_array_equal(core.params["p"], p)
    np.testing.assert_array_equal(core.params["d"], make_controller("joint_position_controller").validate({})["d"])


RAW_ONLY = '''
from panda_bench_controllers.effort import JointEffortController


class RawOnlyEffort(JointEffortController):
    """Adds a gravity torque of its own making: meaningful on the raw interface only."""
    name = "raw_only_effort"
    INTERFACES = ("raw",)
'''


def test_a_law_declaring_raw_only_is_refused_on_an_fci_scenario_with_one_line(tmp_path, monkeypatch):
    from pathlib import Path

    from panda_bench_controllers.gains import build_controller
    from panda_bench_tasks.run_model import RunSpec, prepare

    (tmp_path / "raw_only_module.py").write_text(RAW_ONLY)
    monkeypatch.syspath_prepend(str(tmp_path))
    spec = "raw_only_module:RawOnlyEffort"
    build_controller(spec, scenario="ideal")  # raw: accepted
    with pytest.raises(ConfigError) as exc:
        build_controller(spec, scenario="realistic")
    assert str(exc.value) == ("scenario: realistic: its torque interface is fci, but raw_only_effort expects "
                              "raw (the class's INTERFACES)")
    with pytest.raises(ConfigError, match="--scenario: realistic: its torque interface is fci"):
        prepare(RunSpec(spec, "pick_and_place", scenario="realistic", out=Path(tmp_path)))
    for name in CONTROLLERS:  # every built-in runs on both
        assert set(resolve_controller(name).cls.INTERFACES) == {"raw", "fci"}
