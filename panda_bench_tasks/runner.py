"""One run with the engine its spec names: validate (ConfigError on bad input), then run in process or as
the node graph (plain or composed), watched in Foxglove when the spec asks (``--live``)."""
from __future__ import annotations

from panda_bench_sim.contract.bag_format import has_ground_truth

from .engine import run_inprocess
from .held_run import HeldRun
from .run_model import RunResult, RunSpec, prepare


def run_one(spec: RunSpec) -> RunResult:
    """Validate (ConfigError on bad input), then run with the chosen engine; ``spec.analyze``: then analyse
    the completed run here, from what the in-process engine held (no bag read) or from the graph's bag."""
    config = prepare(spec)
    held = HeldRun(spec.bag_path, config) if spec.analyze and spec.engine == "inprocess" else None
    live = None
    if spec.live_port is not None:
        from .live import LiveView  # lazy: the Foxglove view (and the analysis it draws on) only for --live

        live = LiveView(spec.live_port, truth=has_ground_truth(config), name=spec.run_name)
        live.announce()
    try:
        if spec.engine == "inprocess":
            result = run_inprocess(spec, config, live, held)
        else:
            from .graph import GraphRun  # lazy: a warm worker of in-process runs never loads the node graph

            result = GraphRun(spec, config, live).run()
    finally:
        if live is not None:
            live.close()
    result.scenario, result.seed, result.twin_of = spec.scenario, spec.seed, spec.twin_of or ""
    if spec.analyze and result.status == "completed":
        result.metrics = _metrics(result, held)
    return result


def _metrics(result: RunResult, held) -> dict:
    from panda_bench_analysis.analysis import result_metrics  # lazy: scipy loads only in workers that analyse
    from panda_bench_analysis.bag import load_bag  # lazy: with the analysis

    try:
        run = held.run_data() if held is not None else load_bag(result.bag)
        return result_metrics(run)
    except Exception as exc:  # an unanalysable run is the caller's to judge (the tuner: a failed run)
        return {"error": f"analysis failed: {type(exc).__name__}: {exc}"}
