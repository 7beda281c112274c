"""The benchmark scripts of test/perf run end to end (tiny sizes; no timing is asserted)."""
import json
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent / "perf"))


def test_make_perf_scripts_produce_every_figure(tmp_path):
    import run_perf

    out = tmp_path / "perf.json"
    figures = run_perf.main(["--quick", "--json", str(out)])
    written = json.loads(out.read_text())
    for key in ("machine", "a_ceiling", "b_inprocess_rtf", "c_graph_rtf", "d_recorder", "e_analysis"):
        assert key in figures and key in written
    assert figures["a_ceiling"]["us_per_step"]["bare_step_simulation"] > 0
    for row in figures["b_inprocess_rtf"]["per_controller"].values():
        assert row["status"] == "completed" and row["recording"] > 0 and row["no_recording"] > 0
    assert all(r["status"] == "completed" for r in figures["c_graph_rtf"]["per_controller"].values())
    assert figures["d_recorder"]["dropped"] == 0
    assert figures["e_analysis"]["full_report_with_figures_s"] > 0
