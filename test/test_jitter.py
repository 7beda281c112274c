"""Jitter that is jitter (issue 21, item 2): the chatter is the absolute torque above the cut-off over the
steady samples; the start-up, move starts and pushes are reported apart; the share keeps the slow torque in
its denominator; the dominant frequency is the chatter's."""
from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from frames import SHORT_TASK

from panda_bench_analysis import metrics as m

FS = 1000.0


def test_the_share_keeps_the_slow_torque_in_its_denominator():
    """20 N·m of holding torque, a 0.9 Hz motion of 5 N·m and 0.1 N·m of 40 Hz chatter: the time-domain share
    is the chatter's energy over all of it (about 2e-5); Welch with per-segment mean removal drops the holding
    torque and most of the motion and calls the same chatter a far larger share."""
    t = np.arange(0, 8, 1 / FS)
    slow = 20.0 + 5.0 * np.sin(2 * np.pi * 0.9 * t)
    chatter = 0.1 * np.sin(2 * np.pi * 40.0 * t)
    tau = slow + chatter
    hp = m.highpass(t, tau, 10.0, 4)
    share = m.highpass_share(tau, hp)
    expected = np.mean(chatter ** 2) / np.mean(tau ** 2)
    assert share == pytest.approx(expected, rel=0.02)
    assert m.high_frequency_ratio(t, tau, 10.0, 1024) > 20 * share
    both = m.highpass_share(np.column_stack([tau, tau]), np.column_stack([hp, 0 * hp]), t < 4)
    first = t < 4
    assert both[0] == pytest.approx(np.sum(hp[first] ** 2) / np.sum(tau[first] ** 2)) and both[1] == 0.0
    assert np.isnan(m.highpass_share(np.zeros(10), np.zeros(10)))
    with pytest.raises(ValueError, match="same shape"):
        m.highpass_share(tau, hp[:-1])


def test_windows_mask_is_half_open_and_unions_the_windows():
    t = np.arange(10) * 0.1
    np.testing.assert_array_equal(m.windows_mask(t, [(0.0, 0.2), (0.15, 0.35), (0.9, 2.0)]),
                                  [True, True, True, True, False, False, False, False, False, True])
    assert not m.windows_mask(t, []).any()


def test_the_start_up_step_is_a_transient_not_chatter(tmp_path):
    """The effort controller on the raw ideal plant starts from τ = 0 (a step of its whole gravity
    feedforward at tick 0) and then follows a smooth move: the step is in the transient high-pass RMS, the
    chatter over the steady samples is two orders of magnitude smaller; the dominant frequency is the one
    above the cut-off."""
    from panda_bench_analysis.analysis import analyze_run, load_parameters
    from panda_bench_analysis.bag import load_bag
    from panda_bench_tasks.run_model import RunSpec
    from panda_bench_tasks.runner import run_one

    task = tmp_path / "short.yaml"
    task.write_text(SHORT_TASK)
    params = load_parameters()
    result = run_one(RunSpec("joint_effort_controller", str(task), out=tmp_path, engine="inprocess", quiet=True))
    run = load_bag(Path(result.bag))
    assert np.abs(np.diff(run.tau[:3], axis=0)).max() > 10.0  # the step at the start, to the feedforward
    jitter = analyze_run(run, params).metrics["jitter"]
    j = jitter["all"]
    # steady: after the start-up and the move's first 0.5 s, before the push and after its 0.5 s
    assert j["steady_s"] == pytest.approx(2.1 - 0.8 - 0.6, abs=2e-3)
    assert j["transient_hp_rms_Nm"] > 1.0 and j["hp_rms_Nm"] < 1e-2 * j["transient_hp_rms_Nm"]
    whole = np.sqrt(np.mean(m.highpass(run.t, run.tau, 10.0, 4) ** 2, axis=0)).max()
    assert whole > 100 * j["hp_rms_Nm"]  # what the run-wide high-pass RMS said before
    assert j["dominant_hz"] >= params.metrics.hf_cutoff_hz
    assert max(jitter["joint"]["hp_rms_Nm"].values()) == j["hp_rms_Nm"]
