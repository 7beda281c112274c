"""Numpy forward kinematics against PyBullet, vectorisation, velocities, URDF variants."""
import numpy as np
import pybullet as pb
import pytest
from scipy.spatial.transform import Rotation

from panda_bench_sim.contract.config import data_dir
from panda_bench_sim.contract.panda import JOINT_NAMES, LINK_NAMES, Q_MAX, Q_MIN, READY_POSE
from panda_bench_sim.core import PandaPlant, load_preset
from panda_bench_sim.kinematics import Kinematics, quaternions

URDF = data_dir("urdf") / "panda.urdf"
RNG = np.random.default_rng(11)
POSES = [READY_POSE] + [RNG.uniform(Q_MIN, Q_MAX) for _ in range(5)]


@pytest.fixture(scope="module")
def kin():
    return Kinematics.from_urdf(URDF)


@pytest.fixture(scope="module")
def bullet():
    """The URDF in a PyBullet client of the test's own, as the plant loads it."""
    c = pb.connect(pb.DIRECT)
    body = pb.loadURDF(str(URDF), useFixedBase=True, flags=pb.URDF_USE_INERTIA_FROM_FILE, physicsClientId=c)
    joints, links = {}, {}
    for j in range(pb.getNumJoints(body, physicsClientId=c)):
        info = pb.getJointInfo(body, j, physicsClientId=c)
        joints[info[1].decode()] = j
        links[info[12].decode()] = j
    yield c, body, [joints[n] for n in JOINT_NAMES], links
    pb.disconnect(c)


def _bullet_frames(bullet, q):
    """{link: (frame origin, CoM)} from PyBullet's double-precision CoM frame.

    PyBullet keeps each link's CoM frame in principal axes; the URDF frame origin is
    com − R_link · c_local with R_link = R_com · R_inertial⁻¹. (Its own worldLinkFramePosition
    goes through single precision and is only good to ~4e-8 m, see the plant test below.)
    """
    c, body, joints, links = bullet
    for i, j in enumerate(joints):
        pb.resetJointState(body, j, float(q[i]), 0.0, physicsClientId=c)
    out = {"panda_link0": (np.zeros(3), np.array(pb.getBasePositionAndOrientation(body, physicsClientId=c)[0]))}
    for name, j in links.items():
        st = pb.getLinkState(body, j, computeForwardKinematics=1, physicsClientId=c)
        r_com = np.array(pb.getMatrixFromQuaternion(st[1])).reshape(3, 3)
        r_inertial = np.array(pb.getMatrixFromQuaternion(st[3])).reshape(3, 3)
        com = np.array(st[0])
        out[name] = (com - r_com @ r_inertial.T @ np.array(st[2]), com)
    return out


def test_every_link_frame_and_com_agree_with_pybullet(kin, bullet):
    assert set(kin.link_names) == set(LINK_NAMES)
    for q in POSES:
        ref = _bullet_frames(bullet, q)
        assert set(ref) == set(LINK_NAMES)
        for link, (origin, com) in ref.items():
            np.testing.assert_allclose(kin.link_position(q, link), origin, rtol=0, atol=1e-9, err_msg=link)
            np.testing.assert_allclose(kin.com_position(q, link), com, rtol=0, atol=1e-9, err_msg=link)


def test_agrees_with_the_plants_link_position(kin):
    """PandaPlant.link_position (PyBullet worldLinkFramePosition) matches to its single-precision accuracy."""
    with PandaPlant(load_preset("gaz2019")) as plant:
        for q in POSES:
            plant.reset(q)
            for link in LINK_NAMES[1:]:  # the plant reports the base's CoM for panda_link0
                np.testing.assert_allclose(kin.link_position(q, link), plant.link_position(link), rtol=0, atol=1e-7,
                                           err_msg=link)
        plant.reset(READY_POSE)
        flange = kin.flange_position(READY_POSE)
        np.testing.assert_allclose(flange, plant.link_position("panda_link8"), rtol=0, atol=1e-7)
    # The Panda's well-known ready-pose flange position, for orientation (not the reference of the test).
    np.testing.assert_allclose(flange, [0.307, 0.0, 0.59], atol=2e-3)


def test_frames_are_proper_transforms_consistent_with_positions(kin):
    q = POSES[2]
    frames = kin.link_frames(q)
    for link, T in frames.items():
        assert T.shape == (4, 4)
        np.testing.assert_allclose(T[3], [0, 0, 0, 1])
        np.testing.assert_allclose(T[:3, :3] @ T[:3, :3].T, np.eye(3), atol=1e-12)
        assert np.linalg.det(T[:3, :3]) == pytest.approx(1.0)
        np.testing.assert_allclose(T[:3, 3], kin.link_position(q, link), atol=1e-15)
        np.testing.assert_allclose(T[:3, :3] @ kin.com_offset(link) + T[:3, 3], kin.com_position(q, link), atol=1e-15)


def test_vectorised_queries_match_single_samples(kin):
    Q = np.array(POSES)
    for link in ("panda_link3", "panda_link5", "panda_link8"):
        P = kin.positions_many(Q, link)
        C = kin.com_positions_many(Q, link)
        assert P.shape == C.shape == (len(POSES), 3)
        for k, q in enumerate(POSES):
            np.testing.assert_array_equal(P[k], kin.link_position(q, link))
            np.testing.assert_array_equal(C[k], kin.com_position(q, link))
    many = kin.link_frames_many(Q)
    np.testing.assert_array_equal(many["panda_link6"][3], kin.link_frames(POSES[3])["panda_link6"])


def test_velocities_match_finite_differences(kin):
    """v = J(q) q̇ for origins and CoMs, checked against a central difference along q + s q̇."""
    Q = RNG.uniform(Q_MIN + 0.1, Q_MAX - 0.1, size=(20, 7))
    QD = RNG.uniform(-2, 2, size=(20, 7))
    h = 1e-6
    for link in ("panda_link2", "panda_link4", "panda_link7", "panda_link8"):
        fd = (kin.positions_many(Q + h * QD, link) - kin.positions_many(Q - h * QD, link)) / (2 * h)
        np.testing.assert_allclose(kin.velocities_many(Q, QD, link), fd, atol=1e-7)
        fd = (kin.com_positions_many(Q + h * QD, link) - kin.com_positions_many(Q - h * QD, link)) / (2 * h)
        np.testing.assert_allclose(kin.velocities_many(Q, QD, link, "com"), fd, atol=1e-7)
    assert np.abs(kin.velocities_many(Q, QD, "panda_link8")).max() > 0.1  # not vacuously zero


def test_moving_links_exclude_the_fixed_origins(kin):
    assert kin.moving_links() == ("panda_link3", "panda_link4", "panda_link5", "panda_link6", "panda_link7",
                                  "panda_link8")


def test_hand_urdf_adds_the_hand_frame(kin):
    hand = Kinematics.from_urdf(data_dir("urdf") / "panda_hand.urdf")
    assert "panda_hand" in hand.link_names
    q = POSES[4]
    T8, Th = hand.link_frames(q)["panda_link8"], hand.link_frames(q)["panda_hand"]
    np.testing.assert_allclose(Th[:3, 3], T8[:3, 3], atol=1e-15)
    c, s = np.cos(-np.pi / 4), np.sin(-np.pi / 4)
    np.testing.assert_allclose(T8[:3, :3].T @ Th[:3, :3], [[c, -s, 0], [s, c, 0], [0, 0, 1]], atol=1e-9)
    np.testing.assert_allclose(hand.com_position(q, "panda_hand"), Th[:3, :3] @ [-0.01, 0, 0.03] + Th[:3, 3],
                               atol=1e-15)
    np.testing.assert_allclose(hand.flange_position(q), kin.flange_position(q), atol=1e-15)


def test_gazebo_reference_urdf_has_same_frames_other_coms(kin):
    gz = Kinematics.from_urdf(data_dir("urdf") / "panda_gazebo_reference.urdf")
    q = POSES[1]
    np.testing.assert_allclose(gz.link_position(q, "panda_link7"), kin.link_position(q, "panda_link7"), atol=1e-15)
    assert np.linalg.norm(gz.com_position(q, "panda_link5") - kin.com_position(q, "panda_link5")) > 0.01


def test_bad_queries_name_the_problem(kin, tmp_path):
    with pytest.raises(KeyError, match="unknown link 'panda_link9'"):
        kin.link_position(READY_POSE, "panda_link9")
    with pytest.raises(ValueError, match=r"shape \(N, 7\)"):
        kin.positions_many(np.zeros((3, 6)))
    bad = tmp_path / "bad.urdf"
    bad.write_text("<robot name='x'><link name='a'/></robot>")
    with pytest.raises(ValueError, match="not a Panda URDF"):
        Kinematics.from_urdf(bad)


def test_joint_transforms_chain_to_the_link_frames(kin):
    """/tf's parent → child transforms (translation, quaternion), chained from the root, give every link's world
    frame; the constant ones are exactly the fixed joints'."""
    Q = np.random.default_rng(3).uniform(Q_MIN, Q_MAX, size=(40, 7))
    local = kin.joint_transforms_many(Q)
    frames = kin.link_frames_many(Q)
    assert list(local) == [link for link in kin.link_names if link != kin.root]
    world = {kin.root: np.broadcast_to(np.eye(4), (40, 4, 4))}
    for child, (parent, p, quat) in local.items():
        assert parent == kin.parent_links()[child]
        np.testing.assert_allclose(np.linalg.norm(quat, axis=1), 1.0, atol=1e-15)
        assert np.all(quat[:, 3] >= 0)
        T = np.zeros((40, 4, 4))
        T[:, :3, :3] = Rotation.from_quat(quat).as_matrix()
        T[:, :3, 3], T[:, 3, 3] = p, 1.0
        world[child] = world[parent] @ T
        np.testing.assert_allclose(world[child], frames[child], atol=1e-12, err_msg=child)
    constant = {c for c, (_, p, quat) in local.items() if np.ptp(p, 0).max() == 0 and np.ptp(quat, 0).max() == 0}
    assert kin.fixed_links() == constant == {"panda_link8"}


def test_quaternions_equal_scipys_for_every_branch():
    """Shepperd's four branches (trace largest, or one diagonal element) against SciPy, up to the sign."""
    R = np.concatenate([Rotation.random(500, random_state=2).as_matrix(),
                        np.stack([np.eye(3), np.diag([1.0, -1, -1]), np.diag([-1.0, 1, -1]), np.diag([-1.0, -1, 1])])])
    ref = Rotation.from_matrix(R).as_quat()
    ref[ref[:, 3] < 0] *= -1
    mine = quaternions(R)
    gap = np.minimum(np.abs(mine - ref).max(1), np.abs(mine + ref).max(1))  # w = 0: either sign is the rotation
    assert gap.max() < 1e-14
