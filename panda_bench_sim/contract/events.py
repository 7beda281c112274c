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


def make_event(source: str, event: str, stamp_ns: int, **fields) -> str:
    payload = {"source": source, "event": event, "stamp_ns": int(stamp_ns), "t": stamp_ns * 1e-9}
    payload.update(fields)
    return json.dumps(payload, sort_keys=True, allow_nan=False, default=_jsonable)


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
