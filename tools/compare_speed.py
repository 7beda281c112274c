"""A source tree's speed, for comparing two commits: ``python tools/compare_speed.py TREE OUT``.

Runs aic on pick_and_place (28 s) in-process five times with TREE's code and prints the best CPU time per
tick of the engine loop (the bag's block writes included) and the best CPU time of ``load_bag`` on the
result. Run it on a worktree of the old commit and on this one, alternately, on an idle machine.
"""
import shutil
import sys
import time
from pathlib import Path

tree = sys.argv[1]
sys.path.insert(0, tree)
out = Path(sys.argv[2])
shutil.rmtree(out, ignore_errors=True)
try:
    from panda_bench_tasks.run_model import RunSpec
    from panda_bench_tasks.runner import run_one
except ImportError:  # a tree from before the run model had its own module
    from panda_bench_tasks.launcher import RunSpec, run_one
from panda_bench_analysis.bag import load_bag  # noqa: E402

best_cpu = best_read = 1e9
for k in range(5):
    r = run_one(RunSpec("aic", "pick_and_place", out=out / f"r{k}", engine="inprocess", quiet=True))
    best_cpu = min(best_cpu, r.run_cpu_s)
    t0 = time.process_time()
    load_bag(r.bag)
    best_read = min(best_read, time.process_time() - t0)
ticks = r.sim_time_s * 1000
print(f"{tree}: in-process loop {best_cpu / ticks * 1e6:.2f} µs CPU/tick ({ticks:.0f} ticks), "
      f"load_bag {best_read:.3f} s CPU (best of 5)")
