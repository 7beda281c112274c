"""What every table of the report shares: the :class:`Table` type, number formatting, the report's
controller labels, strict JSON, and the paper's Tables 1 and 2 the report compares to."""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from .analysis import NEGATIVE_CONTROLS, PAPER_LABELS

# docs/reference.md, Paper numbers, Tables 1 and 2 of Zhang & Liu 2021.
PAPER_TABLE = {
    "joint_effort_controller": ("3 and 5", 0.3),
    "joint_position_controller": ("3.7 and 5.7", 0.1),
    "joint_velocity_controller": ("3.1 and 4.5", 0.2),
    "aic": ("3 and 5", 0.3),
    "mrac": ("6.4", 0.1),
}
SHORT_JOINTS = [f"j{i}" for i in range(1, 8)]


# ---------------------------------------------------------------------------------- formatting
def fmt(v, digits: int = 3, scale: float = 1.0) -> str:
    """A number for a table: ``—`` for missing/NaN, yes/no for booleans, ``digits`` significant digits."""
    if v is None:
        return "—"
    if isinstance(v, bool):
        return "yes" if v else "no"
    if isinstance(v, str):
        return v
    try:
        x = float(v) * scale
    except (TypeError, ValueError):
        return str(v)
    if not math.isfinite(x):
        return "—"
    if x == 0:
        return "0"
    if abs(x) >= 10 ** digits or abs(x) < 10 ** -(digits + 1):
        return f"{x:.{digits - 1}e}"
    return f"{x:.{digits}g}"


def display_label(ctrl: str) -> str:
    """The report's name of a controller; a negative control says so wherever it appears."""
    return PAPER_LABELS.get(ctrl, ctrl) + (" — NEGATIVE CONTROL" if ctrl in NEGATIVE_CONTROLS else "")


def strict_jsonable(x):
    """NaN/inf → None, numpy → Python, recursively (strict JSON)."""
    if isinstance(x, dict):
        return {str(k): strict_jsonable(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [strict_jsonable(v) for v in x]
    if isinstance(x, np.ndarray):
        return strict_jsonable(x.tolist())
    if isinstance(x, (np.floating, float)):
        return float(x) if math.isfinite(x) else None
    if isinstance(x, np.integer):
        return int(x)
    if isinstance(x, np.bool_):
        return bool(x)
    return x


@dataclass
class Table:
    """Headers, rows of strings, a caption; ``keep`` leading columns identify a row (repeated when split)."""

    headers: list[str]
    rows: list[list[str]]
    caption: str = ""
    keep: int = 1
    max_columns: int | None = None  # split beyond this many columns (None: the page's default)

    def parts(self, max_columns: int) -> list["Table"]:
        """The table as one or more tables of at most ``max_columns`` columns, each repeating the ``keep``
        identifying columns, so a wide table reads on a 1200 px page without scrolling sideways."""
        if len(self.headers) <= max_columns:
            return [self]
        keep = min(self.keep, max_columns - 1)
        rest = list(range(keep, len(self.headers)))
        per = max_columns - keep
        n = -(-len(rest) // per)
        per = -(-len(rest) // n)  # even parts: 8 + 8, not 13 + 3
        out = []
        for k in range(n):
            cols = list(range(keep)) + rest[k * per:(k + 1) * per]
            cap = f"{self.caption} ({k + 1}/{n})" if self.caption else f"({k + 1}/{n})"
            out.append(Table([self.headers[c] for c in cols], [[r[c] for c in cols] for r in self.rows], cap, keep,
                             self.max_columns))
        return out

    def transposed(self, caption: str | None = None, max_columns: int | None = 6) -> "Table":
        """Rows become columns: the first column's cells become the headers (for few rows of many metrics).
        Its columns are named by long cells (controller and run names), so it splits after ``max_columns``."""
        headers = [self.headers[0]] + [r[0] for r in self.rows]
        rows = [[h] + [r[c] for r in self.rows] for c, h in enumerate(self.headers) if c > 0]
        return Table(headers, rows, self.caption if caption is None else caption, 1, max_columns)
