"""Compiled rigid-body dynamics (panda_bench_sim.dynamics) against PyBullet's calculateInverseDynamics and
calculateMassMatrix on the same URDF: every shipped plant preset, a known payload with a full tensor, a URDF
with other axes and fixed links between joints; random states within the joint limits (no ROS)."""
import dataclasses
import xml.etree.ElementTree as ET

import numpy as np
import pytest
from numba import njit

from panda_bench_sim.contract.config import ConfigError, data_dir
from panda_bench_sim.contract.panda import Q_MAX, Q_MIN, QD_MAX, READY_POSE
from panda_bench_sim.core import PandaModel, friction_torque, load_preset
from panda_bench_sim.dynamics import MODEL_ROWS, inverse_dynamics_into, loss_terms, mass_matrix_into, rigid_body_model
from panda_bench_sim.kinematics import Kinematics
from panda_bench_sim.scenario import Payload

PRESETS = sorted(p.stem for p in (data_dir("config") / "plant").glob("*.yaml"))
# A payload as a scenario declares it (known: true), off the flange axis, with a full inertia tensor.
PAYLOAD = Payload(1.3, np.array([0.03, -0.02, 0.11]),
                  np.array([[3.1e-3, 4e-4, -2.5e-4], [4e-4, 2.2e-3, 1.5e-4], [-2.5e-4, 1.5e-4, 2.7e-3]]), True)
# Measured: 3e-15 of the largest torque (or mass-matrix entry). Taking the file's tensors exactly, without
# PyBullet's Jacobi sweeps (dynamics._bullet_principal_axes), would leave 3e-10.
RTOL = 1e-12


def random_states(seed: int, n: int = 40):
    rng = np.random.default_rng(seed)
    for _ in range(n):
        yield rng.uniform(Q_MIN, Q_MAX), rng.uniform(-QD_MAX, QD_MAX), rng.uniform(-20.0, 20.0, 7)


def bullet_id(model: PandaModel, q, qd, qdd):
    return model._bullet.inverse_dynamics(q, qd, qdd)


def assert_agrees(actual, expected, what):
    scale = np.abs(expected).max()
    assert scale > 0
    err = np.abs(actual - expected).max() / scale
    assert err <= RTOL, f"{what}: {err:.2e} of the largest entry"


@pytest.fixture(scope="module", params=[(p, None) for p in PRESETS] + [("gaz2019", PAYLOAD)],
                ids=PRESETS + ["gaz2019+payload"])
def model(request):
    name, payload = request.param
    m = PandaModel(load_preset(name), payload)
    yield m
    m.close()


def test_rigid_body_and_mass_matrix_agree_with_pybullet(model):
    for q, qd, qdd in random_states(1):
        assert_agrees(model.rigid_body_inverse_dynamics(q, qd, qdd), bullet_id(model, q, qd, qdd), "RNEA")
        assert_agrees(model.gravity(q), bullet_id(model, q, np.zeros(7), np.zeros(7)), "gravity")
        assert_agrees(model.mass_matrix(q), model._bullet.mass_matrix(q), "mass matrix")
    M = model.mass_matrix(READY_POSE)
    np.testing.assert_array_equal(M, M.T)  # written symmetric
    assert np.linalg.eigvalsh(M).min() > 0


def test_inverse_dynamics_adds_damping_then_friction(model):
    preset = model.preset
    for q, qd, qdd in random_states(2, 10):
        rigid = model.rigid_body_inverse_dynamics(q, qd, qdd)
        # The order of the plant's net_torques, reversed: (rigid + damping q̇) + friction(q̇), bit for bit.
        expected = (rigid + preset.joint_damping * qd) + friction_torque(preset.friction_phi, qd)
        np.testing.assert_array_equal(model.inverse_dynamics(q, qd, qdd), expected)
        # The rigid part is M q̈ + (what does not depend on q̈).
        np.testing.assert_allclose(rigid - model.rigid_body_inverse_dynamics(q, qd, np.zeros(7)),
                                   model.mass_matrix(q) @ qdd, rtol=0, atol=1e-12 * np.abs(rigid).max())


def test_known_payload_is_in_the_model():
    with_payload, without = PandaModel(load_preset("gaz2019"), PAYLOAD), PandaModel(load_preset("gaz2019"))
    try:
        assert np.abs(with_payload.gravity(READY_POSE) - without.gravity(READY_POSE)).max() > 1.0
        # Merged into link 7's body: the payload's mass is there, nothing else changed.
        a, b = with_payload.kernel_arrays, without.kernel_arrays
        assert a[13, 6] == pytest.approx(b[13, 6] + PAYLOAD.mass, rel=1e-15)
        np.testing.assert_array_equal(a[:, :6], b[:, :6])
    finally:
        with_payload.close()
        without.close()


def _reshaped_urdf(tmp_path):
    """The gaz2019 URDF with joint 3 turning about −z, joint 5 about a tilted axis, a fixed link with mass
    and a rotated inertial between joints 4 and 5 (fixed-link merging, axis folding), link 3's tensor
    made impossible (izz > ixx + iyy) and link 6 without <inertial> (PyBullet's readings of both)."""
    preset = load_preset("gaz2019")
    root = ET.parse(preset.urdf_path).getroot()
    links = {link.get("name"): link for link in root.iter("link")}
    links["panda_link3"].find("inertial/inertia").set("izz", "0.5")
    links["panda_link6"].remove(links["panda_link6"].find("inertial"))
    joints = {j.get("name"): j for j in root.iter("joint")}
    joints["panda_joint3"].find("axis").set("xyz", "0 0 -1")
    joints["panda_joint5"].find("axis").set("xyz", "0.3 -0.4 0.866")
    j5 = joints["panda_joint5"]
    j5.find("parent").set("link", "spacer")
    spacer = ET.SubElement(root, "link", name="spacer")
    inertial = ET.SubElement(spacer, "inertial")
    ET.SubElement(inertial, "origin", xyz="0.01 0.02 -0.03", rpy="0.3 -0.2 0.1")
    ET.SubElement(inertial, "mass", value="0.4")
    ET.SubElement(inertial, "inertia", ixx="0.002", iyy="0.003", izz="0.0025", ixy="0.0003", ixz="-0.0001",
                  iyz="0.0002")
    fixed = ET.SubElement(root, "joint", name="spacer_joint", type="fixed")
    ET.SubElement(fixed, "parent", link="panda_link4")
    ET.SubElement(fixed, "child", link="spacer")
    ET.SubElement(fixed, "origin", xyz="0.01 -0.02 0.03", rpy="0.2 0.1 -0.3")
    path = tmp_path / "reshaped.urdf"
    path.write_text(ET.tostring(root, encoding="unicode"))
    return dataclasses.replace(preset, urdf_path=path)


def test_other_axes_and_fixed_links_between_joints(tmp_path):
    model = PandaModel(_reshaped_urdf(tmp_path))
    try:
        for q, qd, qdd in random_states(3, 20):
            assert_agrees(model.rigid_body_inverse_dynamics(q, qd, qdd), bullet_id(model, q, qd, qdd), "RNEA")
            assert_agrees(model.mass_matrix(q), model._bullet.mass_matrix(q), "mass matrix")
    finally:
        model.close()


def test_pybullet_reading_of_inertia_tensors():
    """A tensor that is no rigid body's is zeroed, as PyBullet does; a link without inertial gets mass 1."""
    root = ET.parse(load_preset("gaz2019").urdf_path).getroot()
    links = {link.get("name"): link for link in root.iter("link")}
    links["panda_link3"].find("inertial/inertia").set("izz", "0.5")  # izz > ixx + iyy
    links["panda_link6"].remove(links["panda_link6"].find("inertial"))
    model = rigid_body_model(root, loss_terms(None, np.zeros(7)), "test.urdf")
    m = model[13]
    assert m[5] == 1.0
    # Link 3's rotational inertia about its origin is its CoM's point mass alone.
    c = model[14:17, 2] / m[2]
    np.testing.assert_allclose(model[17:20, 2], m[2] * (c @ c - c ** 2), rtol=1e-12)


def test_bad_urdf_and_bad_input_name_what_is_wrong(tmp_path):
    preset = load_preset("gaz2019")
    root = ET.parse(preset.urdf_path).getroot()
    ET.SubElement(root.find("link"), "inertial")  # a second, empty inertial on the base: ignored
    bad = next(link for link in root.iter("link") if link.get("name") == "panda_link2")
    bad.find("inertial/mass").set("value", "heavy")
    path = tmp_path / "bad.urdf"
    path.write_text(ET.tostring(root, encoding="unicode"))
    with pytest.raises(ConfigError, match=f"^{path}: link panda_link2: inertial needs <mass value=...>"):
        PandaModel(dataclasses.replace(preset, urdf_path=path))
    root = ET.parse(preset.urdf_path).getroot()
    finger = ET.SubElement(root, "joint", name="finger", type="prismatic")
    ET.SubElement(finger, "parent", link="panda_link8")
    ET.SubElement(finger, "child", link="panda_link8")
    with pytest.raises(ValueError, match="my.urdf: joint finger: type 'prismatic' is not modelled"):
        rigid_body_model(root, loss_terms(None, np.zeros(7)), "my.urdf")
    finger.set("type", "revolute")
    with pytest.raises(ValueError, match="my.urdf: joint finger: a movable joint that is not one of"):
        rigid_body_model(root, loss_terms(None, np.zeros(7)), "my.urdf")
    model = PandaModel(load_preset("gaz2019"))
    try:
        with pytest.raises(ValueError, match="qd: expected 7 joint values, got shape \\(6,\\)"):
            model.inverse_dynamics(READY_POSE, np.zeros(6), np.zeros(7))
        assert model.kernel_arrays.shape == (MODEL_ROWS, 7) and not model.kernel_arrays.flags.writeable
    finally:
        model.close()


@njit
def _id_in_a_kernel(model, q, qd, qdd, with_losses):
    out = np.empty(7)
    inverse_dynamics_into(model, q, qd, qdd, out, with_losses)
    return out


def test_kernels_compiled_code_calls_give_the_python_calls_bits():
    model = PandaModel(load_preset("gaz2019"))
    try:
        for q, qd, qdd in random_states(4, 5):
            np.testing.assert_array_equal(_id_in_a_kernel(model.kernel_arrays, q, qd, qdd, True),
                                          model.inverse_dynamics(q, qd, qdd))
            np.testing.assert_array_equal(_id_in_a_kernel(model.kernel_arrays, q, qd, qdd, False),
                                          model.rigid_body_inverse_dynamics(q, qd, qdd))
        out = np.empty((7, 7))
        mass_matrix_into(model.kernel_arrays, READY_POSE, out)
        np.testing.assert_array_equal(out, model.mass_matrix(READY_POSE))
    finally:
        model.close()


def test_gravity_many_is_gravity_row_by_row_to_the_bit(model):
    """The analysis's g(q) of every sample (one compiled loop) gives each row's gravity() exactly."""
    Q = np.array([q for q, _, _ in random_states(11, 25)])
    want = np.array([model.gravity(q) for q in Q])
    got = model.gravity_many(Q)
    assert got.shape == (25, 7) and got.tobytes() == want.tobytes()
    assert model.gravity_many(Q[:, :].T.copy().T).tobytes() == want.tobytes()  # a Fortran-ordered copy too
    with pytest.raises(ValueError, match="shape"):
        model.gravity_many(Q[:, :6])


def test_gravity_is_along_minus_z_of_the_world():
    """A point mass on the flange, all else massless: g(q) is that mass's weight through the Jacobian."""
    root = ET.parse(load_preset("gaz2019").urdf_path).getroot()
    for link in root.iter("link"):
        inertial = link.find("inertial")
        if inertial is not None:
            inertial.find("mass").set("value", "0")
            for k in ("ixx", "iyy", "izz", "ixy", "ixz", "iyz"):
                inertial.find("inertia").set(k, "0")
    links = {link.get("name"): link for link in root.iter("link")}
    links["panda_link8"].find("inertial/mass").set("value", "2.0")
    model = rigid_body_model(root, loss_terms(None, np.zeros(7)), "point.urdf")
    kin = Kinematics.from_string(ET.tostring(root, encoding="unicode"))
    for q in (READY_POSE, np.array([0.4, 0.3, -0.5, -1.8, 0.7, 1.9, -0.6])):
        out = np.empty(7)
        inverse_dynamics_into(model, q, np.zeros(7), np.zeros(7), out, False)
        # τ = m g ∂z_flange/∂q, the flange's height differentiated by central differences
        dz = np.array([(kin.flange_position(q + e)[2] - kin.flange_position(q - e)[2]) / 2e-6
                       for e in np.eye(7) * 1e-6])
        assert np.abs(dz).max() > 0.1
        np.testing.assert_allclose(out, 2.0 * 9.81 * dz, rtol=0, atol=1e-7)
