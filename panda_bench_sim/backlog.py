"""Flow control between the sim and the recorder (docs/design.md, Topics: ``recorder_progress``).

The run's streams are reliable keep-all: no message may be lost. DDS keeps what a reader has not taken in the
writer's bounded history, and once that is full a publish waits briefly and then fails (``RCLError: cannot
publish data``), so a recorder starved of CPU used to crash the sim. Lockstep already makes the sim wait for
the controller; this makes it wait for the recorder too: the recorder says how far it has written
(``recorder_progress``, the stamp of the last tick it holds on every lockstep stream) and the sim holds the
next tick while it is more than :data:`WINDOW_TICKS` ahead of that. A run then slows to the recorder's pace,
and a recorder that makes no progress for the lockstep timeout ends the run with that reason. A free run
cannot wait: more than :data:`FREE_RUN_LIMIT_TICKS` behind ends it with the reason. No ROS imports here.
"""
from __future__ import annotations

# Ticks the sim may be ahead of the recorder's last report. Small against a keep-all writer's bounded history
# (thousands of samples; /clock sends one per physics step, several per tick with a short physics_step), large
# against ACK_EVERY_TICKS so the sim rarely stops for the report's round trip.
WINDOW_TICKS = 200
# The recorder reports after this many ticks written on every lockstep stream (and on its 20 Hz timer).
ACK_EVERY_TICKS = 25
# A free run (wall-clock ticks) cannot hold a tick back: this far behind it ends, well before a writer is full.
FREE_RUN_LIMIT_TICKS = 2000

# A hold this long (wall s) is reported once in the sim's log: the run is slowed by its recorder.
REPORT_HOLD_S = 1.0


class RecorderBacklog:
    """The sim's view of its recorder: the stamp it reported, whether to hold the next tick, and for how long.

    Flow control applies only once a recorder has reported (a run without one, or with a recorder that does
    not report, such as ``ros2 bag record``, runs as before). Wall times are passed in, so it is tested
    without a clock.
    """

    def __init__(self, period_ns: int, window_ticks: int = WINDOW_TICKS):
        if period_ns <= 0 or window_ticks < 1:
            raise ValueError(f"RecorderBacklog: period_ns {period_ns} and window_ticks {window_ticks} must be > 0")
        self.period_ns, self.window_ticks = int(period_ns), int(window_ticks)
        self.reset()

    def reset(self) -> None:
        """A new run: forget the recorder (its next report says where it stands)."""
        self.recorded_ns: int | None = None  # the last stamp the recorder holds on every lockstep stream
        self.progress_wall: float | None = None  # when that stamp last advanced
        self.held_since: float | None = None  # the current hold's start (None: not holding)
        self.holds = 0  # holds this run
        self.held_s = 0.0  # wall seconds held this run
        self.reported = False  # the current hold was reported in the log

    def progress(self, stamp_ns: int, wall: float) -> None:
        """The recorder's report: it holds every lockstep stream up to ``stamp_ns``."""
        stamp_ns = int(stamp_ns)
        if self.recorded_ns is None or stamp_ns > self.recorded_ns:
            self.recorded_ns = stamp_ns
            self.progress_wall = wall

    def behind_ticks(self, now_ns: int) -> int:
        """Ticks the sim at ``now_ns`` is ahead of the recorder (0 without a recorder)."""
        if self.recorded_ns is None:
            return 0
        return max(0, (int(now_ns) - self.recorded_ns) // self.period_ns)

    def must_hold(self, now_ns: int) -> bool:
        """Hold the tick at ``now_ns``: the recorder is more than the window behind."""
        return self.behind_ticks(now_ns) > self.window_ticks

    def hold(self, wall: float) -> None:
        if self.held_since is None:
            self.held_since, self.reported = wall, False
            self.holds += 1

    def release(self, wall: float) -> None:
        if self.held_since is not None:
            self.held_s += wall - self.held_since
            self.held_since = None

    @property
    def holding(self) -> bool:
        return self.held_since is not None

    def stalled_s(self, wall: float) -> float:
        """Wall seconds the current hold has gone without the recorder's progress (0 when not holding)."""
        if self.held_since is None:
            return 0.0
        return wall - max(self.held_since, self.progress_wall if self.progress_wall is not None else self.held_since)

    def stats(self, wall: float) -> dict:
        """Holds and wall seconds held this run (wall clock: kept out of the bag's events, see events.py)."""
        held = self.held_s + (wall - self.held_since if self.held_since is not None else 0.0)
        return {"holds": self.holds, "held_s": round(held, 3)}
