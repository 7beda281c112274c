"""Task files: shipped tasks, timeline, reference profiles, disturbances, validation of bad files."""
import copy
import json

import numpy as np
import pytest
import yaml

from panda_bench_sim.contract.config import ConfigError, data_dir
from panda_bench_sim.contract.panda import P1_LEFT_BIN, P2_PLACE, P3_RIGHT_BIN, QD_MAX, READY_POSE
from panda_bench_sim.contract.trajectory import quintic_schedule, step_schedule
from panda_bench_sim.kinematics import Kinematics
from panda_bench_tasks.task import STEP_RAMP_NS, WrenchEvent, check_task, load_task, main, task_events, task_summary

TASK_DIR = data_dir("config") / "tasks"
SHIPPED = sorted(p.stem for p in TASK_DIR.glob("*.yaml"))
ORDER = ["initial", "right_shelf", "place", "left_shelf", "place", "initial"]
# Pick and place timeline: hold 3 s, then 5 × (move 2 s, hold 3 s). Times are whole nanoseconds; seconds
# are ns · 1e-9, the conversion ros_io and events use, so the test compares like with like.
STARTS_NS = [0, 3, 5, 8, 10, 13, 15, 18, 20, 23, 25]
STARTS_NS = [s * 1_000_000_000 for s in STARTS_NS]
STARTS = [ns * 1e-9 for ns in STARTS_NS]
MOVE_STARTS = STARTS[1::2]
MOVE_ENDS = STARTS[2::2]
KIN = Kinematics.from_urdf(data_dir("urdf") / "panda.urdf")


BENCHMARK_TASKS = ("pick_and_place", "pick_and_place_step", "robustness")


def test_the_three_tasks_of_the_issue_are_shipped():
    assert set(BENCHMARK_TASKS) <= set(SHIPPED)


@pytest.mark.parametrize("name", SHIPPED)
def test_every_shipped_task_loads(name):
    task = load_task(name)
    path = TASK_DIR / f"{name}.yaml"
    assert task.name == name and task.source == str(path)
    assert task.text == path.read_text()
    if name in BENCHMARK_TASKS:  # room to settle (AIC, MRAC), yet a suite of minutes on two cores
        assert 25.0 <= task.duration_s <= 30.0
    else:  # short tasks for tuning objectives
        assert 0.0 < task.duration_s <= 30.0
    np.testing.assert_array_equal(task.initial_pose, task.trajectory.sample(0.0)[0])
    json.dumps(task_summary(task))
    assert check_task(path).duration_ns == task.duration_ns  # by path as well as by name


def test_pick_and_place_poses_come_from_the_reference():
    task = load_task("pick_and_place")
    np.testing.assert_allclose(task.poses["initial"], READY_POSE, rtol=0, atol=1e-15)
    np.testing.assert_array_equal(task.poses["right_shelf"], P3_RIGHT_BIN)
    np.testing.assert_array_equal(task.poses["place"], P2_PLACE)
    np.testing.assert_array_equal(task.poses["left_shelf"], P1_LEFT_BIN)
    assert task.sequence == tuple(ORDER)


@pytest.mark.parametrize("name", ["pick_and_place", "pick_and_place_step", "robustness"])
def test_timeline(name):
    task = load_task(name)
    assert [s.start_s for s in task.segments] == STARTS
    assert task.segment_starts_ns == tuple(STARTS_NS)
    assert [s.kind for s in task.segments] == ["hold"] + ["move", "hold"] * 5
    assert [s.pose for s in task.segments] == ["initial"] + [p for p in ORDER[1:] for _ in range(2)]
    assert task.duration_ns == 28_000_000_000 and task.duration_s == 28.0
    assert task.segment_bounds_ns(0) == (0, 3_000_000_000)
    assert task.segment_bounds_ns(len(STARTS) - 1) == (25_000_000_000, 28_000_000_000)


def test_quintic_reference_reaches_each_pose_at_rest():
    task = load_task("pick_and_place")
    traj = task.trajectory
    assert traj.interpolation == "quintic"
    for t0, t1, pose_from, pose_to in zip(MOVE_STARTS, MOVE_ENDS, ORDER[:-1], ORDER[1:]):
        q, qd, qdd = traj.sample(t1)
        np.testing.assert_array_equal(q, task.poses[pose_to])
        np.testing.assert_array_equal(qd, 0.0)
        np.testing.assert_array_equal(qdd, 0.0)
        q, qd, _ = traj.sample(t1 - 1e-6)  # arriving: nearly there, nearly at rest
        np.testing.assert_allclose(q, task.poses[pose_to], atol=1e-12)
        np.testing.assert_allclose(qd, 0.0, atol=1e-9)
        np.testing.assert_array_equal(traj.sample(t0)[0], task.poses[pose_from])
        _, qd_mid, _ = traj.sample(0.5 * (t0 + t1))  # min-jerk peak speed 1.875 Δ/T at mid-move
        np.testing.assert_allclose(qd_mid, 1.875 * (task.poses[pose_to] - task.poses[pose_from]) / (t1 - t0),
                                   atol=1e-9)
        assert (np.abs(qd_mid) < QD_MAX).all()
    # Same points the shared builder makes for equal move times: one sampler, one answer.
    ref = quintic_schedule([0.0, 3.0, 8.0, 13.0, 18.0, 23.0], [task.poses[p] for p in ORDER], 2.0)
    ts = np.linspace(-1.0, 29.0, 3001)
    for a, b in zip(traj.sample_many(ts), ref.sample_many(ts)):
        np.testing.assert_allclose(a, b, rtol=0, atol=1e-12)


def test_step_reference_switches_with_the_1ms_ramp():
    task = load_task("pick_and_place_step")
    traj = task.trajectory
    assert traj.interpolation == "linear" and STEP_RAMP_NS == 1_000_000
    for ns, pose_from, pose_to in zip(STARTS_NS[1::2], ORDER[:-1], ORDER[1:]):
        q_from, q_to = task.poses[pose_from], task.poses[pose_to]
        np.testing.assert_array_equal(traj.sample((ns - 1000) * 1e-9)[0], q_from)
        np.testing.assert_array_equal(traj.sample(ns * 1e-9)[0], q_from)
        np.testing.assert_allclose(traj.sample((ns + 500_000) * 1e-9)[0], 0.5 * (q_from + q_to), atol=1e-9)
        np.testing.assert_array_equal(traj.sample((ns + 1_000_000) * 1e-9)[0], q_to)
        np.testing.assert_array_equal(traj.sample((ns + 4_999_000_000) * 1e-9)[0], q_to)  # held move_time + dwell
    np.testing.assert_array_equal(traj.segment_starts(), [0.0] + MOVE_STARTS)
    ref = step_schedule([0.0, 3.0, 8.0, 13.0, 18.0, 23.0], [task.poses[p] for p in ORDER])
    ts = np.linspace(-1.0, 29.0, 3001)
    np.testing.assert_allclose(traj.sample_many(ts)[0], ref.sample_many(ts)[0], rtol=0, atol=1e-12)


def test_trajectory_message_round_trip_is_exact():
    from panda_bench_sim.contract.messages import trajectory_from_msg, trajectory_to_msg

    for name in ("pick_and_place", "pick_and_place_step"):
        traj = load_task(name).trajectory
        back = trajectory_from_msg(trajectory_to_msg(traj, 0))
        np.testing.assert_array_equal(back.times, traj.times)
        np.testing.assert_array_equal(back.positions, traj.positions)
        assert back.interpolation == traj.interpolation
        ts = np.linspace(0, 28, 2801)
        for a, b in zip(back.sample_many(ts), traj.sample_many(ts)):
            np.testing.assert_array_equal(a, b)


def test_robustness_disturbances_are_start_end_pairs_during_moves():
    task = load_task("robustness")
    assert [w.stamp_ns for w in task.disturbances] == [4_000_000_000, 4_100_000_000, 14_000_000_000, 14_100_000_000]
    assert [w.link for w in task.disturbances] == ["panda_link7"] * 2 + ["panda_link5"] * 2
    assert all(isinstance(w, WrenchEvent) for w in task.disturbances)
    starts, ends = task.disturbances[0::2], task.disturbances[1::2]
    assert [w.is_end for w in task.disturbances] == [False, True, False, True]
    for s, e in zip(starts, ends):
        assert np.linalg.norm(s.force) == pytest.approx(40.0)
        assert e.force == (0.0, 0.0, 0.0) and e.torque == (0.0, 0.0, 0.0)
    for p in task.pushes:  # each push lands inside a move segment
        seg = max(i for i, ns in enumerate(task.segment_starts_ns) if ns <= p.start_ns)
        assert task.segments[seg].kind == "move"
        assert p.end_ns <= task.segment_bounds_ns(seg)[1]
        assert p.direction == "opposite_motion"


def test_opposite_motion_pushes_against_the_links_reference_velocity():
    task = load_task("robustness")
    for p in task.pushes:
        q, qd, _ = task.trajectory.sample(p.start_ns * 1e-9)
        v = KIN.velocities_many(q[None], qd[None], p.link, "com")[0]
        assert np.linalg.norm(v) > 0.1  # mid-move: clearly moving
        f = np.array(p.force)
        assert np.dot(f / np.linalg.norm(f), v / np.linalg.norm(v)) < -0.99


def test_task_events_schedule():
    task = load_task("robustness")
    evs = task_events(task)
    assert [e.stamp_ns for e in evs] == sorted(e.stamp_ns for e in evs)
    segs = [e for e in evs if e.event == "segment_start"]
    assert [e.stamp_ns for e in segs] == list(task.segment_starts_ns)
    assert segs[3].fields == {"index": 3, "pose": "place", "kind": "move"}
    assert segs[4].fields == {"index": 4, "pose": "place", "kind": "hold"}
    dist = [(e.stamp_ns, e.event, e.fields["link"]) for e in evs if e.event.startswith("disturbance")]
    assert dist == [(4_000_000_000, "disturbance_start", "panda_link7"),
                    (4_100_000_000, "disturbance_end", "panda_link7"),
                    (14_000_000_000, "disturbance_start", "panda_link5"),
                    (14_100_000_000, "disturbance_end", "panda_link5")]
    assert evs[-1].event == "task_finished" and evs[-1].stamp_ns == task.duration_ns


# ---------------------------------------------------------------------- custom and bad files
BASE = yaml.safe_load((TASK_DIR / "pick_and_place.yaml").read_text())


def _write(tmp_path, edit=None, text=None):
    path = tmp_path / "task.yaml"
    if text is None:
        data = copy.deepcopy(BASE)
        if edit is not None:
            edit(data)
        text = yaml.safe_dump(data, sort_keys=False)
    path.write_text(text)
    return path


def test_repetitions_and_per_entry_overrides(tmp_path):
    def edit(d):
        d["repetitions"] = 2
        d["sequence"][2] = {"pose": "place", "move_time": 3.0, "dwell": 0.5}
    task = load_task(_write(tmp_path, edit))
    assert task.sequence == tuple(ORDER[:1] + ORDER[1:] * 2)
    # 3 + 2 × (4 × (2 + 3) + (3 + 0.5))
    assert task.duration_ns == 50_000_000_000
    s = task.segments
    assert task.segment_starts_ns[2:6] == (5_000_000_000, 8_000_000_000, 11_000_000_000, 11_500_000_000)
    assert (s[2].pose, s[3].pose, s[4].pose, s[5].pose) == ("right_shelf", "place", "place", "left_shelf")
    assert (s[2].kind, s[3].kind, s[4].kind, s[5].kind) == ("hold", "move", "hold", "move")


def test_world_frame_force_is_used_as_given(tmp_path):
    def edit(d):
        d["disturbances"] = [{"link": "panda_link6", "start": 3.5, "duration": 0.2, "force": [0, 0, -30],
                              "torque": [0, 1, 0]}]
    task = load_task(_write(tmp_path, edit))
    assert task.disturbances == (WrenchEvent(3_500_000_000, "panda_link6", (0.0, 0.0, -30.0), (0.0, 1.0, 0.0)),
                                 WrenchEvent(3_700_000_000, "panda_link6", (0.0, 0.0, 0.0), (0.0, 0.0, 0.0)))
    assert task.pushes[0].direction == "world"


def _set(path, value):
    def edit(d):
        node = d
        for k in path[:-1]:
            node = node[k]
        node[path[-1]] = value
    return edit


def _push(**fields):
    base = {"link": "panda_link7", "start": 4.0, "duration": 0.1, "magnitude": 40.0}
    base.update(fields)
    return {k: v for k, v in base.items() if v is not None}


BAD = {
    "unknown top-level key": (_set(["speed"], 1.0), "speed", "unknown key"),
    "unknown profile": (_set(["profile"], "cubic"), "profile", "expected one of quintic, step"),
    "unknown pose in sequence": (_set(["sequence", 2], "middle"), "sequence[2]", "unknown pose 'middle'"),
    "unknown pose in entry": (_set(["sequence", 2], {"pose": "middle"}), "sequence[2].pose", "unknown pose"),
    "unknown entry key": (_set(["sequence", 1], {"pose": "right_shelf", "speed": 2}), "sequence[1].speed",
                          "unknown key"),
    "move on the first entry": (_set(["sequence", 0], {"pose": "initial", "move_time": 1.0}),
                                "sequence[0].move_time", "no move"),
    "same pose twice": (_set(["sequence", 2], "right_shelf"), "sequence[2]", "same pose"),
    "pose of 6 numbers": (_set(["poses", "place"], [0, 0.2, 0, -1, 0, 1.2]), "poses.place", "7 joint positions"),
    "pose outside joint limits": (_set(["poses", "place", 3], 0.1), "poses.place[3]", "panda_joint4 = 0.1 rad"),
    "non-numeric pose value": (_set(["poses", "place", 1], "zero"), "poses.place[1]", "expected a number"),
    "move_time zero": (_set(["move_time"], 0.0), "move_time", "must be > 0"),
    "dwell negative": (_set(["dwell"], -1.0), "dwell", "must be > 0"),
    "entry dwell zero": (_set(["sequence", 3], {"pose": "left_shelf", "dwell": 0}), "sequence[3].dwell", "must be > 0"),
    "move too fast": (_set(["move_time"], 0.5), "move_time", "above its 2.175 rad/s limit"),
    "step move within ramp": (lambda d: d.update(profile="step", move_time=0.001), "move_time", "1 ms ramp"),
    "repetitions zero": (_set(["repetitions"], 0), "repetitions", "must be >= 1"),
    "repetitions fractional": (_set(["repetitions"], 1.5), "repetitions", "whole number"),
    "repetition moves to itself": (lambda d: d.update(sequence=["initial", "place", "left_shelf", "place"],
                                                      repetitions=2), "repetitions", "to itself"),
    "unknown disturbance key": (_set(["disturbances"], [_push(strength=3)]), "disturbances[0].strength", "unknown key"),
    "unknown link": (_set(["disturbances"], [_push(link="panda_link9")]), "disturbances[0].link",
                     "unknown link 'panda_link9'"),
    "fixed link": (_set(["disturbances"], [_push(link="panda_link0")]), "disturbances[0].link", "never moves"),
    "non-numeric force": (_set(["disturbances"], [_push(magnitude=None, force=[0, "up", 0])]),
                          "disturbances[0].force[1]", "expected a number"),
    "force of 2 numbers": (_set(["disturbances"], [_push(magnitude=None, force=[0, 1])]), "disturbances[0].force",
                           "3 numbers"),
    "scalar force": (_set(["disturbances"], [_push(magnitude=None, force=40)]), "disturbances[0].force", "3 numbers"),
    "zero force": (_set(["disturbances"], [_push(magnitude=None, force=[0, 0, 0])]), "disturbances[0].force",
                   "zero wrench"),
    "force and magnitude": (_set(["disturbances"], [_push(force=[0, 0, 1])]), "disturbances[0]", "not both"),
    "neither force nor magnitude": (_set(["disturbances"], [_push(magnitude=None)]), "disturbances[0]",
                                    "exactly one of force"),
    "non-numeric magnitude": (_set(["disturbances"], [_push(magnitude="strong")]), "disturbances[0].magnitude",
                              "expected a number"),
    "unknown direction": (_set(["disturbances"], [_push(direction="along_motion")]), "disturbances[0].direction",
                          "opposite_motion"),
    "push while holding": (_set(["disturbances"], [_push(start=0.5)]), "disturbances[0].direction", "does not move"),
    "missing start": (_set(["disturbances"], [_push(start=None)]), "disturbances[0].start", "missing"),
    "too short": (_set(["disturbances"], [_push(duration=0.0001)]), "disturbances[0].duration", "physics step"),
    "starts not increasing": (_set(["disturbances"], [_push(start=14.0), _push(start=4.0)]), "disturbances[1].start",
                              "strictly increase"),
    "overlapping": (_set(["disturbances"], [_push(start=4.0, duration=0.5), _push(start=4.3)]),
                    "disturbances[1].start", "overlaps disturbances[0]"),
    "after the end": (_set(["disturbances"], [_push(start=28.0, magnitude=None, force=[1, 0, 0])]),
                      "disturbances[0].start", "not before the task's end"),
    "ends after the end": (_set(["disturbances"], [_push(start=27.95, magnitude=None, force=[1, 0, 0])]),
                           "disturbances[0].duration", "after the task's end"),
    "disturbances not a list": (_set(["disturbances"], {"link": "panda_link7"}), "disturbances", "expected a list"),
}


@pytest.mark.parametrize("case", sorted(BAD))
def test_bad_task_file_names_file_and_key(tmp_path, case):
    edit, key, problem = BAD[case]
    path = _write(tmp_path, edit)
    with pytest.raises(ConfigError) as info:
        load_task(path)
    msg = str(info.value)
    assert "\n" not in msg
    assert msg.startswith(f"{path}: {key}: "), msg
    assert problem in msg, msg


def test_malformed_yaml_and_unknown_name(tmp_path):
    path = _write(tmp_path, text="poses: {initial: [0, 1\nsequence: [a, b]\n")
    with pytest.raises(ConfigError, match=r"task\.yaml: malformed YAML: line \d+"):
        load_task(path)
    with pytest.raises(ConfigError, match="unknown task name; known: .*pick_and_place"):
        load_task("no_such_task")


def test_cli_check_exits_2_with_one_line(tmp_path, capsys):
    path = _write(tmp_path, _set(["poses", "place", 3], 0.1))
    assert main([str(path)]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and f"{path}: poses.place[3]: " in err
    assert main(["robustness"]) == 0
    assert json.loads(capsys.readouterr().out)["duration_s"] == 28.0
