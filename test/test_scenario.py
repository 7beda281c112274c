"""Scenarios without DDS: loader and bad files, seeded streams, the ideal plant, mismatch, payload, the engine."""
from __future__ import annotations

import hashlib
import subprocess
from pathlib import Path

import numpy as np
import pytest

from panda_bench_sim import scenario as sc
from panda_bench_sim.contract.panda import READY_POSE
from panda_bench_sim.core import PandaPlant, load_preset, nominal_model

SHIPPED = ("ideal", "sensor_noise", "delay", "payload", "mismatch", "realistic", "realistic_raw", "realistic_libfranka",
           "franka_strict")
# 0.3 s: hold the ready pose, a small 0.1 s move, hold (the cheapest task that runs every controller).
HOLD_TASK = """
description: hold, small move, hold
poses:
  initial: [0.0, -0.7853981633974483, 0.0, -2.356194490192345, 0.0, 1.5707963267948966, 0.7853981633974483]
  near: [0.02, -0.7653981633974483, 0.0, -2.336194490192345, 0.0, 1.5707963267948966, 0.7853981633974483]
sequence: [initial, near]
move_time: 0.1
dwell: 0.1
"""


def write(tmp_path: Path, text: str, name: str = "scenario.yaml") -> Path:
    path = tmp_path / name
    path.write_text(text)
    return path


@pytest.fixture(scope="module")
def hold_task(tmp_path_factory) -> Path:
    path = tmp_path_factory.mktemp("task") / "hold.yaml"
    path.write_text(HOLD_TASK)
    return path


# ------------------------------------------------------------------------------------ files
@pytest.mark.parametrize("name", SHIPPED)
def test_shipped_scenarios_load_with_a_sourced_comment(name):
    scenario = sc.load_scenario(name)
    assert scenario.name == name and scenario.text.startswith("#")  # every file says where its numbers come from
    assert scenario.description
    exact = scenario.sensors.exact and scenario.actuation.exact and scenario.mismatch.exact
    assert exact == (name in ("ideal", "payload")) and (scenario.payload is not None) == (name == "payload")


@pytest.mark.parametrize("text, key, problem", [
    ("sensors: {position_noise_sd: 0.1}\n", "sensors.position_noise_sd", "unknown key"),
    ("sensor: {}\n", "sensor", "unknown key"),
    ("sensors: {position_noise_std: -1.0e-4}\n", "sensors.position_noise_std[0]", "must be >= 0.0"),
    ("sensors: {velocity_noise_std: [0, 0, 0, -1, 0, 0, 0]}\n", "sensors.velocity_noise_std[3]", "must be >= 0.0"),
    ("actuation: {delay_ticks: 2.5}\n", "actuation.delay_ticks", "whole number of control ticks"),
    ("actuation: {command_filter_hz: 0}\n", "actuation.command_filter_hz", "must be > 0"),
    ("interface: torque\n", "interface", "expected one of raw, fci"),
    ("payload: {mass: 1.0, com: [0, 0, 0.1], inertia: {ixx: 0.01, iyy: 0.01, izz: 0.01, ixy: 0.02}}\n",
     "payload.inertia", "not positive definite"),
    ("payload: {mass: 1.0, com: [0, 0, 0.1], inertia: {ixx: 0.001, iyy: 0.001, izz: 0.01}}\n",
     "payload.inertia", "triangle inequality"),
    ("pushes: {count: 2, links: [panda_link5], force: [10, 20], duration: [0.1, 0.6], window: [1, 2]}\n",
     "pushes.duration", "pushes would overlap"),
])
def test_bad_scenario_file_stops_before_any_process_with_one_line(tmp_path, hold_task, monkeypatch, capsys, text,
                                                                  key, problem):
    from panda_bench_tasks import cli as launcher

    path = write(tmp_path, text)

    def no_process(*args, **kwargs):
        raise AssertionError("a process was started for a bad scenario file")

    monkeypatch.setattr(subprocess, "Popen", no_process)
    code = launcher.main(["run", "--controller", "aic", "--task", str(hold_task), "--scenario", str(path),
                          "--out", str(tmp_path / "out"), "--quiet"])
    err = capsys.readouterr().err
    assert code == 2
    assert err.count("\n") == 1 and str(path) in err and f": {key}: " in err and problem in err, err
    assert not (tmp_path / "out").exists()


def test_unknown_scenario_name_and_negative_seed_exit_2(tmp_path, hold_task, capsys):
    from panda_bench_tasks import cli as launcher

    assert launcher.main(["run", "--controller", "aic", "--task", str(hold_task), "--scenario", "no_such",
                          "--out", str(tmp_path)]) == 2
    assert "config/scenarios: no_such: unknown scenario name; known: delay, franka_strict, ideal, mismatch" in \
        capsys.readouterr().err
    assert launcher.main(["run", "--controller", "aic", "--task", str(hold_task), "--seed", "-1",
                          "--out", str(tmp_path)]) == 2
    assert "--seed: -1: seed must be a whole number >= 0" in capsys.readouterr().err


# ------------------------------------------------------------------------------------ seeds
def test_each_purpose_has_its_own_stream(tmp_path):
    pushes = ("pushes: {count: 2, links: [panda_link4, panda_link7], force: [20, 40], duration: [0.05, 0.1], "
              "window: [1.0, 3.0]}\n")
    alone = sc.draw(sc.load_scenario(str(write(tmp_path, pushes, "a.yaml"))), seed=7)
    more = sc.load_scenario(str(write(tmp_path, pushes + "mismatch: {mass_range: 0.2}\ninitial_offset: 0.05\n",
                                      "b.yaml")))
    with_more = sc.draw(more, seed=7)
    assert alone.pushes == with_more.pushes  # switching other perturbations on moves no push
    assert not np.array_equal(with_more.mass_scale, np.ones(7)) and with_more.initial_offset.any()
    other_seed = sc.draw(more, seed=8)
    assert other_seed.pushes != with_more.pushes and not np.array_equal(other_seed.mass_scale, with_more.mass_scale)
    for p in with_more.pushes:
        assert p.link in ("panda_link4", "panda_link7") and 20 <= np.linalg.norm(p.force) <= 40
        assert 1e9 <= p.start_ns < p.end_ns <= 3e9 and 0.05e9 <= p.end_ns - p.start_ns <= 0.1e9
        assert p.start_ns % 1_000_000 == 0 and p.end_ns % 1_000_000 == 0
    assert with_more.pushes[0].end_ns <= 2e9 <= with_more.pushes[1].start_ns  # one push per window slice
    # Position noise does not depend on whether velocity noise is drawn too.
    a = sc.SensorRuntime(sc.SensorModel(position_noise_std=np.full(7, 1e-3)), 3, 0.001)
    b = sc.SensorRuntime(sc.SensorModel(position_noise_std=np.full(7, 1e-3), velocity_noise_std=np.full(7, 1.0)),
                         3, 0.001)
    z = np.zeros(7)
    for _ in range(5):
        assert np.array_equal(a.measure(z, z)[0], b.measure(z, z)[0])


# ------------------------------------------------------------------------------------ plant core
def drive(plant: PandaPlant, ticks: int = 300):
    """Gravity plus a sine on every joint; (truth q, measured q, measured q̇, applied τ) per tick."""
    plant.reset(READY_POSE)
    g = plant.gravity(READY_POSE)
    out = []
    for k in range(ticks):
        q_true = plant.state()[0]
        q, qd, tau = plant.measure()
        out.append((q_true, q, qd, tau))
        plant.set_effort(g + 3.0 * np.sin(0.05 * k + np.arange(7)))
        plant.step()
    plant.close()
    return [np.array(x) for x in zip(*out)]


def test_ideal_scenario_is_todays_plant_bit_for_bit():
    preset = load_preset("gaz2019")
    before = drive(PandaPlant(preset))
    ideal = PandaPlant(preset, scenario=sc.load_scenario("ideal"), seed=5)
    assert ideal._sensors is None and ideal._actuation is None and ideal.draws.pushes == ()
    after = drive(ideal)
    for a, b in zip(before, after):
        assert np.array_equal(a, b)


def test_estimated_velocity_is_the_filtered_finite_difference():
    model = sc.SensorModel(velocity_cutoff_hz=100.0)
    runtime = sc.SensorRuntime(model, 0, 0.001)
    alpha = 1.0 - np.exp(-2 * np.pi * 100.0 * 0.001)
    q = np.zeros(7)
    assert np.array_equal(runtime.measure(q, np.ones(7))[1], np.zeros(7))  # not the simulator's velocity
    v = np.zeros(7)
    for k in range(1, 50):  # a 1 rad/s ramp: the estimate converges to 1 with the filter's time constant
        q = np.full(7, 0.001 * k)
        v = v + alpha * (1.0 - v)
        np.testing.assert_allclose(runtime.measure(q, np.zeros(7))[1], v, rtol=1e-9)
    assert v[0] > 0.95


def test_mismatch_plant_masses_are_the_drawn_ones_and_the_model_is_nominal():
    preset = load_preset("gaz2019")
    scenario = sc.load_scenario("mismatch")
    plant = PandaPlant(preset, scenario=scenario, seed=11)
    model = nominal_model("gaz2019", scenario)
    nominal = PandaPlant(preset)
    draws = sc.draw(scenario, 11)
    assert np.all(np.abs(draws.mass_scale - 1) <= 0.2) and np.ptp(draws.mass_scale) > 0.05
    for i in range(7):
        link = f"panda_link{i + 1}"
        m0, inertia0 = nominal.link_dynamics(link)
        m, inertia = plant.link_dynamics(link)
        assert m == pytest.approx(m0 * draws.mass_scale[i], rel=1e-12)
        np.testing.assert_allclose(np.sort(inertia), np.sort(inertia0) * draws.inertia_scale[i], rtol=1e-6)
        assert model.link_dynamics(link)[0] == m0  # the controllers' model keeps the published mass
    q = READY_POSE
    assert not np.allclose(plant.gravity(q), model.gravity(q), atol=0.05)
    ideal_model = nominal_model("gaz2019")
    np.testing.assert_array_equal(model.gravity(q), ideal_model.gravity(q))  # exactly the ideal run's model
    # ... which is PyBullet's nominal arm to rounding (compiled Newton–Euler against calculateInverseDynamics)
    np.testing.assert_allclose(model.gravity(q), nominal.gravity(q), rtol=0, atol=1e-12)
    for p in (plant, nominal, model, ideal_model):
        p.close()


def test_payload_is_in_the_plant_and_in_the_model_only_when_known(tmp_path):
    body = ("payload: {mass: 1.0, com: [0, 0, 0.1], inertia: {ixx: 1.667e-3, iyy: 1.667e-3, izz: 1.667e-3}, "
            "known: %s}\n")
    unknown = sc.load_scenario(str(write(tmp_path, body % "false", "u.yaml")))
    known = sc.load_scenario(str(write(tmp_path, body % "true", "k.yaml")))
    preset = load_preset("gaz2019")
    plant = PandaPlant(preset, scenario=unknown)
    ideal = nominal_model("gaz2019")
    assert plant.link_dynamics("panda_scenario_payload")[0] == 1.0
    np.testing.assert_array_equal(nominal_model("gaz2019", unknown).gravity(READY_POSE), ideal.gravity(READY_POSE))
    np.testing.assert_allclose(nominal_model("gaz2019", known).gravity(READY_POSE), plant.gravity(READY_POSE),
                               atol=1e-12)
    assert np.abs(plant.gravity(READY_POSE) - ideal.gravity(READY_POSE)).max() > 0.5
    # robot_description is the plant's URDF: the payload link is in it; an ideal plant's is the preset's file.
    assert 'name="panda_scenario_payload"' in plant.robot_description()
    assert PandaPlant(preset).robot_description() == preset.urdf_path.read_text()


def test_gazebo_reference_inertia_of_links_3_and_5_survives_pybullet():
    """The published tensors are not positive definite and PyBullet zeroed them; the preset's URDF now
    carries the nearest valid ones, and PyBullet keeps every link's tensor as written."""
    import xml.etree.ElementTree as ET

    import pybullet

    preset = load_preset("gazebo_reference")
    model = nominal_model("gazebo_reference")
    links = {link.get("name"): link for link in ET.parse(preset.urdf_path).getroot().iter("link")}
    b = model._physics
    for i in range(1, 8):
        name = f"panda_link{i}"
        inertia = links[name].find("inertial/inertia").attrib
        t = {k: float(v) for k, v in inertia.items()}
        written = np.array([[t["ixx"], t["ixy"], t["ixz"]], [t["ixy"], t["iyy"], t["iyz"]],
                            [t["ixz"], t["iyz"], t["izz"]]])
        info = pybullet.getDynamicsInfo(b.body, b.link_index[name], physicsClientId=b.client)
        rot = np.array(pybullet.getMatrixFromQuaternion(info[4])).reshape(3, 3)
        held = rot @ np.diag(info[2]) @ rot.T
        assert np.linalg.eigvalsh(written).min() > 0, name
        np.testing.assert_allclose(held, written, atol=1e-8, err_msg=name)
    model.close()


# ------------------------------------------------------------------------------------ engine
def _digest(bag: Path, topic: str) -> str:
    from rosbags.highlevel import AnyReader

    with AnyReader([bag]) as reader:
        conns = [c for c in reader.connections if c.topic == topic]
        data = sorted((t, bytes(raw)) for _, t, raw in reader.messages(connections=conns))
    return hashlib.sha256(b"".join(raw for _, raw in data)).hexdigest() if data else ""


def test_engine_records_truth_scenario_and_draws(tmp_path, hold_task):
    from panda_bench_analysis.bag import load_bag
    from panda_bench_tasks.run_model import RunSpec
    from panda_bench_tasks.runner import run_one

    spec = RunSpec("joint_position_controller", str(hold_task), scenario="realistic", seed=4, engine="inprocess",
                   out=tmp_path, quiet=True)
    result = run_one(spec)
    assert result.status == "completed", result.reason
    assert spec.run_name == "joint_position_controller-hold-realistic-s4"
    run = load_bag(result.bag)
    cfg = run.config["scenario"]
    assert run.config["seed"] == 4 and cfg["name"] == "realistic" and cfg["text"] == sc.load_scenario("realistic").text
    assert cfg["draws"] == sc.draw(sc.load_scenario("realistic"), 4).as_dict()
    assert run.truth and run.scenario == "realistic" and run.topic_counts["/ground_truth/joint_states"] == 300
    error = run.q_measured - run.q
    assert 0 < np.abs(error).max() < 1e-4 and not np.array_equal(run.qd_measured, run.qd)
    # Same seed again: the same bag; another seed: other measurements.
    again = run_one(RunSpec("joint_position_controller", str(hold_task), scenario="realistic", seed=4,
                            engine="inprocess", out=tmp_path / "again", quiet=True))
    for topic in ("/joint_states", "/ground_truth/joint_states", "/effort_command"):
        assert _digest(Path(again.bag), topic) == _digest(Path(result.bag), topic), topic
    other = run_one(RunSpec("joint_position_controller", str(hold_task), scenario="realistic", seed=5,
                            engine="inprocess", out=tmp_path / "other", quiet=True))
    assert other.status == "completed", other.reason
    # Another seed: other sensor noise, so other measurements and commands; the same truth would be a
    # coincidence only if the noise did not reach the loop.
    for topic in ("/joint_states", "/effort_command", "/ground_truth/joint_states"):
        assert _digest(Path(other.bag), topic) != _digest(Path(result.bag), topic), topic
    assert load_bag(other.bag).config["scenario"]["draws"] == sc.draw(sc.load_scenario("realistic"), 5).as_dict()


def test_torque_noise_is_added_to_the_command_and_reported_as_applied(tmp_path):
    scenario = sc.load_scenario(str(write(tmp_path, "actuation: {torque_noise_std: [0.1, 0.1, 0.1, 0.1, 0.02, 0.02, "
                                                    "0.02]}\n")))
    plant = PandaPlant(load_preset("gaz2019"), gravity_compensation=True, scenario=scenario, seed=2)
    plant.reset(READY_POSE)
    command = np.full(7, 0.5)
    noise = []
    for _ in range(2000):
        applied = plant.set_effort(command)
        noise.append(applied - command)
        assert np.array_equal(plant.measure()[2], applied)  # what joint_states reports
        plant.step()
    noise = np.array(noise)
    np.testing.assert_allclose(noise.std(axis=0), [0.1] * 4 + [0.02] * 3, rtol=0.08)
    assert np.all(np.abs(noise.mean(axis=0)) < 5 * noise.std(axis=0) / np.sqrt(2000))
    plant.close()
