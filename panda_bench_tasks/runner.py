"""One run with the engine its spec names: validate (ConfigError on bad input), then run in process or as
the node graph (plain or composed)."""
from __future__ import annotations

from .engine import run_inprocess
from .graph import GraphRun
from .run_model import RunResult, RunSpec, prepare


def run_one(spec: RunSpec) -> RunResult:
    """Validate (ConfigError on bad input), then run with the chosen engine."""
    config = prepare(spec)
    if spec.engine == "inprocess":
        result = run_inprocess(spec, config)
    else:
        result = GraphRun(spec, config).run()
    result.scenario, result.seed = spec.scenario, spec.seed
    return result
