"""Solid shapes with a pose: the known obstacles of a scene (boxes, cylinders, spheres, meshes) and their
signed distance.

A :class:`Shape` is what the physics builds, what the robot knows of its scene and what the heat field
insulates: one description for all three. Sizes follow URDF's conventions: a box's ``size`` is its full
extent along its own axes, a cylinder's axis is its own z, a mesh's ``size`` is the scale of its file's
axes (:mod:`wbloc.meshes`: its frame at the centre of its bounding box), and a pose is a position and
roll-pitch-yaw (R = Rz(yaw) Ry(pitch) Rx(roll)). :func:`signed_distance` is the plain numpy reference (a
mesh's from its distance grid, whose exact reference is :func:`wbloc.meshes.mesh_distance`);
:func:`shape_distance` its compiled twin for one point (the robot's clearance calls it per surface sample).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Literal, Sequence

import numba
import numpy as np

from wbloc.meshes import MeshSolid, grid_distance, mesh_solid
from wbloc.portable import cos, matmul, norm, sin

ShapeKind = Literal["box", "cylinder", "sphere", "mesh"]
#: The compiled kernels' code for each kind.
KIND_CODES = {"box": 0, "cylinder": 1, "sphere": 2, "mesh": 3}
#: What a shape's ``size`` holds, per kind.
SIZES = {"box": ("x", "y", "z"), "cylinder": ("radius", "length"), "sphere": ("radius",),
         "mesh": ("x scale", "y scale", "z scale")}
#: Numbers per row of :func:`packed`'s sizes (a mesh's grid: lower (3), spacing, its shape (3), its start, the
#: mesh's half-widths (3)).
PACKED_SIZE = 11


def size_error(kind: str, size: tuple[float, ...]) -> str | None:
    """Why ``size`` does not describe a ``kind`` (a message naming what it holds), or None."""
    if len(size) != len(SIZES[kind]) or not all(v > 0 for v in size):
        unit = "" if kind == "mesh" else " [m]"
        return f"a {kind} needs size = [{', '.join(SIZES[kind])}]{unit}, all > 0, got {list(size)}"
    return None


def rpy_matrix(rpy: Sequence[float]) -> np.ndarray:
    """The rotation of roll-pitch-yaw angles [rad] as URDF defines it: Rz(yaw) Ry(pitch) Rx(roll)."""
    (cr, cp, cy), (sr, sp, sy) = cos(np.asarray(rpy, dtype=float)), sin(np.asarray(rpy, dtype=float))
    return np.array([[cy * cp, cy * sp * sr - sy * cr, cy * sp * cr + sy * sr],
                     [sy * cp, sy * sp * sr + cy * cr, sy * sp * cr - cy * sr],
                     [-sp, cp * sr, cp * cr]])


@dataclass(frozen=True)
class Shape:
    """A solid at a pose. kind: box, cylinder, sphere or mesh; size: a box's full extents (3,) [m], a
    cylinder's (radius, length) [m], a sphere's (radius,) [m], a mesh's scale (3,); mesh: a mesh's file (an
    absolute path; :mod:`wbloc.meshes`); position [m] and rpy [rad]: its frame in the world; name: for
    messages and the simulator's body."""

    kind: ShapeKind
    size: tuple[float, ...]
    position: tuple[float, float, float] = (0.0, 0.0, 0.0)
    rpy: tuple[float, float, float] = (0.0, 0.0, 0.0)
    name: str = "obstacle"
    mesh: str | None = None

    def __post_init__(self) -> None:
        error = size_error(self.kind, self.size)
        if error:
            raise ValueError(error)
        if (self.kind == "mesh") != (self.mesh is not None):
            raise ValueError("a mesh, and only a mesh, needs its file")

    @property
    def mesh_data(self) -> MeshSolid:
        """A mesh's solid: its triangles and distance grid, centred, scaled (ValueError for any other kind)."""
        if self.mesh is None:
            raise ValueError(f"a {self.kind} has no mesh")
        return mesh_solid(self.mesh, tuple(float(v) for v in self.size))

    @property
    def rotation(self) -> np.ndarray:
        """(3, 3) the shape's axes in the world."""
        return rpy_matrix(self.rpy)

    @property
    def half_extents(self) -> np.ndarray:
        """(3,) [m] the half-widths of the shape's own bounding box along its axes."""
        s = self.size
        if self.kind == "mesh":
            return np.array(self.mesh_data.half_extents)
        if self.kind == "box":
            return np.array(s) / 2
        return np.array((s[0], s[0], s[1] / 2) if self.kind == "cylinder" else (s[0], s[0], s[0]))

    @property
    def bounding_radius(self) -> float:
        """[m] the radius of the ball about the position that holds the shape."""
        return float(np.sqrt(np.sum(self.half_extents ** 2)))

    def moved(self, position: Sequence[float], rpy: Sequence[float]) -> Shape:
        """The shape with its pose composed after a parent's (``position``, ``rpy``): parent * self."""
        parent = rpy_matrix(rpy)
        rotation = matmul(parent, self.rotation)
        at = matmul(parent, np.asarray(self.position)) + np.asarray(position, dtype=float)
        return Shape(self.kind, self.size, tuple(float(v) for v in at), matrix_rpy(rotation), self.name, self.mesh)


def matrix_rpy(r: np.ndarray) -> tuple[float, float, float]:
    """Roll-pitch-yaw [rad] of a rotation (the inverse of :func:`rpy_matrix`, pitch within +-pi/2)."""
    # math's (the C library's), not numpy's, whose vectorised arcsin and arctan2 may differ between CPUs
    pitch = math.asin(min(1.0, max(-1.0, -float(r[2, 0])))) + 0.0  # no -0.0
    if abs(r[2, 0]) < 1.0 - 1e-12:
        return math.atan2(r[2, 1], r[2, 2]), pitch, math.atan2(r[1, 0], r[0, 0])
    return math.atan2(-r[1, 2], r[1, 1]), pitch, 0.0  # gimbal lock: the roll takes the yaw


def quaternion_matrix(q: np.ndarray) -> np.ndarray:
    """The rotation of quaternion (w, x, y, z), normalised here (uniform over rotations when q is normal)."""
    w, x, y, z = np.asarray(q, dtype=float) / norm(q)
    return np.array([[1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
                     [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
                     [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)]])


def signed_distance(shape: Shape, points: np.ndarray) -> np.ndarray:
    """(N,) [m] the signed distance of each point (N, 3) to ``shape``: negative inside, the Euclidean
    distance to its surface outside (exact for a box, a cylinder and a sphere; a mesh's from its grid)."""
    local = matmul(np.atleast_2d(np.asarray(points, dtype=float)) - np.asarray(shape.position), shape.rotation)
    if shape.kind == "mesh":
        return shape.mesh_data.signed_distance(local)
    if shape.kind == "sphere":
        return np.sqrt(np.sum(local * local, axis=1)) - shape.size[0]
    if shape.kind == "box":
        excess = np.abs(local) - shape.half_extents
    else:
        radial = np.sqrt(local[:, 0] ** 2 + local[:, 1] ** 2)
        excess = np.stack([radial - shape.size[0], np.abs(local[:, 2]) - shape.size[1] / 2], axis=1)
    outside = np.maximum(excess, 0.0)
    return np.sqrt(np.sum(outside * outside, axis=1)) + np.minimum(excess.max(axis=1), 0.0)


def scene_distance(shapes: Sequence[Shape], points: np.ndarray) -> np.ndarray:
    """(N,) [m] the signed distance of each point to the nearest of ``shapes`` (inf with none)."""
    points = np.atleast_2d(np.asarray(points, dtype=float))
    out = np.full(len(points), np.inf)
    for shape in shapes:
        out = np.minimum(out, signed_distance(shape, points))
    return out


def packed(shapes: Sequence[Shape]) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """The shapes as the compiled kernels take them: kind codes (K,), sizes (K, PACKED_SIZE) (a box's half
    extents, a cylinder's radius and half length, a sphere's radius, a mesh's grid as
    :func:`~wbloc.meshes.grid_distance` reads it), rotations (K, 3, 3), positions (K, 3), and the meshes'
    grid values end to end (at least one number)."""
    kinds = np.array([KIND_CODES[s.kind] for s in shapes], dtype=np.int64)
    sizes = np.zeros((len(shapes), PACKED_SIZE))
    grids: list[np.ndarray] = []
    start = 0
    for k, s in enumerate(shapes):
        if s.kind == "mesh":
            solid = s.mesh_data
            sizes[k] = (*solid.lower, solid.spacing, *solid.values.shape, start, *solid.half_extents)
            grids.append(solid.values.ravel())
            start += solid.values.size
        else:
            sizes[k, :3] = s.half_extents if s.kind == "box" else (s.size[0], s.size[1] / 2, 0.0) \
                if s.kind == "cylinder" else (s.size[0], 0.0, 0.0)
    rotations = np.array([s.rotation for s in shapes]).reshape(len(shapes), 3, 3)
    positions = np.array([s.position for s in shapes], dtype=float).reshape(len(shapes), 3)
    field = np.ascontiguousarray(np.concatenate(grids)) if grids else np.zeros(1)
    return kinds, sizes, rotations, positions, field


@numba.njit(cache=True, nogil=True)
def shape_distance(kind, size, rotation, position, field, x, y, z):
    """:func:`signed_distance` of the point (x, y, z) to one packed shape (see :func:`packed`; ``field``: the
    meshes' grids), compiled."""
    dx, dy, dz = x - position[0], y - position[1], z - position[2]
    lx = rotation[0, 0] * dx + rotation[1, 0] * dy + rotation[2, 0] * dz
    ly = rotation[0, 1] * dx + rotation[1, 1] * dy + rotation[2, 1] * dz
    lz = rotation[0, 2] * dx + rotation[1, 2] * dy + rotation[2, 2] * dz
    if kind == 3:
        return grid_distance(field, size, lx, ly, lz)
    if kind == 2:
        return np.sqrt(lx * lx + ly * ly + lz * lz) - size[0]
    if kind == 0:
        ex, ey, ez = abs(lx) - size[0], abs(ly) - size[1], abs(lz) - size[2]
    else:
        ex, ey, ez = np.sqrt(lx * lx + ly * ly) - size[0], abs(lz) - size[1], -np.inf
    ox, oy, oz = max(ex, 0.0), max(ey, 0.0), max(ez, 0.0)
    return np.sqrt(ox * ox + oy * oy + oz * oz) + min(max(ex, max(ey, ez)), 0.0)


__all__ = ["PACKED_SIZE", "SIZES", "Shape", "ShapeKind", "matrix_rpy", "packed", "quaternion_matrix", "rpy_matrix",
           "scene_distance", "shape_distance", "signed_distance", "size_error"]
