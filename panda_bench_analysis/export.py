"""``panda-bench export RUN --out DIR [--rate HZ]``: a copy of a run bag that Foxglove and RViz can play.

A run bag holds what the nodes exchanged (joint states, efforts, events); a 3D
view also needs the arm's link frames. The export writes ``DIR/<run>/`` (a
rosbag2 MCAP directory) with every message of the run, unchanged, plus:

* ``/tf`` (tf2_msgs/msg/TFMessage) at ``--rate`` Hz: one transform per URDF
  joint, parent link → child link, as robot_state_publisher would send them,
  computed by the project's own forward kinematics
  (:class:`panda_bench_sim.kinematics.Kinematics`) from the recorded
  ``joint_states`` at their own stamps;
* ``/robot_description`` (std_msgs/String), the URDF the run recorded, or the
  run's plant URDF for a bag recorded before sim_node published it;
* ``/disturbance_markers`` (visualization_msgs/MarkerArray): each push as an
  arrow ending at the pushed link's centre of mass, along the force, with a
  label, for as long as the push lasts (deleted when it ends);
* ``/rosout`` (rcl_interfaces/msg/Log): the run's ``/events`` as log lines, so
  Foxglove's Log panel lists them (errors at level ERROR).

Every stamp is the run's sim time; the bag's metadata is the run's, plus
``panda_bench_export`` (source bag, rate). ``config/foxglove/panda_bench.json``
is the matching Foxglove layout (3D arm, joint positions, torques, events).
"""
from __future__ import annotations

import argparse
import json
import math
import sys
import time
from pathlib import Path

import numpy as np
from rosbags.rosbag2 import Reader, StoragePlugin, Writer
from rosbags.typesys import Stores, get_typestore

from panda_bench_sim.contract.bag_format import offered_qos
from panda_bench_sim.contract.config import data_dir
from panda_bench_sim.kinematics import Kinematics

from .analysis import run_urdf
from .bag import BagError, load_bag

__all__ = ["export_run", "main", "ExportError", "MARKER_TOPIC", "TF_TOPIC", "LOG_TOPIC", "tf_messages", "push_markers",
           "push_markers_deleted", "log_message"]

TF_TOPIC = "/tf"
MARKER_TOPIC = "/disturbance_markers"
LOG_TOPIC = "/rosout"
# Arrow length per newton of push, clipped so a 5 N and a 200 N push both stay readable next to a 1 m arm.
ARROW_M_PER_N = 0.005
ARROW_LENGTH_M = (0.08, 0.4)
_LOG_LEVEL = {"error": 40, "run_finished": 20}


class ExportError(ValueError):
    """The run cannot be exported (no bag, no joint states, output exists); the message says which and why."""


def _typestore():
    return get_typestore(Stores.ROS2_JAZZY)


def _time(ts, ns: int):
    sec, nanosec = divmod(int(ns), 1_000_000_000)
    return ts.types["builtin_interfaces/msg/Time"](sec=sec, nanosec=nanosec)


def sample_indices(stamp_ns: np.ndarray, rate: float) -> np.ndarray:
    """Indices of the ``joint_states`` samples for a ``rate`` Hz stream: the first sample at or after each
    multiple of the period, from the first stamp to the last (the last sample always included)."""
    if stamp_ns.size == 0:
        return np.zeros(0, dtype=int)
    period = 1e9 / rate
    grid = stamp_ns[0] + np.arange(0, (stamp_ns[-1] - stamp_ns[0]) / period + 1) * period
    idx = np.unique(np.searchsorted(stamp_ns, np.ceil(grid - 1e-3).astype(np.int64)))
    idx = idx[idx < stamp_ns.size]
    if idx[-1] != stamp_ns.size - 1:
        idx = np.append(idx, stamp_ns.size - 1)
    return idx


def tf_messages(kin, stamps_ns: np.ndarray, Q: np.ndarray, ts):
    """One TFMessage per sample: every joint's parent → child transform (:meth:`Kinematics.joint_transforms_many`,
    the same transforms sim_node sends on /tf)."""
    Transform = ts.types["geometry_msgs/msg/Transform"]
    TransformStamped = ts.types["geometry_msgs/msg/TransformStamped"]
    Vector3 = ts.types["geometry_msgs/msg/Vector3"]
    Quaternion = ts.types["geometry_msgs/msg/Quaternion"]
    Header = ts.types["std_msgs/msg/Header"]
    TFMessage = ts.types["tf2_msgs/msg/TFMessage"]
    local = kin.joint_transforms_many(Q)
    out = []
    for k, ns in enumerate(stamps_ns):
        stamp = _time(ts, ns)
        transforms = []
        for child, (parent, p, quat) in local.items():
            transforms.append(TransformStamped(
                header=Header(stamp=stamp, frame_id=parent), child_frame_id=child,
                transform=Transform(translation=Vector3(x=p[k, 0], y=p[k, 1], z=p[k, 2]),
                                    rotation=Quaternion(x=quat[k, 0], y=quat[k, 1], z=quat[k, 2], w=quat[k, 3]))))
        out.append((int(ns), TFMessage(transforms=transforms)))
    return out


def _marker(ts, root: str, ns_stamp: int, mid: int, mtype: int, action: int, points=(), pose_xyz=(0.0, 0.0, 0.0),
            scale=(0.0, 0.0, 0.0), text: str = ""):
    M = ts.types["visualization_msgs/msg/Marker"]
    Header = ts.types["std_msgs/msg/Header"]
    Point = ts.types["geometry_msgs/msg/Point"]
    return M(header=Header(stamp=_time(ts, ns_stamp), frame_id=root), ns="push", id=mid, type=mtype, action=action,
             pose=ts.types["geometry_msgs/msg/Pose"](position=Point(x=pose_xyz[0], y=pose_xyz[1], z=pose_xyz[2]),
                                                     orientation=ts.types["geometry_msgs/msg/Quaternion"](
                                                         x=0.0, y=0.0, z=0.0, w=1.0)),
             scale=ts.types["geometry_msgs/msg/Vector3"](x=scale[0], y=scale[1], z=scale[2]),
             color=ts.types["std_msgs/msg/ColorRGBA"](r=0.85, g=0.1, b=0.1, a=1.0),
             lifetime=ts.types["builtin_interfaces/msg/Duration"](sec=0, nanosec=0), frame_locked=False,
             points=list(points), colors=[],
             texture_resource="", texture=ts.types["sensor_msgs/msg/CompressedImage"](
                 header=Header(stamp=_time(ts, 0), frame_id=""), format="", data=np.zeros(0, np.uint8)),
             uv_coordinates=[], text=text, mesh_resource="",
             mesh_file=ts.types["visualization_msgs/msg/MeshFile"](filename="", data=np.zeros(0, np.uint8)),
             mesh_use_embedded_materials=False)


def push_markers(ts, root: str, stamp_ns: int, index: int, link: str, force, com) -> object:
    """The MarkerArray of push ``index`` (0-based) at one instant: an arrow whose tip is the pushed link's CoM
    ``com`` (world frame), along the force, and its label. The wrench is in the world frame at the link's CoM
    (docs/design.md, Topics), so the arrow is drawn in the root frame."""
    M = ts.types["visualization_msgs/msg/Marker"]
    Point = ts.types["geometry_msgs/msg/Point"]
    f = np.asarray(force, dtype=float)
    norm = float(np.linalg.norm(f))
    length = float(np.clip(ARROW_M_PER_N * norm, *ARROW_LENGTH_M))
    tail = np.asarray(com, dtype=float) - f / norm * length
    arrow = _marker(ts, root, stamp_ns, 2 * index, M.ARROW, M.ADD,
                    points=[Point(x=tail[0], y=tail[1], z=tail[2]), Point(x=com[0], y=com[1], z=com[2])],
                    scale=(0.015, 0.035, 0.05))
    text = _marker(ts, root, stamp_ns, 2 * index + 1, M.TEXT_VIEW_FACING, M.ADD,
                   pose_xyz=(tail[0], tail[1], tail[2] + 0.05), scale=(0.0, 0.0, 0.04),
                   text=f"push {index + 1}: {norm:.0f} N on {link}")
    return ts.types["visualization_msgs/msg/MarkerArray"](markers=[arrow, text])


def push_markers_deleted(ts, root: str, stamp_ns: int, index: int) -> object:
    """The MarkerArray that removes push ``index``'s arrow and label (the push has ended)."""
    M = ts.types["visualization_msgs/msg/Marker"]
    return ts.types["visualization_msgs/msg/MarkerArray"](markers=[
        _marker(ts, root, stamp_ns, 2 * index, M.ARROW, M.DELETE),
        _marker(ts, root, stamp_ns, 2 * index + 1, M.TEXT_VIEW_FACING, M.DELETE)])


def marker_messages(kin, run, sample_idx: np.ndarray, ts):
    """MarkerArrays for every push: its arrow and label (:func:`push_markers`) at each exported sample while it
    lasts, then a DELETE at its end."""
    stamps = run.stamp_ns
    out = []
    for d in run.disturbances:
        if d.link not in kin.link_names or d.force_norm == 0.0:
            continue
        on_ns = int(round(d.t_on * 1e9))
        off_ns = int(round(d.t_off * 1e9)) if d.t_off is not None else int(stamps[-1]) + 1
        during = sample_idx[(stamps[sample_idx] >= on_ns) & (stamps[sample_idx] < off_ns)]
        first = int(np.searchsorted(stamps, on_ns))
        if first < stamps.size and (during.size == 0 or during[0] != first):
            during = np.concatenate(([first], during))  # a push shorter than the export period still shows
        if during.size == 0:
            continue
        com = kin.com_positions_many(run.q[during], d.link)
        for k, i in enumerate(during):
            out.append((int(stamps[i]), push_markers(ts, kin.root, int(stamps[i]), d.index, d.link, d.force, com[k])))
        if d.t_off is not None:
            out.append((off_ns, push_markers_deleted(ts, kin.root, off_ns, d.index)))
    return out


def log_message(ts, event: dict):
    """One ``/events`` entry as an rcl_interfaces/msg/Log line: name = its source, msg = the event and its fields
    (errors at level ERROR)."""
    kind = str(event.get("event", "?"))
    fields = {k: v for k, v in event.items() if k not in ("event", "source", "stamp_ns")}
    if kind == "run_config":
        fields = {"controller": (fields.get("config") or {}).get("controller", {}).get("name", "?")}
    text = kind + (": " + json.dumps(fields, sort_keys=True, default=str)[:400] if fields else "")
    ns = int(event.get("stamp_ns", 0))
    return ts.types["rcl_interfaces/msg/Log"](stamp=_time(ts, ns), level=_LOG_LEVEL.get(kind, 20),
                                              name=str(event.get("source", "")), msg=text, file="", function="",
                                              line=0)


def log_messages(run, ts):
    """``/events`` as rcl_interfaces/msg/Log lines (:func:`log_message`)."""
    return [(int(e.get("stamp_ns", 0)), log_message(ts, e)) for e in run.events]


def _recorded_description(bag_dir: Path) -> str | None:
    with Reader(bag_dir) as reader:
        conns = [c for c in reader.connections if c.topic.rsplit("/", 1)[-1] == "robot_description"]
        if not conns:  # (rosbags reads every topic for an empty list)
            return None
        for conn, _, raw in reader.messages(connections=conns):
            return _typestore().deserialize_cdr(bytes(raw), conn.msgtype).data
    return None


def export_run(run_path, out_dir, rate: float = 100.0) -> Path:
    """Write the Foxglove/RViz copy of the bag ``run_path`` into ``out_dir/<run name>``; returns that path."""

    if not (isinstance(rate, (int, float)) and math.isfinite(rate) and rate > 0):
        raise ExportError(f"--rate must be a positive number of Hz, got {rate}")
    run_path = Path(run_path)
    bag_dir = run_path if run_path.is_dir() else run_path.parent
    if not (bag_dir / "metadata.yaml").is_file():
        raise ExportError(f"{run_path}: not a rosbag2 run directory (no metadata.yaml)")
    try:
        run = load_bag(bag_dir)
    except BagError as exc:
        raise ExportError(str(exc)) from None
    if run.stamp_ns.size == 0:
        raise ExportError(f"{bag_dir}: no /joint_states messages, nothing to draw")
    target = Path(out_dir) / run.name
    if target.exists():
        raise ExportError(f"{target}: exists; an export never overwrites a bag (choose another --out)")
    ts = _typestore()
    description = _recorded_description(bag_dir)
    if description is None:
        urdf, _ = run_urdf(run)
        description = Path(urdf).read_text()
        description_source = urdf
    else:
        description_source = "the bag's robot_description"
    try:
        kin = Kinematics.from_string(description, f"{bag_dir}: robot_description")
    except ValueError as exc:
        raise ExportError(str(exc)) from None

    idx = sample_indices(run.stamp_ns, rate)
    added = {TF_TOPIC: ("tf2_msgs/msg/TFMessage", tf_messages(kin, run.stamp_ns[idx], run.q[idx], ts)),
             MARKER_TOPIC: ("visualization_msgs/msg/MarkerArray", marker_messages(kin, run, idx, ts)),
             LOG_TOPIC: ("rcl_interfaces/msg/Log", log_messages(run, ts))}
    String = ts.types["std_msgs/msg/String"]

    target.parent.mkdir(parents=True, exist_ok=True)
    with Reader(bag_dir) as reader:
        custom = dict(reader.storage.metadata.custom or {})
        writer = Writer(target, version=9, storage_plugin=StoragePlugin.MCAP)
        for key, value in custom.items():
            writer.set_custom_data(key, value)
        writer.set_custom_data("panda_bench_export", json.dumps(
            {"source": str(bag_dir.resolve()), "rate_hz": rate, "tf_messages": len(idx),
             "robot_description": description_source}, sort_keys=True))
        with writer:
            conns = {}
            for c in reader.connections:
                conns[c.id] = writer.add_connection(c.topic, c.msgtype, msgdef=c.msgdef.data, rihs01=c.digest,
                                                    serialization_format=c.ext.serialization_format,
                                                    offered_qos_profiles=c.ext.offered_qos_profiles)
            queue = []  # (log time, order, connection, CDR) of the added topics, merged in log-time order
            for topic, (msgtype, msgs) in added.items():
                conn = writer.add_connection(topic, msgtype, typestore=ts,
                                             offered_qos_profiles=[offered_qos(False)])
                for k, (ns, msg) in enumerate(msgs):
                    queue.append((ns, len(queue), conn, ts.serialize_cdr(msg, msgtype)))
            if not any(c.topic.rsplit("/", 1)[-1] == "robot_description" for c in reader.connections):
                conn = writer.add_connection("/robot_description", "std_msgs/msg/String", typestore=ts,
                                             offered_qos_profiles=[offered_qos(True)])
                queue.append((0, -1, conn, ts.serialize_cdr(String(data=description), "std_msgs/msg/String")))
            queue.sort(key=lambda m: (m[0], m[1]))
            k = 0
            write = writer.write
            for conn, log_time, raw in reader.messages():
                while k < len(queue) and queue[k][0] <= log_time:
                    write(queue[k][2], queue[k][0], queue[k][3])
                    k += 1
                write(conns[conn.id], log_time, raw)
            for ns, _, conn, raw in queue[k:]:
                write(conn, ns, raw)
    return target


def main(argv=None) -> int:
    """``panda-bench export RUN --out DIR [--rate HZ]``; exit 0 ok, 2 bad input."""
    parser = argparse.ArgumentParser(
        prog="panda-bench export",
        description="Copy a run bag with what a 3D view needs: /tf of every link (the project's forward "
                    "kinematics of the recorded joint_states), /robot_description, the pushes as MarkerArray "
                    "arrows on /disturbance_markers and the events as /rosout log lines. Open the .mcap in "
                    "Foxglove with config/foxglove/panda_bench.json, or play it with `ros2 bag play` for RViz.")
    parser.add_argument("run", metavar="RUN", help="run bag directory")
    parser.add_argument("--out", metavar="DIR", required=True, help="folder to write the exported bag into "
                        "(DIR/<run name>/)")
    parser.add_argument("--rate", type=float, default=100.0, help="/tf rate in Hz (default 100)")
    args = parser.parse_args(argv)
    t0 = time.monotonic()
    try:
        target = export_run(args.run, args.out, args.rate)
    except ExportError as exc:
        print(f"panda-bench export: {exc}", file=sys.stderr)
        return 2

    mcap = next(target.glob("*.mcap"), target)
    print(f"exported {args.run} -> {target} in {time.monotonic() - t0:.1f} s; open {mcap} in Foxglove "
          f"with the layout {data_dir('config') / 'foxglove' / 'panda_bench.json'}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
