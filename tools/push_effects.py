#!/usr/bin/env python3
"""``push_effects.py RESULTS``: what the pushes did, per controller, against each run's baseline.

For every controller of a results folder: the runs with pushes, the baseline their push metrics were
measured against (the undisturbed twin, ``<run>-twin``, or the reference where a run has none), the
per-run largest push peak deviation (rad, joints) as a mean over the runs with its Student-t 95 %
interval and its maximum, and the pushes recovered. E.g. after ``panda-bench study robustness_mc``.
"""
from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))
from panda_bench_analysis.analysis import analyze_results, load_parameters  # noqa: E402
from panda_bench_analysis.bag import load_results  # noqa: E402
from panda_bench_analysis.stats import t_interval  # noqa: E402


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("results", type=Path, help="results folder")
    args = parser.parse_args(argv)
    suite = analyze_results(load_results(args.results), load_parameters())
    print(f"{args.results}: {len(suite.runs)} runs, {len(suite.twins)} twins")
    print(f"{'controller':28s} {'runs':>4s} {'baseline':>9s}  peak deviation per run, mean [t 95 %] (max) rad"
          f"   pushes recovered")
    for controller, ras in suite.by_controller().items():
        pushed = [ra for ra in ras if ra.metrics["disturbances"]]
        if not pushed:
            continue
        peaks = np.array([ra.metrics["summary"]["peak_deviation_max_rad"] for ra in pushed], dtype=float)
        twins = sum(ra.metrics["push_baseline"] != "reference" for ra in pushed)
        baseline = "twin" if twins == len(pushed) else "reference" if twins == 0 else f"twin {twins}"
        lo, hi = t_interval(peaks) if peaks.size > 1 else (np.nan, np.nan)
        recovered = sum(ra.metrics["summary"]["pushes_recovered"] for ra in pushed)
        pushes = sum(ra.metrics["summary"]["pushes"] for ra in pushed)
        print(f"{controller:28s} {len(pushed):4d} {baseline:>9s}  {np.nanmean(peaks):.3f} [{lo:.3f}, {hi:.3f}] "
              f"({np.nanmax(peaks):.3f})   {recovered}/{pushes}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
