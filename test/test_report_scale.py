"""Reports that scale (issue 23, item 4): the results folder analysed on worker processes without holding every
run's arrays gives exactly the serial analysis's numbers, and ``--figures`` chooses (and the report states)
which runs get figures of their own."""
from __future__ import annotations

import json
import os
import re
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from test_bag import config_for, synthetic_run, write_run_bag

from panda_bench_analysis.analysis import analyze_folder, analyze_results, load_parameters
from panda_bench_analysis.bag import load_results
from panda_bench_analysis.choices import parse_figures
from panda_bench_analysis.report import analyze, build_report
from panda_bench_analysis.study_stats import figure_choice, planned_figure_runs
from panda_bench_sim.contract.config import ConfigError

REPO = Path(__file__).resolve().parent.parent
PARAMS = load_parameters()
SCENARIO = {"name": "realistic_pushes", "text": ""}


def _run(root: Path, name: str, controller: str, seed: int, push: bool, twin_of: str = "", failed: bool = False):
    src = synthetic_run(push=push)
    rng = np.random.default_rng(seed)  # each seed its own "noise"; a twin shares its run's
    src["q"] = src["q"] + rng.normal(0.0, 2e-4, src["q"].shape)
    if failed:
        src["status"] = dict(src["status"], status="failed", reason="simulation diverged at t = 0.799 s")
    cfg = config_for(controller=controller, task="synthetic", seed=seed, scenario=SCENARIO,
                     **({"twin_of": twin_of} if twin_of else {}))
    write_run_bag(root / name, config=cfg, **src)


@pytest.fixture(scope="module")
def folder(tmp_path_factory) -> Path:
    """Two controllers × three seeds with pushes, each with its twin; a pushed run whose baseline is an undisturbed
    run of another name; a failed run; a damaged bag; a summary naming a bag that is not there."""
    root = tmp_path_factory.mktemp("study")
    for ctrl in ("joint_position_controller", "aic"):
        for seed in range(3):
            name = f"{ctrl}-synthetic-s{seed}"
            _run(root, name, ctrl, seed, push=True)
            _run(root, f"{name}-twin", ctrl, seed, push=False, twin_of=name)
    _run(root, "lonely-push", "joint_position_controller", 7, push=True)
    _run(root, "lonely-nopush", "joint_position_controller", 7, push=False)
    _run(root, "aic-synthetic-s9", "aic", 9, push=True, failed=True)
    (root / "corrupt").mkdir()
    (root / "corrupt" / "corrupt.mcap").write_bytes(b"\x89MCAP0\r\n" + b"\xff" * 100)
    (root / "summary.json").write_text(json.dumps([{"run": "gone", "controller": "aic", "task": "synthetic",
                                                    "status": "completed", "reason": "", "bag": "gone"}]))
    return root


def _outputs(out: Path) -> dict[str, str]:
    """Every file of a report but the figures, the generation time taken out."""
    files = {p.name: p.read_text() for p in out.iterdir() if p.is_file()}
    for k in ("report.md", "report.html"):
        files[k] = re.sub(r"generated \d{4}-\d\d-\d\d \d\d:\d\d UTC", "generated —", files[k])
    return files


def test_parallel_lean_analysis_gives_exactly_the_serial_numbers(folder, tmp_path, monkeypatch):
    serial = analyze_results(load_results(folder), PARAMS)
    monkeypatch.setenv("PANDA_BENCH_FIGURE_WORKERS", "2")
    build_report(serial, tmp_path / "serial", figures=2)
    page = analyze(folder, tmp_path / "parallel", figures=2)  # two worker processes, runs without their arrays
    assert page == tmp_path / "parallel" / "report.html"
    a, b = _outputs(tmp_path / "serial"), _outputs(tmp_path / "parallel")
    assert set(a) == set(b) and {"statistics.json", "metrics.json", "metrics_long.csv", "runs.csv"} <= set(a)
    for name in a:
        assert a[name] == b[name], name
    stats = json.loads(a["statistics.json"])
    assert stats["repeated"] and stats["comparisons"]
    runs = {r["run"]: r for r in json.loads(a["metrics.json"])["runs"]}
    assert runs["aic-synthetic-s1"]["push_baseline"] == "aic-synthetic-s1-twin"
    assert runs["lonely-push"]["push_baseline"] == "lonely-nopush"  # found over the whole folder, not by name
    # The per-run figures of the reloaded runs are the serial ones, pixel for pixel.
    pngs = sorted(p.name for p in (tmp_path / "serial" / "figures").glob("*.png"))
    assert pngs == sorted(p.name for p in (tmp_path / "parallel" / "figures").glob("*.png"))
    assert any(p.endswith("_positions.png") for p in pngs)
    for p in pngs:
        assert ((tmp_path / "serial" / "figures" / p).read_bytes()
                == (tmp_path / "parallel" / "figures" / p).read_bytes()), p


def test_a_script_without_a_main_guard_writes_a_report_on_workers(folder, tmp_path):
    """A user's script calling analyze() at its top level (no ``if __name__ == "__main__"``): no report worker
    imports it again (multiprocessing's forkserver did, every worker ran the script's call again and died:
    BrokenProcessPool), so the script runs once and its report is the command's."""
    marker = tmp_path / "script_ran"
    script = tmp_path / "my_report.py"
    script.write_text(
        "from panda_bench_analysis.report import analyze\n"
        f"with open({str(marker)!r}, 'a') as f:\n    f.write('ran\\n')\n"
        f"print(analyze({str(folder)!r}, {str(tmp_path / 'script')!r}))\n")
    env = dict(os.environ, PYTHONPATH=str(REPO), PANDA_BENCH_FIGURE_WORKERS="2")
    done = subprocess.run([sys.executable, str(script)], cwd=tmp_path, env=env, capture_output=True, text=True,
                          timeout=600)
    assert done.returncode == 0, done.stdout + done.stderr
    assert done.stdout.strip().endswith("report.html") and marker.read_text() == "ran\n"
    cli = subprocess.run([sys.executable, "-m", "panda_bench_tasks.cli", "analyze", str(folder), "--out",
                          str(tmp_path / "cli")], cwd=tmp_path, env=env, capture_output=True, text=True, timeout=600)
    assert cli.returncode == 0, cli.stdout + cli.stderr
    assert _outputs(tmp_path / "script") == _outputs(tmp_path / "cli")


def test_the_lean_suite_holds_metrics_not_arrays(folder):
    suite = analyze_folder(folder, PARAMS)
    serial = analyze_results(load_results(folder), PARAMS)
    assert [ra.name for ra in suite.runs] == [ra.name for ra in serial.runs]
    assert suite.errors == serial.errors and suite.failed == serial.failed and suite.twins == serial.twins
    assert [s.path for s in suite.results.skipped] == [s.path for s in serial.results.skipped]
    for ra, full in zip(suite.runs, serial.runs):
        assert ra.run.lean and ra.run.q.size == ra.run.tau.size == ra.ee.size == ra.baseline_q.size == 0
        assert json.dumps(ra.metrics, default=str) == json.dumps(full.metrics, default=str)  # NaN as NaN
        assert ra.baseline_path == full.baseline_path
        np.testing.assert_array_equal(ra.run.stamp_ns, full.run.stamp_ns[[0, -1]])  # the ends only
        assert ra.run.duration == full.run.duration and ra.run.t[-1] == full.run.t[-1]
    assert all(r.lean for r in suite.results.runs)
    assert {id(r) for r in suite.results.runs} >= {id(ra.run) for ra in suite.runs}  # one copy of each run


def test_figures_choice_is_stated_per_rule(folder):
    suite = analyze_folder(folder, PARAMS)
    names = lambda rule: [ra.name for ra in figure_choice(suite, rule).runs]  # noqa: E731
    # auto in a study: each controller on each task once (lowest seed), and the lowest failed seed
    assert set(names("auto")) == {"joint_position_controller-synthetic-s0", "aic-synthetic-s0", "aic-synthetic-s9"}
    choice = figure_choice(suite, "auto")
    assert choice.why[id(next(ra for ra in suite.runs if ra.name == "aic-synthetic-s9"))].endswith(
        "that did not complete")
    assert names("all") == [ra.name for ra in suite.runs] and names("none") == []
    assert set(names("pushed")) == {ra.name for ra in suite.runs if ra.name != "lonely-nopush"}
    assert len(names(1)) == 1 and set(names(1)) <= set(names("auto"))
    four = names(4)
    assert len(four) == 4 and set(names("auto")) <= set(four)
    assert len(names(100)) == len(suite.runs)


def test_the_plan_from_summary_json_is_the_choice_after_the_analysis(folder):
    """The runs the report plans figures for before reading a bag (summary.json's rows) are the ones
    figure_choice picks after the analysis, for every rule but pushed (the summary knows no pushes)."""
    suite = analyze_folder(folder, PARAMS)
    rows = [{"run": ra.name, "controller": ra.run.controller, "task": ra.run.task, "status": ra.run.run_status,
             "scenario": ra.run.scenario, "seed": ra.run.seed, "twin_of": ""} for ra in reversed(suite.runs)]
    rows.append({"run": "aic-synthetic-s1-twin", "controller": "aic", "task": "synthetic", "status": "completed",
                 "scenario": "realistic_pushes", "seed": 1, "twin_of": "aic-synthetic-s1"})
    for rule in ("auto", "all", "none", 1, 4, 100):
        assert planned_figure_runs(rows, rule) == {ra.name for ra in figure_choice(suite, rule).runs}, rule
    assert planned_figure_runs(rows, "pushed") == set()


def test_a_planned_run_keeps_its_whole_analysis_for_its_figures(folder, tmp_path, monkeypatch):
    """The job of a planned run pickles its whole analysis (the serial one, array for array) and its figures
    are drawn from that, not from the bags again; a run analysed again against a baseline found elsewhere in
    the folder keeps none (its job's was against another baseline)."""
    from panda_bench_analysis import figures
    from panda_bench_analysis.analysis import saved_analysis

    suite = analyze_folder(folder, PARAMS, None, lambda rows: {"aic-synthetic-s0", "lonely-push"}, tmp_path)
    by_name = {ra.name: ra for ra in suite.runs}
    serial = {ra.name: ra for ra in analyze_results(load_results(folder), PARAMS).runs}
    assert by_name["lonely-push"].saved is None and by_name["aic-synthetic-s1"].saved is None
    kept = saved_analysis(by_name["aic-synthetic-s0"].saved)
    full = serial["aic-synthetic-s0"]
    assert json.dumps(kept.metrics, default=str) == json.dumps(full.metrics, default=str)
    for a, b in ((kept.run.q, full.run.q), (kept.ee, full.ee), (kept.baseline_q, full.baseline_q)):
        assert a.size and a.tobytes() == b.tobytes()
    monkeypatch.setattr(figures, "reanalyze", lambda *a: pytest.fail("analysed again"))
    mp = PARAMS.metrics
    out = figures._run_figures((by_name["aic-synthetic-s0"].saved, tmp_path / "s0", PARAMS.figure_dpi,
                                mp.recovery_band_rad, mp.ee_band_m, "", figures.RUN_FIGURES))
    assert out["positions"][0].is_file() and out["disturbances"]


def test_report_says_which_runs_have_figures_and_why(folder, tmp_path):
    analyze(folder, tmp_path / "rep")  # the default: auto
    md = (tmp_path / "rep" / "report.md").read_text()
    section = md[md.index("## 6. Figures per run"):md.index("## 7.")]
    assert "3 of 9 runs have figures of their own: each controller on each task once" in section
    assert "| aic-synthetic-s9 | lowest seed of its controller, task and scenario that did not complete |" in section
    drawn = {p.name.rsplit("_", 1)[0] for p in (tmp_path / "rep" / "figures").glob("*_positions.png")}
    assert drawn == {"joint_position_controller-synthetic-s0", "aic-synthetic-s0", "aic-synthetic-s9"}
    analyze(folder, tmp_path / "none", figures="none")
    assert not list((tmp_path / "none" / "figures").glob("*_positions.*"))
    md = (tmp_path / "none" / "report.md").read_text()
    assert "0 of 9 runs have figures of their own: none (--figures none)" in md


@pytest.mark.parametrize("value, expected", [("auto", "auto"), ("ALL", "all"), ("pushed", "pushed"),
                                             ("none", "none"), ("12", 12), (0, 0)])
def test_figures_values(value, expected):
    assert parse_figures(value) == expected


@pytest.mark.parametrize("command", [["analyze", "RESULTS"], ["study", "robustness_mc", "--out", "OUT"],
                                     ["suite", "--out", "OUT"]])
def test_a_bad_figures_value_is_one_line_before_anything_runs(command, tmp_path):
    with pytest.raises(ConfigError, match=r"^--figures: 'banana': expected auto, all, pushed, none or a whole "):
        parse_figures("banana")
    argv = [str(tmp_path / "x") if a in ("RESULTS", "OUT") else a for a in command] + ["--figures", "banana"]
    done = subprocess.run([sys.executable, "-m", "panda_bench_tasks.cli", *argv], cwd=REPO, capture_output=True,
                          text=True, timeout=120, env={"PYTHONPATH": str(REPO), "PATH": "/usr/bin:/bin"})
    assert done.returncode == 2 and done.stdout == ""
    assert done.stderr.splitlines() == ["panda-bench: --figures: 'banana': expected auto, all, pushed, none or a "
                                        "whole number of runs N >= 0"]
    assert not (tmp_path / "x").exists()


def test_a_saved_runs_figures_are_a_job_each_the_longest_first(folder, tmp_path):
    """The per-run figures of a run whose analysis was saved are one job per figure (so a pool's processes share
    them evenly), every run's push responses first; a run that would be analysed again from its bags draws its
    four in one job (one analysis, not four)."""
    from panda_bench_analysis import figures

    suite = analyze_folder(folder, PARAMS, None, lambda rows: {"aic-synthetic-s0", "aic-synthetic-s1"}, tmp_path)
    by_name = {ra.name: ra for ra in suite.runs}
    runs = [by_name["aic-synthetic-s0"], by_name["aic-synthetic-s2"], by_name["aic-synthetic-s1"]]
    jobs, whose = figures._figure_jobs(suite, runs, tmp_path / "figures")
    assert [(runs[i].name, job[-1]) for i, job in zip(whose, jobs)] == [
        ("aic-synthetic-s0", ("disturbances",)), ("aic-synthetic-s2", figures.RUN_FIGURES),
        ("aic-synthetic-s1", ("disturbances",)), ("aic-synthetic-s0", ("positions",)),
        ("aic-synthetic-s1", ("positions",)), ("aic-synthetic-s0", ("efforts",)),
        ("aic-synthetic-s1", ("efforts",)), ("aic-synthetic-s0", ("motion",)), ("aic-synthetic-s1", ("motion",))]
    assert all(isinstance(job[0], Path) for i, job in zip(whose, jobs) if i != 1)
    assert jobs[1][0] == (by_name["aic-synthetic-s2"].run.path, by_name["aic-synthetic-s2"].baseline_path, PARAMS)
