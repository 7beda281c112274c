"""A run held in memory as its bag would hold it, so the run is analysed where it ran (``RunSpec.analyze``).

The in-process engine hands this object what it writes to the bag: the single messages (events, the
reference; their CDR payloads, as written) and the 1 kHz rows of every block (the arrays the payloads are
encoded from). :meth:`HeldRun.run_data` then gives the analysis the :class:`RunData` that reading the bag
would give (:func:`panda_bench_analysis.bag.run_from_arrays`; test_held_run checks every field and the
metrics against the bag's), without writing a file or decoding one. Tuning holds its runs this way and
writes no bags unless asked to.
"""
from __future__ import annotations

from collections import defaultdict
from pathlib import Path

import numpy as np

from panda_bench_analysis.bag import RunData, run_from_arrays
from panda_bench_sim.contract.bag_format import has_ground_truth, metadata_json, parse_metadata_json
from panda_bench_sim.contract.panda import N_JOINTS
from panda_bench_sim.contract.topics import (
    CLOCK,
    EFFORT_COMMAND,
    EVENTS,
    GROUND_TRUTH,
    JOINT_STATES,
    REFERENCE,
    RUN_TOPICS,
    absolute,
)


class HeldRun:
    """One run's bag contents in memory: its configuration and status as the bag's metadata reads back,
    its events and reference as payloads, its 1 kHz streams as arrays."""

    def __init__(self, path: Path, config: dict):
        self.path = Path(path)
        self.config = parse_metadata_json(metadata_json(config))  # what the bag's metadata gives back
        self.status: dict | None = None
        self.counts: dict[str, int] = defaultdict(int)
        self.events: list[tuple[bytes, int]] = []
        self.reference: bytes | None = None
        self.state_topic, self.state_labels = "", ()
        self._measured: list[tuple] = []  # per block: stamps, q, q̇, τ applied (as /joint_states)
        self._truth: list[np.ndarray] = []  # per block: (2, n, 7) true q, q̇ (as /ground_truth/joint_states)
        self._commands: list[tuple] = []  # per block: stamps, τ commanded
        self._states: list[np.ndarray] = []  # per block: rows of <controller>/state (stamp s first)

    def open(self, state_topic: str, state_labels) -> None:
        """The run's controller state stream; the topics counted from zero, as RunBag opens them."""
        self.state_topic, self.state_labels = absolute(state_topic), tuple(state_labels)
        topics = list(RUN_TOPICS) + [state_topic] + ([GROUND_TRUTH] if has_ground_truth(self.config) else [])
        for topic in topics:
            self.counts[absolute(topic)] += 0

    def write(self, topic: str, data, log_time: int) -> None:
        """A single message, as ``RunBag.write`` takes it (the engine always gives the log time)."""
        self.counts[absolute(topic)] += 1
        if topic == EVENTS:
            self.events.append((bytes(data), int(log_time)))
        elif topic == REFERENCE:
            self.reference = bytes(data)

    def block(self, stamps, rows, n_measured: int, n_effort: int, truth, state_stamps, state_rows,
              n_clock: int) -> None:
        """One block of 1 kHz rows (the engine's buffers, copied): ``rows[:, 0..2]`` are /joint_states'
        q, q̇, τ of the first ``n_measured`` ticks, ``rows[:, 3]`` the commands of the first ``n_effort``."""
        n, m, k = n_measured, n_effort, len(state_stamps)
        self._measured.append((stamps[:n].copy(), rows[:n, 0].copy(), rows[:n, 1].copy(), rows[:n, 2].copy()))
        self._commands.append((stamps[:m].copy(), rows[:m, 3].copy()))
        if truth is not None:
            self._truth.append(truth[:2, :n].copy())
        self._states.append(state_rows[:k].copy())
        counts = self.counts
        counts[absolute(JOINT_STATES)] += n
        counts[absolute(EFFORT_COMMAND)] += m
        counts[self.state_topic] += k
        counts[absolute(CLOCK)] += n_clock
        if truth is not None:
            counts[absolute(GROUND_TRUTH)] += n

    def set_status(self, status: dict) -> None:
        self.status = parse_metadata_json(metadata_json(status))

    def run_data(self) -> RunData:
        """The run as :func:`~panda_bench_analysis.bag.load_bag` would read it from its bag."""
        def joined(parts, i, width=None):
            arrays = [p[i] for p in parts]
            if arrays:
                return np.concatenate(arrays)
            return np.empty(0, dtype=np.int64) if width is None else np.empty((0, width))

        n_joints = N_JOINTS
        stamps = joined(self._measured, 0)
        truth = None
        if self._truth:
            both = np.concatenate(self._truth, axis=1)
            truth = (both[0], both[1])
        states = np.concatenate(self._states) if self._states else np.empty((0, 1 + len(self.state_labels)))
        state_streams = {self.state_topic: (states[:, 0], self.state_labels, states[:, 1:])} if len(states) else {}
        return run_from_arrays(self.path, self.config, self.status, stamps, joined(self._measured, 1, n_joints),
                               joined(self._measured, 2, n_joints), joined(self._measured, 3, n_joints),
                               joined(self._commands, 0), joined(self._commands, 1, n_joints), self.reference,
                               self.events, state_streams, dict(self.counts), truth)
