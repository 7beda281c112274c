"""PandaPlant / PandaModel against independent physics: gravity from the tables of docs/reference.md, clamps,
friction, wrenches, holding, model queries, preset validation and divergence (no ROS)."""
import math
from pathlib import Path

import numpy as np
import pytest

from panda_bench_sim.contract.config import ConfigError
from panda_bench_sim.contract.panda import P1_LEFT_BIN, P3_RIGHT_BIN, Q_MAX, Q_MIN, QD_MAX, READY_POSE, TAU_MAX
from panda_bench_sim.core import PandaModel, PandaPlant, SimulationDiverged, friction_torque, load_preset

G = 9.81

# ---------------------------------------------------------------- docs/reference.md tables (Panda data, Gaz 2019
# dynamics, Gazebo reference model), typed in here
# docs/reference.md, Panda data: joint origins (parent -> child): xyz, rpy; every axis local z.
# The flange (link8) is fixed.
JOINT_ORIGINS = [
    ((0.0, 0.0, 0.333), (0.0, 0.0, 0.0)),
    ((0.0, 0.0, 0.0), (-math.pi / 2, 0.0, 0.0)),
    ((0.0, -0.316, 0.0), (math.pi / 2, 0.0, 0.0)),
    ((0.0825, 0.0, 0.0), (math.pi / 2, 0.0, 0.0)),
    ((-0.0825, 0.384, 0.0), (-math.pi / 2, 0.0, 0.0)),
    ((0.0, 0.0, 0.0), (math.pi / 2, 0.0, 0.0)),
    ((0.088, 0.0, 0.0), (math.pi / 2, 0.0, 0.0)),
]
FLANGE_XYZ = (0.0, 0.0, 0.107)
# docs/reference.md, Gaz 2019 dynamics: links 1..7 mass (kg) and CoM in the link frame (m).
GAZ_MASS = [4.970684, 0.646926, 3.228604, 3.587895, 1.225946, 1.666555, 0.735522]
GAZ_COM = [(3.875e-3, 2.081e-3, -0.04762), (-3.141e-3, -2.872e-2, 3.495e-3), (2.7518e-2, 3.9252e-2, -6.6502e-2),
           (-5.317e-2, 0.104419, 2.7454e-2), (-1.1953e-2, 4.1065e-2, -3.8437e-2),
           (6.0149e-2, -1.4117e-2, -1.0517e-2), (1.0517e-2, -4.252e-3, 6.1597e-2)]
# docs/reference.md, Gazebo reference model: links 1..7 plus link8 (0.001 kg at the flange origin, rigid with link 7).
GZ_MASS = [2.34471, 2.36414, 2.38050, 2.42754, 3.49611, 1.46736, 0.45606]
GZ_COM = [(0.000011, -0.031266, -0.069373), (-0.000013, -0.070322, 0.031178), (0.044348, 0.024928, -0.038130),
          (-0.038550, 0.039526, 0.024716), (-0.000064, 0.038412, -0.109970), (0.051002, 0.006933, 0.006169),
          (0.0, 0.0, 0.0)]
GZ_LINK8_MASS = 0.001
# docs/reference.md, Gaz 2019 dynamics: friction.
PHI = np.array([[0.54615, 0.87224, 0.64068, 1.2794, 0.83904, 0.30301, 0.56489],
                [5.1181, 9.0657, 10.136, 5.5903, 8.3469, 17.133, 10.336],
                [0.039533, 0.025882, -0.04607, 0.036194, 0.026226, -0.021047, 0.0035526]])

RANDOM_POSE = np.random.default_rng(7).uniform(Q_MIN + 0.1, Q_MAX - 0.1)
POSES = {"ready": READY_POSE, "P1": P1_LEFT_BIN, "P3": P3_RIGHT_BIN, "random": RANDOM_POSE}


def _rot_x(a):
    c, s = math.cos(a), math.sin(a)
    return np.array([[1.0, 0.0, 0.0], [0.0, c, -s], [0.0, s, c]])


def _rot_z(a):
    c, s = math.cos(a), math.sin(a)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def forward_kinematics(q):
    """World origin o_j, axis z_j and rotation R_j of joint frames 1..7 (base at the world origin)."""
    R, p = np.eye(3), np.zeros(3)
    origins, axes, rotations = [], [], []
    for (xyz, (roll, pitch, yaw)), qj in zip(JOINT_ORIGINS, q):
        assert pitch == 0.0 and yaw == 0.0  # the Panda's joint origins only roll
        p = p + R @ np.array(xyz)
        R = R @ _rot_x(roll) @ _rot_z(qj)
        origins.append(p)
        axes.append(R[:, 2])
        rotations.append(R)
    return origins, axes, rotations


def point_masses(q, masses, coms, extra=()):
    """World CoM of every link 1..7, plus ``extra`` (mass, point in the flange frame) rigid with link 7."""
    origins, _, rotations = forward_kinematics(q)
    points = [(m, o + R @ np.array(c)) for m, c, o, R in zip(masses, coms, origins, rotations)]
    flange = origins[6] + rotations[6] @ np.array(FLANGE_XYZ)
    for m, c in extra:
        points.append((m, flange + rotations[6] @ np.array(c)))
    return points, flange


def gravity_by_hand(q, masses, coms, extra=()):
    """Holding torque g(q): τ_j = −Σ_{i ≥ j} (z_j × (c_i − o_j)) · (m_i g), g = (0, 0, −9.81)."""
    origins, axes, _ = forward_kinematics(q)
    points, _ = point_masses(q, masses, coms, extra)
    g = np.array([0.0, 0.0, -G])
    tau = np.zeros(7)
    for j in range(7):
        # Link i (and anything fixed to link 7) hangs below joint j exactly when i >= j.
        for i, (m, c) in enumerate(points):
            if min(i, 6) >= j:
                tau[j] -= np.cross(axes[j], c - origins[j]) @ (m * g)
    return tau


@pytest.fixture(scope="module")
def gaz():
    return load_preset("gaz2019")


@pytest.fixture(scope="module")
def plant(gaz):
    p = PandaPlant(gaz)
    yield p
    p.close()


@pytest.fixture(scope="module")
def plant_gc(gaz):
    p = PandaPlant(gaz, gravity_compensation=True)
    yield p
    p.close()


def write_preset(tmp_path: Path, text: str, name="custom.yaml") -> str:
    path = tmp_path / name
    path.write_text(text)
    return str(path)


# ---------------------------------------------------------------------------- gravity
@pytest.mark.parametrize("pose", POSES, ids=list(POSES))
def test_gravity_matches_hand_computation_from_reference_tables(plant, pose):
    q = POSES[pose]
    expected = gravity_by_hand(q, GAZ_MASS, GAZ_COM)
    np.testing.assert_allclose(plant.gravity(q), expected, rtol=0, atol=1e-6)
    # Not trivially zero: the shoulder carries several N·m at every one of these poses.
    assert np.abs(expected[1]) > 1.0 or np.abs(expected[3]) > 1.0


@pytest.mark.parametrize("pose", POSES, ids=list(POSES))
def test_gazebo_reference_gravity_matches_section4_inertials(pose):
    q = POSES[pose]
    with PandaPlant(load_preset("gazebo_reference")) as p:
        expected = gravity_by_hand(q, GZ_MASS, GZ_COM, extra=[(GZ_LINK8_MASS, (0.0, 0.0, 0.0))])
        np.testing.assert_allclose(p.gravity(q), expected, rtol=0, atol=1e-6)
        # The two presets are different arms: the hand computation must tell them apart.
        assert np.abs(expected - gravity_by_hand(q, GAZ_MASS, GAZ_COM)).max() > 0.1


def test_flange_position_matches_hand_kinematics(plant):
    for q in POSES.values():
        plant.reset(q)
        _, flange = point_masses(q, GAZ_MASS, GAZ_COM)
        np.testing.assert_allclose(plant.link_position("panda_link8"), flange, atol=1e-9)


def test_payload_adds_analytic_gravity_torque_on_joint2(tmp_path, plant):
    path = write_preset(tmp_path, "urdf: panda.urdf\nfriction: null\npayload:\n  mass: 1.0\n  com: [0.0, 0.0, 0.0]\n")
    q = READY_POSE
    origins, axes, _ = forward_kinematics(q)
    _, flange = point_masses(q, GAZ_MASS, GAZ_COM)
    # Joint 2's axis is horizontal at q1 = 0; the lever arm of a vertical force is the horizontal
    # distance from the axis to the flange, perpendicular to the axis.
    assert abs(axes[1][2]) < 1e-12
    lever = np.cross(axes[1], flange - origins[1])[2]
    expected_delta = 1.0 * G * lever
    assert abs(expected_delta) > 1.0
    with PandaPlant(load_preset(path)) as loaded:
        delta = loaded.gravity(q) - plant.gravity(q)
    assert delta[1] == pytest.approx(expected_delta, abs=1e-6)
    # ... and everywhere, it is the hand computation with one more point mass at the flange.
    np.testing.assert_allclose(delta, gravity_by_hand(q, [0.0] * 7, GAZ_COM, extra=[(1.0, (0.0, 0.0, 0.0))]),
                               atol=1e-6)


# ---------------------------------------------------------------------------- effort clamp
def test_hard_clamp_clips_to_tau_max_and_reports_applied(plant):
    plant.reset(READY_POSE)
    inside = 0.5 * TAU_MAX * np.array([1, -1, 1, -1, 1, -1, 1])
    np.testing.assert_array_equal(plant.set_effort(inside), inside)
    np.testing.assert_array_equal(plant.state()[2], inside)
    wild = np.array([200.0, -200.0, 87.5, -1e6, 12.01, -50.0, 1e9])
    applied = plant.set_effort(wild)
    np.testing.assert_array_equal(applied, np.clip(wild, -TAU_MAX, TAU_MAX))
    np.testing.assert_array_equal(plant.state()[2], applied)
    plant.step()
    np.testing.assert_array_equal(plant.state()[2], applied)  # held through the step (zero-order hold)


def soft_range_by_hand(q, qd, k_p=100.0, k_v=40.0):
    """docs/reference.md, Gazebo reference model: Gazebo's soft effort limits."""
    v_lo = np.clip(-k_p * (q - Q_MIN), -QD_MAX, QD_MAX)
    v_hi = np.clip(-k_p * (q - Q_MAX), -QD_MAX, QD_MAX)
    return np.clip(-k_v * (qd - v_lo), -TAU_MAX, TAU_MAX), np.clip(-k_v * (qd - v_hi), -TAU_MAX, TAU_MAX)


def test_gazebo_soft_clamp_shrinks_range_near_position_limits():
    with PandaPlant(load_preset("gazebo_reference")) as p:
        # Near the upper limit of joints 1-3, the lower limit of 4-7, with various velocities.
        q = np.array([Q_MAX[0] - 0.005, Q_MAX[1] - 0.001, Q_MAX[2] - 0.05, Q_MIN[3] + 0.004, Q_MIN[4] + 0.0,
                      Q_MIN[5] + 0.01, 0.0])
        qd = np.array([0.0, 0.3, -0.2, 0.0, -0.1, 0.05, 0.0])
        p.reset(q, qd)
        lo, hi = soft_range_by_hand(q, qd)
        assert hi[0] == pytest.approx(20.0) and lo[3] == pytest.approx(-16.0)  # the formula at work
        for command in (TAU_MAX * 10, -TAU_MAX * 10, np.zeros(7)):
            applied = p.set_effort(command)
            np.testing.assert_allclose(applied, np.clip(command, lo, hi), atol=1e-12)
            np.testing.assert_allclose(p.state()[2], applied, atol=1e-12)
        # Far from the limits at rest the whole ±τ_max range is available.
        p.reset(READY_POSE)
        np.testing.assert_allclose(p.set_effort(TAU_MAX * 10), TAU_MAX)


# ---------------------------------------------------------------------------- friction
def test_friction_function_zero_at_rest_and_opposes_motion():
    np.testing.assert_array_equal(friction_torque(PHI, np.zeros(7)), np.zeros(7))
    assert np.array_equal(friction_torque(None, np.ones(7)), np.zeros(7))
    for speed in (0.06, 0.2, 1.0, 2.5):
        qd = np.array([1, -1, 1, -1, 1, -1, 1]) * speed
        assert np.all(np.abs(qd) > np.abs(PHI[2]))
        tau = friction_torque(PHI, qd)
        np.testing.assert_array_equal(np.sign(tau), np.sign(qd))
        np.testing.assert_array_equal(np.sign(friction_torque(PHI, -qd)), -np.sign(qd))
    # Value check against the formula at one speed.
    qd = np.full(7, 0.3)
    by_hand = PHI[0] / (1 + np.exp(-PHI[1] * (qd + PHI[2]))) - PHI[0] / (1 + np.exp(-PHI[1] * PHI[2]))
    np.testing.assert_allclose(friction_torque(PHI, qd), by_hand, rtol=1e-12)


def test_friction_decelerates_a_gravity_compensated_joint(plant_gc):
    qd0 = np.array([0.0, 0.0, 0.0, 0.5, 0.0, 0.0, 0.0])
    plant_gc.reset(READY_POSE, qd0)
    plant_gc.set_effort(np.zeros(7))
    energies, speeds = [], []
    for _ in range(10):
        q, qd, _ = plant_gc.state()
        energies.append(0.5 * qd @ plant_gc.mass_matrix(q) @ qd)
        speeds.append(qd[3])
        plant_gc.step(50)
    # Gravity is compensated and nothing else drives the arm: friction only removes energy.
    assert np.all(np.diff(energies) < 0)
    assert np.all(np.diff(speeds) < 0) and speeds[-1] < 0.8 * speeds[0]


def test_no_friction_preset_keeps_energy(tmp_path):
    # Control for the test above: without friction the same motion keeps its kinetic energy.
    path = write_preset(tmp_path, "urdf: panda.urdf\nfriction: null\n")
    with PandaPlant(load_preset(path), gravity_compensation=True) as p:
        p.reset(READY_POSE, np.array([0.0, 0.0, 0.0, 0.5, 0.0, 0.0, 0.0]))
        q, qd, _ = p.state()
        e0 = 0.5 * qd @ p.mass_matrix(q) @ qd
        p.step(450)
        q, qd, _ = p.state()
        assert 0.5 * qd @ p.mass_matrix(q) @ qd == pytest.approx(e0, rel=0.02)


# ---------------------------------------------------------------------------- wrench, hold
@pytest.mark.parametrize("force", [(20.0, 0.0, 0.0), (0.0, -20.0, 0.0), (14.0, 14.0, 0.0)])
def test_wrench_on_link7_moves_flange_along_force(plant_gc, force):
    plant_gc.reset(READY_POSE)
    p0 = plant_gc.link_position("panda_link8")
    plant_gc.set_wrench("panda_link7", force)
    plant_gc.step(30)
    d = plant_gc.link_position("panda_link8") - p0
    assert np.linalg.norm(d) > 1e-3
    assert d @ np.array(force) / (np.linalg.norm(d) * np.linalg.norm(force)) > 0.9
    # Clearing the wrench: with gravity compensated and friction the arm now only slows down.
    plant_gc.clear_wrench()
    qd_before = np.linalg.norm(plant_gc.state()[1])
    plant_gc.step(5)
    assert np.linalg.norm(plant_gc.state()[1]) < qd_before


def test_wrench_rejects_unknown_link(plant):
    with pytest.raises(KeyError, match="panda_link99"):
        plant.set_wrench("panda_link99", (1.0, 0.0, 0.0))


def test_gravity_command_holds_ready_pose_for_two_seconds(plant):
    plant.reset(READY_POSE)
    worst = 0.0
    for _ in range(2000):
        q = plant.state()[0]
        plant.set_effort(plant.gravity(q))
        plant.step()
        worst = max(worst, np.abs(plant.state()[0] - READY_POSE).max())
    assert worst < 1e-4
    # Control: without the command the arm falls well beyond that within the same time.
    plant.reset(READY_POSE)
    plant.step(200)
    assert np.abs(plant.state()[0] - READY_POSE).max() > 0.01


# ---------------------------------------------------------------------------- model queries
def test_mass_matrix_symmetric_positive_definite(plant):
    for q in POSES.values():
        M = plant.mass_matrix(q)
        assert M.shape == (7, 7)
        np.testing.assert_allclose(M, M.T, atol=1e-10)
        assert np.linalg.eigvalsh(0.5 * (M + M.T)).min() > 0


def test_inverse_dynamics_at_rest_is_gravity(plant):
    for q in POSES.values():
        np.testing.assert_allclose(plant.inverse_dynamics(q, np.zeros(7), np.zeros(7)), plant.gravity(q),
                                   atol=1e-12)


def test_inverse_dynamics_adds_friction_to_rigid_body(plant):
    q, qd, qdd = P1_LEFT_BIN, np.array([0.3, -0.2, 0.1, 0.4, -0.5, 0.2, 0.6]), np.linspace(-1, 1, 7)
    rigid = plant.rigid_body_inverse_dynamics(q, qd, qdd)
    np.testing.assert_allclose(plant.inverse_dynamics(q, qd, qdd), rigid + friction_torque(PHI, qd), atol=1e-12)
    # The rigid part is M q̈ + (terms independent of q̈).
    np.testing.assert_allclose(rigid - plant.rigid_body_inverse_dynamics(q, qd, np.zeros(7)),
                               plant.mass_matrix(q) @ qdd, atol=1e-9)


def test_model_and_plant_agree(gaz, plant):
    model = PandaModel(gaz)
    try:
        qd, qdd = np.array([0.1, 0.2, -0.3, 0.4, -0.5, 0.6, -0.7]), np.linspace(0.5, -0.5, 7)
        for q in POSES.values():
            np.testing.assert_allclose(model.gravity(q), plant.gravity(q), atol=1e-12)
            np.testing.assert_allclose(model.mass_matrix(q), plant.mass_matrix(q), atol=1e-12)
            np.testing.assert_allclose(model.inverse_dynamics(q, qd, qdd), plant.inverse_dynamics(q, qd, qdd),
                                       atol=1e-12)
    finally:
        model.close()


def test_model_queries_do_not_disturb_the_plant(gaz):
    with PandaPlant(gaz) as a, PandaPlant(gaz) as b:
        a.reset(READY_POSE)
        b.reset(READY_POSE)
        for _ in range(20):
            a.step()
            b.gravity(P1_LEFT_BIN)
            b.mass_matrix(P3_RIGHT_BIN)
            b.step()
        np.testing.assert_array_equal(a.state()[0], b.state()[0])
        np.testing.assert_array_equal(a.state()[1], b.state()[1])


# ---------------------------------------------------------------------------- presets
def test_unknown_preset_names_it_and_lists_known():
    with pytest.raises(ConfigError) as info:
        load_preset("no_such_plant")
    text = str(info.value)
    assert "no_such_plant" in text and "gaz2019" in text and "gazebo_reference" in text
    assert "\n" not in text


def test_preset_unknown_key(tmp_path):
    path = write_preset(tmp_path, "urdf: panda.urdf\njoint_dampin: 0.5\n")
    with pytest.raises(ConfigError) as info:
        load_preset(path)
    assert info.value.source == path and info.value.key == "joint_dampin"
    assert str(info.value).startswith(f"{path}: joint_dampin:") and "\n" not in str(info.value)


def test_preset_nested_unknown_key(tmp_path):
    path = write_preset(tmp_path, "urdf: panda.urdf\nfriction:\n  phi1: 0.1\n  phi2: 1\n  phi3: 0\n  phi4: 2\n")
    with pytest.raises(ConfigError) as info:
        load_preset(path)
    assert info.value.source == path and info.value.key == "friction.phi4"


def test_preset_missing_urdf_file(tmp_path):
    missing = tmp_path / "nowhere.urdf"
    path = write_preset(tmp_path, f"urdf: {missing}\n")
    with pytest.raises(ConfigError) as info:
        load_preset(path)
    assert info.value.source == path and info.value.key == "urdf"
    assert str(missing) in str(info.value) and "\n" not in str(info.value)


def test_preset_malformed_urdf(tmp_path):
    urdf = tmp_path / "broken.urdf"
    urdf.write_text('<?xml version="1.0"?>\n<robot name="panda">\n  <link name="a">\n</robot>\n')
    path = write_preset(tmp_path, f"urdf: {urdf}\n")
    preset = load_preset(path)
    with pytest.raises(ConfigError) as info:
        PandaPlant(preset)
    assert info.value.source == str(urdf)
    assert "malformed URDF" in str(info.value) and "\n" not in str(info.value)


def test_preset_urdf_that_is_not_a_panda(tmp_path):
    urdf = tmp_path / "box.urdf"
    urdf.write_text('<?xml version="1.0"?>\n<robot name="box"><link name="a"/></robot>\n')
    with pytest.raises(ConfigError) as info:
        PandaPlant(load_preset(write_preset(tmp_path, f"urdf: {urdf}\n")))
    assert info.value.source == str(urdf) and "panda_joint1" in str(info.value)


def test_preset_bad_value_names_key(tmp_path):
    path = write_preset(tmp_path, "urdf: panda.urdf\njoint_damping: [1, 2, 3]\n")
    with pytest.raises(ConfigError) as info:
        load_preset(path)
    assert info.value.key == "joint_damping"


# ---------------------------------------------------------------------------- divergence
def test_divergence_on_huge_velocity_names_joint(plant):
    qd = np.zeros(7)
    qd[4] = 80.0  # far beyond joint 5's 2.61 rad/s
    plant.reset(READY_POSE, qd)
    with pytest.raises(SimulationDiverged, match="panda_joint5"):
        plant.step()
    plant.reset(READY_POSE)  # the plant is usable again after a reset
    plant.step(3)


def test_divergence_on_huge_wrench(plant):
    plant.reset(READY_POSE)
    plant.set_wrench("panda_link7", (1e6, 0.0, 0.0))
    with pytest.raises(SimulationDiverged, match=r"panda_joint\d"):
        plant.step(100)
    plant.reset(READY_POSE)


def test_robot_description_is_the_simulated_urdf_with_its_payload(tmp_path):
    """What sim_node publishes: the preset's URDF file as is, or with the payload link the plant carries."""
    import tempfile
    import xml.etree.ElementTree as ET

    from panda_bench_sim.core import robot_description

    plain = load_preset("gaz2019")
    assert robot_description(plain) == plain.urdf_path.read_text()
    before = set(Path(tempfile.gettempdir()).glob("panda_bench_payload_*"))
    path = write_preset(tmp_path, "urdf: panda.urdf\npayload:\n  mass: 1.5\n  com: [0.0, 0.0, 0.02]\n")
    root = ET.fromstring(robot_description(load_preset(path)))
    (payload,) = [link for link in root.iter("link") if link.get("name") == "panda_payload"]
    assert payload.find("inertial/mass").get("value") == "1.5"
    (joint,) = [j for j in root.iter("joint") if j.get("name") == "panda_payload_joint"]
    assert joint.find("parent").get("link") == "panda_link8"
    assert set(Path(tempfile.gettempdir()).glob("panda_bench_payload_*")) == before  # no temp file left


# ------------------------------------------------------------------------- Franka's torque interface (fci)
def _fci_scenario(tmp_path, extra: str = ""):
    from panda_bench_sim.scenario import load_scenario

    path = tmp_path / "fci.yaml"
    path.write_text("interface: fci\n" + extra)
    return load_scenario(str(path))


def test_fci_holds_the_ideal_arm_still_under_a_zero_command(tmp_path):
    """On the fci interface the plant adds its internal model's gravity and friction: a zero command holds the
    ideal arm (the internal model is the plant) still; on the raw interface the same command lets it fall."""
    fci = PandaPlant(load_preset("gaz2019"), scenario=_fci_scenario(tmp_path))
    try:
        fci.reset(READY_POSE)
        np.testing.assert_allclose(fci.state()[2], fci.gravity(READY_POSE), atol=1e-9)  # held from the start
        worst = 0.0
        for _ in range(2000):
            fci.set_effort(np.zeros(7))
            fci.step()
            worst = max(worst, np.abs(fci.state()[0] - READY_POSE).max())
        assert worst < 1e-9, worst
    finally:
        fci.close()
    raw = PandaPlant(load_preset("gaz2019"))
    try:
        raw.reset(READY_POSE)
        for _ in range(200):
            raw.set_effort(np.zeros(7))
            raw.step()
        assert np.abs(raw.state()[0] - READY_POSE).max() > 0.01
    finally:
        raw.close()


def test_fci_adds_the_nominal_models_gravity_and_friction_not_the_plants(tmp_path):
    """With a mismatched plant the compensation is still the internal (nominal) model's: applied − command is
    g_nominal(q) + friction_nominal(q̇) at the tick's true state, exactly."""
    from panda_bench_sim.dynamics import joint_losses_into, loss_terms

    scenario = _fci_scenario(tmp_path, "mismatch:\n  mass_scale: 1.1\n  friction_scale: 1.5\n")
    preset = load_preset("gaz2019")
    plant, model = PandaPlant(preset, scenario=scenario), PandaModel(preset)
    try:
        plant.reset(READY_POSE, qd=np.linspace(-0.5, 0.5, 7))
        rng = np.random.default_rng(5)
        for _ in range(20):
            q, qd, _ = plant.state()
            command = rng.normal(0.0, 3.0, 7)
            applied = plant.set_effort(command)
            losses = np.empty(7)
            joint_losses_into(loss_terms(preset.friction_phi, preset.joint_damping), qd, losses)
            np.testing.assert_allclose(applied - command, model.gravity(q) + losses, rtol=0, atol=1e-12)
            assert np.abs(plant.gravity(q) - model.gravity(q)).max() > 0.1  # the plant itself is heavier
            plant.step()
    finally:
        plant.close()
        model.close()


def test_libfranka_command_filter_step_response(tmp_path):
    """franka::lowpassFilter at 1 kHz, 100 Hz: y_k = a x + (1 − a) y_{k−1}, a = Δt / (Δt + 1 / (2π·100))."""
    from panda_bench_sim.scenario import ActuationRuntime

    scenario = _fci_scenario(tmp_path, "actuation:\n  command_filter_hz: 100.0\n")
    runtime = ActuationRuntime(scenario.actuation, 0, 0.001, np.full(7, 87.0))
    a = 0.001 / (0.001 + 1.0 / (2 * math.pi * 100.0))
    y = np.zeros(7)
    out = []
    for _ in range(20):
        y = runtime.apply(np.ones(7), y)
        out.append(y[0])
    np.testing.assert_allclose(out, 1.0 - (1.0 - a) ** np.arange(1, 21), rtol=1e-15)
    # the discrete pole (1 − a) is the continuous time constant's: −Δt / ln(1 − a) = 2.05 ms at 100 Hz
    assert -0.001 / math.log(1.0 - a) == pytest.approx(2.05e-3, abs=0.01e-3)


def test_fci_rate_limit_holds_on_the_command_without_gravity(tmp_path):
    """libfranka's order: filter, then 1000 N·m/s on the command the robot takes; the gravity it adds is not
    rate limited (the arm is held from the first tick)."""
    scenario = _fci_scenario(tmp_path, "actuation:\n  command_filter_hz: 100.0\n  torque_rate_limit: 1000.0\n")
    plant, model = PandaPlant(load_preset("gaz2019"), scenario=scenario), PandaModel(load_preset("gaz2019"))
    try:
        plant.reset(READY_POSE)
        sent = []
        step = np.array([8.0, 8.0, 8.0, 8.0, 1.0, 1.0, 1.0])
        for k in range(60):
            q, qd, _ = plant.state()
            applied = plant.set_effort(step if k < 30 else -step)
            sent.append(applied - model.gravity(q) - _losses(plant, qd))
            plant.step()
        steps = np.abs(np.diff(np.vstack([np.zeros(7)] + sent), axis=0))
        assert steps.max() <= 1.0 + 1e-9  # 1000 N·m/s × 1 ms
        # the filtered 8 N·m step rises faster than the limit: limited; the 1 N·m one (0.39 N·m a tick) is not
        np.testing.assert_allclose(steps[:5, :4], 1.0, rtol=1e-9)
        assert steps[:5, 4:].max() < 0.4
        assert np.abs(sent[29] - step).max() < 1e-3 and np.abs(sent[59] + step).max() < 1e-3  # and reached
    finally:
        plant.close()
        model.close()


def _losses(plant, qd):
    from panda_bench_sim.dynamics import joint_losses_into, loss_terms

    out = np.empty(7)
    joint_losses_into(loss_terms(plant.nominal_preset.friction_phi, plant.nominal_preset.joint_damping), qd, out)
    return out


def test_the_fci_model_has_no_gravity_and_no_friction(tmp_path):
    """A controller's nominal model on fci: the rigid body's M q̈ + c, what the robot leaves to the controller."""
    from panda_bench_sim.core import nominal_model

    fci, raw = nominal_model("gaz2019", _fci_scenario(tmp_path)), nominal_model("gaz2019")
    try:
        rng = np.random.default_rng(2)
        for _ in range(5):
            q, qd, qdd = rng.uniform(Q_MIN, Q_MAX), rng.normal(0, 1, 7), rng.normal(0, 3, 7)
            assert np.all(fci.gravity(q) == 0.0)
            expected = raw.rigid_body_inverse_dynamics(q, qd, qdd) - raw.gravity(q)
            np.testing.assert_allclose(fci.inverse_dynamics(q, qd, qdd), expected, rtol=1e-12, atol=1e-10)
            np.testing.assert_allclose(fci.rigid_body_inverse_dynamics(q, qd, qdd), expected, rtol=1e-12, atol=1e-10)
    finally:
        fci.close()
        raw.close()


def test_gravity_compensation_and_fci_are_refused_together(tmp_path):
    with pytest.raises(ValueError, match="would both add gravity"):
        PandaPlant(load_preset("gaz2019"), gravity_compensation=True, scenario=_fci_scenario(tmp_path))


def test_an_unknown_interface_names_the_key(tmp_path):
    from panda_bench_sim.scenario import load_scenario

    path = tmp_path / "bad.yaml"
    path.write_text("interface: torque\n")
    with pytest.raises(ConfigError, match="interface"):
        load_scenario(str(path))
