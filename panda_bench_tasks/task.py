"""Task files (``config/tasks/*.yaml``) → one reference trajectory, a disturbance schedule and a timeline.

Pure Python (no ROS): the task node, the in-process engine, the launcher's
pre-flight check and the analysis all load tasks through :func:`load_task`, so
they agree on every time and every force to the nanosecond and the bit.

Timeline (every profile): the robot starts at rest at the first pose of the
sequence (the sim's ``initial_pose``) and holds it for that entry's ``dwell``.
Each further entry is then one *move* segment of ``move_time`` followed by one
*hold* segment of ``dwell``. The task ends at the end of the last dwell, the reference's
last point (so the reference alone tells a sim how long the run is).

* ``quintic``: the reference moves over the whole move segment as a
  minimum-jerk quintic with zero velocity and acceleration at both ends.
* ``step``: the paper's goal switching. At the move segment's start the goal
  jumps to the next pose over a 1 ms linear ramp and is held for
  ``move_time + dwell``; ``move_time`` is then the time the controller is given
  to get there (the hold segment after it is where steady-state metrics apply).

All times are quantised to whole nanoseconds, so the ``reference_trajectory``
message (``time_from_start`` in ns) rebuilds exactly this trajectory, and event
and disturbance stamps are exact integers in sim time.
"""
from __future__ import annotations

import functools
import json
import sys
from dataclasses import dataclass
from pathlib import Path
from typing import NamedTuple

import numpy as np

from panda_bench_sim.contract.config import (
    ConfigError,
    as_float,
    as_str,
    check_keys,
    data_dir,
    load_yaml,
    resolve_named,
)
from panda_bench_sim.contract.events import DISTURBANCE_END, DISTURBANCE_START, SEGMENT_START, TASK_FINISHED
from panda_bench_sim.contract.panda import JOINT_NAMES, N_JOINTS, Q_MAX, Q_MIN, QD_MAX
from panda_bench_sim.contract.trajectory import Trajectory
from panda_bench_sim.kinematics import Kinematics

__all__ = ["Task", "Segment", "Push", "WrenchEvent", "TaskEvent", "load_task", "check_task", "task_summary",
           "task_events", "pushable_links", "PROFILES", "STEP_RAMP_NS"]

NS_PER_S = 1_000_000_000
PROFILES = ("quintic", "step")
DIRECTIONS = ("opposite_motion",)
STEP_RAMP_NS = 1_000_000  # the 1 ms goal-switch ramp of docs/design.md, Reference trajectory semantics
MIN_DISTURBANCE_NS = 1_000_000  # one default physics step: anything shorter would never be applied
FD_HALF_NS = 1_000_000  # ±1 ms central difference for the motion direction
MIN_PUSH_SPEED = 0.01  # m/s: below this the "direction of motion" is not defined well enough
QUINTIC_PEAK = 1.875  # peak of d/dτ (10τ³ − 15τ⁴ + 6τ⁵)
DEFAULTS = {"profile": "quintic", "move_time": 2.0, "dwell": 1.0, "repetitions": 1}

_TASK_KEYS = {"description", "profile", "poses", "sequence", "move_time", "dwell", "repetitions", "disturbances"}
_ENTRY_KEYS = {"pose", "move_time", "dwell"}
_DISTURBANCE_KEYS = {"link", "start", "duration", "force", "magnitude", "direction", "torque"}
_DEFAULT_URDF = "panda.urdf"


class Segment(NamedTuple):
    """One stretch of the timeline: ``kind`` is ``"hold"`` (at ``pose``) or ``"move"`` (towards ``pose``)."""

    start_s: float
    pose: str
    kind: str


class WrenchEvent(NamedTuple):
    """One ``disturbance`` message: world-frame wrench at ``link``'s CoM from ``stamp_ns`` on (zero = end)."""

    stamp_ns: int
    link: str
    force: tuple[float, float, float]
    torque: tuple[float, float, float]

    @property
    def is_end(self) -> bool:
        return not any(self.force) and not any(self.torque)


class Push(NamedTuple):
    """A resolved disturbance of the task file: ``[start_ns, end_ns)`` on ``link``."""

    index: int
    link: str
    start_ns: int
    end_ns: int
    force: tuple[float, float, float]
    torque: tuple[float, float, float]
    direction: str  # "world" (a given vector) or "opposite_motion"
    magnitude: float  # |force|, N


class TaskEvent(NamedTuple):
    """One ``events`` message the task publishes: ``make_event("task", event, stamp_ns, **fields)``."""

    stamp_ns: int
    event: str
    fields: dict


@dataclass(frozen=True, eq=False)
class Task:
    name: str
    source: str
    text: str  # the file's YAML as written (bag metadata)
    description: str
    profile: str
    poses: dict  # name → read-only (7,) array
    sequence: tuple[str, ...]  # every pose visited, in order, repetitions expanded
    initial_pose: np.ndarray
    trajectory: Trajectory
    segments: tuple[Segment, ...]
    segment_starts_ns: tuple[int, ...]
    pushes: tuple[Push, ...]
    disturbances: tuple[WrenchEvent, ...]  # start/end pairs in time order
    duration_ns: int
    kinematics_urdf: str  # the URDF the opposite_motion directions were computed with

    @property
    def duration_s(self) -> float:
        return self.duration_ns * 1e-9

    def segment_bounds_ns(self, index: int) -> tuple[int, int]:
        """``(start_ns, end_ns)`` of segment ``index`` (the end is the next start, or the task's end)."""
        starts = self.segment_starts_ns
        end = starts[index + 1] if index + 1 < len(starts) else self.duration_ns
        return starts[index], end


# ---------------------------------------------------------------------- loading
def load_task(name_or_path: str | Path, urdf: str | Path | None = None) -> Task:
    """Load and validate ``config/tasks/<name>.yaml`` (or a YAML path).

    ``urdf`` is the model whose link CoMs define "opposite to the motion"
    (default ``urdf/panda.urdf``, the default plant's). Every problem raises a
    :class:`ConfigError` naming the file and the key, e.g. ``poses.place[3]``.
    """
    path = resolve_named("tasks", str(name_or_path))
    data = load_yaml(path)
    text = path.read_text()
    src = str(path)
    check_keys(data, _TASK_KEYS, src)
    description = as_str(data.get("description", ""), src, "description")
    profile = as_str(data.get("profile", DEFAULTS["profile"]), src, "profile", PROFILES)
    move_ns = _duration_ns(data.get("move_time", DEFAULTS["move_time"]), src, "move_time", profile)
    dwell_ns = _duration_ns(data.get("dwell", DEFAULTS["dwell"]), src, "dwell")
    reps = data.get("repetitions", DEFAULTS["repetitions"])
    if isinstance(reps, bool) or not isinstance(reps, int):
        raise ConfigError(src, "repetitions", f"expected a whole number >= 1, got {reps!r}")
    if reps < 1:
        raise ConfigError(src, "repetitions", f"must be >= 1, got {reps}")
    poses = _poses(data, src)
    entries = _sequence(data, src, poses, move_ns, dwell_ns, profile)

    # Expand the repetitions: the entries after the first are visited `reps` times.
    visits = [entries[0]] + entries[1:] * reps
    for k in range(1, len(visits)):
        if visits[k].pose == visits[k - 1].pose:
            # Only a repetition can create this (adjacent entries are checked in _sequence).
            raise ConfigError(src, "repetitions", f"repeating the sequence moves from '{visits[k - 1].pose}' to "
                              f"itself (the last entry equals sequence[1]); end the sequence elsewhere")

    segments, starts, times, points = [], [], [0], [poses[visits[0].pose]]
    t = 0
    segments.append(Segment(0.0, visits[0].pose, "hold"))
    starts.append(0)
    t += visits[0].dwell_ns
    for k in range(1, len(visits)):
        v = visits[k]
        q_prev, q_next = poses[visits[k - 1].pose], poses[v.pose]
        if profile == "quintic":
            _check_speed(src, v, visits[k - 1].pose, q_prev, q_next)
        reach = v.move_ns if profile == "quintic" else STEP_RAMP_NS
        times += [t, t + reach]
        points += [q_prev, q_next]
        segments.append(Segment(t * 1e-9, v.pose, "move"))
        starts.append(t)
        t += v.move_ns
        segments.append(Segment(t * 1e-9, v.pose, "hold"))
        starts.append(t)
        t += v.dwell_ns
    duration_ns = t
    if times[-1] < duration_ns:  # the final hold as a point: the reference then says how long the task is
        times.append(duration_ns)
        points.append(poses[visits[-1].pose])

    t_s = np.array(times, dtype=np.int64) * 1e-9  # the receiver's (stamp + time_from_start) · 1e-9, exactly
    pts = np.array(points)
    if profile == "quintic":
        zeros = np.zeros_like(pts)
        trajectory = Trajectory(JOINT_NAMES, t_s, pts, zeros, zeros.copy())
    else:
        trajectory = Trajectory(JOINT_NAMES, t_s, pts)

    urdf_path = Path(urdf) if urdf is not None else data_dir("urdf") / _DEFAULT_URDF
    pushes = _disturbances(data, src, trajectory, duration_ns, urdf_path)
    wrenches = []
    for p in pushes:
        wrenches.append(WrenchEvent(p.start_ns, p.link, p.force, p.torque))
        wrenches.append(WrenchEvent(p.end_ns, p.link, (0.0, 0.0, 0.0), (0.0, 0.0, 0.0)))

    return Task(name=path.stem, source=src, text=text, description=description, profile=profile, poses=poses,
                sequence=tuple(v.pose for v in visits), initial_pose=poses[visits[0].pose], trajectory=trajectory,
                segments=tuple(segments), segment_starts_ns=tuple(starts), pushes=tuple(pushes),
                disturbances=tuple(wrenches), duration_ns=duration_ns, kinematics_urdf=str(urdf_path))


def check_task(name_or_path: str | Path, urdf: str | Path | None = None) -> Task:
    """Validate a task before any process starts: the loaded Task, or a one-line ConfigError (CLI: exit 2)."""
    return load_task(name_or_path, urdf)


class _Visit(NamedTuple):
    index: int  # entry index in the file's sequence
    pose: str
    move_ns: int
    dwell_ns: int
    move_key: str  # key to blame for this entry's move_time


def _duration_ns(value, src: str, key: str, profile: str | None = None) -> int:
    seconds = as_float(value, src, key, min_value=0.0, exclusive_min=True)
    ns = int(round(seconds * NS_PER_S))
    if ns <= 0:
        raise ConfigError(src, key, f"must be > 0 after rounding to whole nanoseconds, got {value!r}")
    if profile == "step" and ns <= STEP_RAMP_NS:
        raise ConfigError(src, key, f"must be longer than the step profile's 1 ms ramp, got {seconds} s")
    return ns


def _poses(data: dict, src: str) -> dict:
    raw = data.get("poses")
    if raw is None:
        raise ConfigError(src, "poses", "missing (a mapping of pose name → 7 joint positions, rad)")
    if not isinstance(raw, dict) or not raw:
        raise ConfigError(src, "poses", f"expected a mapping of pose name → 7 joint positions, got {raw!r}")
    poses = {}
    for name, value in raw.items():
        if not isinstance(name, str) or not name:
            raise ConfigError(src, f"poses.{name}", "pose names must be non-empty strings")
        key = f"poses.{name}"
        if not isinstance(value, (list, tuple)) or len(value) != N_JOINTS:
            got = f"{len(value)} values" if isinstance(value, (list, tuple)) else repr(value)
            raise ConfigError(src, key, f"expected a list of {N_JOINTS} joint positions (rad), got {got}")
        q = np.array([as_float(v, src, f"{key}[{i}]") for i, v in enumerate(value)])
        bad = np.flatnonzero((q < Q_MIN) | (q > Q_MAX))
        if bad.size:
            i = int(bad[0])
            raise ConfigError(src, f"{key}[{i}]", f"{JOINT_NAMES[i]} = {q[i]:g} rad is outside its limits "
                              f"[{Q_MIN[i]:g}, {Q_MAX[i]:g}] (docs/reference.md, Panda data)")
        q.flags.writeable = False
        poses[name] = q
    return poses


def _sequence(data: dict, src: str, poses: dict, move_ns: int, dwell_ns: int, profile: str) -> list[_Visit]:
    raw = data.get("sequence")
    if raw is None:
        raise ConfigError(src, "sequence", "missing (a list of pose names: the first is the start)")
    if not isinstance(raw, list) or len(raw) < 2:
        raise ConfigError(src, "sequence", f"expected a list of at least 2 pose names, got {raw!r}")
    known = ", ".join(poses)
    out = []
    for i, entry in enumerate(raw):
        key = f"sequence[{i}]"
        e_move, e_dwell, move_key = move_ns, dwell_ns, "move_time"
        if isinstance(entry, dict):
            check_keys(entry, _ENTRY_KEYS, src, key + ".")
            if "pose" not in entry:
                raise ConfigError(src, key + ".pose", "missing")
            name_key = key + ".pose"
            name = entry["pose"]
            if "move_time" in entry:
                if i == 0:
                    raise ConfigError(src, key + ".move_time", "the first pose is where the robot starts at rest; "
                                      "it has no move")
                move_key = key + ".move_time"
                e_move = _duration_ns(entry["move_time"], src, move_key, profile)
            if "dwell" in entry:
                e_dwell = _duration_ns(entry["dwell"], src, key + ".dwell")
        else:
            name_key, name = key, entry
        if not isinstance(name, str):
            raise ConfigError(src, name_key, f"expected a pose name, got {name!r}; defined poses: {known}")
        if name not in poses:
            raise ConfigError(src, name_key, f"unknown pose '{name}'; defined poses: {known}")
        if out and out[-1].pose == name:
            raise ConfigError(src, name_key, f"same pose as sequence[{i - 1}] ('{name}'): a move needs a new pose; "
                              "lengthen the previous dwell to hold longer")
        out.append(_Visit(i, name, e_move, e_dwell, move_key))
    return out


def _check_speed(src: str, v: _Visit, prev: str, q_from: np.ndarray, q_to: np.ndarray) -> None:
    peak = QUINTIC_PEAK * np.abs(q_to - q_from) / (v.move_ns * 1e-9)
    over = np.flatnonzero(peak > QD_MAX)
    if over.size:
        j = int(over[0])
        raise ConfigError(src, v.move_key, f"moving '{prev}' → '{v.pose}' (sequence[{v.index}]) in "
                          f"{v.move_ns * 1e-9:g} s peaks at {peak[j]:.3g} rad/s on {JOINT_NAMES[j]}, above its "
                          f"{QD_MAX[j]:g} rad/s limit; lengthen the move")


@functools.lru_cache(maxsize=4)
def _kinematics(urdf: str) -> Kinematics:
    return Kinematics.from_urdf(urdf)


def pushable_links(urdf: str | Path | None = None) -> tuple[str, ...]:
    """Links a disturbance may push: those whose frame origin moves with the joints."""
    path = Path(urdf) if urdf is not None else data_dir("urdf") / _DEFAULT_URDF
    return _kinematics(str(path)).moving_links()


def _vector3(value, src: str, key: str, what: str) -> tuple[float, float, float]:
    if not isinstance(value, (list, tuple)) or len(value) != 3:
        got = f"{len(value)} values" if isinstance(value, (list, tuple)) else repr(value)
        raise ConfigError(src, key, f"expected a list of 3 numbers ({what}), got {got}")
    return tuple(as_float(v, src, f"{key}[{i}]") for i, v in enumerate(value))


def _disturbances(data: dict, src: str, trajectory: Trajectory, duration_ns: int, urdf: Path) -> list[Push]:
    raw = data.get("disturbances")
    if raw is None:
        return []
    if not isinstance(raw, list):
        raise ConfigError(src, "disturbances", f"expected a list of disturbances, got {raw!r}")
    try:
        kin = _kinematics(str(urdf))
    except ValueError as exc:
        raise ConfigError(urdf, "", str(exc)) from None
    links = kin.moving_links()
    out: list[Push] = []
    for i, d in enumerate(raw):
        key = f"disturbances[{i}]"
        if not isinstance(d, dict):
            raise ConfigError(src, key, f"expected a mapping with link, start, duration and force or magnitude, "
                              f"got {d!r}")
        check_keys(d, _DISTURBANCE_KEYS, src, key + ".")
        for required in ("link", "start", "duration"):
            if required not in d:
                raise ConfigError(src, f"{key}.{required}", "missing")
        link = d["link"]
        if not isinstance(link, str) or link not in kin.link_names:
            raise ConfigError(src, key + ".link", f"unknown link {link!r}; pushable links: {', '.join(links)}")
        if link not in links:
            raise ConfigError(src, key + ".link", f"{link}'s origin never moves (it lies on the axes of joints "
                              f"1–2), so a push there does not displace the arm; pushable links: {', '.join(links)}")
        start_ns = int(round(as_float(d["start"], src, key + ".start", min_value=0.0) * NS_PER_S))
        dur_s = as_float(d["duration"], src, key + ".duration", min_value=0.0, exclusive_min=True)
        dur_ns = int(round(dur_s * NS_PER_S))
        if dur_ns < MIN_DISTURBANCE_NS:
            raise ConfigError(src, key + ".duration", f"must be at least one physics step (0.001 s), got {dur_s:g} s")
        end_ns = start_ns + dur_ns
        if out:
            prev = out[-1]
            if start_ns <= prev.start_ns:
                raise ConfigError(src, key + ".start", f"{start_ns * 1e-9:g} s is not after disturbances[{i - 1}]'s "
                                  f"start {prev.start_ns * 1e-9:g} s (start times must strictly increase)")
            if start_ns <= prev.end_ns:
                raise ConfigError(src, key + ".start", f"{start_ns * 1e-9:g} s overlaps disturbances[{i - 1}], "
                                  f"which ends at {prev.end_ns * 1e-9:g} s")
        if start_ns >= duration_ns:
            raise ConfigError(src, key + ".start", f"{start_ns * 1e-9:g} s is not before the task's end at "
                              f"{duration_ns * 1e-9:g} s")
        if end_ns > duration_ns:
            raise ConfigError(src, key + ".duration", f"the disturbance ends at {end_ns * 1e-9:g} s, after the "
                              f"task's end at {duration_ns * 1e-9:g} s")
        torque = _vector3(d["torque"], src, key + ".torque", "world-frame torque, N·m") if "torque" in d \
            else (0.0, 0.0, 0.0)
        has_force, has_mag = "force" in d, "magnitude" in d
        if has_force == has_mag:
            raise ConfigError(src, key, "give exactly one of force (a world-frame vector, N) or magnitude "
                              "(N, with direction: opposite_motion)" + (", not both" if has_force else ""))
        if has_force:
            if "direction" in d:
                raise ConfigError(src, key + ".direction", "only with magnitude; force is already a world-frame "
                                  "vector")
            force = _vector3(d["force"], src, key + ".force", "world-frame force, N")
            direction, magnitude = "world", float(np.linalg.norm(force))
            if not any(force) and not any(torque):
                raise ConfigError(src, key + ".force", "force and torque are zero: a zero wrench ends a disturbance, "
                                  "it cannot start one")
        else:
            magnitude = as_float(d["magnitude"], src, key + ".magnitude", min_value=0.0, exclusive_min=True)
            direction = as_str(d.get("direction", "opposite_motion"), src, key + ".direction", DIRECTIONS)
            force = _opposite_motion(src, key, kin, trajectory, link, start_ns, magnitude)
        out.append(Push(i, link, start_ns, end_ns, force, torque, direction, magnitude))
    return out


def _opposite_motion(src: str, key: str, kin: Kinematics, trajectory: Trajectory, link: str, start_ns: int,
                     magnitude: float) -> tuple[float, float, float]:
    """−magnitude · unit(reference CoM velocity of ``link`` at ``start_ns``), by a ±1 ms central difference."""
    ts = np.array([start_ns - FD_HALF_NS, start_ns + FD_HALF_NS], dtype=np.int64) * 1e-9
    Q, _, _ = trajectory.sample_many(ts)
    c = kin.com_positions_many(Q, link)
    v = (c[1] - c[0]) / (2 * FD_HALF_NS * 1e-9)
    speed = float(np.linalg.norm(v))
    if speed < MIN_PUSH_SPEED:
        raise ConfigError(src, key + ".direction", f"opposite_motion: the reference does not move {link} at "
                          f"t = {start_ns * 1e-9:g} s (CoM speed {speed:.3g} m/s < {MIN_PUSH_SPEED} m/s); start the "
                          "push during a move, or give force as a vector")
    return tuple(float(x) for x in -magnitude * v / speed)


# ---------------------------------------------------------------------- schedule and summary
_ORDER = {DISTURBANCE_END: 0, SEGMENT_START: 1, DISTURBANCE_START: 2, TASK_FINISHED: 3}


def task_events(task: Task) -> list[TaskEvent]:
    """Every event the task publishes, in stamp order (ends before starts at one instant, finish last)."""
    out = [TaskEvent(ns, SEGMENT_START, {"index": i, "pose": s.pose, "kind": s.kind})
           for i, (ns, s) in enumerate(zip(task.segment_starts_ns, task.segments))]
    for p in task.pushes:
        out.append(TaskEvent(p.start_ns, DISTURBANCE_START, {"index": p.index, "link": p.link, "force": list(p.force),
                                                            "torque": list(p.torque)}))
        out.append(TaskEvent(p.end_ns, DISTURBANCE_END, {"index": p.index, "link": p.link, "force": [0.0, 0.0, 0.0],
                                                        "torque": [0.0, 0.0, 0.0]}))
    out.append(TaskEvent(task.duration_ns, TASK_FINISHED, {"task": task.name, "segments": len(task.segments)}))
    out.sort(key=lambda e: (e.stamp_ns, _ORDER[e.event]))
    return out


def task_summary(task: Task) -> dict:
    """JSON-friendly description of a task for bag metadata and reports."""
    return {
        "name": task.name, "source": task.source, "description": task.description, "profile": task.profile,
        "duration_s": task.duration_s, "initial_pose": task.initial_pose.tolist(),
        "poses": {k: v.tolist() for k, v in task.poses.items()}, "sequence": list(task.sequence),
        "segments": [{"index": i, "start_s": s.start_s, "end_s": task.segment_bounds_ns(i)[1] * 1e-9,
                      "pose": s.pose, "kind": s.kind} for i, s in enumerate(task.segments)],
        "trajectory": {"points": int(task.trajectory.times.size), "interpolation": task.trajectory.interpolation},
        "disturbances": [{"index": p.index, "link": p.link, "start_s": p.start_ns * 1e-9, "end_s": p.end_ns * 1e-9,
                          "force": list(p.force), "torque": list(p.torque), "direction": p.direction,
                          "magnitude": p.magnitude} for p in task.pushes],
        "kinematics_urdf": task.kinematics_urdf if task.pushes else None,
    }


def main(argv=None) -> int:
    """``python -m panda_bench_tasks.task <name or path>...``: validate tasks, print their summaries."""
    argv = sys.argv[1:] if argv is None else argv
    if not argv or argv[0] in ("-h", "--help"):
        print("usage: python -m panda_bench_tasks.task TASK [TASK...]  (name in config/tasks or a YAML path)")
        return 0 if argv else 2
    for arg in argv:
        try:
            task = load_task(arg)
        except ConfigError as exc:
            print(f"task: {exc}", file=sys.stderr)
            return 2
        summary = task_summary(task)
        print(json.dumps({k: summary[k] for k in ("name", "profile", "duration_s", "sequence", "disturbances")}))
    return 0


if __name__ == "__main__":
    sys.exit(main())
