"""Metrics of recorded runs (panda_bench_analysis.analysis) and the report (panda_bench_analysis.report).

The report is built from short real runs: the PyBullet plant core and controller cores stepped in-process,
written to bags by ``test_bag.write_run_bag`` in the recorder's format.
"""
from __future__ import annotations

import csv
import html as html_lib
import json
import math
import re
import shutil
import subprocess
import time

import numpy as np
import pytest
from test_bag import GOAL, MS, NS, config_for, synthetic_run, write_run_bag, write_synthetic

from panda_bench_analysis.analysis import analyze_results, analyze_run, goal_segments, load_parameters
from panda_bench_analysis.bag import load_bag, load_results
from panda_bench_analysis.report import analyze, main
from panda_bench_controllers.registry import make_controller
from panda_bench_sim.contract import events as ev
from panda_bench_sim.contract.config import load_yaml, resolve_named, ros_parameters
from panda_bench_sim.contract.panda import JOINT_NAMES, READY_POSE
from panda_bench_sim.contract.trajectory import quintic_schedule, step_schedule
from panda_bench_sim.core import PandaModel, PandaPlant, load_preset

PARAMS = load_parameters()


# ---------------------------------------------------------------------------------- metrics on known answers
def test_step_response_metrics_match_the_analytic_first_order_answer(tmp_path):
    """A step reference followed by an exact first-order response: time to reach, rise and settling times
    are τ·ln(...) of the largest step, overshoot 0, steady-state error the analytic mean."""
    tau_c = 0.05
    t_step, n = 0.1, 1000
    traj = step_schedule([0.0, t_step], [READY_POSE, GOAL])
    stamps = np.arange(n, dtype=np.int64) * MS
    t = stamps / NS
    step = GOAL - READY_POSE
    s = np.clip(t - t_step, 0.0, None)[:, None]
    q = READY_POSE + step * (1.0 - np.exp(-s / tau_c))
    z = np.zeros_like(q)
    bag = write_run_bag(tmp_path / "first_order", stamps, q, z, z, traj, config=config_for())
    ra = analyze_run(load_bag(bag), PARAMS)
    segs = ra.metrics["segments"]
    assert [(sg["kind"], sg["t_start"]) for sg in segs] == [("hold", 0.0), ("move", t_step)]
    move = segs[1]
    big = float(np.max(np.abs(step)))
    band = PARAMS.metrics.abs_band_rad
    dt = 1e-3
    # "Band held" time = first sample after the last violation: within one sample of the exact crossing.
    assert move["all"]["time_to_reach_s"] == pytest.approx(tau_c * math.log(big / band), abs=dt)
    for j, name in enumerate(JOINT_NAMES):
        assert move["joint"]["time_to_reach_s"][name] == pytest.approx(
            tau_c * math.log(abs(step[j]) / band), abs=dt)
    assert move["joint"]["rise_time_s"]["panda_joint1"] == pytest.approx(tau_c * math.log(9.0), abs=1e-4)
    assert move["all"]["settling_time_rel_s"] == pytest.approx(tau_c * math.log(50.0), abs=dt)
    assert move["all"]["overshoot_pct"] == 0.0
    # Joints moving less than min_step_rad (none here: all move ≥ 0.2 rad) would be excluded.
    assert all(abs(v) >= PARAMS.min_step_rad for v in move["joint"]["step_rad"].values())
    # Steady-state error: mean |e| over the last 0.5 s, e = step·exp(-s/τ), a sample mean.
    last = t >= t[-1] - PARAMS.metrics.steady_window_s
    expected = np.mean(np.abs(step[6]) * np.exp(-s[last, 0] / tau_c))
    assert move["joint"]["steady_state_error_rad"]["panda_joint7"] == pytest.approx(expected, rel=1e-9)
    # The end effector reaches its 1 mm band; FK agrees with PyBullet's at the goal.
    assert 0 < move["ee"]["time_to_reach_s"] < 0.4
    with PandaPlant(load_preset("gaz2019")) as plant:
        plant.reset(GOAL)
        np.testing.assert_allclose(ra.ee[-1], plant.link_position("panda_link8"), atol=1e-4)


def test_push_metrics_and_undisturbed_baseline(tmp_path):
    """A half-sine deviation of 0.05 rad on joint 4 lasting 0.2 s after a 50 ms push: recovery into the
    0.01 rad band is analytic; with the undisturbed twin in the results the tracking lag drops out."""
    root = tmp_path / "results"
    write_synthetic(root / "pushed")
    write_synthetic(root / "undisturbed", push=False)
    suite = analyze_results(load_results(root), PARAMS)
    by_name = {ra.name: ra for ra in suite.runs}
    pushed = by_name["pushed"]
    assert pushed.baseline_name == "undisturbed"
    (d,) = pushed.metrics["disturbances"]
    t_on, t_off, width, amp, band = 0.5, 0.55, 0.2, 0.05, PARAMS.metrics.recovery_band_rad
    back = t_on + width - width / math.pi * math.asin(band / amp)  # |d| falls below the band for good
    assert d["all"]["recovery_time_s"] == pytest.approx(back - t_off, abs=1e-3)
    assert d["all"]["response_time_s"] == pytest.approx(back - t_on, abs=1e-3)
    assert d["all"]["recovered"] is True
    assert d["all"]["peak_deviation_rad"] == pytest.approx(amp, abs=1e-6)
    assert d["all"]["peak_joint"] == "panda_joint4"
    assert d["joint"]["peak_deviation_rad"]["panda_joint1"] == 0.0  # exact: only joint 4 was pushed
    assert d["all"]["iae_rad_s"] == pytest.approx(amp * width * 2 / math.pi, rel=1e-3)
    assert d["ee"]["peak_deviation_m"] > 0.005
    assert pushed.metrics["summary"]["pushes_recovered"] == 1
    assert by_name["undisturbed"].metrics["disturbances"] == []


def test_segments_are_labelled_from_the_task_events(tmp_path):
    bag, _ = write_synthetic(tmp_path / "run")
    segs = goal_segments(load_bag(bag), PARAMS)
    assert [(s.kind, s.pose, s.t_start) for s in segs] == [("hold", "initial", 0.0), ("move", "goal", 0.1)]
    np.testing.assert_array_equal(segs[1].target, GOAL)


def test_jitter_metrics_see_the_torque_chatter(tmp_path):
    """The synthetic torque is a 3 Hz sine plus a 500 Hz ±0.05 N·m square wave (alternating 0 / 0.1): the
    dominant frequency above the cut-off is the square wave's."""
    bag, src = write_synthetic(tmp_path / "run", n=2000, push=False)
    ra = analyze_run(load_bag(bag), PARAMS)
    j = ra.metrics["jitter"]["joint"]
    assert j["dominant_hz"]["panda_joint3"] == pytest.approx(500.0, rel=0.01)  # the chatter, not the 3 Hz motion
    # Total variation: the square wave alone gives 0.1 per tick on top of the sine's 4·amplitude·f.
    t = src["stamps_ns"] / NS
    tv_expected = np.sum(np.abs(np.diff(src["tau"][:, 0]))) / (t[-1] - t[0])
    assert j["tv_rate_Nm_s"]["panda_joint1"] == pytest.approx(tv_expected, rel=1e-12)
    assert 0 < j["hf_ratio"]["panda_joint1"] < 1
    assert j["hf_ratio"]["panda_joint1"] > j["hf_ratio"]["panda_joint7"]  # same chatter, bigger sine


# ---------------------------------------------------------------------------------- a short real run
RUN_TICKS = 2500
MOVE = (0.3, 1.0)  # start, duration of the quintic move, s
PUSH = (0.8, 0.9, "panda_link7", (0.0, 0.0, -40.0))  # t_on, t_off, link, force (N): mid-move


def _controller(name: str, model):
    path = resolve_named("controllers", name)
    params = dict(ros_parameters(load_yaml(path), path, "controller_node"))
    params.pop("controller", None)
    c = make_controller(name, model=model)
    c.configure(params, str(path))
    return c, params


def real_run(root, name: str, run: str, push: bool = True, fail_at: float | None = None):
    """Plant core + controller core in lockstep for RUN_TICKS ticks, recorded like the recorder does."""
    preset = load_preset("gaz2019")
    traj = quintic_schedule([MOVE[0]], [GOAL], MOVE[1], q_start=READY_POSE)
    model = PandaModel(preset) if name == "joint_effort_controller" else None
    plant = PandaPlant(preset)
    try:
        ctrl, params = _controller(name, model)
        ctrl.set_reference(traj)
        plant.reset(READY_POSE)
        q, qd, _ = plant.state()
        ctrl.activate(0.0, q, qd)
        stamps, Q, QD, TAU, CMD = [], [], [], [], []
        events = [(0, "sim", ev.RUN_STARTED, {"mode": "lockstep"}),
                  (0, "task", ev.SEGMENT_START, {"pose": "initial", "kind": "hold", "index": 0}),
                  (int(MOVE[0] * NS), "task", ev.SEGMENT_START, {"pose": "goal", "kind": "move", "index": 1}),
                  (int((MOVE[0] + MOVE[1]) * NS), "task", ev.SEGMENT_START,
                   {"pose": "goal", "kind": "hold", "index": 2})]
        status = {"status": "completed", "ticks": RUN_TICKS}
        labels = ["stamp"] + list(ctrl.state_labels())
        state_rows = []
        t_on, t_off, link, force = PUSH
        for k in range(RUN_TICKS):
            ns = k * MS
            t = ns / NS
            q, qd, tau = plant.state()
            stamps.append(ns)
            Q.append(q)
            QD.append(qd)
            TAU.append(tau)
            if fail_at is not None and t >= fail_at:
                status = {"status": "failed", "ticks": k, "reason": f"simulation diverged at t = {t:.3f} s"}
                events.append((ns, "sim", ev.ERROR, {"message": status["reason"]}))
                break
            cmd = ctrl.update(t, q, qd)
            CMD.append(cmd)
            if k % 10 == 0:
                state_rows.append(np.concatenate(([t], ctrl.state_values())))
            plant.set_effort(cmd)
            if push and ns == int(t_on * NS):
                plant.set_wrench(link, force)
                events.append((ns, "sim", ev.DISTURBANCE_START, {"link": link, "force": list(force)}))
            if push and ns == int(t_off * NS):
                plant.clear_wrench()
                events.append((ns, "sim", ev.DISTURBANCE_END, {"link": link, "force": [0.0, 0.0, 0.0]}))
            plant.step()
        n = len(CMD)
        events.append((stamps[-1], "sim", ev.RUN_FINISHED, status))
        cfg = config_for(controller=name, task="robustness_short" if push else "pick_place_short",
                         engine="inprocess", plant=preset.as_dict())
        cfg["controller"]["params"] = {k: (v.tolist() if hasattr(v, "tolist") else v) for k, v in params.items()}
        status_md = dict(status, event=ev.RUN_FINISHED, source="sim")
        m = len(stamps)
        return write_run_bag(root / run, np.array(stamps), np.array(Q), np.array(QD), np.array(TAU), traj,
                             command=np.vstack([CMD, np.zeros((m - n, 7))]) if m > n else np.array(CMD),
                             events=events, config=cfg, status=status_md,
                             state=(f"/{name}/state", labels, np.array(state_rows)))
    finally:
        plant.close()
        if model is not None:
            model.close()


@pytest.fixture(scope="module")
def results(tmp_path_factory):
    root = tmp_path_factory.mktemp("results")
    real_run(root, "joint_position_controller", "position_push")
    real_run(root, "joint_position_controller", "position_nopush", push=False)
    real_run(root, "joint_effort_controller", "effort_push")
    real_run(root, "joint_position_controller", "position_failed", push=False, fail_at=1.0)
    # A corrupt bag, a bag without its reference and a launch that never produced a bag.
    (root / "corrupt").mkdir()
    (root / "corrupt" / "corrupt.mcap").write_bytes(b"\x89MCAP0\r\n" + b"\xff" * 100)
    src = synthetic_run(n=200)
    write_run_bag(root / "noref", config=config_for(), skip_topics=("/reference_trajectory",), **src)
    (root / "summary.json").write_text(json.dumps([
        {"run": "position_push", "controller": "joint_position_controller", "task": "robustness_short",
         "status": "completed", "reason": "", "bag": "position_push"},
        {"run": "aic_crash", "controller": "aic", "task": "robustness_short", "status": "failed",
         "reason": "controller node exited with code 1", "bag": None}]))
    return root


@pytest.fixture(scope="module")
def report(results, tmp_path_factory):
    out = tmp_path_factory.mktemp("report")
    page = analyze(results, out)
    return out, page


def test_real_run_metrics_are_plausible(results):
    suite = analyze_results(load_results(results), PARAMS)
    by = {ra.name: ra for ra in suite.runs}
    assert set(by) == {"position_push", "position_nopush", "effort_push", "position_failed"}
    pos = by["position_push"].metrics
    assert pos["push_baseline"] == "position_nopush"
    (d,) = pos["disturbances"]
    assert (d["t_on"], d["t_off"], d["link"]) == (0.8, 0.9, "panda_link7")
    assert d["all"]["peak_deviation_rad"] > 1e-3 and d["ee"]["peak_deviation_m"] > 1e-4
    # Before the push the pushed run and its twin are identical (lockstep determinism).
    ra = by["position_push"]
    before = ra.run.t < 0.8
    np.testing.assert_array_equal(ra.baseline_q[before], ra.run.q[before])
    # The open-loop effort controller follows the quintic on its nominal plant to round-off until pushed.
    eff = by["effort_push"]
    early = eff.run.t < 0.8
    assert np.max(np.abs(eff.run.q_ref[early] - eff.run.q[early])) < 1e-6
    assert eff.metrics["push_baseline"] == "reference"
    # Joint-space PID jitters more than the feed-forward (applied torque total variation).
    assert pos["summary"]["tv_rate_Nm_s"] > eff.metrics["summary"]["tv_rate_Nm_s"]
    failed = by["position_failed"].metrics
    assert failed["status"] == "failed" and "diverged" in failed["reason"]
    assert {f["run"] for f in suite.failed} == {"position_failed", "aic_crash"}


def test_report_contains_every_table_and_figure(report, results):
    out, page = report
    assert page == out / "report.html"
    md = (out / "report.md").read_text()
    html = page.read_text()
    for heading in ["1. Runs", "2. Skipped bags and failed runs", "3. Summary per controller",
                    "4. Comparison across controllers", "5. Robustness: the paper's Table 1 and Table 2",
                    "6. Figures per run", "7. Our results beside the paper", "8. Metric definitions and parameters",
                    "9. Per-run details", "10. Files"]:
        assert f"## {heading}" in md
        assert heading.replace("'", "&#x27;") in html
    for caption in ["Table 1 (basic controllers)", "Table 2 (advanced controllers)", "every push in detail",
                    "force applied at (s)", "response time (s)", "paper: response time (s)"]:
        assert caption in md
    # Skipped bags with their reasons, failed runs with theirs.
    assert "corrupt" in md and "missing /reference_trajectory" in md
    assert "position_failed" in md and "simulation diverged at t = 1.000 s" in md
    assert "aic_crash" in md and "controller node exited with code 1" in md
    # Paper comparison points and the parameters next to the numbers.
    for point in ["The three basic controllers take the same time to reach the poses",
                  "Position and velocity PID jitter visibly in effort",
                  "MRAC completes the cycle faster than AIC", "AIC reacts more smoothly to the force",
                  "Response times after the force"]:
        assert point in md
    assert "| abs_band_rad | 0.01 |" in md and "| recovery_timeout_s | 3.0 |" in md
    # Figures: positions and efforts for every analysed run, push responses and the arm's motion for the pushed
    # ones, comparison; each as SVG (embedded) and PNG at >= 200 dpi, the comparison also as PDF.
    figs = sorted(p.name for p in (out / "figures").iterdir())
    stems = {"comparison"}
    for run in ["position_push", "position_nopush", "effort_push", "position_failed"]:
        stems |= {f"{run}_positions", f"{run}_efforts"}
    stems |= {f"{run}_{kind}" for run in ("position_push", "effort_push") for kind in ("disturbances", "motion")}
    assert set(figs) == {f"{s}.{ext}" for s in stems for ext in ("svg", "png")} | {"comparison.pdf"}
    from PIL import Image

    for stem in stems:
        png = out / "figures" / f"{stem}.png"
        assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and f"figures/{stem}.png" in md
        with Image.open(png) as im:
            assert min(im.info["dpi"]) >= 199.5 and im.size[0] >= 1500, (stem, im.info, im.size)
        if stem == "comparison":
            assert (out / "figures" / f"{stem}.pdf").read_bytes()[:5] == b"%PDF-" and f"figures/{stem}.pdf" in md
        assert b"<svg" in (out / "figures" / f"{stem}.svg").read_bytes()[:2000]
    # Self-contained HTML: every figure embedded as SVG, nothing fetched from elsewhere.
    assert html.count("data:image/svg+xml;base64,") == len(stems)
    assert not re.search(r'src="(?!data:)', html) and "<link" not in html


def test_machine_readable_outputs(report):
    out, _ = report
    data = json.loads((out / "metrics.json").read_text())
    assert {r["run"] for r in data["runs"]} == {"position_push", "position_nopush", "effort_push", "position_failed"}
    assert data["parameters"]["abs_band_rad"] == 0.01
    assert {s["bag"].rsplit("/", 1)[-1] for s in data["skipped"]} == {"corrupt", "noref"}
    run = next(r for r in data["runs"] if r["run"] == "position_push")
    assert set(run["segments"][1]["joint"]["time_to_reach_s"]) == set(JOINT_NAMES)
    with (out / "metrics_long.csv").open() as f:
        rows = list(csv.DictReader(f))
    keys = {(r["run"], r["scope"], r["metric"]) for r in rows}
    params = {r["metric"]: r["value"] for r in rows if r["scope"] == "parameter"}
    assert params["abs_band_rad"] == "0.01" and params["hf_cutoff_hz"] == "10.0" and len(params) == 21
    for metric in ["time_to_reach_s", "rise_time_s", "settling_time_rel_s", "overshoot_pct",
                   "steady_state_error_rad", "iae_rad_s", "ise_rad2_s", "itae_rad_s2", "rmse_rad"]:
        assert ("position_push", "segment", metric) in keys
    for metric in ["tv_rate_Nm_s", "rms_rate_Nm_s", "hf_ratio", "dominant_hz", "saturation_ratio"]:
        assert ("position_push", "jitter", metric) in keys
    for metric in ["peak_deviation_rad", "recovery_time_s", "response_time_s", "recovered", "iae_rad_s"]:
        assert ("position_push", "disturbance", metric) in keys
    assert ("position_push", "energy", "effort_energy_N2m2s") in keys
    with (out / "paper_tables.csv").open() as f:
        table = list(csv.reader(f))
    assert table[0][:4] == ["table", "controller", "force applied at (s)", "response time (s)"]
    rows = {r[1]: r for r in table[1:]}
    assert list(rows) == ["effort", "position", "velocity", "AIC", "MRAC"]
    assert rows["position"][0] == "1" and rows["AIC"][0] == "2"
    assert rows["position"][2] == "0.8" and float(rows["position"][3]) > 0.1  # our push onset, response time
    assert rows["position"][4:6] == ["3.7 and 5.7", "0.1"]  # the paper's
    assert rows["velocity"][2] == rows["MRAC"][2] == "not in these results"
    assert (out / "runs.csv").read_text().count("\n") == 5
    assert "joint_position_controller" in (out / "controllers.csv").read_text()


def test_cli(results, tmp_path, capsys):
    small = tmp_path / "small"
    for run in ("position_nopush", "corrupt"):
        shutil.copytree(results / run, small / run)
    assert main([str(small)]) == 0
    captured = capsys.readouterr()
    assert "1 run(s) analysed" in captured.out and (small / "report" / "report.html").is_file()
    assert f"skipped {small / 'corrupt'}: missing /joint_states and /reference_trajectory" in captured.err
    assert "corrupt.mcap: file is truncated or damaged" in captured.err
    params = tmp_path / "params.yaml"
    params.write_text("metrics:\n  abs_band_rad: 0.5\n")
    assert main([str(small), "--out", str(tmp_path / "rep"), "--params", str(params)]) == 0
    data = json.loads((tmp_path / "rep" / "metrics.json").read_text())
    assert data["parameters"]["abs_band_rad"] == 0.5
    capsys.readouterr()
    params.write_text("metrics:\n  no_such: 1\n")
    assert main([str(small), "--params", str(params)]) == 2
    assert "params.yaml: metrics.no_such: unknown key" in capsys.readouterr().err
    empty = tmp_path / "empty"
    empty.mkdir()
    assert main([str(empty)]) == 2
    assert "no run bags found" in capsys.readouterr().err
    with pytest.raises(SystemExit) as exc:
        main(["--help"])
    assert exc.value.code == 0
    assert "RESULTS_DIR" in capsys.readouterr().out


def test_paper_comparison_verdicts_follow_the_numbers(tmp_path):
    """Jitter finding: 'position worst, effort smoothest, on every joint' agrees only when our torques say so."""
    from panda_bench_analysis.report import paper_comparison

    def suite_with(chatter: dict):
        root = tmp_path / "_".join(f"{k[6:9]}{v}" for k, v in chatter.items())
        for ctrl, amp in chatter.items():
            src = synthetic_run(n=1500, push=False)  # the chatter is judged after the start-up and the move's start
            wave = 5.0 * np.sin(np.linspace(0, 7.5, 1500)) + amp * (np.arange(1500) % 2)
            src["tau"] = np.repeat(wave[:, None], 7, axis=1)
            write_run_bag(root / ctrl, config=config_for(controller=ctrl), **src)
        return analyze_results(load_results(root), PARAMS)

    def jitter_row(suite):
        rows = paper_comparison(suite).rows
        return next(r for r in rows if r[0].startswith("Position and velocity PID jitter"))

    row = jitter_row(suite_with({"joint_effort_controller": 0.0, "joint_position_controller": 1.0,
                                 "joint_velocity_controller": 0.5}))
    assert row[2].startswith("reproduced (")
    assert "position worst ✓" in row[2] and "effort smoothest ✓" in row[2] and "every joint ✓" in row[2]
    assert "high-pass" in row[1] and "N·m" in row[1]  # the number behind the verdict
    row = jitter_row(suite_with({"joint_effort_controller": 2.0, "joint_position_controller": 0.1,
                                 "joint_velocity_controller": 0.5}))
    assert row[2].startswith("not reproduced") and "position worst ✗" in row[2] and "effort smoothest ✗" in row[2]
    verdicts = [r[2].split(" (")[0] for r in paper_comparison(suite_with({"aic": 0.0})).rows]
    assert set(verdicts) <= {"reproduced", "partly", "not reproduced", "not testable here"}


def test_summary_never_ranks_the_negative_control(tmp_path):
    """The open-loop negative control has the smoothest torque by construction (it never reads the sensors):
    the summary names it only in its own clause, never as the smoothest or fastest controller."""
    from panda_bench_analysis.tables import summary_sentences

    root = tmp_path / "runs"
    for ctrl, amp in {"joint_effort_controller.open_loop": 0.0, "joint_position_controller": 1.0,
                      "aic": 0.5}.items():
        src = synthetic_run(n=600, push=False)
        wave = 5.0 * np.sin(np.linspace(0, 3, 600)) + amp * (np.arange(600) % 2)
        src["tau"] = np.repeat(wave[:, None], 7, axis=1)
        write_run_bag(root / ctrl, config=config_for(controller=ctrl), **src)
    first, second, _ = summary_sentences(analyze_results(load_results(root), PARAMS))
    assert first.startswith("3 completed runs of 3 controllers") and "apart from the negative control" in first
    assert "as a negative control should fail" in first
    assert "smoothest with AIC" in second and "NEGATIVE CONTROL" not in second


# ---------------------------------------------------------------------------------- the page a reader sees
def test_report_opens_with_a_three_sentence_summary_and_linked_contents(report):
    out, page = report
    md = (out / "report.md").read_text()
    text = page.read_text()
    summary = re.search(r'<p class="summary">(.*?)</p>', text, re.S).group(1)
    sentences = [x for x in re.split(r"(?<=\.) (?=[A-Z0-9])", html_lib.unescape(summary)) if x]
    assert len(sentences) == 3, sentences
    # With the numbers: 3 completed runs of 2 controllers, moves reached, torque TV, pushes recovered.
    assert sentences[0].startswith("3 completed runs of 2 controllers") and "N·m/s" in sentences[1]
    assert re.search(r"Of 2 pushes, \d recovered|Of 2 pushes, \d were recovered", sentences[2])
    assert "2 run(s) did not complete" in sentences[2]
    assert text.index('class="summary"') < text.index('id="contents"') < text.index('id="1-runs"')
    # Every h2/h3 is in the contents, linked by its anchor, in Markdown (GitHub anchors) and HTML.
    anchors = re.findall(r'<h[23] id="([^"]+)"', text)
    links = re.findall(r'<nav id="toc">(.*?)</nav>', text, re.S)[0]
    assert sorted(re.findall(r'href="#([^"]+)"', links)) == sorted(a for a in anchors if a != "contents")
    assert "- [1. Runs](#1-runs)" in md and "- [7. Our results beside the paper](#7-our-results-beside-the-paper)" in md


def test_wide_tables_are_split_or_transposed_and_notation_is_rendered(report):
    from panda_bench_analysis.report import MAX_COLUMNS

    out, page = report
    md = (out / "report.md").read_text()
    text = page.read_text()
    header_rows = [ln for ln in md.splitlines() if ln.startswith("|---")]
    assert header_rows and max(ln.count("|") - 1 for ln in header_rows) <= MAX_COLUMNS
    # Section 3: one column per run, the metrics as rows.
    sec3 = md[md.index("## 3. Summary per controller"):md.index("## 4.")]
    assert "| task | robustness_short |" in sec3  # effort: its one run
    assert "| task | pick_place_short | pick_place_short | robustness_short |" in sec3  # position: three
    assert "| pushes recovered | — | — | 1/1 |" in sec3
    # Split tables repeat their key columns and say which part they are.
    assert "every push in detail (1/2)" in md and "every push in detail (2/2)" in md
    # Notation: no raw TeX-like subscripts; Unicode in Markdown, MathML in HTML.
    assert "τ_{" not in md and "τ_{" not in text
    assert "Σ\\|τₖ₊₁ − τₖ\\|" in md  # (| escaped in a Markdown table)
    assert "<math><msub><mi>τ</mi><mrow><mi>k</mi><mo>+</mo><mn>1</mn></mrow></msub></math>" in text
    assert "<math><msub><mi>q</mi><mtext>target</mtext></msub></math>" in text
    assert "abs_band_rad" in text  # parameter names stay as they are


def test_figures_mark_failed_runs_and_partial_values(report):
    out, _ = report
    figs = out / "figures"
    # svg.fonttype 'none' keeps text as text: what a reader sees is searchable.
    failed = (figs / "position_failed_positions.svg").read_text()
    assert "RUN FAILED at t = 1.000 s: simulation diverged" in failed and "failed" in (
        figs / "position_failed_efforts.svg").read_text()
    assert "RUN FAILED" not in (figs / "position_push_positions.svg").read_text()
    comparison = (figs / "comparison.svg").read_text()
    assert "rests on n of m moves/pushes" in comparison and "no value (not reached / failed)" in comparison
    motion = (figs / "position_push_motion.svg").read_text()
    assert "push 1: 40 N on panda_link7" in motion and "push starts" in motion
    # A 2.5 s signal at 1 kHz is drawn as a min-max band with its mean: the band is one raster image inside the
    # vector figure (a few hundred KB less per figure), the lines and every text stay vector.
    efforts = (figs / "position_push_efforts.svg").read_text()
    assert efforts.count("<image") >= 7 and "<path" in efforts and "applied τ (band: range)" in efforts


PROBE = """<script>
window.addEventListener("load", () => {
  const vw = document.documentElement.clientWidth;
  const tooWide = [];
  for (const el of document.querySelectorAll("table, figure, img, nav, p, ul, h1, h2, h3")) {
    const r = el.getBoundingClientRect();
    if (r.right > vw + 0.5 || r.left < -0.5 || el.scrollWidth > el.clientWidth + 1 && el.tagName !== "IMG") {
      const label = (el.querySelector("caption") || {}).textContent || el.getAttribute("alt") || el.textContent;
      tooWide.push(`${el.tagName} ${Math.round(r.width)}px ${String(label).slice(0, 80)}`);
    }
  }
  const links = [...document.querySelectorAll("nav#toc a[href^='#']")];
  const broken = links.map(a => a.getAttribute("href"))
                      .filter(h => !document.getElementById(decodeURIComponent(h.slice(1))));
  const imgs = [...document.images];
  const out = document.createElement("pre");
  out.id = "layout-probe";
  out.textContent = JSON.stringify({
    innerWidth: window.innerWidth, clientWidth: vw, scrollWidth: document.documentElement.scrollWidth,
    tables: document.querySelectorAll("table").length, images: imgs.length,
    unloaded: imgs.filter(i => !i.complete || i.naturalWidth === 0).length,
    tooWide, links: links.length, headings: document.querySelectorAll("h2[id], h3[id]").length, broken});
  document.body.appendChild(out);
});
</script>
"""
CHROMIUM_FLAGS = ["--headless", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
                  "--disable-background-networking", "--disable-component-update", "--disable-sync",
                  "--hide-scrollbars"]


def test_report_fits_a_1200px_window_in_chromium(report, tmp_path):
    """The real browser: no table or figure wider than a 1200 px viewport, no sideways scrolling, every contents
    link lands on its heading, every embedded figure decodes."""
    exe = next((shutil.which(n) for n in ("chromium", "chromium-browser") if shutil.which(n)), None)
    if exe is None:
        pytest.skip("did not run: no chromium on PATH (Debian package 'chromium'; .ci/run installs it)")
    out, page = report
    probe = tmp_path / "probe.html"
    probe.write_text(page.read_text().replace("</body>", PROBE + "</body>"))
    result = subprocess.run([exe, *CHROMIUM_FLAGS, f"--user-data-dir={tmp_path / 'profile'}", "--window-size=1200,900",
                             "--virtual-time-budget=30000", "--dump-dom", probe.as_uri()],
                            capture_output=True, text=True, timeout=240)
    found = re.search(r'<pre id="layout-probe">(.*?)</pre>', result.stdout, re.S)
    assert found, f"no layout result from Chromium (exit {result.returncode}): {result.stderr[-2000:]}"
    layout = json.loads(html_lib.unescape(found.group(1)))
    assert layout["innerWidth"] == 1200
    assert layout["tooWide"] == [], layout["tooWide"]
    assert layout["scrollWidth"] <= layout["clientWidth"]
    assert layout["images"] == len(list((out / "figures").glob("*.svg"))) and layout["unloaded"] == 0
    assert layout["tables"] >= 15
    assert layout["links"] == layout["headings"] - 1 >= 12 and layout["broken"] == []


def test_schedule_table_and_time_to_reach_after_the_reference(tmp_path):
    """Quintic: the lag is measured from the move's end; step: from the goal switch; the negative control is
    labelled; the gravity-free energy, HP jitter and 50/90 % recoveries are filled."""
    from panda_bench_analysis.tables import schedule_table

    move = (0.1, 0.3)
    for ctrl in ("joint_effort_controller", "joint_effort_controller.open_loop"):
        # 1.5 s: the chatter measures need steady samples after the start-up, the move's start and the push
        src = synthetic_run(n=1500, push=False, move=move)
        write_run_bag(tmp_path / f"{ctrl}-quintic", config=config_for(controller=ctrl), **src)
        step = synthetic_run(n=1500, push=False, move=move)
        step["trajectory"] = step_schedule([move[0]], [GOAL], q_start=READY_POSE)
        write_run_bag(tmp_path / f"{ctrl}-step", config=config_for(controller=ctrl), **step)
        pushed = synthetic_run(n=1500, push=True, move=move)
        write_run_bag(tmp_path / f"{ctrl}-push", config=config_for(controller=ctrl), **pushed)
    suite = analyze_results(load_results(tmp_path), PARAMS)
    for ra in suite.runs:
        moves = [s for s in ra.metrics["segments"] if s["kind"] == "move"]
        assert moves, ra.name
        for s in moves:
            a = s["all"]
            if ra.name.endswith("-step"):  # from the goal switch: the time to reach itself
                assert a["reference_arrival_s"] == pytest.approx(s["t_start"])
                assert a["time_to_reach_after_reference_s"] == a["time_to_reach_s"]
            else:  # from the quintic move's end
                assert a["reference_arrival_s"] == pytest.approx(move[0] + move[1], abs=1.5e-3)
                # (0 when already within the band as the reference arrives, never negative)
                assert a["time_to_reach_after_reference_s"] == pytest.approx(
                    max(0.0, a["time_to_reach_s"] - (a["reference_arrival_s"] - s["t_start"])), abs=1e-9)
        summary = ra.metrics["summary"]
        assert math.isfinite(summary["hp_rms_Nm"]) and math.isfinite(summary["gravity_free_energy_N2m2s"])
        if ra.name.endswith("-push"):
            d = ra.metrics["disturbances"][0]["all"]
            assert 0 < d["recovery_50_s"] < d["recovery_90_s"]
    table = schedule_table(suite)
    rows = {r[0]: r for r in table.rows}
    assert "effort open loop — NEGATIVE CONTROL (joint_effort_controller.open_loop)" in rows
    row = rows["effort (joint_effort_controller)"]
    assert row[1] == "1/1" and row[6] == "1/1"  # one quintic and one step move
    assert table.headers[2] == "quintic: lag after the move end (s)"
    assert table.headers[7] == "step: time to reach from the switch (s)"


def test_figure_workers_follow_the_cores_and_the_override(monkeypatch):
    from panda_bench_analysis.figures import figure_workers

    monkeypatch.delenv("PANDA_BENCH_FIGURE_WORKERS", raising=False)
    assert figure_workers(1) == 1 and 1 <= figure_workers(50) <= 8
    monkeypatch.setenv("PANDA_BENCH_FIGURE_WORKERS", "1")
    assert figure_workers(50) == 1
    monkeypatch.setenv("PANDA_BENCH_FIGURE_WORKERS", "3")
    assert figure_workers(2) == 2 and figure_workers(10) == 3
    monkeypatch.setenv("PANDA_BENCH_FIGURE_WORKERS", "two")
    with pytest.raises(ValueError, match="PANDA_BENCH_FIGURE_WORKERS: expected a whole number, got 'two'"):
        figure_workers(4)


def test_report_workers_fork_from_a_server_that_imported_the_analysis(tmp_path, monkeypatch):
    """A worker's first job finds the analysis and matplotlib imported (by the forkserver, once); the server
    starts early for a folder of bags, not for one bag or when the report works in its own process."""
    from panda_bench_analysis.analysis import report_pool
    from panda_bench_analysis.workers import PRELOAD, imported, start_forkserver

    monkeypatch.delenv("PANDA_BENCH_FIGURE_WORKERS", raising=False)
    bag = tmp_path / "one"
    bag.mkdir()
    (bag / "metadata.yaml").write_text("{}")
    assert not start_forkserver(bag) and not start_forkserver(tmp_path / "nothing")
    monkeypatch.setenv("PANDA_BENCH_FIGURE_WORKERS", "1")
    assert not start_forkserver(tmp_path)
    monkeypatch.setenv("PANDA_BENCH_FIGURE_WORKERS", "2")
    assert start_forkserver(tmp_path)
    pool = report_pool(2)
    try:
        assert pool.submit(imported).result(timeout=120) == list(PRELOAD)
    finally:
        pool.shutdown()


def test_the_report_pool_answers_in_order_cancels_what_waits_and_breaks_when_a_worker_dies():
    """The report's pool (forks of its server): results and a job's own exception come back on their futures;
    a job no worker has started can be cancelled; a worker killed on its job fails that job and every pending
    one with BrokenProcessPool naming the signal, and the pool refuses new jobs."""
    import os
    import signal
    from concurrent.futures.process import BrokenProcessPool

    from panda_bench_analysis.workers import JobPool

    pool = JobPool(2)
    try:
        pids = {pool.submit(os.getpid).result(timeout=120) for _ in range(6)}
        assert os.getpid() not in pids and 1 <= len(pids) <= 2
        assert list(pool.map(abs, [-3, 4, -5])) == [3, 4, 5]
        assert list(pool.map(pow, range(20), [2] * 20, chunksize=6)) == [k * k for k in range(20)]
        with pytest.raises(ValueError, match="invalid literal"):
            pool.submit(int, "x").result(timeout=60)
        sleeping = [pool.submit(time.sleep, 1.0) for _ in range(2)]
        deadline = time.monotonic() + 60
        while not all(f.running() for f in sleeping) and time.monotonic() < deadline:
            time.sleep(0.01)
        waiting = pool.submit(abs, -1)  # both workers are busy: it waits
        assert waiting.cancel() and not any(f.cancel() for f in sleeping)
        assert [f.result(timeout=60) for f in sleeping] == [None, None] and waiting.cancelled()
        running = pool.submit(time.sleep, 5.0)
        killed = pool.submit(signal.raise_signal, signal.SIGKILL)
        with pytest.raises(BrokenProcessPool, match=r"\(pid \d+\) was killed by SIGKILL while on a job"):
            killed.result(timeout=60)
        with pytest.raises(BrokenProcessPool, match="killed by SIGKILL"):
            running.result(timeout=1)
        with pytest.raises(BrokenProcessPool):
            pool.submit(abs, -3)
    finally:
        pool.shutdown()


def test_reference_kinematics_is_computed_once_for_equal_references(monkeypatch):
    """The end effector's reference path: the forward kinematics of the first run's reference, copied for a
    later run with the same reference positions (equal, not the same array), computed again for another."""
    from panda_bench_analysis import analysis
    from panda_bench_sim.contract.config import data_dir

    urdf = str(data_dir("urdf") / "panda.urdf")
    kin = analysis.run_kinematics(urdf)
    calls = []
    real = type(kin).positions_many
    monkeypatch.setattr(type(kin), "positions_many", lambda self, q, link: calls.append(len(q)) or real(self, q, link))
    monkeypatch.setattr(analysis, "_REFERENCE_FK", [])
    q_ref = np.tile(np.array(READY_POSE), (50, 1)) + np.linspace(0, 0.3, 50)[:, None]
    first = analysis.reference_positions(urdf, q_ref, "panda_link8")
    again = analysis.reference_positions(urdf, q_ref.copy(), "panda_link8")
    assert calls == [50] and again.tobytes() == real(kin, q_ref, "panda_link8").tobytes() and again is not first
    again[:] = 0.0  # a caller's copy: the next run's is untouched
    assert analysis.reference_positions(urdf, q_ref, "panda_link8").tobytes() == first.tobytes()
    other = analysis.reference_positions(urdf, q_ref + 1e-3, "panda_link8")
    assert calls == [50, 50] and not np.array_equal(other, first)


def test_the_driver_draws_the_figure_jobs_no_worker_has_started(monkeypatch):
    """Once its own figures are done the report's process draws, last first, the per-run figure jobs still
    waiting for a worker (a future it can cancel); the results keep the jobs' order."""
    from panda_bench_analysis import figures

    class Job:
        def __init__(self, started, value):
            self.started, self.value, self.cancelled = started, value, False

        def cancel(self):
            self.cancelled = not self.started
            return self.cancelled

        def result(self):
            assert not self.cancelled
            return self.value

    drawn_here = []
    monkeypatch.setattr(figures, "_run_figures", lambda job: drawn_here.append(job) or f"here {job}")
    pending = [Job(True, "worker 0"), Job(True, "worker 1"), Job(False, None), Job(False, None)]
    assert figures._steal(pending, ["a", "b", "c", "d"]) == ["worker 0", "worker 1", "here c", "here d"]
    assert drawn_here == ["d", "c"]


def test_report_html_embeds_figures_up_to_its_budget_and_links_the_rest(tmp_path):
    """report.html stays small for any study: figures are embedded while they fit the budget, then linked
    from figures/ beside the page (the files exist, the page says so); within the budget it is self-contained."""
    import re

    from panda_bench_analysis.report import Doc, Figure

    folder = tmp_path / "figures"
    folder.mkdir()
    doc = Doc()
    for k in range(4):
        svg = folder / f"f{k}.svg"
        svg.write_text(f"<svg xmlns='http://www.w3.org/2000/svg'>{'<g/>' * 500}<!-- {k} --></svg>")
        doc.fig(Figure(svg, f"figure {k}", (svg,)))
    size = (folder / "f0.svg").stat().st_size
    page = doc.to_html("t", tmp_path, embed_budget=2 * size)
    sources = re.findall(r'<img alt="[^"]*" src="([^"]*)"', page)
    assert [s.startswith("data:image/svg+xml;base64,") for s in sources] == [True, True, False, False]
    assert sources[2:] == ["figures/f2.svg", "figures/f3.svg"] and all((tmp_path / s).is_file() for s in sources[2:])
    assert "2 figures are linked from figures/" in page
    whole = doc.to_html("t", tmp_path)
    assert all(s.startswith("data:") for s in re.findall(r'src="([^"]*)"', whole)) and "linked from" not in whole
