"""The planar arm: Jacobians against finite differences, link geometry."""

import numpy as np

from wbloc.robots.base import JointLimits
from wbloc.robots.planar import PlanarArm


def _arm() -> PlanarArm:
    lim = JointLimits(np.full(4, -2.5), np.full(4, 2.5), np.ones(4))
    return PlanarArm([0.4, 0.3, 0.25, 0.2], 0.04, [0.5, 0.0], np.pi / 2, lim)


def test_jacobian_matches_finite_differences() -> None:
    arm, rng = _arm(), np.random.default_rng(0)
    for _ in range(10):
        q = rng.uniform(-2, 2, 4)
        links = [0, 2, 3]
        pts = rng.uniform(-0.05, 0.2, (3, 2))
        st = arm.link_states(q, links, pts)
        h = 1e-6
        for j in range(4):
            dq = np.zeros(4)
            dq[j] = h
            plus, minus = arm.link_states(q + dq, links, pts), arm.link_states(q - dq, links, pts)
            fd_lin = (plus.point - minus.point) / (2 * h)
            fd_ang = (np.arctan2(plus.rotation[:, 1, 0], plus.rotation[:, 0, 0])
                      - np.arctan2(minus.rotation[:, 1, 0], minus.rotation[:, 0, 0])) / (2 * h)
            np.testing.assert_allclose(st.jacobian[:, :2, j], fd_lin, atol=1e-7)
            np.testing.assert_allclose(st.jacobian[:, 2, j], fd_ang, atol=1e-7)


def test_links_chain_and_corners() -> None:
    arm = _arm()
    angles, joints = arm.joints(np.zeros(4))
    np.testing.assert_allclose(joints[-1], [0.5, 1.15])
    corners = arm.link_corners(np.zeros(4))
    np.testing.assert_allclose(corners[0], [[0.52, 0], [0.52, 0.4], [0.48, 0.4], [0.48, 0]], atol=1e-12)
