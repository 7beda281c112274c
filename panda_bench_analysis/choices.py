"""The analysis's command-line choices, shared by ``panda-bench analyze`` and the commands that end in a report
(``suite``, ``study``). Importing this loads nothing heavy, so a bad value answers in one line before any
bag is read or run is started."""
from __future__ import annotations

from panda_bench_sim.contract.config import ConfigError

__all__ = ["FIGURE_RULES", "DEFAULT_FIGURES", "FIGURES_HELP", "parse_figures"]

#: ``--figures``: which runs get figures of their own (the aggregate figures are always drawn).
FIGURE_RULES = ("auto", "all", "pushed", "none")
DEFAULT_FIGURES = "auto"
FIGURES_HELP = ("which runs get figures of their own (the comparison and interval figures are always drawn): "
                "auto (default: every run when each controller ran each task once; in a study each controller on "
                "each task once, its first scenario at its lowest seed, and any scenario's lowest seed that did not "
                "complete), all, pushed (every run with a push), none, or N (at most N runs: auto's first, then "
                "further scenarios and seeds)")


def parse_figures(value) -> str | int:
    """``--figures`` as a rule name or a number of runs; :class:`ConfigError` (one line) for anything else."""
    text = str(value).strip().lower()
    if text in FIGURE_RULES:
        return text
    if text.isdigit():
        return int(text)
    raise ConfigError("--figures", repr(str(value)), "expected auto, all, pushed, none or a whole number of runs "
                                                     "N >= 0")
