#!/usr/bin/env python3
"""``admissibility_table.py RESULTS [RESULTS ...]``: would a real Panda accept each run? One table.

For every run bag under each results folder: the verdict of ``panda_bench_analysis.admissibility``
(config/robot/panda_limits.yaml, the limits torque control enforces) and the first violation of every limit,
the motion-generator ones (acceleration, jerk) included as "reported", and on the node graph each answer's
wall-clock latency against the 1 ms slot (reported). E.g. after
``panda-bench suite --scenario realistic --out R --engine inprocess``.
"""
from __future__ import annotations

import argparse
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))
from panda_bench_analysis.admissibility import UNITS, load_limits  # noqa: E402
from panda_bench_analysis.analysis import analyze_run, load_parameters  # noqa: E402
from panda_bench_analysis.bag import find_bags, load_bag  # noqa: E402


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("results", nargs="+", type=Path, help="results folders (or run bags)")
    args = parser.parse_args(argv)
    params, limits = load_parameters(), load_limits()
    print(f"{'run':48s} {'status':10s} verdict; first violation per limit (time s)")
    for folder in args.results:
        for bag in find_bags(folder):
            run = load_bag(bag)
            adm = analyze_run(run, params).metrics["admissibility"]
            verdict = "admissible" if adm["admissible"] else f"NOT admissible: {adm['first_violation']}"
            print(f"{run.name:48s} {run.run_status:10s} {verdict}")
            lat = adm["answer_latency"]
            if lat:
                print(f"{'':60s} answer latency: p50 {lat['p50_us']:.0f} µs, p99 {lat['p99_us']:.0f} µs, max "
                      f"{lat['max_us']:.0f} µs over {lat['answers']} answers; {lat['misses']} later than the "
                      f"{lat['slot_us']:.0f} µs slot (longest run {lat['longest_miss_run']}) (reported)")
            for name, v in adm["violations"].items():
                if v is not None:
                    counted = "" if limits[name].in_torque_control else " (reported: binds motion generators)"
                    print(f"{'':60s} {name}: {v['where']} {v['value']:.4g} {UNITS[name]} (limit {v['bound']:g}) "
                          f"at {v['t']:.3f}{counted}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
