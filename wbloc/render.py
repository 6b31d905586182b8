"""Pictures of the Panda scene: agents on the links (cf. paper Fig. 1) and camera images.

Everything renders off-screen (matplotlib's Agg canvas, PyBullet's
TinyRenderer), so it works on a machine without a display.
"""

from __future__ import annotations

from pathlib import Path
from typing import Sequence

import numpy as np
import pybullet
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure
from mpl_toolkits.mplot3d.art3d import Poly3DCollection
from PIL import Image
from pybullet_utils.bullet_client import BulletClient

from wbloc.robots.panda import N_LINKS, Panda

# Paper Fig. 1: blue, turquoise and purple agents on links 5, 6 and 7.
LINK_COLOURS = {5: "#1f4fd8", 6: "#20c0b8", 7: "#8e44ad"}
OTHER_COLOUR = "#e67e22"
FRAME_AXIS = 0.06  # [m] length of the drawn link-frame axes


def agents_figure(
    panda: Panda,
    q: np.ndarray,
    bodies_points: dict[int, np.ndarray],
    path: str | Path,
    box: tuple[Sequence[float], Sequence[float]] | None = None,
) -> Path:
    """Save a 3-D PNG of agents on the Panda at configuration ``q`` (7,) [rad].

    bodies_points maps a paper link number to its agents (n, 3) in that link's
    frame [m]. Draws the links' collision meshes faintly, the skeleton through
    the link-frame origins to the end-effector point, each frame's axes
    (x red, y green, z blue), the agents coloured by link, and the edges of
    ``box`` = (lower, upper) dashed in red if given.
    """
    links = list(range(1, N_LINKS + 1))
    states = panda.link_states(q, links, np.zeros((N_LINKS, 3)))
    ee = states.rotation[-1] @ panda.ee_point + states.origin[-1]
    skeleton = np.vstack([panda.base_position, states.origin, ee])

    fig = Figure(figsize=(7, 7), dpi=110)
    FigureCanvasAgg(fig)
    ax = fig.add_subplot(projection="3d")
    for k, rotation, origin in zip(links, states.rotation, states.origin):
        mesh = panda.mesh(k)
        triangles = mesh.vertices[mesh.faces] @ rotation.T + origin
        faces = Poly3DCollection(triangles, facecolor="0.6", edgecolor="none", alpha=0.08)
        ax.add_collection3d(faces)
        for axis, colour in zip(rotation.T, ("r", "g", "b")):
            segment = np.vstack([origin, origin + FRAME_AXIS * axis])
            ax.plot(*segment.T, color=colour, linewidth=1.2)
    ax.plot(*skeleton.T, color="k", linewidth=2, marker="o", markersize=3, label="skeleton")

    plotted = [skeleton]
    for k, points in sorted(bodies_points.items()):
        row = links.index(k)
        world = np.asarray(points, dtype=float) @ states.rotation[row].T + states.origin[row]
        plotted.append(world)
        ax.scatter(*world.T, s=6, color=LINK_COLOURS.get(k, OTHER_COLOUR), depthshade=False,
                   label=f"{panda.link_name(k)} ({len(world)} agents)")

    if box is not None:
        corners = np.array(np.meshgrid(*zip(*box), indexing="ij")).reshape(3, -1).T
        for a in range(8):
            for b in range(a + 1, 8):
                if np.count_nonzero(corners[a] != corners[b]) == 1:  # an edge
                    ax.plot(*corners[[a, b]].T, "--", color="#c0392b", linewidth=0.8)
        plotted.append(corners)
    everything = np.vstack(plotted)
    centre = (everything.max(axis=0) + everything.min(axis=0)) / 2
    half = (everything.max(axis=0) - everything.min(axis=0)).max() / 2 + 0.02
    ax.set_xlim(centre[0] - half, centre[0] + half)
    ax.set_ylim(centre[1] - half, centre[1] + half)
    ax.set_zlim(centre[2] - half, centre[2] + half)
    ax.set_box_aspect((1, 1, 1))
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")
    ax.set_zlabel("z [m]")
    ax.legend(loc="upper left", fontsize=8)
    path = Path(path)
    fig.savefig(path)
    return path


def render_scene(
    client: BulletClient,
    target: Sequence[float] = (0.4, 0.0, 0.4),
    distance: float = 1.6,
    yaw: float = 45.0,
    pitch: float = -25.0,
    size: tuple[int, int] = (640, 480),
    fov: float = 50.0,
) -> np.ndarray:
    """A TinyRenderer camera image (height, width, 3) uint8 of the client's scene, headless.

    The camera looks at ``target`` [m] from ``distance`` [m] at ``yaw`` and
    ``pitch`` [deg] (z up), with a vertical field of view ``fov`` [deg];
    ``size`` is (width, height) in pixels.
    """
    width, height = size
    view = client.computeViewMatrixFromYawPitchRoll(
        cameraTargetPosition=list(target),
        distance=distance,
        yaw=yaw,
        pitch=pitch,
        roll=0.0,
        upAxisIndex=2,
    )
    projection = client.computeProjectionMatrixFOV(
        fov=fov, aspect=width / height, nearVal=0.02, farVal=20.0
    )
    _, _, rgba, _, _ = client.getCameraImage(
        width, height, view, projection, shadow=1, renderer=pybullet.ER_TINY_RENDERER
    )
    return np.asarray(rgba, dtype=np.uint8).reshape(height, width, 4)[:, :, :3]


def save_image(image: np.ndarray, path: str | Path) -> Path:
    """Write an RGB image array as PNG."""
    path = Path(path)
    Image.fromarray(image).save(path)
    return path
