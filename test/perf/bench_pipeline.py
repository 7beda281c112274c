#!/usr/bin/env python3
"""Studies and tuning against the simulation they run (#23): wall time over the sum of the runs' engine loops.

(j) A 14-run study: the seven built-in controllers × ``pick_and_place`` × {ideal, realistic}, ``--jobs 1``,
    in process, with bags (``run_study``, as ``panda-bench study --no-report``). Its wall time (from the
    start of ``run_study``: the checks, the warm worker's start, every run, the summaries) against the sum
    of its runs' engine loops, and the sim time it delivers end to end against the bare-step ceiling
    measured right before; then its report (``panda-bench analyze`` in a fresh process): wall, peak RSS
    and report.html's size.
(k) A 10-trial tuning of ``joint_position_controller`` on ``fair`` (``panda-bench tune``, default ``--jobs``,
    in process): its wall time (trials and validation) against the sum of every run's loop (each run's
    ``loop_s``, kept with its cost in the study's storage and the validation record).

Before measuring, every controller's compiled ticks are loaded once (a short warm-up study), so a source
change's one-off compilation is not counted. Ratios hold across machines; the absolute seconds do not.

Usage: ``python test/perf/bench_pipeline.py [--quick] [--json PATH]``. No assertions.
"""
from __future__ import annotations

import argparse
import json
import os
import sqlite3
import sys
import tempfile
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[2]
for p in (str(REPO), str(REPO / "test" / "perf")):
    if p not in sys.path:
        sys.path.insert(0, p)

import bench_physics  # noqa: E402
import bench_report  # noqa: E402
import bench_startup  # noqa: E402

STUDY = ("description: every controller, pick and place, ideal and realistic (make perf (j))\n"
         "controllers: all\ntasks: [pick_and_place]\nscenarios: [ideal, realistic]\nseeds: 1\n")


def _ceiling_rtf() -> float:
    us = bench_physics.bench_bare(bench_physics.load_preset("gaz2019"), 3000, 0.001, time.perf_counter_ns)
    return 1e3 / us


def study_figures(work: Path, duration: float | None, quick: bool = False) -> dict:
    from panda_bench_tasks.study import load_study, run_study

    path = work / "study14.yaml"
    # --quick: two controllers, so that the check stays cheap (its figures mean nothing)
    path.write_text(STUDY.replace("controllers: all", "controllers: [aic, joint_position_controller]") if quick
                    else STUDY)
    study = load_study(path)
    warm = run_study(study, work / "warm", jobs=1, quiet=True, engine="inprocess", duration=0.05)  # ticks loaded
    if not warm.ok:
        return {"error": "warm-up study failed"}
    ceiling = _ceiling_rtf()
    outcome = run_study(study, work / "study14", jobs=1, quiet=True, engine="inprocess", duration=duration)
    loops = sum(r.run_wall_s for r in outcome.results)
    sim = sum(r.sim_time_s for r in outcome.results)
    return {"runs": len(outcome.results), "failed": sum(r.status != "completed" for r in outcome.results),
            "sim_s": round(sim, 2), "wall_s": round(outcome.wall_time_s, 2), "sum_of_loops_s": round(loops, 2),
            "wall_over_loops": round(outcome.wall_time_s / loops, 3), "ceiling_rtf": round(ceiling, 1),
            "delivered_rtf": round(sim / outcome.wall_time_s, 2),
            "delivered_over_ceiling": round(sim / outcome.wall_time_s / ceiling, 3),
            "loops_over_ceiling": round(sim / loops / ceiling, 3),
            "report": bench_report.measure(results=work / "study14", work=work / "report")}


def tuning_figures(work: Path, trials: int, duration: float | None) -> dict:
    out = work / "tune"
    args = ["tune", "--controller", "joint_position_controller", "--objective", "fair", "--trials", str(trials),
            "--out", str(out), "--quiet"]
    if duration is not None:  # --quick: a shorter objective (the same task and seeds)
        objective = work / "fair_quick.yaml"
        objective.write_text((REPO / "config" / "tuning" / "fair.yaml").read_text() + f"duration: {duration}\n")
        args[args.index("fair")] = str(objective)
    try:
        command_wall, _ = bench_startup.command(args, timeout=3600)
    except RuntimeError as exc:
        return {"error": str(exc)}
    record = json.loads((out / "joint_position_controller.tuning.json").read_text())
    trial_loops, trial_runs = 0.0, 0
    with sqlite3.connect(out / "tune.db") as db:
        for (value,) in db.execute("SELECT value_json FROM trial_user_attributes WHERE key = 'runs'"):
            for run in json.loads(value):
                trial_loops += run["loop_s"]
                trial_runs += 1
    validation = record["validation"]
    val_loops = sum(r["loop_s"] for r in validation["runs"])
    wall = record["wall_time_s_this_invocation"] + validation["wall_time_s"]
    return {"trials": record["trials"], "trial_runs": trial_runs, "validation_runs": len(validation["runs"]),
            "jobs": os.cpu_count(), "wall_trials_and_validation_s": round(wall, 2),
            "sum_of_loops_s": round(trial_loops + val_loops, 2),
            "wall_over_loops": round(wall / (trial_loops + val_loops), 3),
            "command_wall_s": round(command_wall, 2)}


def measure(quick: bool = False) -> dict:
    with tempfile.TemporaryDirectory(prefix="panda_bench_pipeline_") as tmp:
        work = Path(tmp)
        return {"j_study": study_figures(work, 0.3 if quick else None, quick),
                "k_tuning": tuning_figures(work, 2 if quick else 10, 0.5 if quick else None)}


def print_figures(f: dict) -> None:
    s = f["j_study"]
    print("\n(j) study of the controllers × pick_and_place × {ideal, realistic} (14 runs; --quick: 4), --jobs 1, in "
          "process, bags")
    if "error" in s:
        print(f"  {s['error']}")
    else:
        print(f"  {s['runs']} runs ({s['failed']} failed), {s['sim_s']} s sim: wall {s['wall_s']} s, sum of engine "
              f"loops {s['sum_of_loops_s']} s -> wall / loops {s['wall_over_loops']}")
        print(f"  delivered {s['delivered_rtf']}x real time = {s['delivered_over_ceiling']} of the bare-step ceiling "
              f"({s['ceiling_rtf']}x); the loops alone {s['loops_over_ceiling']}")
        bench_report.print_figures(s["report"], "   ")
    k = f["k_tuning"]
    print("\n(k) tuning of joint_position_controller on fair (default --jobs, in process)")
    if "error" in k:
        print(f"  {k['error']}")
    else:
        trials = ", ".join(f"{n} {state}" for state, n in k["trials"].items() if n)
        print(f"  trials: {trials}; {k['trial_runs']} trial runs + {k['validation_runs']} validation runs on "
              f"{k['jobs']} cores: wall {k['wall_trials_and_validation_s']} s, sum of loops {k['sum_of_loops_s']} s "
              f"-> wall / loops {k['wall_over_loops']} (whole command {k['command_wall_s']} s)")


def main(argv=None) -> dict:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="tiny sizes: check that the benchmark runs")
    parser.add_argument("--json", metavar="PATH", help="also write the figures here")
    args = parser.parse_args(argv)
    figures = {"machine": bench_physics.machine_facts(), **measure(args.quick)}
    print_figures(figures)
    if args.json:
        Path(args.json).write_text(json.dumps(figures, indent=1, default=str))
    return figures


if __name__ == "__main__":
    main()
