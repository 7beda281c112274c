"""Holding a run to a multiple of real time (``--pace``, sim_node's ``pace``), for a viewer to follow.

Lockstep runs as fast as the machine allows; a person watching wants the arm at the speed of the real one.
The pacer sleeps whenever the sim is ahead of ``pace`` × the wall time since the run started, and never
changes what is computed: a paced run's bag is the unpaced run's.
"""
from __future__ import annotations

import math
import time

# Sleep only once this far ahead: at 1 kHz, one sleep every few ticks instead of one per tick.
MIN_SLEEP_S = 0.002


def check_pace(pace, where: str) -> float:
    """``pace`` as a float: a finite number >= 0 (0 = as fast as possible); ValueError naming ``where`` otherwise."""
    if isinstance(pace, bool) or not isinstance(pace, (int, float)) or not math.isfinite(pace) or pace < 0:
        raise ValueError(f"{where}: pace must be a finite number >= 0 (1 = real time, 0 = unpaced), got {pace!r}")
    return float(pace)


class Pacer:
    """``wait(sim_ns)`` returns once the wall clock has reached sim time ``sim_ns`` / ``pace`` since
    :meth:`start`; with pace 0 it returns at once."""

    def __init__(self, pace: float = 0.0):
        self.pace = check_pace(pace, "Pacer")
        self._t0: float | None = None
        self.slept_s = 0.0

    def start(self, sim_ns: int = 0) -> None:
        """The run (re)starts at sim time ``sim_ns`` now."""
        if self.pace > 0:
            self._t0 = time.monotonic() - sim_ns * 1e-9 / self.pace

    def wait(self, sim_ns: int) -> None:
        if self.pace <= 0:
            return
        if self._t0 is None:
            self.start(sim_ns)
            return
        ahead = self._t0 + sim_ns * 1e-9 / self.pace - time.monotonic()
        if ahead > MIN_SLEEP_S:
            time.sleep(ahead)
            self.slept_s += ahead
