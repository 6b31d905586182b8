"""Watertight triangle meshes as solids: read from any file trimesh reads, and their signed distance.

A mesh solid is the mesh of a file scaled per axis, and centred: its bounding box's centre is its frame's
origin (so that a mesh's ``position`` is its centre, as a box's or a cylinder's is), its axes the file's.
Its signed distance is exact in :func:`mesh_distance` (the nearest triangle's distance, negative where the
winding number says inside: plain numpy, the reference), and tabulated on a grid of at most
``GRID_SPACING_M`` padded by ``GRID_PAD_M`` (:class:`MeshSolid`'s ``values``) that the compiled kernels
interpolate trilinearly (:func:`grid_distance`; its numpy twin :func:`interpolate`). The grid is exact at its
nodes; between them it is off by at most about a node's spacing at an edge or a corner, nothing on a face.
Outside the grid (GRID_PAD_M or more from the mesh's bounding box) a point's distance is the larger of two
lower bounds: its distance to the mesh's bounding box, and the value at the grid's nearest point c less
|p - c| (continuous at the grid's faces; never more than the true distance, so a ray may march by it). The
grids are kept in the disk cache (:mod:`wbloc.cache`) by the mesh's vertices and faces.
"""

from __future__ import annotations

import io
import math
from dataclasses import dataclass
from functools import lru_cache
from pathlib import Path

import numba
import numpy as np

from wbloc.cache import cached_arrays, digest
from wbloc.files import read_user_file

#: A mesh file's size [bytes], and the most triangles a mesh may have (its grid's cost grows with them).
MAX_MESH_BYTES = 20_000_000
MAX_FACES = 5000
#: The distance grid's spacing: the mesh's largest extent over GRID_NODES, at most GRID_SPACING_M [m]; its
#: padding beyond the mesh's bounding box: GRID_PAD_M [m], at most PAD_NODES nodes.
GRID_NODES, GRID_SPACING_M, GRID_PAD_M, PAD_NODES = 48, 0.004, 0.03, 12
#: The most nodes a grid may have (a larger mesh's spacing grows to keep within them), and the most
#: node-triangle pairs its exact distances may take (beyond them the mesh is refused: about a minute).
MAX_GRID_NODES, MAX_GRID_WORK = 1_000_000, 1_000_000_000
#: The grid must resolve the solid: points THIN_SAMPLES on its surface, a node's spacing in along their faces'
#: normals, lie inside it (else the spacing is halved, down to MIN_SPACING_M [m], then the mesh is refused).
THIN_SAMPLES, MIN_SPACING_M = 2000, 0.0005
#: Point-triangle pairs per numpy block of :func:`mesh_distance`.
BLOCK_PAIRS = 2_000_000


@dataclass(frozen=True, eq=False)
class MeshSolid:
    """A watertight mesh centred on its bounding box: ``vertices`` (V, 3) [m], ``faces`` (F, 3) (outward
    winding), ``half_extents`` (3,) [m]; its signed distance on a grid: ``values`` (nx, ny, nz) [m] at the
    nodes lower + spacing * (i, j, k); ``centre`` (3,) [m]: where its frame is in its file's (scaled)."""

    vertices: np.ndarray
    faces: np.ndarray
    half_extents: np.ndarray
    values: np.ndarray
    lower: np.ndarray
    spacing: float
    centre: np.ndarray

    def signed_distance(self, points: np.ndarray) -> np.ndarray:
        """(N,) [m] the tabulated signed distance of points (N, 3) in the mesh's frame (:func:`interpolate`)."""
        return interpolate(self.values, self.lower, self.spacing, self.half_extents, points)

    def trimesh(self):
        """The mesh as a ``trimesh.Trimesh`` (for sampling its surface)."""
        import trimesh

        return trimesh.Trimesh(self.vertices, self.faces, process=False)


def read_mesh(path: str | Path) -> tuple[np.ndarray, np.ndarray]:
    """The vertices (V, 3) and faces (F, 3) of the watertight mesh in the file at ``path`` (any format trimesh
    reads, by its suffix), its faces wound outward. ValueError with a one-line reason otherwise."""
    import trimesh

    data = read_user_file(path, MAX_MESH_BYTES)
    suffix = Path(path).suffix.lower().lstrip(".")
    try:
        mesh = trimesh.load(io.BytesIO(data), file_type=suffix, force="mesh", process=True)
    except Exception as exc:  # trimesh raises whatever its readers raise on a bad file
        raise ValueError(f"is not a mesh trimesh reads ({type(exc).__name__}: {str(exc)[:80]})") from None
    if not isinstance(mesh, trimesh.Trimesh) or len(mesh.faces) == 0:
        raise ValueError("holds no triangles")
    if len(mesh.faces) > MAX_FACES:
        raise ValueError(f"has {len(mesh.faces)} triangles, more than {MAX_FACES} (simplify it)")
    if not mesh.is_watertight:
        raise ValueError("is not watertight (a solid's surface must be closed)")
    if not mesh.is_winding_consistent:
        raise ValueError("has faces wound against their neighbours' (a solid's must agree)")
    vertices, faces = np.asarray(mesh.vertices, dtype=float), np.asarray(mesh.faces, dtype=np.int64)
    volumes = [_volume(np.asarray(b.vertices), np.asarray(b.faces)) for b in mesh.split(only_watertight=False)]
    if min(volumes) < 0 < max(volumes):
        raise ValueError("has a body wound inside out, or a cavity (a solid of bodies each wound outward)")
    if volumes[0] < 0:
        faces = faces[:, ::-1]
    return np.ascontiguousarray(vertices), np.ascontiguousarray(faces)


def _volume(vertices: np.ndarray, faces: np.ndarray) -> float:
    """The signed volume the faces enclose (positive when they are wound outward)."""
    a, b, c = (vertices[faces[:, k]] for k in range(3))
    return float(np.sum(a * np.cross(b, c)) / 6.0)


def mesh_distance(vertices: np.ndarray, faces: np.ndarray, points: np.ndarray) -> np.ndarray:
    """(N,) [m] the exact signed distance of points (N, 3) to the closed mesh: the distance to its nearest
    triangle, negative where the generalised winding number (the triangles' solid angles over 4 pi) exceeds
    one half."""
    points = np.atleast_2d(np.asarray(points, dtype=float))
    a, b, c = (vertices[faces[:, k]] for k in range(3))
    out = np.empty(len(points))
    step = max(1, BLOCK_PAIRS // len(faces))
    for start in range(0, len(points), step):
        p = points[start:start + step, None, :]
        distance = np.sqrt(_triangle_distance2(p, a, b, c)).min(axis=1)
        winding = _solid_angles(a - p, b - p, c - p).sum(axis=1) / (4.0 * math.pi)
        out[start:start + step] = np.where(winding > 0.5, -distance, distance)
    return out


def _triangle_distance2(p: np.ndarray, a: np.ndarray, b: np.ndarray, c: np.ndarray) -> np.ndarray:
    """(N, F) the squared distance of points p (N, 1, 3) to triangles (a, b, c) (F, 3) each: the plane's
    where p projects inside the triangle, else the nearest edge's."""
    n = np.cross(b - a, c - a)
    n2 = np.maximum(np.sum(n * n, axis=-1), 1e-300)
    inside = np.ones(np.broadcast_shapes(p.shape[:-1], a.shape[:-1]), dtype=bool)
    for u, v in ((a, b), (b, c), (c, a)):
        inside &= np.sum(np.cross(v - u, p - u) * n, axis=-1) >= 0.0
    plane = np.sum((p - a) * n, axis=-1) ** 2 / n2
    edges = np.minimum(np.minimum(_segment_distance2(p, a, b), _segment_distance2(p, b, c)),
                       _segment_distance2(p, c, a))
    return np.where(inside, plane, edges)


def _segment_distance2(p: np.ndarray, u: np.ndarray, v: np.ndarray) -> np.ndarray:
    e = v - u
    t = np.clip(np.sum((p - u) * e, axis=-1) / np.maximum(np.sum(e * e, axis=-1), 1e-300), 0.0, 1.0)
    d = p - (u + t[..., None] * e)
    return np.sum(d * d, axis=-1)


def _solid_angles(a: np.ndarray, b: np.ndarray, c: np.ndarray) -> np.ndarray:
    """The signed solid angle each triangle (a, b, c), as seen from the origin of its vectors, subtends
    (van Oosterom and Strackee 1983)."""
    la, lb, lc = (np.sqrt(np.sum(v * v, axis=-1)) for v in (a, b, c))
    det = np.sum(a * np.cross(b, c), axis=-1)
    den = la * lb * lc + np.sum(a * b, axis=-1) * lc + np.sum(b * c, axis=-1) * la + np.sum(c * a, axis=-1) * lb
    return 2.0 * np.arctan2(det, den)


@numba.njit(cache=True, nogil=True)
def mesh_distance_fast(vertices, faces, points):
    """:func:`mesh_distance`, compiled (the grid's exact distances): per point, the nearest triangle's distance
    (Ericson's closest point on a triangle) and the winding number (van Oosterom and Strackee's solid angles)."""
    out = np.empty(points.shape[0])
    for p in range(points.shape[0]):
        px, py, pz = points[p, 0], points[p, 1], points[p, 2]
        best, solid = np.inf, 0.0
        for f in range(faces.shape[0]):
            a, b, c = vertices[faces[f, 0]], vertices[faces[f, 1]], vertices[faces[f, 2]]
            best = min(best, _triangle_distance2_one(px, py, pz, a, b, c))
            ax, ay, az = a[0] - px, a[1] - py, a[2] - pz
            bx, by, bz = b[0] - px, b[1] - py, b[2] - pz
            cx, cy, cz = c[0] - px, c[1] - py, c[2] - pz
            la = math.sqrt(ax * ax + ay * ay + az * az)
            lb = math.sqrt(bx * bx + by * by + bz * bz)
            lc = math.sqrt(cx * cx + cy * cy + cz * cz)
            det = ax * (by * cz - bz * cy) + ay * (bz * cx - bx * cz) + az * (bx * cy - by * cx)
            den = la * lb * lc + (ax * bx + ay * by + az * bz) * lc + (bx * cx + by * cy + bz * cz) * la \
                + (cx * ax + cy * ay + cz * az) * lb
            solid += 2.0 * math.atan2(det, den)
        d = math.sqrt(best)
        out[p] = -d if solid / (4.0 * math.pi) > 0.5 else d
    return out


@numba.njit(cache=True, nogil=True)
def _triangle_distance2_one(px, py, pz, a, b, c):
    """The squared distance of a point to the triangle (a, b, c) (Ericson, Real-Time Collision Detection 5.1.5)."""
    abx, aby, abz = b[0] - a[0], b[1] - a[1], b[2] - a[2]
    acx, acy, acz = c[0] - a[0], c[1] - a[1], c[2] - a[2]
    apx, apy, apz = px - a[0], py - a[1], pz - a[2]
    d1 = abx * apx + aby * apy + abz * apz
    d2 = acx * apx + acy * apy + acz * apz
    if d1 <= 0.0 and d2 <= 0.0:
        qx, qy, qz = a[0], a[1], a[2]
    else:
        bpx, bpy, bpz = px - b[0], py - b[1], pz - b[2]
        d3 = abx * bpx + aby * bpy + abz * bpz
        d4 = acx * bpx + acy * bpy + acz * bpz
        cpx, cpy, cpz = px - c[0], py - c[1], pz - c[2]
        d5 = abx * cpx + aby * cpy + abz * cpz
        d6 = acx * cpx + acy * cpy + acz * cpz
        vc, vb, va = d1 * d4 - d3 * d2, d5 * d2 - d1 * d6, d3 * d6 - d5 * d4
        if d3 >= 0.0 and d4 <= d3:
            qx, qy, qz = b[0], b[1], b[2]
        elif vc <= 0.0 and d1 >= 0.0 and d3 <= 0.0:
            t = d1 / (d1 - d3)
            qx, qy, qz = a[0] + t * abx, a[1] + t * aby, a[2] + t * abz
        elif d6 >= 0.0 and d5 <= d6:
            qx, qy, qz = c[0], c[1], c[2]
        elif vb <= 0.0 and d2 >= 0.0 and d6 <= 0.0:
            t = d2 / (d2 - d6)
            qx, qy, qz = a[0] + t * acx, a[1] + t * acy, a[2] + t * acz
        elif va <= 0.0 and d4 - d3 >= 0.0 and d5 - d6 >= 0.0:
            t = (d4 - d3) / ((d4 - d3) + (d5 - d6))
            qx, qy, qz = b[0] + t * (c[0] - b[0]), b[1] + t * (c[1] - b[1]), b[2] + t * (c[2] - b[2])
        else:
            denom = 1.0 / (va + vb + vc)
            v, w = vb * denom, vc * denom
            qx, qy, qz = a[0] + abx * v + acx * w, a[1] + aby * v + acy * w, a[2] + abz * v + acz * w
    dx, dy, dz = px - qx, py - qy, pz - qz
    return dx * dx + dy * dy + dz * dz


def interpolate(values: np.ndarray, lower: np.ndarray, spacing: float, half: np.ndarray, points: np.ndarray
                ) -> np.ndarray:
    """(N,) the grid ``values`` interpolated trilinearly at points (N, 3); outside the grid, the larger of the
    distance to the box of half-widths ``half`` about the origin and the value at the grid's nearest point less
    the distance to it (the module docstring; the numpy twin of :func:`grid_distance`)."""
    points = np.atleast_2d(np.asarray(points, dtype=float))
    dims = np.array(values.shape)
    upper = lower + spacing * (dims - 1)
    clamped = np.clip(points, lower, upper)
    outside = np.sqrt(np.sum((points - clamped) ** 2, axis=1))
    excess = np.maximum(np.abs(points) - half, 0.0)
    to_box = np.sqrt(np.sum(excess * excess, axis=1))
    u = (clamped - lower) / spacing
    i = np.minimum(np.floor(u).astype(np.int64), dims - 2)
    f = u - i
    out = np.zeros(len(points))
    for corner in range(8):
        bits = np.array([(corner >> 2) & 1, (corner >> 1) & 1, corner & 1])
        w = np.prod(np.where(bits, f, 1.0 - f), axis=1)
        out += w * values[i[:, 0] + bits[0], i[:, 1] + bits[1], i[:, 2] + bits[2]]
    return np.where(outside > 0.0, np.maximum(to_box, out - outside), out)


@numba.njit(cache=True, nogil=True)
def grid_distance(field, meta, x, y, z):
    """:func:`interpolate` at one point (x, y, z), compiled, from a grid packed as ``field`` (flat values) and
    ``meta`` (lower (3), spacing, nx, ny, nz, start of the grid in ``field``, the mesh's half-widths (3))."""
    h = meta[3]
    nx, ny, nz, start = int(meta[4]), int(meta[5]), int(meta[6]), int(meta[7])
    cx = min(max(x, meta[0]), meta[0] + h * (nx - 1))
    cy = min(max(y, meta[1]), meta[1] + h * (ny - 1))
    cz = min(max(z, meta[2]), meta[2] + h * (nz - 1))
    outside = (x - cx) * (x - cx) + (y - cy) * (y - cy) + (z - cz) * (z - cz)
    ux, uy, uz = (cx - meta[0]) / h, (cy - meta[1]) / h, (cz - meta[2]) / h
    i, j, k = min(int(math.floor(ux)), nx - 2), min(int(math.floor(uy)), ny - 2), min(int(math.floor(uz)), nz - 2)
    fx, fy, fz = ux - i, uy - j, uz - k
    base = start + (i * ny + j) * nz + k
    out = 0.0
    for corner in range(8):
        bx, by, bz = (corner >> 2) & 1, (corner >> 1) & 1, corner & 1
        w = (fx if bx else 1.0 - fx) * (fy if by else 1.0 - fy) * (fz if bz else 1.0 - fz)
        out += w * field[base + (bx * ny + by) * nz + bz]
    if outside > 0.0:
        ex, ey, ez = max(abs(x) - meta[8], 0.0), max(abs(y) - meta[9], 0.0), max(abs(z) - meta[10], 0.0)
        return max(math.sqrt(ex * ex + ey * ey + ez * ez), out - math.sqrt(outside))
    return out


def _counts(half: np.ndarray, spacing: float) -> np.ndarray:
    """Nodes per axis of the grid over the half-widths ``half`` and its padding."""
    pad = min(GRID_PAD_M, PAD_NODES * spacing)
    return np.ceil(2 * (half + pad) / spacing).astype(int) + 1


def _nodes(half: np.ndarray, spacing: float) -> float:
    return float(np.prod(_counts(half, spacing).astype(float)))


def _resolving(vertices: np.ndarray, faces: np.ndarray, half: np.ndarray, spacing: float) -> float:
    """``spacing``, halved until THIN_SAMPLES points on the surface, that far in along their faces' normals,
    lie inside the solid; a ValueError when it falls below MIN_SPACING_M or the grid outgrows MAX_GRID_NODES
    first."""
    import trimesh

    mesh = trimesh.Trimesh(vertices, faces, process=False)
    points, index = trimesh.sample.sample_surface(mesh, THIN_SAMPLES, seed=np.random.default_rng(0))
    normals = np.asarray(mesh.face_normals)[index]
    while spacing >= MIN_SPACING_M and _nodes(half, spacing) <= MAX_GRID_NODES:
        if np.all(mesh_distance_fast(vertices, faces, points - spacing * normals) < 0.0):
            return spacing
        spacing /= 2
    raise ValueError(f"has parts too thin for a distance grid of at most {MAX_GRID_NODES:.0e} nodes, "
                     f"{MIN_SPACING_M * 1000:g} mm apart, to hold (scale it up, or thicken them)")


def mesh_centre(path: str, scale: tuple[float, float, float]) -> np.ndarray:
    """(3,) [m] the centre of the scaled mesh's bounding box in its file's frame (where its solid's frame is)."""
    return mesh_solid(path, scale).centre


@lru_cache(maxsize=32)
def mesh_solid(path: str, scale: tuple[float, float, float]) -> MeshSolid:
    """The solid of the mesh file at ``path`` scaled by ``scale`` (3,) and centred, with its distance grid
    (from the disk cache when it holds it). ValueError with a one-line reason for a file that is not a
    watertight mesh."""
    vertices, faces = read_mesh(path)
    vertices = vertices * np.asarray(scale, dtype=float)
    lo, hi = vertices.min(axis=0), vertices.max(axis=0)
    centre = 0.5 * (lo + hi)
    vertices = np.ascontiguousarray(vertices - centre)
    half = 0.5 * (hi - lo)
    spacing = max(min(GRID_SPACING_M, float(2 * half.max()) / GRID_NODES), MIN_SPACING_M)
    while _nodes(half, spacing) > MAX_GRID_NODES:
        spacing *= 1.25
    spacing = _resolving(vertices, faces, half, spacing)
    counts = _counts(half, spacing)
    if np.prod(counts.astype(float)) * len(faces) > MAX_GRID_WORK:
        raise ValueError(f"has {len(faces)} triangles over {np.prod(counts.astype(float)):.3g} grid nodes: its "
                         f"distances would take too long (simplify it)")
    lower = -0.5 * spacing * (counts - 1)

    def build() -> dict[str, np.ndarray]:
        axes = [lower[k] + spacing * np.arange(counts[k]) for k in range(3)]
        nodes = np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1).reshape(-1, 3)
        return {"values": mesh_distance_fast(vertices, faces, nodes).reshape(tuple(counts))}

    key = digest([vertices, faces, spacing, tuple(counts)], [mesh_distance_fast], ("numpy", "numba"))
    values = cached_arrays("mesh-distance", key, build, ("values",))["values"]
    for a in (vertices, faces, half, values, lower, centre):
        a.setflags(write=False)
    return MeshSolid(vertices, faces, half, values, lower, spacing, centre)


__all__ = ["MAX_FACES", "MeshSolid", "grid_distance", "interpolate", "mesh_centre", "mesh_distance",
           "mesh_distance_fast", "mesh_solid", "read_mesh"]
