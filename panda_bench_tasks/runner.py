"""One run with the engine its spec names: validate (ConfigError on bad input), then run in process or as
the node graph (plain or composed), watched in Foxglove when the spec asks (``--live``)."""
from __future__ import annotations

from panda_bench_sim.contract.bag_format import has_ground_truth

from .engine import run_inprocess
from .run_model import RunResult, RunSpec, prepare


def run_one(spec: RunSpec) -> RunResult:
    """Validate (ConfigError on bad input), then run with the chosen engine."""
    config = prepare(spec)
    live = None
    if spec.live_port is not None:
        from .live import LiveView  # lazy: the Foxglove view (and the analysis it draws on) only for --live

        live = LiveView(spec.live_port, truth=has_ground_truth(config), name=spec.run_name)
        live.announce()
    try:
        if spec.engine == "inprocess":
            result = run_inprocess(spec, config, live)
        else:
            from .graph import GraphRun  # lazy: a warm worker of in-process runs never loads the node graph

            result = GraphRun(spec, config, live).run()
    finally:
        if live is not None:
            live.close()
    result.scenario, result.seed, result.twin_of = spec.scenario, spec.seed, spec.twin_of or ""
    return result
