"""The Panda loaded into a PyBullet client: collisions, teleports and PyBullet's own kinematics.

:class:`PandaBody` is the simulated side of a :class:`wbloc.robots.Panda`
model: the closed-gripper URDF loaded with a fixed base, queries of its
self-collision, and PyBullet's kinematics and dynamics as the references the
model is tested against. Its :attr:`PandaBody.model` carries the dynamic
parameters PyBullet actually simulates.
"""

from __future__ import annotations

from typing import Sequence

import numpy as np

from wbloc.portable import matmul
from wbloc.robots.base import LinkStates
from wbloc.robots.panda import N_LINKS, Inertia, Panda
from wbloc.sim.client import BulletClient, ClientOwner, connect, pybullet

ARM_JOINTS = tuple(range(N_LINKS))  # PyBullet joint indices of panda_joint1..7, the only DoF
_ZEROS_DOF = [0.0] * N_LINKS


class PandaBody(ClientOwner):
    """A fixed-base Panda in a PyBullet client.

    model: the robot model to load (its URDF and base position; an identified
    model's inertias are simulated as the file gives them, ``pybullet_data``'s
    are replaced by PyBullet with inertias computed from the collision shapes).
    client: the PyBullet client to load into; if None, the body creates and
    owns a DIRECT client, which :meth:`close` disconnects. self_collision: its
    links collide with each other except within one body and between
    neighbouring bodies (the URDF's link 7 and hand overlap, as each joint's
    two links do), else they pass through each other.
    """

    def __init__(self, model: Panda | None = None, client: BulletClient | None = None,
                 self_collision: bool = False) -> None:
        model = Panda() if model is None else model
        self._owns_client = client is None
        self._closed = False
        self.client = connect() if client is None else client
        flags = pybullet.URDF_USE_INERTIA_FROM_FILE if model.inertials == "identified" else 0
        if self_collision:
            flags |= pybullet.URDF_USE_SELF_COLLISION | pybullet.URDF_USE_SELF_COLLISION_EXCLUDE_PARENT
        self.body_id = self.client.loadURDF(
            str(model.urdf), basePosition=model.base_position.tolist(), useFixedBase=True, flags=flags
        )
        n_joints = self.client.getNumJoints(self.body_id)
        names = [self.client.getJointInfo(self.body_id, j)[12].decode() for j in range(n_joints)]
        if names != model.link_names:
            raise RuntimeError(f"PyBullet's link order {names} differs from the model's {model.link_names}")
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
        #: The model, with the dynamic parameters PyBullet simulates.
        self.model = model.with_inertia(self.simulated_inertia(model))
        self._self_pairs = [(a, b) for a in range(-1, n_joints) for b in range(a + 1, n_joints)
                            if abs(Panda.body_of(a) - Panda.body_of(b)) > 1]
        self._self_links = sorted({i for pair in self._self_pairs for i in pair})
        if self_collision:
            for a in range(-1, n_joints):
                for b in range(a + 1, n_joints):
                    if abs(Panda.body_of(a) - Panda.body_of(b)) <= 1:
                        self.client.setCollisionFilterPair(self.body_id, self.body_id, a, b, 0)

    def simulated_inertia(self, model: Panda) -> Inertia:
        """Mass, centre of mass and inertia of each link body as PyBullet simulates them.

        From ``getDynamicsInfo`` (the mass, the principal moments and the local
        inertial frame, measured from the URDF link frame), combined into link
        bodies by ``model``.
        """
        parts = {}
        for index in range(len(model.link_names)):
            mass, _, diagonal, position, orientation = self.client.getDynamicsInfo(self.body_id, index)[:5]
            frame = np.array(self._matrix(orientation)).reshape(3, 3)
            parts[index] = (mass, np.array(position), matmul(matmul(frame, np.diag(diagonal)), frame.T))
        return model.body_inertia(parts)

    def close(self) -> None:
        """Disconnect the client if this body created it."""
        if self._owns_client and not self._closed:
            self.client.disconnect()
        self._closed = True

    # ------------------------------------------------------------- the state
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

    def collides_at(self, q: np.ndarray, others: Sequence[int] = (), clearance: float = 0.0) -> bool:
        """Teleport to ``q`` and say whether two non-adjacent bodies touch (:meth:`self_collision`), or the arm
        comes within ``clearance`` [m] of one of the client's bodies ``others``."""
        self.set_configuration(q)
        return self.self_collision() or any(self.client.getClosestPoints(self.body_id, other, clearance)
                                            for other in others)

    # ------------------------------------------------------ PyBullet's own models
    def link_states_pybullet(self, q: np.ndarray, links: Sequence[int], points: np.ndarray) -> LinkStates:
        """The model's ``link_states`` through PyBullet, the reference: teleports the arm to ``q``.

        Link frames are composed in float64 from the centre-of-mass frame
        (``getLinkState[0:2]``) and the local inertial frame (``[2:4]``):
        PyBullet's own URDF-frame fields (``[4:6]``) are rounded to float32.
        """
        self.set_configuration(q)
        points = np.asarray(points, dtype=float)
        indices = [Panda.bullet_link(k) for k in links]
        states = self._get_link_states(self.body_id, indices, computeForwardKinematics=1)
        rotation, origin, inertial = [], [], []
        for s in states:
            com_rot = np.array(self._matrix(s[1])).reshape(3, 3)
            local_rot = np.array(self._matrix(s[3])).reshape(3, 3)
            rot = matmul(com_rot, local_rot.T)  # frame = com * inertial^-1
            rotation.append(rot)
            origin.append(np.array(s[0]) - matmul(rot, np.array(s[2])))
            inertial.append(local_rot)
        rotation, origin = np.array(rotation), np.array(origin)
        q_dof = np.asarray(q, dtype=float).tolist()
        rows = []
        for index, point, local_rot in zip(indices, points, inertial):
            # calculateJacobian takes the point from the link frame's origin, along the inertial frame's axes
            linear, angular = self._jacobian(self.body_id, index, matmul(local_rot.T, point).tolist(), q_dof,
                                             _ZEROS_DOF, _ZEROS_DOF)
            rows.append(linear + angular)
        jacobian = np.array(rows).reshape(-1, 6, N_LINKS)
        world = matmul(rotation, points[:, :, None])[:, :, 0] + origin
        return LinkStates(rotation=rotation, origin=origin, point=world, jacobian=jacobian)

    def inverse_dynamics_pybullet(self, q: np.ndarray, qd: np.ndarray, qdd: np.ndarray) -> np.ndarray:
        """PyBullet's ``calculateInverseDynamics`` (the client's gravity), the reference of the model's."""
        as_list = [np.asarray(a, dtype=float).tolist() for a in (q, qd, qdd)]
        return np.array(self.client.calculateInverseDynamics(self.body_id, *as_list))
