"""Write the bundled meshes (``wbloc/urdf/meshes/``): closed prisms of a polygon, as OBJ text.

- ``bracket.obj``: an angle bracket standing on its L-shaped foot (legs 12 and 9 cm long, 3 cm wide), 8 cm
  tall: the hidden part of ``scenarios/parts.toml`` (concave: a box or a cylinder cannot stand for it).
- ``arch.obj``: an arch 20 cm wide and 14 cm tall, its posts and lintel 3 cm thick, 10 cm deep: a known
  obstacle with a tunnel under it (``urdf/arch.urdf``).

Each polygon is counter-clockwise with its cap's triangles given (a fan from a vertex that sees the others,
or the arch's six), so that the file is exact and needs no triangulation library. Run from the repository:
``python tools/make_meshes.py``.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

OUT = Path(__file__).resolve().parent.parent / "wbloc" / "urdf" / "meshes"


def prism(polygon: list[tuple[float, float]], caps: list[tuple[int, int, int]], depth: float
          ) -> tuple[np.ndarray, list[tuple[int, int, int]]]:
    """The closed prism of a counter-clockwise ``polygon`` from 0 to ``depth`` along its third axis."""
    n = len(polygon)
    ring = np.array(polygon, dtype=float)
    vertices = np.vstack([np.column_stack([ring, np.zeros(n)]), np.column_stack([ring, np.full(n, depth)])])
    faces = [(c, b, a) for a, b, c in caps] + [(a + n, b + n, c + n) for a, b, c in caps]
    for i in range(n):
        j = (i + 1) % n
        faces += [(i, j, j + n), (i, j + n, i + n)]
    return vertices, faces


def write_obj(path: Path, vertices: np.ndarray, faces: list[tuple[int, int, int]], comment: str) -> None:
    lines = [f"# {comment}"] + [f"v {x:.6f} {y:.6f} {z:.6f}" for x, y, z in vertices]
    lines += [f"f {a + 1} {b + 1} {c + 1}" for a, b, c in faces]
    path.write_text("\n".join(lines) + "\n")


def main() -> None:
    OUT.mkdir(parents=True, exist_ok=True)
    foot = [(0.0, 0.0), (0.12, 0.0), (0.12, 0.03), (0.03, 0.03), (0.03, 0.09), (0.0, 0.09)]
    fan = [(3, 4, 5), (3, 5, 0), (3, 0, 1), (3, 1, 2)]  # from the inner corner, which sees every vertex
    vertices, faces = prism(foot, fan, 0.08)
    write_obj(OUT / "bracket.obj", vertices, faces, "an angle bracket on its L-shaped foot (tools/make_meshes.py)")
    w, h, t = 0.20, 0.14, 0.03
    profile = [(0, 0), (t, 0), (t, h - t), (w - t, h - t), (w - t, 0), (w, 0), (w, h), (0, h)]
    caps = [(0, 1, 2), (0, 2, 7), (2, 3, 7), (3, 6, 7), (3, 4, 5), (3, 5, 6)]
    vertices, faces = prism(profile, caps, 0.10)
    vertices = vertices[:, [0, 2, 1]]  # the profile in the x-z plane, its depth along y: a mirror image, so
    faces = [(a, c, b) for a, b, c in faces]  # each face is turned to keep its outward winding
    write_obj(OUT / "arch.obj", vertices, faces, "an arch over a tunnel (tools/make_meshes.py)")


if __name__ == "__main__":
    main()
