"""The one configuration loader: YAML files, typed lookups, errors that name file and key.

Every config error is a :class:`ConfigError` whose message is a single line
``<file>: <key>: <problem>`` so command-line tools can print it and exit 2.
"""
from __future__ import annotations

import math
import sys
from pathlib import Path
from typing import Any

import numpy as np
import yaml

# Installed layout: share/panda_bench/config next to the package is not reliable under
# editable installs, so the repository/installed tree is found relative to this file.
_PACKAGE_ROOT = Path(__file__).resolve().parents[2]  # panda_bench_sim/contract/config.py → the tree


def data_dir(kind: str) -> Path:
    """Directory holding ``config`` or ``urdf`` data, source tree first, then install prefix."""
    candidates = [_PACKAGE_ROOT / kind]
    candidates.append(Path(sys.prefix) / "share" / "panda_bench" / kind)
    for c in candidates:
        if c.is_dir():
            return c
    raise FileNotFoundError(f"panda bench data directory '{kind}' not found in {[str(c) for c in candidates]}")


class ConfigError(ValueError):
    """Bad configuration: names the file, the key and what is wrong."""

    def __init__(self, source: str | Path, key: str, problem: str):
        self.source = str(source)
        self.key = key
        self.problem = problem
        super().__init__(f"{self.source}: {key}: {problem}" if key else f"{self.source}: {problem}")


_FAST_LOADER = getattr(yaml, "CSafeLoader", yaml.SafeLoader)


def parse_yaml(text: str):
    """``yaml.safe_load`` of ``text``, on libyaml's parser: a tenth of the pure one's time (a run loads about
    eight files, an analysis reads the scenario and every bag's metadata) and the same objects, through the
    same constructor. On an error the pure parser raises, as safe_load would, saying where."""
    try:
        return yaml.load(text, Loader=_FAST_LOADER)
    except yaml.YAMLError:
        return yaml.safe_load(text)


def load_yaml(path: str | Path) -> dict:
    """Read a YAML mapping, turning every parse or file problem into a ConfigError."""
    path = Path(path)
    try:
        text = path.read_text()
    except FileNotFoundError:
        raise ConfigError(path, "", "file not found") from None
    except OSError as exc:
        raise ConfigError(path, "", f"cannot read: {exc.strerror}") from None
    try:
        data = parse_yaml(text)
    except yaml.YAMLError as exc:
        mark = getattr(exc, "problem_mark", None)
        where = f"line {mark.line + 1}, column {mark.column + 1}: " if mark else ""
        problem = getattr(exc, "problem", None) or str(exc).splitlines()[0]
        raise ConfigError(path, "", f"malformed YAML: {where}{problem}") from None
    if data is None:
        data = {}
    if not isinstance(data, dict):
        raise ConfigError(path, "", f"expected a mapping at top level, got {type(data).__name__}")
    return data


def resolve_named(kind: str, name_or_path: str) -> Path:
    """A config file given by name (``config/<kind>/<name>.yaml``) or by path."""
    p = Path(name_or_path)
    if p.suffix in (".yaml", ".yml") and p.exists():
        return p
    directory = data_dir("config") / kind
    candidate = directory / f"{name_or_path}.yaml"
    if candidate.exists():
        return candidate
    known = sorted(f.stem for f in directory.glob("*.yaml"))
    raise ConfigError(f"config/{kind}", name_or_path,
                      f"unknown {kind.removesuffix('s')} name; known: {', '.join(known)}")


def ros_parameters(data: dict, source: str | Path, node: str | None = None) -> dict:
    """The ``ros__parameters`` mapping of a ROS 2 parameter file (``<node>: ros__parameters: {...}``)."""
    if node is not None and node in data:
        section = data[node]
        prefix = f"{node}."
    elif len(data) == 1:
        (prefix_node, section), = data.items()
        prefix = f"{prefix_node}."
    else:
        raise ConfigError(source, "", f"expected one top-level node name with ros__parameters, got {list(data)}")
    if not isinstance(section, dict) or "ros__parameters" not in section:
        raise ConfigError(source, prefix + "ros__parameters", "missing")
    params = section["ros__parameters"]
    if not isinstance(params, dict):
        raise ConfigError(source, prefix + "ros__parameters", "expected a mapping")
    return params


def check_keys(mapping: dict, allowed, source, prefix: str = "") -> None:
    """Reject keys not in ``allowed``, naming the first offender and the allowed set."""
    unknown = [k for k in mapping if k not in allowed]
    if unknown:
        raise ConfigError(source, prefix + str(unknown[0]), f"unknown key; allowed: {', '.join(sorted(allowed))}")


def as_float(value: Any, source, key: str, *, min_value: float | None = None, max_value: float | None = None,
             exclusive_min: bool = False) -> float:
    """A finite float within an optional range, or a ConfigError naming the key."""
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise ConfigError(source, key, f"expected a number, got {value!r}")
    value = float(value)
    if not math.isfinite(value):
        raise ConfigError(source, key, f"expected a finite number, got {value!r}")
    if min_value is not None and (value < min_value or (exclusive_min and value == min_value)):
        rel = ">" if exclusive_min else ">="
        raise ConfigError(source, key, f"must be {rel} {min_value}, got {value}")
    if max_value is not None and value > max_value:
        raise ConfigError(source, key, f"must be <= {max_value}, got {value}")
    return value


def as_vector(value: Any, source, key: str, length: int, *, min_value: float | None = None,
              exclusive_min: bool = False) -> np.ndarray:
    """A list of ``length`` finite numbers (a scalar is broadcast), or a ConfigError naming the key."""
    if isinstance(value, (int, float)) and not isinstance(value, bool):
        value = [value] * length
    if not isinstance(value, (list, tuple)):
        raise ConfigError(source, key, f"expected a list of {length} numbers, got {value!r}")
    if len(value) != length:
        raise ConfigError(source, key, f"expected a list of {length} numbers, got {len(value)}")
    out = np.empty(length)
    for i, v in enumerate(value):
        out[i] = as_float(v, source, f"{key}[{i}]", min_value=min_value, exclusive_min=exclusive_min)
    return out


def as_bool(value: Any, source, key: str) -> bool:
    if not isinstance(value, bool):
        raise ConfigError(source, key, f"expected true or false, got {value!r}")
    return value


def as_str(value: Any, source, key: str, choices=None) -> str:
    if not isinstance(value, str):
        raise ConfigError(source, key, f"expected a string, got {value!r}")
    if choices is not None and value not in choices:
        raise ConfigError(source, key, f"expected one of {', '.join(choices)}, got {value!r}")
    return value


def clock_interval_steps(rate_hz: float, physics_ns: int, source: str | Path, key: str = "clock_rate") -> int:
    """Physics steps between two ``/clock`` messages for a clock rate (Hz; 0 = every physics step).

    The sim publishes ``/clock`` at t = 0, after every physics step whose index is a multiple of
    this interval, and after the run's last step (so a follower always sees the end time). The
    clock period must be a whole multiple of the physics step, as in Gazebo.
    """
    if not (isinstance(rate_hz, (int, float)) and not isinstance(rate_hz, bool)) or not (rate_hz >= 0.0) \
            or math.isinf(rate_hz):
        raise ConfigError(source, key, f"must be a finite number of Hz >= 0 (0 = every physics step), got {rate_hz!r}")
    if rate_hz == 0.0:
        return 1
    steps = 1e9 / rate_hz / physics_ns
    if steps < 1.0 - 1e-9 or abs(steps - round(steps)) > 1e-6:
        raise ConfigError(source, key, f"{rate_hz:g} Hz: the clock period {1e3 / rate_hz:g} ms must be a whole "
                          f"multiple of the physics step {physics_ns / 1e6:g} ms")
    return int(round(steps))


def parameter_file(parameters: dict[str, dict]) -> str:
    """YAML text of a ROS 2 parameter file: ``{node: {ros__parameters: {...}}}``."""
    return yaml.safe_dump({node: {"ros__parameters": params} for node, params in parameters.items()},
                          default_flow_style=None, sort_keys=True)


def parameters_from_command(command: list[str]) -> dict:
    """``-p name:=value`` pairs of a node's command line as typed values (ROS parses them as YAML)."""
    out = {}
    for flag, arg in zip(command, command[1:]):
        if flag == "-p":
            name, _, value = arg.partition(":=")
            out[name] = yaml.safe_load(value)
    return out
