"""The Franka Emika Panda seen through one PyBullet client (paper §IV-B).

Links are numbered as in the paper: link k = ``panda_linkk`` (k = 1..7), which
is PyBullet link index k - 1. Link 7's *body* also carries everything rigidly
attached to it: ``panda_link8``, the hand and the two fingers, which are
closed. Its mesh and centre of mass combine all of them, expressed in the
``panda_link7`` URDF frame.

The gripper is closed for good: PyBullet loads the URDF of ``pybullet_data``
with its two prismatic finger joints turned into fixed joints at 0
(:func:`closed_gripper_urdf`), so the robot has exactly the 7 arm DoF. The
fingers keep their links, meshes and masses, and touches on them are still
reported on ``panda_leftfinger`` / ``panda_rightfinger``.

Every pose is the URDF link frame (``getLinkState(...)[4:6]``), never the
centre-of-mass frame (``[0:2]``); points on links are given in that frame.
"""

from __future__ import annotations

import atexit
import functools
import re
import shutil
import tempfile
from pathlib import Path
from typing import Sequence
import xml.etree.ElementTree as ET

import numpy as np
import pybullet_data
import trimesh
from pybullet_utils.bullet_client import BulletClient

from wbloc.bullet import ClientOwner, connect
from wbloc.robots.base import JointLimits, LinkStates
from wbloc.robots.chain import SerialChain

URDF_PATH = Path(pybullet_data.getDataPath()) / "franka_panda" / "panda.urdf"
LIMIT_MARGIN = 0.05  # [rad] kept clear of each soft (safety_controller) limit
ARM_JOINTS = tuple(range(7))  # PyBullet joint indices of panda_joint1..7, the only DoF
N_LINKS = 7
_ZEROS_DOF = [0.0] * N_LINKS


@functools.cache
def closed_gripper_urdf() -> Path:
    """``URDF_PATH`` with the finger joints fixed at 0, written once per process to a temporary file.

    Mesh paths are made absolute so the file loads from anywhere. Compared with
    prismatic fingers held shut by joint limits, a physics step of the
    localization run costs 20 instead of 24 us here, and joint states,
    Jacobians and inverse dynamics carry only the arm.
    """
    text = URDF_PATH.read_text()
    text, fixed = re.subn(r'(<joint name="panda_finger_joint[12]") type="prismatic"', r'\1 type="fixed"', text)
    if fixed != 2:
        raise RuntimeError(f"{URDF_PATH} does not have the two prismatic finger joints expected")
    text = text.replace("package://", f"{URDF_PATH.parent}/")
    folder = Path(tempfile.mkdtemp(prefix="wbloc-panda-"))
    atexit.register(shutil.rmtree, folder, ignore_errors=True)
    path = folder / "panda_closed_gripper.urdf"
    path.write_text(text)
    return path


def _rpy_matrix(rpy: Sequence[float]) -> np.ndarray:
    """URDF fixed-axis roll-pitch-yaw: R = Rz(yaw) Ry(pitch) Rx(roll)."""
    r, p, y = rpy
    cr, sr, cp, sp, cy, sy = np.cos(r), np.sin(r), np.cos(p), np.sin(p), np.cos(y), np.sin(y)
    return np.array(
        [
            [cy * cp, cy * sp * sr - sy * cr, cy * sp * cr + sy * sr],
            [sy * cp, sy * sp * sr + cy * cr, sy * sp * cr - cy * sr],
            [-sp, cp * sr, cp * cr],
        ]
    )


def _origin(element: ET.Element | None) -> np.ndarray:
    """4x4 pose of a URDF ``<origin>`` (identity if absent)."""
    pose = np.eye(4)
    if element is not None:
        pose[:3, :3] = _rpy_matrix([float(v) for v in element.get("rpy", "0 0 0").split()])
        pose[:3, 3] = [float(v) for v in element.get("xyz", "0 0 0").split()]
    return pose


class Panda(ClientOwner):
    """A fixed-base Panda loaded from ``pybullet_data``'s ``franka_panda/panda.urdf``.

    client: the PyBullet client to load into; if None, the Panda creates and
    owns a DIRECT client, which :meth:`close` disconnects.
    base_position: world position of ``panda_link0`` [m].
    """

    dim: int = 3
    limits: JointLimits

    def __init__(
        self,
        client: BulletClient | None = None,
        base_position: Sequence[float] = (0.0, 0.0, 0.0),
    ) -> None:
        self._owns_client = client is None
        self._closed = False
        self.client = connect() if client is None else client
        self.base_position = np.asarray(base_position, dtype=float)
        self.body_id = self.client.loadURDF(
            str(closed_gripper_urdf()), basePosition=self.base_position.tolist(), useFixedBase=True
        )
        #: How many times :meth:`set_configuration` has teleported the arm.
        self.teleports = 0
        # Bound client methods: BulletClient otherwise rebuilds a partial per call.
        self._get_link_states = self.client.getLinkStates
        self._get_joint_states = self.client.getJointStates
        self._reset_joints = self.client.resetJointStatesMultiDof
        self._jacobian = self.client.calculateJacobian
        self._matrix = self.client.getMatrixFromQuaternion
        self._closest = self.client.getClosestPoints
        self._aabb = self.client.getAABB

        n_joints = self.client.getNumJoints(self.body_id)
        infos = [self.client.getJointInfo(self.body_id, j) for j in range(n_joints)]
        self._link_names = [info[12].decode() for info in infos]
        joint_index = {info[1].decode(): j for j, info in enumerate(infos)}
        joint_frames = self._parse_urdf(ET.parse(URDF_PATH).getroot(), joint_index)
        inertia = self._body_inertia()
        self._com = list(inertia[1])
        self._chain = SerialChain(*joint_frames, self.base_position, inertia)
        self._self_pairs = [(a, b) for a in range(-1, n_joints) for b in range(a + 1, n_joints)
                            if abs(self.body_of(a) - self.body_of(b)) > 1]
        self._self_links = sorted({i for pair in self._self_pairs for i in pair})
        self._meshes: dict[int, trimesh.Trimesh] = {}
        self._indices: dict[tuple[int, ...], np.ndarray] = {}  # paper links -> PyBullet indices

    def _parse_urdf(self, root: ET.Element, joint_index: dict[str, int]) -> tuple[np.ndarray, np.ndarray]:
        """Limits, the rigid parts of link 7's body and their collision meshes, from the URDF;
        returns the arm joints' origins and axes (see SerialChain)."""
        joints = {j.get("name"): j for j in root.iter("joint")}
        arm = [joints[f"panda_joint{k}"] for k in range(1, N_LINKS + 1)]
        limit = [j.find("limit").attrib for j in arm]
        soft = [j.find("safety_controller").attrib for j in arm]
        self._hard_limits = (
            np.array([float(a["lower"]) for a in limit]),
            np.array([float(a["upper"]) for a in limit]),
        )
        self.limits = JointLimits(
            lower=np.array([float(a["soft_lower_limit"]) for a in soft]) + LIMIT_MARGIN,
            upper=np.array([float(a["soft_upper_limit"]) for a in soft]) - LIMIT_MARGIN,
            velocity=np.array([float(a["velocity"]) for a in limit]),
        )
        self._effort_limits = np.array([float(a["effort"]) for a in limit])
        joint_frames = (np.array([_origin(j.find("origin")) for j in arm]),
                        np.array([[float(v) for v in j.find("axis").get("xyz").split()] for j in arm]))

        # Link frames rigidly attached to panda_link7 (fixed joints and the closed
        # fingers, whose prismatic joints sit at 0), as poses in the link-7 frame.
        children: dict[str, list[ET.Element]] = {}
        for j in joints.values():
            children.setdefault(j.find("parent").get("link"), []).append(j)
        self._in_link7: dict[int, np.ndarray] = {N_LINKS - 1: np.eye(4)}
        stack = [("panda_link7", np.eye(4))]
        while stack:
            parent, pose = stack.pop()
            for j in children.get(parent, []):
                if j.get("type") in ("fixed", "prismatic"):
                    child_pose = pose @ _origin(j.find("origin"))
                    self._in_link7[joint_index[j.get("name")]] = child_pose
                    stack.append((j.find("child").get("link"), child_pose))
        self.ee_point = self._in_link7[self._link_names.index("panda_grasptarget")][:3, 3].copy()

        links = {link.get("name"): link for link in root.iter("link")}
        self._collision: dict[int, tuple[Path, np.ndarray]] = {}
        for index, name in enumerate(self._link_names):
            collision = links[name].find("collision")
            if collision is not None:
                filename = collision.find("geometry/mesh").get("filename")
                path = URDF_PATH.parent / filename.removeprefix("package://")
                self._collision[index] = (path, _origin(collision.find("origin")))
        return joint_frames

    def _body_inertia(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Mass [kg], centre of mass [m] and inertia about it [kg m^2] of each paper link's body,
        in its link frame, as PyBullet simulates them.

        From ``getDynamicsInfo``: the mass, the principal moments and the local
        inertial frame (measured from the URDF link frame); link 7's body
        combines its parts (parallel-axis theorem).
        """
        masses, coms, inertias = [], [], []
        for link in range(1, N_LINKS + 1):
            parts = []
            for index in self._parts(link):
                pose = self._in_link7.get(index, np.eye(4)) if link == N_LINKS else np.eye(4)
                mass, _, diagonal, position, orientation = self.client.getDynamicsInfo(self.body_id, index)[:5]
                frame = pose[:3, :3] @ np.array(self._matrix(orientation)).reshape(3, 3)
                parts.append((mass, pose[:3, :3] @ np.array(position) + pose[:3, 3],
                              frame @ np.diag(diagonal) @ frame.T))
            mass = sum(m for m, _, _ in parts)
            com = sum(m * c for m, c, _ in parts) / mass
            inertia = sum(I + m * ((c - com) @ (c - com) * np.eye(3) - np.outer(c - com, c - com))
                          for m, c, I in parts)
            masses.append(mass)
            coms.append(com)
            inertias.append(inertia)
        return np.array(masses), np.array(coms), np.array(inertias)

    @property
    def hard_limits(self) -> tuple[np.ndarray, np.ndarray]:
        """(lower, upper) URDF ``<limit>`` positions [rad], wider than ``limits``."""
        return self._hard_limits[0].copy(), self._hard_limits[1].copy()

    @property
    def effort_limits(self) -> np.ndarray:
        """(7,) joint torque limits [N m] from the URDF."""
        return self._effort_limits.copy()

    # ----------------------------------------------------------------- lifetime
    def close(self) -> None:
        """Disconnect the client if this Panda created it."""
        if self._owns_client and not self._closed:
            self.client.disconnect()
        self._closed = True


    # ------------------------------------------------------------ link numbers
    @staticmethod
    def bullet_link(link: int) -> int:
        """PyBullet link index of paper link ``link`` (1..7)."""
        if not 1 <= link <= N_LINKS:
            raise ValueError(f"Panda links are numbered 1..{N_LINKS}, got {link}")
        return link - 1

    @staticmethod
    def body_of(bullet_index: int) -> int:
        """Paper link whose body holds PyBullet link ``bullet_index`` (0 = the base).

        Indices 6..11 (link7, link8, hand, fingers, grasp target) all belong to link 7.
        """
        return min(bullet_index + 1, N_LINKS)

    def link_name(self, link: int) -> str:
        """URDF name of paper link ``link``, e.g. ``panda_link6``."""
        return self._link_names[self.bullet_link(link)]

    # -------------------------------------------------------------- kinematics
    def joint_positions(self) -> np.ndarray:
        """(7,) current arm joint positions [rad]."""
        return np.array([s[0] for s in self._get_joint_states(self.body_id, ARM_JOINTS)])

    def set_configuration(self, q: np.ndarray) -> None:
        """Teleport the arm to ``q`` (7,) [rad] with zero velocity (kinematic mode).

        A no-op if the arm is already exactly at ``q``, so reading link states at
        the measured configuration leaves a dynamic simulation undisturbed.
        """
        q = np.asarray(q, dtype=float)
        if q.shape != (N_LINKS,):
            raise ValueError(f"q must have shape (7,), got {q.shape}")
        if not np.array_equal(q, self.joint_positions()):
            self._reset_joints(self.body_id, ARM_JOINTS, q.reshape(-1, 1).tolist())
            self.teleports += 1

    def link_states(self, q: np.ndarray, links: Sequence[int], points: np.ndarray) -> LinkStates:
        """Poses of paper links ``links`` at configuration ``q``, and Jacobians at points.

        points: (L, 3) one body-fixed point per link, in its URDF link frame [m].
        The Jacobian (L, 6, 7) maps arm joint velocities to the point's linear
        velocity and the link's angular velocity in the world frame.
        Kinematics of the URDF's chain (:mod:`wbloc.robots.chain`): the
        simulation is neither read nor moved. :meth:`link_states_pybullet`
        is the same through PyBullet.
        """
        q = np.asarray(q, dtype=float)
        key = tuple(links)
        indices = self._indices.get(key)
        if indices is None:
            indices = self._indices[key] = np.array([self.bullet_link(k) for k in key], dtype=np.int64)
        points = np.ascontiguousarray(points, dtype=float)
        if q.shape != (N_LINKS,) or points.shape != (len(indices), 3):
            raise ValueError(f"need q (7,) and points ({len(indices)}, 3), got {q.shape} and {points.shape}")
        return self._chain.states(q, indices, points)

    def inverse_dynamics(self, q: np.ndarray, qd: np.ndarray, qdd: np.ndarray,
                         gravity: Sequence[float] = (0.0, 0.0, -9.81)) -> np.ndarray:
        """(7,) joint torques [N m] that give the arm acceleration ``qdd`` at (q, qd) under ``gravity``.

        Compiled recursive Newton-Euler (:func:`wbloc.robots.chain.chain_torques`)
        with the masses and inertias PyBullet simulates; PyBullet's
        ``calculateInverseDynamics`` is the reference (tested to 1e-10 N m).
        """
        return self._chain.torques(q, qd, qdd, np.asarray(gravity, dtype=float))

    def dynamics(self, gravity: Sequence[float]) -> tuple:
        """The model arguments of :func:`wbloc.robots.chain.chain_torques` for ``gravity`` [m/s^2]."""
        return self._chain.dynamics(np.asarray(gravity, dtype=float))

    def link_states_pybullet(self, q: np.ndarray, links: Sequence[int], points: np.ndarray) -> LinkStates:
        """:meth:`link_states` through PyBullet, the reference: teleports the arm to ``q``.

        Link frames are composed in float64 from the centre-of-mass frame
        (``getLinkState[0:2]``) and the local inertial frame (``[2:4]``):
        PyBullet's own URDF-frame fields (``[4:6]``) are rounded to float32.
        """
        self.set_configuration(q)
        points = np.asarray(points, dtype=float)
        indices = [self.bullet_link(k) for k in links]
        states = self._get_link_states(self.body_id, indices, computeForwardKinematics=1)
        rotation, origin = [], []
        for s in states:
            com_rot = np.array(self._matrix(s[1])).reshape(3, 3)
            local_rot = np.array(self._matrix(s[3])).reshape(3, 3)
            rot = com_rot @ local_rot.T  # frame = com * inertial^-1
            rotation.append(rot)
            origin.append(np.array(s[0]) - rot @ np.array(s[2]))
        rotation, origin = np.array(rotation), np.array(origin)
        q_dof = np.asarray(q, dtype=float).tolist()
        rows = []
        for index, point in zip(indices, points.tolist()):
            linear, angular = self._jacobian(self.body_id, index, point, q_dof, _ZEROS_DOF, _ZEROS_DOF)
            rows.append(linear + angular)
        jacobian = np.array(rows).reshape(-1, 6, N_LINKS)
        world = (rotation @ points[:, :, None])[:, :, 0] + origin
        return LinkStates(rotation=rotation, origin=origin, point=world, jacobian=jacobian)

    def self_collision(self, margin: float = 0.0) -> bool:
        """Whether two non-adjacent bodies are closer than ``margin`` [m] at the current configuration.

        Works whether or not PyBullet's self-collision flag is set; parts of one
        body (link 7 with hand and fingers) and neighbouring links are not tested.
        Only pairs whose bounding boxes (grown by ``margin``) overlap are queried.
        """
        boxes = {i: self._aabb(self.body_id, i) for i in self._self_links}
        for a, b in self._self_pairs:
            (lo_a, hi_a), (lo_b, hi_b) = boxes[a], boxes[b]
            if all(lo_a[k] - margin <= hi_b[k] and lo_b[k] - margin <= hi_a[k] for k in range(3)) and \
                    self._closest(self.body_id, self.body_id, margin, linkIndexA=a, linkIndexB=b):
                return True
        return False

    # ---------------------------------------------------------------- geometry
    def _parts(self, link: int) -> list[int]:
        """PyBullet links whose collision meshes make up paper link ``link``'s body."""
        index = self.bullet_link(link)
        return list(self._in_link7) if link == N_LINKS else [index]

    def mesh(self, link: int) -> trimesh.Trimesh:
        """Collision mesh of paper link ``link``'s body in its URDF link frame [m] (a copy)."""
        if link not in self._meshes:
            parts = []
            for index in self._parts(link):
                if index not in self._collision:
                    continue
                path, collision_pose = self._collision[index]
                part = trimesh.load(path, force="mesh")
                part.apply_transform(self._in_link7.get(index, np.eye(4)) @ collision_pose)
                parts.append(part)
            self._meshes[link] = trimesh.util.concatenate(parts)
        return self._meshes[link].copy()

    def com(self, link: int) -> np.ndarray:
        """(3,) centre of mass of paper link ``link``'s body in its URDF link frame [m]."""
        return self._com[self.bullet_link(link)].copy()

    def volume(self, link: int) -> float:
        """Volume nu of the convex hull of :meth:`mesh` [m^3] (the meshes are not watertight)."""
        return float(self.mesh(link).convex_hull.volume)
