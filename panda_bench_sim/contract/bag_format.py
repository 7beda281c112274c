"""The run bag's format, shared by its writer (``panda_bench_tasks.bag``) and its reader
(``panda_bench_analysis.bag``): metadata keys and their JSON encoding, the offered QoS recorded per
topic, and the MCAP record layout both read and write directly (docs/design.md, Bag format).

A run bag is a rosbag2 directory: ``metadata.yaml`` and one ``.mcap`` (storage mcap, profile ros2,
ros2msg schemas, CDR payloads). Log time = the message's own sim-time stamp. The run's configuration
is a JSON string in the metadata's ``custom_data`` under :data:`CONFIG_KEY`, its final status under
:data:`STATUS_KEY`.
"""
from __future__ import annotations

import base64
import json
import struct
from pathlib import Path

import yaml
from rosbags.interfaces import Qos, QosDurability, QosHistory, QosLiveliness, QosReliability, QosTime

from .config import parse_yaml

CONFIG_KEY = "panda_bench"
STATUS_KEY = "panda_bench_status"
ROS_DISTRO = "jazzy"
BASE64_PREFIX = "base64:"

# MCAP (https://mcap.dev/spec) record opcodes this project reads or writes itself.
MCAP_MAGIC = b"\x89MCAP0\r\n"
OP_FOOTER = 0x02
OP_SCHEMA = 0x03
OP_CHANNEL = 0x04
OP_MESSAGE = 0x05
OP_CHUNK = 0x06
OP_MESSAGE_INDEX = 0x07
OP_METADATA = 0x0C
# A Message record: opcode, record length, channel id, sequence, log time, publish time (then the data).
MESSAGE_RECORD = struct.Struct("<BQHIQQ")
MESSAGE_RECORD_FIXED = MESSAGE_RECORD.size - 9  # the record length counts what follows opcode and length
CHUNK_BYTES = 2**20  # rosbags' chunk size: a chunk closes after the record that takes it past this


def offered_qos(latched: bool) -> Qos:
    """The QoS a topic's publishers offered, as recorded in the bag (latched: transient local, depth 1)."""
    zero = QosTime(0, 0)
    return Qos(QosHistory.KEEP_LAST if latched else QosHistory.KEEP_ALL, 1 if latched else 0,
               QosReliability.RELIABLE, QosDurability.TRANSIENT_LOCAL if latched else QosDurability.VOLATILE,
               zero, zero, QosLiveliness.AUTOMATIC, zero, False)


def with_ros_distro(metadata_yaml: str) -> str:
    """rosbags writes ``ros_distro: rosbags``; a run bag is a ROS 2 Jazzy bag, as ``ros2 bag info`` should see."""
    return metadata_yaml.replace("ros_distro: rosbags", f"ros_distro: {ROS_DISTRO}", 1)


def json_default(value):
    """``json.dumps`` default for the values a configuration holds (numpy arrays and scalars, paths)."""
    if hasattr(value, "tolist"):
        return value.tolist()
    if isinstance(value, Path):
        return str(value)
    raise TypeError(f"not JSON serialisable: {type(value).__name__}")


def metadata_json(value: dict) -> str:
    """JSON for ``custom_data``. rosbags' YAML emitter (ruamel) can fold a long double-quoted line
    right after an escaping backslash, corrupting the JSON; a value that needs backslashes (newlines,
    quotes: the task file's text) is therefore stored as ``base64:<JSON in base64>``."""
    text = json.dumps(value, sort_keys=True, default=json_default)
    if "\\" in text:
        return BASE64_PREFIX + base64.b64encode(text.encode()).decode()
    return text


def parse_metadata_json(text: str):
    """Inverse of :func:`metadata_json` (raises ValueError on bad base64 or JSON)."""
    if text.startswith(BASE64_PREFIX):
        text = base64.b64decode(text[len(BASE64_PREFIX):]).decode()
    return json.loads(text)


# How a run that failed on its own begins its reason (the sim's and the engine's words): the plant diverged,
# a reflex stopped the arm, the controller sent a non-finite command. The same configuration fails the same
# way again, so a resume may keep such a bag as the run's outcome; any other failure (interrupted, disk full,
# a crash) is the machinery's and is run again.
OUTCOME_FAILURES = ("simulation diverged", "reflex: ", "rejected effort_command")


def failed_by_outcome(status: dict | None) -> bool:
    """Whether a closed bag's final status is a failure that is the run's own outcome (:data:`OUTCOME_FAILURES`)."""
    return (isinstance(status, dict) and status.get("status") == "failed"
            and str(status.get("reason", "")).startswith(OUTCOME_FAILURES))


def read_bag_metadata(path: str | Path) -> tuple[dict | None, dict | None]:
    """(configuration, final status) from a closed bag's ``metadata.yaml``; (None, None) while it is open,
    cut off or unreadable: only a closed bag has its metadata, so this is how a study tells complete bags."""
    try:
        info = parse_yaml((Path(path) / "metadata.yaml").read_text()) or {}
        custom = info.get("rosbag2_bagfile_information", info).get("custom_data") or {}
    except (OSError, yaml.YAMLError, AttributeError):
        return None, None
    out = []
    for key in (CONFIG_KEY, STATUS_KEY):
        try:
            value = parse_metadata_json(str(custom[key])) if key in custom else None
        except ValueError:
            value = None
        out.append(value if isinstance(value, dict) else None)
    return out[0], out[1]


def has_ground_truth(config: dict) -> bool:
    """Whether the run's sim publishes ``ground_truth/joint_states`` (its measurement is not the truth)."""
    scenario = config.get("scenario")
    return bool(isinstance(scenario, dict) and scenario.get("ground_truth_topic"))
