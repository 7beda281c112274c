"""``panda-bench``: the command line on top of everything (argparse and the ``cmd_*`` functions only).

``panda-bench run`` validates the whole configuration before any process starts (exit 2 with one line
on bad input), then runs with the chosen engine (the real node graph by default: recorder, sim,
controller and task node as separate processes on a private ROS_DOMAIN_ID with localhost-only
discovery), shows progress, and exits 0 only if the run completed and the bag was closed.
``suite``, ``study`` and ``tune`` run many; ``analyze``, ``export`` and ``replay`` read bags.
"""
from __future__ import annotations

import argparse
import sys
from dataclasses import replace
from pathlib import Path

from panda_bench_analysis.choices import DEFAULT_FIGURES, FIGURES_HELP, parse_figures
from panda_bench_analysis.workers import start_forkserver
from panda_bench_sim.contract.config import ConfigError
from panda_bench_sim.contract.physics import PHYSICS

from .choices import DEFAULT_PORT, ENGINES, EXECUTORS, EXTERNAL

# Each command imports what it runs: --help and argument errors answer before ROS, PyBullet or numba load.
EXIT_CONFIG = 2


def _add_run_options(p: argparse.ArgumentParser, study: bool = False) -> None:
    if study:
        p.add_argument("--plant", default=None, help="plant preset name or YAML path (default: the study's)")
        p.add_argument("--scenario", default=None, help="run every run on this scenario instead of the study's: "
                       "a name (config/scenarios/<name>.yaml) or YAML path")
        p.add_argument("--seed", type=int, default=None, help="run every run with this seed instead of the study's")
    else:
        p.add_argument("--plant", default="gaz2019", help="plant preset name or YAML path (default: gaz2019)")
        p.add_argument("--scenario", default="ideal", help="scenario name (config/scenarios/<name>.yaml) or YAML "
                       "path: sensor noise, delay, mismatch, payload, pushes (default: ideal)")
        p.add_argument("--seed", type=int, default=0, help="seed of every random draw of the scenario (default: 0)")
    p.add_argument("--out", type=Path, default=Path("results"), required=study == "required",
                   help="results folder" + ("" if study == "required" else " (default: results)"))
    p.add_argument("--duration", type=float, default=None, help="stop after this many seconds of sim time "
                   "(default: the task's own length)")
    p.add_argument("--mode", choices=("lockstep", "free_run"), default="lockstep",
                   help="lockstep (deterministic, default) or free_run (wall clock, for latency studies)")
    p.add_argument("--lockstep-timeout", type=float, default=5.0,
                   help="wall-clock seconds the sim waits for a command before failing the run")
    p.add_argument("--engine", choices=ENGINES, default="graph",
                   help="graph: the real node graph, one process per node (default); composed: the same nodes in "
                   "one rclpy process on one executor (not a ros2 component container); inprocess: the same cores in "
                   "one loop, "
                   "no DDS")
    _add_physics_option(p)
    p.add_argument("--quiet", action="store_true", help="no progress output")
    p.add_argument("--no-twin", action="store_true", help="no undisturbed twin for a run with pushes (by default "
                   "each such run also runs once with its pushes off, the same seed otherwise, named <run>-twin, and "
                   "the analysis measures every push effect against it)")


def _add_physics_option(p: argparse.ArgumentParser) -> None:
    p.add_argument("--physics", choices=PHYSICS, default=None, help="physics engine of the plant: pybullet or "
                   "mujoco (default: the plant preset's, PyBullet); the same URDF, joint losses, clamps and scenario "
                   "on either (docs/design.md, Physics engines)")


def _add_study_options(p: argparse.ArgumentParser) -> None:
    p.add_argument("--jobs", type=int, default=None, help="runs at once (default: the number of cores; with ray: "
                   "the CPUs of the Ray instance it starts)")
    p.add_argument("--executor", choices=EXECUTORS, default="local",
                   help="local: worker processes on this machine (default); ray: a Ray cluster")
    p.add_argument("--address", default=None, help="Ray cluster address (ray start --head prints it); default: "
                   "start a Ray instance on this machine")
    p.add_argument("--no-report", action="store_true", help="skip the analysis report at the end")
    p.add_argument("--figures", default=DEFAULT_FIGURES, metavar="auto|all|pushed|none|N",
                   help="the report's " + FIGURES_HELP)


def cmd_run(args) -> int:
    from .run_model import RunSpec, prepare  # lazy: a fast --help
    from .runner import run_one  # lazy: a fast --help
    from .twins import twin_spec  # lazy: a fast --help

    if args.external_name and args.controller != EXTERNAL:
        raise ConfigError("--external-name", args.external_name, "only with --controller external")
    if args.live_port is not None and not args.live:
        raise ConfigError("--live-port", str(args.live_port), "only with --live")
    spec = RunSpec(args.controller, args.task, args.plant, args.out, args.name, args.duration, args.mode,
                   args.lockstep_timeout, args.gains_file, seed=args.seed, scenario=args.scenario, engine=args.engine,
                   quiet=args.quiet, clock_rate=args.clock_rate, external_name=args.external_name,
                   external_timeout=args.external_timeout, domain_id=args.domain_id,
                   live_port=(DEFAULT_PORT if args.live_port is None else args.live_port) if args.live else None,
                   pace=args.pace, physics=args.physics)
    prepare(spec)  # every input checked before anything is written
    # An external node answers one run; its twin would need the user to start it again.
    twin = None if args.no_twin or args.controller == EXTERNAL else twin_spec(spec)
    if twin is not None:
        prepare(twin)  # the twin's configuration (and its bag path) checked before either run starts
    results = [run_one(spec)]
    if twin is not None:
        results.append(run_one(replace(twin, live_port=None)))
    _print_results(results)
    return 0 if all(r.status == "completed" for r in results) else 1


def cmd_suite(args) -> int:
    """The paper's study (config/studies/paper.yaml), with --controllers/--tasks/--plant/--scenario/--seed
    narrowing or changing it."""
    from .study import SUITE_STUDY, load_study, override  # lazy: a fast --help

    parse_figures(args.figures)  # a bad value stops before any run
    study = override(load_study(SUITE_STUDY), controllers=args.controllers, tasks=args.tasks, plant=args.plant,
                     scenario=args.scenario, seed=args.seed, physics=args.physics)
    return _run_study(study, args)


def cmd_study(args) -> int:
    from .study import load_study, override  # lazy: a fast --help

    parse_figures(args.figures)  # a bad value stops before any run
    return _run_study(override(load_study(args.study), plant=args.plant, scenario=args.scenario, seed=args.seed,
                               physics=args.physics), args)


def _run_study(study, args) -> int:
    from panda_bench_analysis.report import analyze  # lazy: a fast --help

    from .study import run_study  # lazy: a fast --help

    outcome = run_study(study, args.out, jobs=args.jobs, executor=args.executor, address=args.address,
                        quiet=args.quiet, duration=args.duration, mode=args.mode,
                        lockstep_timeout=args.lockstep_timeout, engine=args.engine, twins=not args.no_twin,
                        physics=args.physics)
    _print_results(outcome.results)
    failed = sum(r.status != "completed" for r in outcome.results)
    print(f"study {study.name}: {len(outcome.results)} runs ({len(outcome.skipped)} complete before, {failed} failed), "
          f"wall time {outcome.wall_time_s:.1f} s with --executor {args.executor} --jobs {args.jobs or 'default'}; "
          f"summary: {args.out / 'summary.json'}")
    if not args.no_report:
        report = analyze(args.out, figures=args.figures)
        print(f"report: {report}")
    return 0 if outcome.ok else 1


def _print_results(results: list) -> None:
    for r in results:
        line = (f"{r.run}: {r.status}  sim {r.sim_time_s:.2f} s  wall {r.wall_time_s:.2f} s  "
                f"{r.rtf_running:.2f}x real time  bag {r.bag}")
        print(line + (f"  ({r.reason})" if r.reason else ""))


def cmd_tune(args) -> int:
    """Optuna over the controller's search space (panda_bench_tasks.tuning); all input checked first."""
    from .tuning import TuningError, prepare_tuning, tune  # lazy: a fast --help

    settings = prepare_tuning(args.controller, args.objective, args.trials, args.out, storage=args.storage,
                              study_name=args.study_name, sampler=args.sampler, seed=args.seed, jobs=args.jobs,
                              executor=args.executor, address=args.address, space=args.space, start=args.start,
                              pruning=not args.no_pruning, keep_bags=args.keep_bags, quiet=args.quiet,
                              physics=args.physics)
    try:
        r = tune(settings)
    except TuningError as exc:
        print(f"panda-bench tune: {exc}", file=sys.stderr)
        return 1
    c = r["validation"]["costs"]
    print(f"tune {r['study_name']}: {r['trials']['complete']} complete + {r['trials']['pruned']} pruned trials "
          f"of {r['budget']}, best trial {r['best_trial']}, wall time {r['wall_time_s_this_invocation']:.1f} s here")
    print("cost           training   held-out")
    print(f"start gains  {c['start_training']:10.5g} {c['start_held_out']:10.5g}   {r['start_file']}")
    print(f"tuned gains  {c['tuned_training']:10.5g} {c['tuned_held_out']:10.5g}   {r['gains_file']}")
    print(f"report: {r['report']}")
    return 0


def cmd_leaderboard(args) -> int:
    """Tune, evaluate on held-out runs, rank (panda_bench_tasks.leaderboard); resumable in --out."""
    from .leaderboard import run_leaderboard  # lazy: a fast --help
    from .tuning import TuningError  # lazy: as above

    if args.jobs is not None and args.jobs < 1:
        raise ConfigError("--jobs", str(args.jobs), "need at least 1")
    try:
        made = run_leaderboard(args.leaderboard, args.out, jobs=args.jobs, executor=args.executor,
                               address=args.address, storage=args.storage, quiet=args.quiet, until=args.until)
    except TuningError as exc:
        print(f"panda-bench leaderboard: {exc}", file=sys.stderr)
        return 1
    if "report" in made:
        print(f"leaderboard: {made['report']}")
    else:
        print(f"leaderboard: stopped after the {args.until} stage; the same command without --until continues "
              f"in {made['out']}")
    return 0


def cmd_analyze(args) -> int:
    parse_figures(args.figures)  # a bad value answers before the analysis loads
    start_forkserver(args.results)  # the workers' imports beside the report's own, below
    from panda_bench_analysis.report import main as report_main  # lazy: a fast --help

    return report_main([str(args.results)] + (["--out", str(args.out)] if args.out else [])
                       + (["--params", str(args.params)] if args.params else []) + ["--figures", args.figures])


def cmd_export(args) -> int:
    from panda_bench_analysis.export import main as export_bag_main  # lazy: a fast --help

    return export_bag_main([str(args.run), "--out", str(args.out), "--rate", repr(args.rate)])


def cmd_replay(args) -> int:
    from panda_bench_analysis.replay import replay  # lazy: a fast --help

    return replay(args.bag, rate=args.rate, loop=args.loop, domain_id=args.domain_id)


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="panda-bench",
                                     description="Panda controller benchmark on ROS 2 Jazzy + PyBullet")
    sub = parser.add_subparsers(dest="command", required=True)
    p = sub.add_parser("run", help="one run: controller × task on a plant, recorded to a bag")
    p.add_argument("--controller", required=True, help="a built-in (joint_position_controller, "
                   "joint_velocity_controller, joint_effort_controller, computed_torque_controller, "
                   "joint_impedance_controller, aic, mrac), NAME.VARIANT for a gain set "
                   "(joint_effort_controller.open_loop), an entry point of panda_bench.controllers, "
                   "package.module:ClassName, or 'external' for a node you start yourself")
    p.add_argument("--external-name", default=None, help="with --controller external: the name of your node, "
                   "which must answer each joint_states with one effort_command of the same stamp")
    p.add_argument("--external-timeout", type=float, default=60.0, help="with --controller external: "
                   "wall-clock seconds to wait for that node (default 60)")
    p.add_argument("--domain-id", type=int, default=None, help="ROS_DOMAIN_ID of the graph (default: a free "
                   "one; with --controller external, ROS_DOMAIN_ID of the environment if set)")
    p.add_argument("--task", required=True, help="task name (config/tasks/<name>.yaml) or YAML path")
    p.add_argument("--name", default=None, help="run (bag) name; default <controller>-<task>[-<plant>]")
    p.add_argument("--gains-file", default=None, help="ROS 2 parameter file with the controller's gains")
    p.add_argument("--clock-rate", type=float, default=100.0, help="rate of /clock in sim time, Hz (default 100; "
                   "0 = every physics step); every stamp carries sim time, so no node needs a faster clock")
    p.add_argument("--live", action="store_true", help="watch the run in Foxglove as it happens: serve a Foxglove "
                   "WebSocket connection (the URDF, /tf, joint states, torques, push arrows, events; "
                   "config/foxglove/panda_bench.json is its layout) for the run's length; the bag is unchanged")
    p.add_argument("--live-port", type=int, default=None, help="with --live: TCP port to serve on (default 8765; "
                   "0 = any free port, printed)")
    p.add_argument("--pace", type=float, default=0.0, help="hold a lockstep run to this multiple of real time, "
                   "e.g. 1 to watch it (default 0: as fast as it goes); changes no result")
    _add_run_options(p)
    p.set_defaults(func=cmd_run)
    p = sub.add_parser("suite", help="the paper's study (config/studies/paper.yaml): every controller on its "
                                      "tasks, one results folder, then the report")
    p.add_argument("--controllers", nargs="*", default=None, help="subset of controllers (default: the study's)")
    p.add_argument("--tasks", nargs="*", default=None, help="tasks (default: the study's)")
    _add_study_options(p)
    _add_run_options(p, study=True)
    p.set_defaults(func=cmd_suite)
    p = sub.add_parser("study", help="a study file: controllers × tasks × scenarios × seeds, resumable, on worker "
                                      "processes or a Ray cluster, then the report")
    p.add_argument("study", help="study name (config/studies/<name>.yaml) or YAML path")
    _add_study_options(p)
    _add_run_options(p, study="required")
    p.set_defaults(func=cmd_study)
    p = sub.add_parser("tune", help="Optuna over a controller's search space against an objective file; writes "
                                     "DIR/<controller>.tuned.yaml, validated on held-out seeds, and a report")
    p.add_argument("--controller", required=True, help="controller to tune (built-in or plugin)")
    p.add_argument("--objective", required=True, help="objective name (config/tuning/<name>.yaml) or YAML path")
    p.add_argument("--trials", type=int, required=True, help="the study's budget: total trials (a rerun or another "
                   "machine on the same storage runs only the missing ones)")
    p.add_argument("--out", type=Path, required=True, help="output folder (gain file, report, trial gain files)")
    p.add_argument("--storage", default=None, help="Optuna storage, any SQLAlchemy URL (default: "
                   "sqlite:///OUT/tune.db; e.g. postgresql://user:password@host/db for several machines)")
    p.add_argument("--study-name", default=None, help="study in the storage (default: <controller>-<objective>)")
    p.add_argument("--sampler", choices=("tpe", "cmaes", "random"), default="tpe", help="Optuna sampler (default tpe)")
    p.add_argument("--seed", type=int, default=0, help="sampler seed (default 0)")
    p.add_argument("--space", default=None, help="search-space file (default: config/tuning/<controller>.yaml, "
                   "else the controller class's TUNING)")
    p.add_argument("--start", default=None, help="gain file to start from and to take untuned values from "
                   "(default: the shipped gains)")
    p.add_argument("--no-pruning", action="store_true", help="run every trial on all its training runs")
    _add_physics_option(p)
    p.add_argument("--keep-bags", action="store_true", help="write every trial run's bag (default: none; each run "
                   "is analysed in the worker that ran it)")
    p.add_argument("--jobs", type=int, default=None, help="runs at once (default: the number of cores)")
    p.add_argument("--executor", choices=EXECUTORS, default="local", help="local worker processes (default) or ray")
    p.add_argument("--address", default=None, help="Ray cluster address (with --executor ray)")
    p.add_argument("--quiet", action="store_true", help="no progress output")
    p.set_defaults(func=cmd_tune)
    p = sub.add_parser("leaderboard", help="the fair comparison in one command: tune every controller with the "
                       "same budget, evaluate shipped and tuned gains on held-out runs, rank them with intervals; "
                       "resumable")
    p.add_argument("leaderboard", help="leaderboard name (config/leaderboards/<name>.yaml) or YAML path")
    p.add_argument("--out", type=Path, required=True, help="output folder (rerun the same command to continue)")
    p.add_argument("--jobs", type=int, default=None, help="runs at once (default: the number of cores; with ray: "
                   "the cluster's CPUs)")
    p.add_argument("--executor", choices=EXECUTORS, default="local", help="local worker processes (default) or ray")
    p.add_argument("--address", default=None, help="Ray cluster address (with --executor ray)")
    p.add_argument("--storage", default=None, help="Optuna storage of the tunings, any SQLAlchemy URL (default: "
                   "sqlite:///OUT/tuning/tune.db); machines sharing one continue each other's tunings")
    p.add_argument("--until", choices=("calibrate", "tune", "evaluate"), default=None,
                   help="stop after this stage (the same command without it continues)")
    p.add_argument("--quiet", action="store_true", help="no progress output")
    p.set_defaults(func=cmd_leaderboard)

    p = sub.add_parser("analyze", help="metrics, tables, figures and report of a results folder (or one bag)")
    p.add_argument("results", type=Path, help="results folder or bag directory")
    p.add_argument("--out", type=Path, default=None, help="where to write the report (default: RESULTS/report)")
    p.add_argument("--params", type=Path, default=None,
                   help="metric parameter file (default: config/analysis.yaml)")
    p.add_argument("--figures", default=DEFAULT_FIGURES, metavar="auto|all|pushed|none|N", help=FIGURES_HELP)
    p.set_defaults(func=cmd_analyze)
    p = sub.add_parser("replay", help="republish a bag's messages on their topics with /clock, like ros2 bag play")
    p.add_argument("bag", type=Path, help="bag directory (or .mcap file)")
    p.add_argument("--rate", type=float, default=1.0, help="playback rate (default 1.0)")
    p.add_argument("--loop", action="store_true", help="start again at the end")
    p.add_argument("--domain-id", type=int, default=None,
                   help="ROS_DOMAIN_ID to publish on (default: the environment's)")
    p.set_defaults(func=cmd_replay)
    p = sub.add_parser("export", help="copy a run bag with /tf, /robot_description and push markers for Foxglove/RViz")
    p.add_argument("run", type=Path, help="run bag directory")
    p.add_argument("--out", type=Path, required=True, help="folder for the exported bag (OUT/<run name>/)")
    p.add_argument("--rate", type=float, default=100.0, help="/tf rate in Hz (default 100)")
    p.set_defaults(func=cmd_export)
    return parser


def main(argv=None) -> int:
    args = build_parser().parse_args(argv)
    try:
        return args.func(args)
    except ConfigError as exc:
        print(f"panda-bench: {exc}", file=sys.stderr)
        return EXIT_CONFIG
    except KeyboardInterrupt:
        print("panda-bench: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
