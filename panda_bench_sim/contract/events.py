"""The ``events`` topic's payload: one JSON object per message, built and parsed in one place.

Every event carries ``t`` (sim time, seconds), ``stamp_ns`` (sim time, integer
nanoseconds; the recorder logs the message at this time), ``source`` and
``event``. Keys are sorted so the same event always serialises to the same bytes.
"""
from __future__ import annotations

import json

RUN_STARTED = "run_started"
RUN_FINISHED = "run_finished"
ERROR = "error"
SEGMENT_START = "segment_start"
DISTURBANCE_START = "disturbance_start"
DISTURBANCE_END = "disturbance_end"
TASK_FINISHED = "task_finished"
RECORDER_CLOSED = "recorder_closed"

# Fields of the sim's run_finished measured on the wall clock (they differ between any two runs of one
# configuration): the bag keeps them in its status (metadata), not in the events it records, so a graph
# run's events are the same however loaded the machine was.
WALL_CLOCK_FIELDS = ("answer_latency", "recorder_backlog")


def make_event(source: str, event: str, stamp_ns: int, **fields) -> str:
    payload = {"source": source, "event": event, "stamp_ns": int(stamp_ns), "t": stamp_ns * 1e-9}
    payload.update(fields)
    return json.dumps(payload, sort_keys=True, allow_nan=False, default=_jsonable)


def without_wall_clock(text: str) -> str:
    """``text`` (an event's JSON) without :data:`WALL_CLOCK_FIELDS`, in :func:`make_event`'s bytes; as it was
    when it has none."""
    if not any(f'"{name}"' in text for name in WALL_CLOCK_FIELDS):
        return text
    event = parse_event(text)
    if not {"source", "event", "stamp_ns"} <= set(event):
        return text
    fields = {k: v for k, v in event.items() if k not in WALL_CLOCK_FIELDS + ("source", "event", "stamp_ns", "t")}
    return make_event(event["source"], event["event"], event["stamp_ns"], **fields)


def parse_event(text: str) -> dict:
    """The event's dict; a payload that is not a JSON object yields an ``unparsed`` event."""
    try:
        data = json.loads(text)
    except ValueError:
        return {"event": "unparsed", "text": text}
    return data if isinstance(data, dict) else {"event": "unparsed", "text": text}


def _jsonable(value):
    if hasattr(value, "tolist"):
        return value.tolist()
    raise TypeError(f"not JSON serialisable: {type(value).__name__}")
