#!/usr/bin/env python3
"""``claims_table.py RESULTS``: the paper's claims, part by part, as the report's table 7.1 judges them.

One line per claim part: the claim, the part, n, the estimate with its interval, the Holm-adjusted p
(with the smallest attainable one at this n), what the part says ("supported", "contradicted", "unclear",
"too few") and the claim's verdict (``panda_bench_analysis.study_stats.claims_rows``). E.g. after a study
with several seeds; analyse a subset of its seeds by copying (or hard-linking) those bags into a folder.
"""
from __future__ import annotations

import argparse
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))
from panda_bench_analysis.analysis import analyze_results, load_parameters  # noqa: E402
from panda_bench_analysis.bag import load_results  # noqa: E402
from panda_bench_analysis.study_stats import claims_rows  # noqa: E402


def _g(v) -> str:
    return f"{v:.3g}" if isinstance(v, float) else str(v)


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("results", type=Path, help="results folder")
    args = parser.parse_args(argv)
    rows = claims_rows(analyze_results(load_results(args.results), load_parameters()))
    if not rows:
        print("no claims to judge: every controller ran each task and scenario once (one seed)")
        return 0
    for r in rows:
        print(f"{r['claim']:18s} | {r['part'][:60]:60s} | n = {r['n']} {r['unit']} | {_g(r['estimate'])} "
              f"{r['interval']} [{_g(r['ci_low'])}, {_g(r['ci_high'])}] | Holm p {_g(r['p_holm'])} "
              f"(floor {_g(r['p_floor'])}) | {r['state']} | {r['claim_verdict']}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
