"""The benchmark scripts of test/perf run end to end (tiny sizes; no timing is asserted)."""
import json
import sys
from pathlib import Path

import pytest

sys.path.insert(0, str(Path(__file__).resolve().parent / "perf"))


def test_make_perf_scripts_produce_every_figure(tmp_path):
    import run_perf

    out = tmp_path / "perf.json"
    figures = run_perf.main(["--quick", "--json", str(out)])
    written = json.loads(out.read_text())
    for key in ("machine", "a_ceiling", "b_engines", "c_suite", "d_recorder", "e_analysis", "f_inprocess_profile",
                "g_live", "h_realistic", "h_realistic_mujoco", "i_startup", "jk_pipeline"):
        assert key in figures and key in written
    assert figures["a_ceiling"]["us_per_step"]["bare_step_simulation"] > 0
    engines = figures["b_engines"]["per_engine"]
    assert set(engines) == {"inprocess", "inprocess_no_recording", "composed", "graph"}
    for rows in engines.values():
        for row in rows.values():
            assert row["status"] == "completed" and row["rtf"] > 0 and row["ceiling_rtf"] > 0
            assert row["ratio_to_ceiling"] == pytest.approx(row["rtf"] / row["ceiling_rtf"], rel=0.05, abs=0.002)
    from panda_bench_tasks.study import SUITE_STUDY, load_study

    tasks = len(load_study(SUITE_STUDY).tasks)  # --quick: one controller on each of the paper study's tasks
    for row in figures["c_suite"]["per_engine"].values():
        assert row["runs"] == tasks and row["failed"] == 0 and row["wall_s"] > 0
    assert figures["d_recorder"]["dropped"] == 0 and figures["d_recorder"]["stalled"] == ""
    assert figures["e_analysis"]["full_report_with_figures_s"] > 0
    for row in figures["f_inprocess_profile"].values():
        assert row["tick_us_recording"] > 0 and row["bare_step_us"] > 0
        assert row["ratio_to_ceiling_cpu"] == pytest.approx(row["bare_step_us"] / row["tick_us_recording"], rel=0.01)
        assert sum(row["us_per_tick"].values()) == pytest.approx(row["tick_us_recording"], rel=0.01)
    live = figures["g_live"]["median"]
    assert set(live) == {"plain", "small_blocks", "live_no_client", "live_one_client"}
    assert live["live_no_client"]["messages_sent"] >= 1  # the URDF; nothing else is built while nobody watches
    assert live["live_one_client"]["messages_received"] >= live["live_one_client"]["messages_sent"] > 50
    for physics in ("h_realistic", "h_realistic_mujoco"):  # each engine against its own ceiling
        assert figures[physics]["physics"] == ("mujoco" if physics.endswith("mujoco") else "pybullet")
        for row in figures[physics]["per_controller"].values():
            assert set(row) == {"general", "compiled"} and row["general"]["compiled_share"] == 0
            assert row["compiled"]["compiled_share"] > 0.9 and row["compiled"]["ratio_to_ceiling"] > 0
    start = figures["i_startup"]
    assert 0 < start["help_s"] and 0 < start["run_loop_s"] < start["run_total_s"]
    assert start["run_overhead_s"] == pytest.approx(start["run_total_s"] - start["run_loop_s"], abs=2e-3)
    study, tuning = figures["jk_pipeline"]["j_study"], figures["jk_pipeline"]["k_tuning"]
    assert study["runs"] == 4 and study["failed"] == 0  # --quick: two controllers × two scenarios
    assert study["wall_over_loops"] == pytest.approx(study["wall_s"] / study["sum_of_loops_s"], rel=0.1)  # rounded
    assert study["report"]["runs"] == 4 and study["report"]["report_html_mb"] > 0
    assert tuning["trial_runs"] >= 2 and tuning["validation_runs"] == 8 and tuning["sum_of_loops_s"] > 0
    assert tuning["wall_over_loops"] == pytest.approx(tuning["wall_trials_and_validation_s"]
                                                      / tuning["sum_of_loops_s"], rel=0.1)


def test_bench_report_measures_the_report_of_a_results_folder(tmp_path, capsys):
    """(j) on a folder made here: two short runs; wall, CPU, both peak RSS figures and the page's size."""
    import bench_report

    study = tmp_path / "s.yaml"
    study.write_text("controllers: [joint_position_controller, aic]\ntasks: [pick_and_place]\n")
    from test_study import cli

    made = cli("study", str(study), "--out", str(tmp_path / "out"), "--engine", "inprocess", "--jobs", "1",
               "--duration", "0.3", "--quiet", "--no-report")
    assert made.returncode == 0, made.stderr
    out = tmp_path / "row.json"
    row = bench_report.main(["--results", str(tmp_path / "out"), "--figures", "none", "--json", str(out)])
    assert json.loads(out.read_text()) == row
    assert row["runs"] == row["bags"] == 2 and row["per_run_figure_sets"] == 0
    assert row["wall_s"] > 0 and row["cpu_s"] > 0 and row["report_html_mb"] > 0
    assert row["peak_rss_mb_process_tree"] >= row["peak_rss_mb_largest_process"] * 0.5 > 0
    assert "(j) report of a study" in capsys.readouterr().out


def test_bench_laws_times_every_law_it_is_given(tmp_path, capsys):
    import bench_laws

    out = tmp_path / "laws.json"
    figures = bench_laws.main(["--calls", "60", "--repeat", "1", "--controllers", *bench_laws.LAWS,
                               "joint_position_controller", "--json", str(out)])
    assert json.loads(out.read_text()) == figures
    assert set(figures["laws"]) == {*bench_laws.LAWS, "joint_position_controller"}
    for row in figures["laws"].values():
        assert row["update_us"] > 0 and row["state_values_us"] > 0
    printed = capsys.readouterr().out
    assert all(name in printed for name in figures["laws"]) and "bare stepSimulation" in printed


def test_bench_model_times_the_model_based_laws_and_the_model(tmp_path, capsys):
    import bench_model

    out = tmp_path / "model.json"
    figures = bench_model.main(["--calls", "60", "--repeat", "1", "--json", str(out)])
    assert json.loads(out.read_text()) == figures
    assert set(figures["laws"]) == set(bench_model.CONTROLLERS)
    assert all(row["update_us"] > 0 for row in figures["laws"].values())
    assert all(us > 0 for us in figures["model"].values())  # the compiled call from a kernel included
    printed = capsys.readouterr().out
    assert all(name in printed for name in bench_model.CONTROLLERS) and "inverse_dynamics_in_kernel" in printed


def test_bench_realistic_compares_the_general_loop_and_the_compiled_tick(tmp_path, capsys):
    import bench_realistic

    out = tmp_path / "realistic.json"
    figures = bench_realistic.main(["--duration", "0.2", "--repeat", "1", "--controllers", "joint_position_controller",
                                    "--json", str(out)])
    assert json.loads(out.read_text()) == figures
    row = figures["per_controller"]["joint_position_controller"]
    assert row["general"]["compiled_share"] == 0 and row["compiled"]["compiled_share"] > 0.9
    assert all(row[p]["ratio_to_ceiling"] > 0 and row[p]["completed"] == 1 for p in ("general", "compiled"))
    assert "joint_position_controller" in capsys.readouterr().out
