"""Closed loop without DDS: plant core + controller core, configured from the shipped gain files.

Every controller, on both plant presets, starts at rest at P1 and follows a P1 → P2 reference
starting at t = 0.5 s: a 2 s quintic move (zero velocity and acceleration at both ends) and, for
the closed-loop controllers, the reference code's step goal. The error (max over joints of
|q − P2|) must stay within the documented band from the documented time after the move's end up
to 4 s after it, without leaving the joint limits. The numbers come from the gain files' comments
(config/controllers/*.yaml; tools/tune_check.py runs the same loop over every pose pair).
"""
import dataclasses
from pathlib import Path

import numpy as np
import pytest
import yaml

from panda_bench_controllers.gains import build_controller, default_gains_file
from panda_bench_sim.contract.panda import P1_LEFT_BIN, P2_PLACE, Q_MAX, Q_MIN
from panda_bench_sim.contract.trajectory import quintic_move, step_schedule
from panda_bench_sim.core import PandaPlant, load_preset

H = 0.001
T0 = 0.5            # move start, s
MOVE = 2.0          # quintic duration, s
WINDOW = 4.0        # the criterion: within the band no later than 4 s after the move ends
MIN_WINDOW = 1.0    # the band is checked on at least this long a window (every sample of it)

# (controller, plant, profile, band rad, from s after the move end); checked until WINDOW s after the move
# end, or MIN_WINDOW s after the start of the check where that is later
CASES = [
    # gaz2019: the criterion (0.01 rad no later than 4 s) with the 0.5 s margin the aic and
    # mrac gain files document. Measured on P1-P2: position 0 / 1.18 s, velocity 0 / 1.80 s,
    # effort (feedforward + PD) 0 / 0.83 s, computed torque 0 / 0.75 s, impedance 0 / 0.81 s,
    # aic 2.29 / 3.16 s, mrac 1.51 / 2.62 s (quintic / step).
    ("joint_position_controller", "gaz2019", "quintic", 0.01, 3.5),
    ("joint_position_controller", "gaz2019", "step", 0.01, 3.5),
    ("joint_velocity_controller", "gaz2019", "quintic", 0.01, 3.5),
    ("joint_velocity_controller", "gaz2019", "step", 0.01, 3.5),
    ("joint_effort_controller", "gaz2019", "quintic", 0.01, 3.5),
    ("joint_effort_controller", "gaz2019", "step", 0.01, 3.5),
    ("computed_torque_controller", "gaz2019", "quintic", 0.01, 3.5),
    ("computed_torque_controller", "gaz2019", "step", 0.01, 3.5),
    ("joint_impedance_controller", "gaz2019", "quintic", 0.01, 3.5),
    ("joint_impedance_controller", "gaz2019", "step", 0.01, 3.5),
    ("aic", "gaz2019", "quintic", 0.01, 3.5),
    ("aic", "gaz2019", "step", 0.01, 3.5),
    ("mrac", "gaz2019", "quintic", 0.01, 3.5),
    ("mrac", "gaz2019", "step", 0.01, 3.5),
    # gazebo_reference, aic and mrac with the reference code's values (aic/mrac.gazebo_reference.yaml
    # document what they achieve). The PID controllers have no gazebo_reference gain file and run
    # their gaz2019 gains: near P2 the antiphase joint-1/joint-3 mode of this preset (link 3's
    # tensor zeroed by PyBullet) is beyond the 1 kHz limit of D = 30 (max eig h M^-1 D = 3.2 > 2),
    # so joints 1 and 3 chatter at +-87 N·m. Measured on P1-P2: position 0.2 rad at 1.27 s (0.13
    # left at 4 s) / 0.5 rad at 1.78 s; velocity 0.2 rad at 2.90 s / 0.5 rad at 1.75 s (0.36 left);
    # effort, computed torque and impedance: 0.01 rad at the move end (quintic; effort and impedance
    # with the lowered damping of their gazebo_reference gain files).
    ("joint_position_controller", "gazebo_reference", "quintic", 0.2, 2.0),
    ("joint_position_controller", "gazebo_reference", "step", 0.5, 2.5),
    ("joint_velocity_controller", "gazebo_reference", "quintic", 0.2, 3.5),
    ("joint_velocity_controller", "gazebo_reference", "step", 0.5, 2.5),
    ("joint_effort_controller", "gazebo_reference", "quintic", 0.01, 0.0),
    ("computed_torque_controller", "gazebo_reference", "quintic", 0.01, 0.0),
    ("joint_impedance_controller", "gazebo_reference", "quintic", 0.01, 0.0),
    ("aic", "gazebo_reference", "quintic", 0.02, 3.5),
    ("aic", "gazebo_reference", "step", 0.05, 4.0),
    ("mrac", "gazebo_reference", "quintic", 0.1, 3.0),
    ("mrac", "gazebo_reference", "step", 0.1, 4.0),
]


def closed_loop(controller: str, plant_name: str, q0, traj, n: int, pushes=(), scenario=None):
    """Plant core + controller core from rest at ``q0`` for ``n`` ticks; ``pushes``: (tick, link, force);
    ``scenario`` (a Scenario): the controller reads the scenario's measurement.

    Returns the true positions after each tick (n, 7), whether they left the joint limits, and the gains' source.
    """
    plant = PandaPlant(load_preset(plant_name), scenario=scenario, seed=0, control_period=H)
    pushes = {tick: (link, force) for tick, link, force in pushes}
    try:
        ctl, _, source = build_controller(controller, plant_name, scenario=scenario)
        plant.reset(q0)
        ctl.set_reference(traj)
        q, qd, _ = plant.measure()
        ctl.activate(0.0, q, qd)
        qs = np.empty((n, 7))
        for k in range(n):
            if k in pushes:
                plant.set_wrench(*pushes[k])
            plant.set_effort(ctl.update(k * H, q, qd))
            plant.step()
            qs[k] = plant.state()[0]
            q, qd, _ = plant.measure()
    finally:
        plant.close()
    return qs, bool((qs < Q_MIN - 1e-3).any() or (qs > Q_MAX + 1e-3).any()), source


def pose_change(controller: str, plant_name: str, profile: str, until: float):
    """Run P1 → P2 until ``until`` s after the move end; returns (t after the end, error, left limits, source)."""
    if profile == "quintic":
        traj, t_end = quintic_move(T0, MOVE, P1_LEFT_BIN, P2_PLACE), T0 + MOVE
    else:
        traj, t_end = step_schedule([T0], [P2_PLACE], q_start=P1_LEFT_BIN), T0 + 0.001  # 1 ms ramp
    n = int(round((t_end + until) / H))
    qs, left_limits, source = closed_loop(controller, plant_name, P1_LEFT_BIN, traj, n)
    t_after = (np.arange(n) + 1) * H - t_end
    return t_after, np.abs(qs - P2_PLACE).max(axis=1), left_limits, source


@pytest.mark.parametrize("controller, plant, profile, band, t_from", CASES,
                         ids=[f"{c}-{p}-{prof}" for c, p, prof, *_ in CASES])
def test_pose_change_within_documented_band(controller, plant, profile, band, t_from):
    t_to = max(WINDOW, t_from + MIN_WINDOW)
    t_after, err, left_limits, source = pose_change(controller, plant, profile, t_to)
    assert Path(source).name == default_gains_file(controller, plant).name
    assert np.isfinite(err).all()
    window = err[t_after >= t_from - 1e-9]
    assert len(window) >= MIN_WINDOW / H, f"the band is checked on {len(window)} samples only"
    outside = np.flatnonzero(err > band)
    last_exit = t_after[outside[-1]] if outside.size else -np.inf
    assert window.max() <= band, (f"{controller} on {plant} ({profile}): {window.max():.4f} rad after "
                                  f"{t_from} s (band {band}); last outside the band at {last_exit:.3f} s")
    assert not left_limits, f"{controller} on {plant} ({profile}) left the joint limits"


def test_gazebo_reference_gain_files_are_the_reference_code():
    # aic/mrac on gazebo_reference run the reference code's values, which are the cores' defaults
    # (test_controller_cores checks those against docs/reference.md, AIC and MRAC).
    for controller in ("aic", "mrac"):
        assert default_gains_file(controller, "gazebo_reference").name == f"{controller}.gazebo_reference.yaml"
        ctl, params, _ = build_controller(controller, "gazebo_reference")
        defaults = ctl.validate({})
        assert set(params) == set(defaults)
        for key, value in ctl.params.items():
            np.testing.assert_array_equal(value, defaults[key], err_msg=f"{controller}.{key}")
    # ... and the gaz2019 files differ from them only where the comments say they were tuned.
    tuned = {"aic": {"beta", "k_mu", "k_a"}, "mrac": {"zeta", "alpha1", "e01", "e02", "e11", "e12", "f01", "f02"}}
    for controller, keys in tuned.items():
        ctl, _, _ = build_controller(controller, "gaz2019")
        defaults = ctl.validate({})
        changed = {k for k, v in ctl.params.items() if not np.array_equal(v, defaults[k])}
        assert changed == keys, controller


# Pushes while holding P2, as the robustness task pushes: 40 N for 0.1 s on link 7 (then link 5),
# against the direction of the next move. Every closed-loop baseline must be back within 0.01 rad
# within 3 s of the push's end (the analysis' recovery timeout) and stay; the open-loop feedforward
# (negative control) must not be.
PUSHES = [("panda_link7", (0.0, 40.0, 0.0)), ("panda_link5", (0.0, 0.0, -40.0))]


def held_under_push(controller: str, link: str, force, hold: float = 3.5):
    """Hold P2, push 0.2-0.3 s, hold ``hold`` s; (t after the push's end, error, left limits)."""
    t_push, t_end = 0.2, 0.3
    n = int(round((t_end + hold) / H))
    pushes = [(int(round(t_push / H)), link, force), (int(round(t_end / H)), link, (0.0, 0.0, 0.0))]
    qs, left_limits, _ = closed_loop(controller, "gaz2019", P2_PLACE, quintic_move(0.0, 0.1, P2_PLACE, P2_PLACE),
                                     n, pushes)
    t_after = (np.arange(n) + 1) * H - t_end
    return t_after, np.abs(qs - P2_PLACE).max(axis=1), left_limits


@pytest.mark.parametrize("controller", ["joint_effort_controller", "computed_torque_controller",
                                        "joint_impedance_controller"])
@pytest.mark.parametrize("link, force", PUSHES, ids=[link for link, _ in PUSHES])
def test_closed_loop_baselines_recover_from_pushes(controller, link, force):
    t_after, err, left_limits = held_under_push(controller, link, force)
    assert err[t_after < 0].max() > 1e-3, "the push did not move the arm: the test would prove nothing"
    settled = err[t_after >= 3.0 - 1e-9]
    assert settled.max() <= 0.01, f"{controller}: {settled.max():.4f} rad 3 s after the push on {link}"
    assert not left_limits


def test_open_loop_effort_is_a_negative_control():
    # The same push: feedforward alone has nothing to bring the arm back.
    t_after, err, _ = held_under_push("joint_effort_controller.open_loop", *PUSHES[0], hold=1.0)
    assert err[t_after >= 0.9].min() > 0.01


@pytest.mark.parametrize("controller, mismatch, noise_bound", [("joint_effort_controller", True, 1e-3),
                                                               ("computed_torque_controller", False, 1.5e-3)])
def test_model_based_laws_do_not_sag_at_the_start_on_the_realistic_plant(controller, mismatch, noise_bound):
    """On Franka's torque interface (realistic: fci, 1000 N·m/s on the command; also behind libfranka's 100 Hz
    command filter, realistic_libfranka) the arm is held from the first tick: over the 0.5 s before the move
    the true pose stays within 1e-3 rad of P1. On the raw interface the same plant lets the model-based laws
    sag while the rate limit ramps their gravity torque up from 0 (the control: more than 1e-3 rad).
    Computed torque is checked without the scenario's mismatch: with it (seed 0), the robot's nominal
    compensation is off by the drawn masses and CT's soft wrist stiffness (M₆₆·Kp) leaves joint 6 at 0.026 rad
    after 0.5 s on either interface, an error of the model, not of the start. Without the filter its stiff
    gains turn the sensor noise into up to 1.1e-3 rad (joints 5, 6); with exact sensors it holds P1 to 1e-9."""
    from panda_bench_sim.scenario import load_scenario

    traj = quintic_move(T0, MOVE, P1_LEFT_BIN, P2_PLACE)
    realistic, filtered = load_scenario("realistic"), load_scenario("realistic_libfranka")
    assert realistic.interface == filtered.interface == "fci"
    assert realistic.actuation.command_filter_hz is None and filtered.actuation.command_filter_hz == 100.0
    same = [yaml.safe_load(Path(load_scenario(name).source).read_text())
            for name in ("realistic", "realistic_libfranka", "realistic_raw")]
    assert all(same[0][key] == other[key] for key in ("sensors", "mismatch") for other in same[1:])
    if not mismatch:
        realistic = dataclasses.replace(realistic, mismatch=load_scenario("ideal").mismatch)
        filtered = dataclasses.replace(filtered, mismatch=realistic.mismatch)
        exact = dataclasses.replace(realistic, sensors=load_scenario("ideal").sensors)
        qs, _, _ = closed_loop(controller, "gaz2019", P1_LEFT_BIN, traj, int(T0 / H), scenario=exact)
        assert np.abs(qs - P1_LEFT_BIN).max() < 1e-9
    for fci, bound in ((realistic, noise_bound), (filtered, 1e-3)):
        qs, _, _ = closed_loop(controller, "gaz2019", P1_LEFT_BIN, traj, int(T0 / H), scenario=fci)
        assert np.abs(qs - P1_LEFT_BIN).max() < bound, fci.name
    raw = dataclasses.replace(realistic, interface="raw")
    assert load_scenario("realistic_raw").interface == "raw"
    qs_raw, _, _ = closed_loop(controller, "gaz2019", P1_LEFT_BIN, traj, int(T0 / H), scenario=raw)
    assert np.abs(qs_raw - P1_LEFT_BIN).max() > 1e-3
