"""Model files of a scene's known objects: the collision shapes of a URDF, read without running anything.

A model is a ``<robot>`` whose links hold ``<collision>`` elements of box, cylinder, sphere or mesh geometry
and are joined by ``fixed`` joints (a table, a shelf, an arch). :func:`urdf_shapes` reads them as
:class:`~wbloc.shapes.Shape` rows in the model's root frame. A mesh's ``filename`` is a watertight mesh's
file relative to the model's folder (no ``package://``), its collision origin the file's own origin, as URDF
has it (the shape's frame is then moved to the mesh's centre, :mod:`wbloc.meshes`). A document type
declaration is refused (entities are how an XML file grows without bound); the file is bounded in size like
every file a user names.
The bundled models are in :data:`MODEL_DIR`.
"""

from __future__ import annotations

import re
import xml.etree.ElementTree as ElementTree
from pathlib import Path

import numpy as np

from wbloc.files import read_user_file
from wbloc.meshes import mesh_centre
from wbloc.portable import matmul
from wbloc.shapes import Shape, matrix_rpy, rpy_matrix, size_error

#: The bundled models (the table, the shelf): ``urdf/`` at the repository's top, in the package.
MODEL_DIR = Path(__file__).resolve().parent / "urdf"
#: Size of a model file [bytes], and the most shapes one may hold.
MAX_MODEL_BYTES = 1_000_000
MAX_SHAPES = 200
#: Largest length [m] or angle [rad] a model file may give.
MAX_VALUE = 1000.0


def _floats(text: str | None, n: int, what: str, default: tuple[float, ...] | None = None) -> tuple[float, ...]:
    if text is None:
        if default is None:
            raise ValueError(f"{what} is missing")
        return default
    try:
        values = tuple(float(v) for v in text.split())
    except ValueError:
        raise ValueError(f"{what} must be {n} numbers, got {text[:40]!r}") from None
    if len(values) != n or not all(abs(v) <= MAX_VALUE for v in values):
        raise ValueError(f"{what} must be {n} numbers within +-{MAX_VALUE:g}, got {text[:40]!r}")
    return values


def _origin(element: ElementTree.Element | None, what: str) -> tuple[tuple[float, ...], tuple[float, ...]]:
    if element is None:
        return (0.0, 0.0, 0.0), (0.0, 0.0, 0.0)
    return (_floats(element.get("xyz"), 3, f"{what} origin xyz", (0.0, 0.0, 0.0)),
            _floats(element.get("rpy"), 3, f"{what} origin rpy", (0.0, 0.0, 0.0)))


def _geometry(collision: ElementTree.Element, where: str, folder: Path) -> tuple[str, tuple[float, ...], str | None]:
    geometry = collision.find("geometry")
    if geometry is None or len(geometry) != 1:
        raise ValueError(f"{where}: a collision needs one geometry")
    g = geometry[0]
    if g.tag == "box":
        kind, size = "box", _floats(g.get("size"), 3, f"{where} box size")
    elif g.tag == "cylinder":
        kind, size = "cylinder", (_floats(g.get("radius"), 1, f"{where} cylinder radius")[0],
                                  _floats(g.get("length"), 1, f"{where} cylinder length")[0])
    elif g.tag == "sphere":
        kind, size = "sphere", _floats(g.get("radius"), 1, f"{where} sphere radius")
    elif g.tag == "mesh":
        name = g.get("filename") or ""
        if not name or "://" in name:
            raise ValueError(f"{where}: a mesh's filename is a file relative to the model's folder, got {name[:40]!r}")
        kind, size = "mesh", _floats(g.get("scale"), 3, f"{where} mesh scale", (1.0, 1.0, 1.0))
    else:
        raise ValueError(f"{where}: {g.tag} geometry is not supported (box, cylinder, sphere or mesh)")
    error = size_error(kind, size)
    if error:
        raise ValueError(f"{where}: {error}")
    return kind, size, str((folder / g.get("filename")).resolve()) if kind == "mesh" else None


def _link_poses(root: ElementTree.Element, links: list[str]) -> dict[str, tuple[np.ndarray, np.ndarray]]:
    """Each link's (rotation, position) in the root link's frame, through the fixed joints."""
    parent: dict[str, tuple[str, tuple[float, ...], tuple[float, ...]]] = {}
    for joint in root.findall("joint"):
        name = joint.get("name", "?")
        if joint.get("type") != "fixed":
            raise ValueError(f"joint {name!r}: only fixed joints (a known object does not move)")
        p, c = joint.find("parent"), joint.find("child")
        if p is None or c is None or p.get("link") not in links or c.get("link") not in links:
            raise ValueError(f"joint {name!r}: parent and child must name links of the model")
        if c.get("link") in parent:
            raise ValueError(f"joint {name!r}: link {c.get('link')!r} has two parents")
        parent[c.get("link")] = (p.get("link"), *_origin(joint.find("origin"), f"joint {name!r}"))
    roots = [name for name in links if name not in parent]
    if len(roots) != 1:
        raise ValueError(f"the links must form one tree, found {len(roots)} roots")
    poses = {roots[0]: (np.eye(3), np.zeros(3))}
    for name in links:  # each link's chain up to a posed one, then posed down it (no recursion)
        chain = []
        while name not in poses:
            if len(chain) > len(links):
                raise ValueError("the joints form a cycle")
            chain.append(name)
            name = parent[name][0]
        for child in reversed(chain):
            up, xyz, rpy = parent[child]
            r_up, p_up = poses[up]
            poses[child] = (matmul(r_up, rpy_matrix(rpy)), matmul(r_up, np.asarray(xyz)) + p_up)
    return poses


def urdf_shapes(path: str | Path) -> tuple[Shape, ...]:
    """The collision shapes of the URDF at ``path`` in its root link's frame; a ValueError (one line)
    says what in the file is not a known object."""
    text = read_user_file(path, MAX_MODEL_BYTES).decode("utf-8", errors="replace")
    if re.search(r"<!(DOCTYPE|ENTITY)", text, re.IGNORECASE):
        raise ValueError("a document type declaration is not allowed in a model file")
    try:
        root = ElementTree.fromstring(text)
    except ElementTree.ParseError as exc:
        raise ValueError(f"not well-formed XML ({exc})") from None
    if root.tag != "robot":
        raise ValueError(f"the root element must be <robot>, got <{root.tag}>")
    links = [link.get("name", f"link{i}") for i, link in enumerate(root.findall("link"))]
    if not links:
        raise ValueError("the model has no link")
    if len(set(links)) != len(links):
        raise ValueError(f"link {next(n for n in links if links.count(n) > 1)!r} is named twice")
    poses = _link_poses(root, links)
    shapes: list[Shape] = []
    for link, name in zip(root.findall("link"), links):
        r_link, p_link = poses[name]
        for k, collision in enumerate(link.findall("collision")):
            where = f"link {name!r} collision {k}"
            kind, size, mesh = _geometry(collision, where, Path(path).parent)
            xyz, rpy = _origin(collision.find("origin"), where)
            position = matmul(r_link, np.asarray(xyz)) + p_link
            rotation = matmul(r_link, rpy_matrix(rpy))
            if mesh is not None:  # the file's origin at the collision's origin: the shape's frame at its centre
                try:
                    centre = mesh_centre(mesh, size)
                except ValueError as exc:
                    raise ValueError(f"{where}: mesh {Path(mesh).name}: {exc}") from None
                position = position + matmul(rotation, centre)
            shapes.append(Shape(kind, size, tuple(float(v) for v in position), matrix_rpy(rotation),
                                f"{root.get('name', 'model')}/{name}/{k}", mesh))
            if len(shapes) > MAX_SHAPES:
                raise ValueError(f"more than {MAX_SHAPES} collision shapes")
    if not shapes:
        raise ValueError("the model has no collision shape")
    return tuple(shapes)


__all__ = ["MODEL_DIR", "urdf_shapes"]
