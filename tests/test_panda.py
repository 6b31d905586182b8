"""The Panda's kinematics, bodies and limits against PyBullet's own numbers."""

from __future__ import annotations

from collections.abc import Iterator

import numpy as np
import pybullet
import pytest
import trimesh
from pybullet_utils.bullet_client import BulletClient
from scipy.spatial.transform import Rotation

from wbloc.robots.base import LinkStates
from wbloc.robots.panda import N_LINKS, URDF_PATH, Panda
from wbloc.sampling import sample_surfaces

FD_STEP = 1e-4  # [rad]


@pytest.fixture(scope="module")
def panda() -> Iterator[Panda]:
    with Panda() as robot:
        yield robot


def random_configurations(panda: Panda, count: int, seed: int) -> np.ndarray:
    rng = np.random.default_rng(seed)
    return rng.uniform(panda.limits.lower, panda.limits.upper, size=(count, N_LINKS))


def parts_of(panda: Panda, link: int) -> list[int]:
    """PyBullet link indices of one paper link's body."""
    n = panda.client.getNumJoints(panda.body_id)
    return [i for i in range(n) if panda.body_of(i) == link]


def test_soft_limits_lie_inside_hard_limits(panda: Panda) -> None:
    lower, upper = panda.hard_limits
    assert panda.limits.n == 7
    assert np.all(panda.limits.lower > lower) and np.all(panda.limits.upper < upper)
    assert panda.limits.upper[3] < -0.0698  # joint 4's soft upper limit, shrunk
    np.testing.assert_allclose(panda.limits.velocity, [2.175] * 4 + [2.61] * 3)
    np.testing.assert_allclose(panda.effort_limits, [87] * 4 + [12] * 3)


def test_link_numbering_follows_the_paper(panda: Panda) -> None:
    assert [panda.link_name(k) for k in range(1, 8)] == [f"panda_link{k}" for k in range(1, 8)]
    indices = (-1, 0, 4, 5, 6, 7, 8, 9, 10, 11)
    assert [panda.body_of(i) for i in indices] == [0, 1, 5, 6, 7, 7, 7, 7, 7, 7]
    for bad in (0, 8):
        with pytest.raises(ValueError):
            panda.link_name(bad)


def test_gripper_is_closed_by_fixed_joints(panda: Panda) -> None:
    """The arm's 7 joints are the only DoF; the fingers keep their links, shapes and masses, shut."""
    client, body = panda.client, panda.body_id
    infos = [client.getJointInfo(body, j) for j in range(client.getNumJoints(body))]
    assert [i[1].decode() for i in infos if i[2] != pybullet.JOINT_FIXED] == [f"panda_joint{k}" for k in range(1, 8)]
    original = client.loadURDF(str(URDF_PATH), panda.base_position.tolist(), useFixedBase=True)
    panda.set_configuration(np.zeros(N_LINKS))  # where the original URDF is loaded
    try:
        for j in (9, 10):
            assert infos[j][12].decode() in ("panda_leftfinger", "panda_rightfinger")
            assert client.getDynamicsInfo(body, j)[0] == client.getDynamicsInfo(original, j)[0] > 0
            assert len(client.getCollisionShapeData(body, j)) == 1
            np.testing.assert_allclose(client.getLinkState(body, j)[4], client.getLinkState(original, j)[4], atol=1e-6)
    finally:
        client.removeBody(original)


def test_com_matches_pybullet(panda: Panda) -> None:
    client, body = panda.client, panda.body_id
    for q in random_configurations(panda, 3, seed=1):
        panda.set_configuration(q)
        for k in range(1, 7):
            states = panda.link_states(q, [k], panda.com(k)[None])
            centre = client.getLinkState(body, k - 1)[0]
            np.testing.assert_allclose(states.point[0], centre, atol=1e-6)
        # Link 7's body: mass-weighted centre of its parts.
        parts = parts_of(panda, 7)
        masses = np.array([client.getDynamicsInfo(body, i)[0] for i in parts])
        centres = np.array([s[0] for s in client.getLinkStates(body, parts)])
        states = panda.link_states(q, [7], panda.com(7)[None])
        np.testing.assert_allclose(states.point[0], masses @ centres / masses.sum(), atol=1e-6)


def test_ee_point_is_the_grasp_target(panda: Panda) -> None:
    for q in random_configurations(panda, 2, seed=2):
        states = panda.link_states(q, [7], panda.ee_point[None])
        panda.set_configuration(q)
        target = panda.client.getLinkState(panda.body_id, 11, computeForwardKinematics=1)[4]
        np.testing.assert_allclose(states.point[0], target, atol=1e-6)


def test_link_states_report_link_frames_not_com_frames(panda: Panda) -> None:
    q = random_configurations(panda, 1, seed=3)[0]
    states = panda.link_states(q, [5, 6, 7], np.zeros((3, 3)))
    panda.set_configuration(q)
    assert isinstance(states, LinkStates)
    assert states.jacobian.shape == (3, 6, 7)
    for row, k in enumerate([5, 6, 7]):
        frame = panda.client.getLinkState(panda.body_id, k - 1, computeForwardKinematics=1)
        np.testing.assert_allclose(states.origin[row], frame[4], atol=1e-6)
        np.testing.assert_allclose(states.point[row], frame[4], atol=1e-6)
        rotation = np.array(panda.client.getMatrixFromQuaternion(frame[5])).reshape(3, 3)
        np.testing.assert_allclose(states.rotation[row], rotation, atol=1e-6)


def test_com_jacobians_match_finite_differences(panda: Panda) -> None:
    links = [4, 5, 6, 7]
    coms = np.array([panda.com(k) for k in links])
    for q in random_configurations(panda, 3, seed=4):
        jacobian = panda.link_states(q, links, coms).jacobian
        for j in range(N_LINKS):
            step = np.zeros(N_LINKS)
            step[j] = FD_STEP
            plus = panda.link_states(q + step, links, coms)
            minus = panda.link_states(q - step, links, coms)
            linear = (plus.point - minus.point) / (2 * FD_STEP)
            turn = np.einsum("lij,lkj->lik", plus.rotation, minus.rotation)  # R+ R-^T
            angular = Rotation.from_matrix(turn).as_rotvec() / (2 * FD_STEP)
            np.testing.assert_allclose(jacobian[:, :3, j], linear, atol=1e-3)
            np.testing.assert_allclose(jacobian[:, 3:, j], angular, atol=1e-3)


@pytest.mark.parametrize("base", [(0.0, 0.0, 0.0), (0.35, -0.2, 0.12)])
def test_compiled_kinematics_equal_pybullet(base) -> None:
    """The compiled chain against PyBullet's forward kinematics and calculateJacobian, in float64."""
    rng = np.random.default_rng(11)
    with Panda(base_position=base) as panda:
        for q in random_configurations(panda, 20, seed=12):
            links = list(rng.permutation(np.arange(1, 8))[: rng.integers(1, 8)])
            points = rng.normal(scale=0.1, size=(len(links), 3))
            fast = panda.link_states(q, links, points)
            reference = panda.link_states_pybullet(q, links, points)
            for name, a, b in zip(LinkStates._fields, fast, reference):
                np.testing.assert_allclose(a, b, rtol=0, atol=1e-12, err_msg=name)


def test_link_states_leave_the_simulation_alone(panda: Panda) -> None:
    client, body = panda.client, panda.body_id
    q = random_configurations(panda, 1, seed=5)[0]
    for j in range(N_LINKS):
        client.resetJointState(body, j, q[j], targetVelocity=0.1 * (j + 1))
    panda.link_states(q + 0.3, [7], np.zeros((1, 3)))
    states = client.getJointStates(body, range(N_LINKS))
    np.testing.assert_array_equal([s[0] for s in states], q)
    np.testing.assert_allclose([s[1] for s in states], 0.1 * np.arange(1, 8))
    panda.set_configuration(q)  # already there: a no-op that keeps the velocities
    np.testing.assert_allclose([s[1] for s in client.getJointStates(body, range(N_LINKS))], 0.1 * np.arange(1, 8))
    panda.set_configuration(q + 0.01)  # a real move teleports with zero velocity
    assert all(s[1] == 0.0 for s in client.getJointStates(body, range(N_LINKS)))


def test_agents_stay_on_their_link_surface(panda: Panda) -> None:
    links = [5, 6, 7]
    meshes = [panda.mesh(k) for k in links]
    agents = sample_surfaces(meshes, 300, seed=6)
    client = panda.client
    sphere = client.createCollisionShape(pybullet.GEOM_SPHERE, radius=1e-3)
    probe = client.createMultiBody(0, sphere)
    try:
        for q in random_configurations(panda, 2, seed=7):
            states = panda.link_states(q, links, np.zeros((3, 3)))
            panda.set_configuration(q)
            for row, (k, mesh, points) in enumerate(zip(links, meshes, agents)):
                pose = np.eye(4)
                pose[:3, :3], pose[:3, 3] = states.rotation[row], states.origin[row]
                world = points @ states.rotation[row].T + states.origin[row]
                placed = mesh.copy().apply_transform(pose)
                _, distance, _ = trimesh.proximity.closest_point(placed, world)
                assert distance.max() < 1e-4
                # PyBullet's own geometry (convex hulls of the parts, 1 mm margin):
                # every agent lies inside or on it, so mesh placement agrees.
                for x in world[::5]:
                    client.resetBasePositionAndOrientation(probe, x.tolist(), [0, 0, 0, 1])
                    gaps = [
                        c[8]
                        for i in parts_of(panda, k)
                        for c in client.getClosestPoints(probe, panda.body_id, 0.05, linkIndexB=i)
                    ]
                    assert gaps and min(gaps) < 0.0
    finally:
        client.removeBody(probe)


def test_bodies_have_expected_size(panda: Panda) -> None:
    areas = {k: panda.mesh(k).area for k in (5, 6, 7)}
    assert areas[5] == pytest.approx(0.135, abs=0.005)
    assert areas[6] == pytest.approx(0.099, abs=0.005)
    assert areas[7] > 0.033 + 0.05  # link 7 plus the hand and fingers
    for k in range(1, 8):
        volume = panda.volume(k)
        assert 1e-4 < volume < 1e-2
        assert volume == pytest.approx(panda.mesh(k).convex_hull.volume)


def test_close_disconnects_only_an_owned_client() -> None:
    shared = BulletClient(pybullet.DIRECT)
    try:
        with Panda(client=shared, base_position=(1.0, 0.0, 0.0)) as robot:
            # base_position places the URDF frame of panda_link0 (joint 1 sits 0.333 m above it);
            # getBasePositionAndOrientation would report the base's COM, 5 cm higher.
            origin = robot.link_states(np.zeros(N_LINKS), [1], np.zeros((1, 3))).origin[0]
            np.testing.assert_allclose(origin, [1.0, 0.0, 0.333], atol=1e-6)
        assert shared.getNumBodies() == 1
    finally:
        shared.disconnect()
    owned = Panda()
    owned.close()
    with pytest.raises(pybullet.error):
        owned.client.getNumBodies()


def test_self_collision_equals_querying_every_pair(panda: Panda) -> None:
    """The bounding-box prefilter changes nothing: some random postures collide, and agree."""
    client, body = panda.client, panda.body_id
    found = []
    for q in random_configurations(panda, 60, seed=13):
        panda.set_configuration(q)
        brute = any(client.getClosestPoints(body, body, 0.0, linkIndexA=a, linkIndexB=b)
                    for a, b in panda._self_pairs)
        assert panda.self_collision() == brute
        found.append(brute)
    assert any(found) and not all(found)


@pytest.mark.parametrize("base", [(0.0, 0.0, 0.0), (0.3, -0.2, 0.1)])
def test_inverse_dynamics_matches_pybullet(base) -> None:
    """The compiled Newton-Euler torques equal calculateInverseDynamics (same masses, inertias, gravity)."""
    panda = Panda(base_position=base)
    gravity = (0.0, 0.0, -9.81)
    panda.client.setGravity(*gravity)
    rng = np.random.default_rng(6)
    try:
        for _ in range(30):
            q = rng.uniform(panda.limits.lower, panda.limits.upper)
            qd, qdd = rng.uniform(-2, 2, N_LINKS), rng.uniform(-10, 10, N_LINKS)
            expected = panda.client.calculateInverseDynamics(panda.body_id, q.tolist(), qd.tolist(), qdd.tolist())
            np.testing.assert_allclose(panda.inverse_dynamics(q, qd, qdd, gravity), expected, rtol=0, atol=1e-10)
        assert np.abs(panda.inverse_dynamics(q, 0 * qd, 0 * qdd, (0.0, 0.0, 0.0))).max() == 0.0  # at rest, no gravity
    finally:
        panda.close()
