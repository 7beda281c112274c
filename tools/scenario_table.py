#!/usr/bin/env python3
"""Per controller and task, jitter and accuracy of two results folders side by side (e.g. ideal vs realistic).

    .venv/bin/python tools/scenario_table.py results/ideal results/realistic

Columns, from the analysis of each folder (config/analysis.yaml parameters): the high-frequency share
of the applied torque (Σhp² / Στ² over the steady samples, worst joint), its total variation
rate (N·m/s, summed over joints) and the steady-state error (rad, worst joint and hold) measured on
the truth (``ground_truth/joint_states`` where the bag has it). Prints one Markdown table.
"""
from __future__ import annotations

import argparse
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from panda_bench_analysis.analysis import analyze_results, load_parameters  # noqa: E402
from panda_bench_analysis.bag import load_results  # noqa: E402


def _analyse(folder: Path):
    suite = analyze_results(load_results(folder), load_parameters())
    out = {}
    for ra in suite.runs:
        s = ra.metrics["summary"]
        out[ra.run.controller, ra.run.task] = (ra.run.scenario, ra.run.truth, ra.run.run_status, s)
    return out, suite.params


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("a", type=Path, help="first results folder (e.g. the ideal plant's)")
    parser.add_argument("b", type=Path, help="second results folder (e.g. the realistic plant's)")
    args = parser.parse_args(argv)
    a, params = _analyse(args.a)
    b, _ = _analyse(args.b)
    name_a = next(iter(a.values()))[0] if a else str(args.a)
    name_b = next(iter(b.values()))[0] if b else str(args.b)
    mp = params.metrics
    print(f"high-frequency ratio: applied-torque power above {mp.hf_cutoff_hz:g} Hz (Welch, {mp.welch_nperseg} "
          f"samples), worst joint; total variation: Σ|Δτ| per second, summed over joints; steady-state error: "
          f"mean |q_target − q| over the last {mp.steady_window_s:g} s of each segment, worst joint and segment, "
          f"on the truth")
    print()
    print(f"| controller | task | HF ratio {name_a} | HF ratio {name_b} | TV {name_a} (N·m/s) | TV {name_b} (N·m/s) | "
          f"SSE {name_a} (rad) | SSE {name_b} (rad) | truth in {name_b} |")
    print("|---|---|---|---|---|---|---|---|---|")
    for key in sorted(set(a) | set(b), key=lambda k: (k[1], list(a).index(k) if k in a else 99)):
        ca, cb = a.get(key), b.get(key)

        def cell(c, metric, fmt):
            if c is None:
                return "—"
            if c[2] != "completed":
                return c[2]
            return format(c[3][metric], fmt)

        print(f"| {key[0]} | {key[1]} | {cell(ca, 'hf_ratio', '.2e')} | {cell(cb, 'hf_ratio', '.2e')} | "
              f"{cell(ca, 'tv_rate_Nm_s', '.1f')} | {cell(cb, 'tv_rate_Nm_s', '.1f')} | "
              f"{cell(ca, 'steady_state_error_max_rad', '.2e')} | {cell(cb, 'steady_state_error_max_rad', '.2e')} | "
              f"{'yes' if cb is not None and cb[1] else 'no'} |")
    return 0


if __name__ == "__main__":
    sys.exit(main())
