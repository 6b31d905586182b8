"""Meshes as solids: the exact signed distance against trimesh's, the distance grid against it, the compiled grid
against numpy's, files refused in one line, and a mesh in the physics, the heat field, the robot's knowledge of
its scene, the margin it keeps, and the pose belief."""

from __future__ import annotations

import math
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings, strategies as st
from scipy.spatial import ConvexHull

from wbloc import Panda, load_scenario
from wbloc.cli import main
from wbloc.experiments import SCENARIO_DIR, builders
from wbloc.meshes import (GRID_PAD_M, MAX_FACES, MAX_GRID_NODES, grid_distance, mesh_distance, mesh_distance_fast,
                          mesh_solid, read_mesh, _segment_distance2)
from wbloc.models import MODEL_DIR, urdf_shapes
from wbloc.shapes import Shape, packed, shape_distance, signed_distance

BRACKET = str(MODEL_DIR / "meshes" / "bracket.obj")
ARCH = str(MODEL_DIR / "meshes" / "arch.obj")
UNIT = (1.0, 1.0, 1.0)


def write_cube(path: Path, size: float = 0.1, drop: int = 0) -> str:
    """An OBJ of a cube of ``size`` [m] about the origin, its last ``drop`` faces left out."""
    import trimesh

    cube = trimesh.creation.box((size, size, size))
    faces = cube.faces[:len(cube.faces) - drop]
    lines = [f"v {x} {y} {z}" for x, y, z in cube.vertices] + [f"f {a + 1} {b + 1} {c + 1}" for a, b, c in faces]
    path.write_text("\n".join(lines) + "\n")
    return str(path)


@pytest.mark.parametrize("path", [BRACKET, ARCH])
def test_the_exact_distance_is_trimeshs(path: str) -> None:
    import trimesh

    solid = mesh_solid(path, UNIT)
    points = np.random.default_rng(0).uniform(-0.15, 0.15, (1500, 3))
    theirs = -trimesh.proximity.signed_distance(trimesh.Trimesh(solid.vertices, solid.faces), points)
    np.testing.assert_allclose(mesh_distance(solid.vertices, solid.faces, points), theirs, atol=1e-6)


@settings(max_examples=40, deadline=None)
@given(st.sampled_from([BRACKET, ARCH]), st.lists(st.tuples(*[st.floats(-0.3, 0.3)] * 3), min_size=1, max_size=30))
def test_the_grid_is_the_exact_distance_within_a_node_and_below_it_outside(path: str, points: list) -> None:
    solid = mesh_solid(path, UNIT)
    p = np.array(points)
    exact, tabulated = mesh_distance(solid.vertices, solid.faces, p), solid.signed_distance(p)
    near = np.all(np.abs(p) <= solid.half_extents + GRID_PAD_M - 1e-9, axis=1)
    assert np.all(np.abs(tabulated - exact)[near] <= solid.spacing)
    assert np.all(tabulated[~near] <= exact[~near] + 1e-12)  # a lower bound: a ray may march by it
    np.testing.assert_array_equal(np.sign(tabulated[exact < -solid.spacing]), -1.0)
    kinds, sizes, _, _, field = packed([Shape("mesh", UNIT, mesh=path)])
    compiled = [grid_distance(field, sizes[0], *q) for q in p]
    np.testing.assert_allclose(compiled, tabulated, rtol=0, atol=1e-12)


def test_a_posed_mesh_is_its_distance_in_its_frame_compiled_or_not() -> None:
    shape = Shape("mesh", (1.0, 2.0, 0.5), (0.5, 0.1, 0.3), (0.1, 0.2, 0.3), mesh=BRACKET)
    points = np.random.default_rng(1).uniform(-0.2, 0.2, (300, 3)) + shape.position
    local = (points - shape.position) @ shape.rotation
    solid = mesh_solid(BRACKET, (1.0, 2.0, 0.5))
    np.testing.assert_allclose(signed_distance(shape, points), solid.signed_distance(local), atol=1e-12)
    assert np.allclose(shape.half_extents, [0.06, 0.09, 0.02])  # the scale per axis of a 12 x 9 x 8 cm part
    kinds, sizes, rotations, positions, field = packed([Shape("box", (0.1, 0.1, 0.1)), shape])
    compiled = [shape_distance(kinds[1], sizes[1], rotations[1], positions[1], field, *p) for p in points]
    np.testing.assert_allclose(compiled, signed_distance(shape, points), atol=1e-12)


@pytest.mark.parametrize("name,content,says", [
    ("part.obj", None, "not watertight"),
    ("part.obj", "v 0 0 0\nv 1 0 0\nv 0 1 0\n", "holds no triangles"),
    ("part.stl", "solid x\nfacet normal nonsense\n", "holds no triangles"),
    ("part.docx", "v 0 0 0\n", "not a mesh trimesh reads"),
])
def test_a_file_that_is_not_a_watertight_mesh_is_refused_in_one_line(tmp_path, name, content, says) -> None:
    path = tmp_path / name
    if content is None:
        write_cube(path, drop=1)
    else:
        path.write_text(content)
    with pytest.raises(ValueError, match=says) as refused:
        read_mesh(path)
    assert "\n" not in str(refused.value)


def test_a_mesh_of_too_many_triangles_is_refused(tmp_path) -> None:
    import trimesh

    ball = trimesh.creation.icosphere(subdivisions=5)  # 20480 triangles
    assert len(ball.faces) > MAX_FACES
    path = tmp_path / "ball.stl"
    ball.export(path)
    with pytest.raises(ValueError, match="simplify it"):
        read_mesh(path)


def test_a_scenario_naming_a_bad_mesh_exits_2_naming_the_field(tmp_path, capsys) -> None:
    write_cube(tmp_path / "open.obj", drop=2)
    text = (SCENARIO_DIR / "parts.toml").read_text()
    (tmp_path / "urdf" / "meshes").mkdir(parents=True)
    for name in ("table.urdf", "arch.urdf", "meshes/arch.obj"):
        (tmp_path / "urdf" / name).write_bytes((MODEL_DIR / name).read_bytes())
    scenario = tmp_path / "sub" / "parts.toml"
    scenario.parent.mkdir()
    scenario.write_text(text.replace('mesh = "../urdf/meshes/bracket.obj"', 'mesh = "../open.obj"'))
    assert main(["check", str(scenario)]) == 2
    err = capsys.readouterr().err
    assert "object.mesh" in err and "not watertight" in err and err.count("\n") == 1
    assert not list(tmp_path.glob("runs*"))


def test_a_models_mesh_keeps_its_files_origin_and_the_shape_sits_at_its_centre() -> None:
    (arch,) = urdf_shapes(MODEL_DIR / "arch.urdf")
    assert arch.kind == "mesh" and arch.position == pytest.approx((0.10, 0.05, 0.07))  # the corner at the origin
    moved = arch.moved((0.56, 0.12, 0.20), (0.0, 0.0, math.pi / 2))
    corner = np.array(moved.position) + moved.rotation @ -np.array(arch.half_extents)
    assert corner == pytest.approx([0.56, 0.12, 0.20])


def test_a_mesh_obstacle_is_its_triangles_in_the_physics() -> None:
    """PyBullet's distance from a small ball to the arch (concave: under its lintel too) is the mesh's."""
    import pybullet

    from wbloc.sim.world import World

    arch = Shape("mesh", UNIT, (0.5, 0.0, 0.07), name="arch", mesh=ARCH)
    world = World()
    try:
        body = world.add_obstacle(arch)
        probe = world.client.createMultiBody(0.0, world.client.createCollisionShape(pybullet.GEOM_SPHERE, radius=0.005),
                                             -1, [0, 0, 2])
        for point in ([0.5, 0.0, 0.03], [0.5, 0.0, 0.16], [0.36, 0.0, 0.05], [0.5, 0.08, 0.10], [0.62, 0.0, 0.05]):
            world.client.resetBasePositionAndOrientation(probe, point, [0, 0, 0, 1])
            contact = world.client.getClosestPoints(probe, body, 0.2)
            assert contact, point
            d = min(c[8] for c in contact) + 0.005
            solid = arch.mesh_data
            exact = mesh_distance(solid.vertices, solid.faces, (np.array([point]) - arch.position) @ arch.rotation)[0]
            assert d == pytest.approx(exact, abs=1e-4), point
        # a convex link's contact with the triangles is its contact with a box of the same face (a triangle
        # mesh's default margin put it 1 mm off)
        part = Shape("mesh", UNIT, (0.5, 0.5, 0.04), name="bracket", mesh=BRACKET)
        leg = Shape("box", (0.12, 0.03, 0.08), (0.5, 0.47, 0.04))  # its long leg, y -0.045 .. -0.015 about it
        bodies = world.add_obstacle(part), world.add_obstacle(leg)
        cube = world.client.createMultiBody(0.0, world.client.createCollisionShape(
            pybullet.GEOM_MESH, vertices=[[x, y, z] for x in (-0.01, 0.01) for y in (-0.01, 0.01) for z in (-0.01, 0.01)]),
            -1, [0, 0, 2])
        for gap in (0.003, 0.0, -0.002):
            world.client.resetBasePositionAndOrientation(cube, [0.57 + gap, 0.47, 0.04], [0, 0, 0, 1])
            mesh_gap, box_gap = (min(c[8] for c in world.client.getClosestPoints(cube, b, 0.05)) for b in bodies)
            assert mesh_gap == pytest.approx(box_gap, abs=1e-4)
    finally:
        world.close()


def test_the_heat_field_walls_the_arch_but_not_the_tunnel_under_it() -> None:
    s = load_scenario(SCENARIO_DIR / "parts.toml")
    grid, walls = s.grid.grid(), s.wall_cells()
    arch = next(shape for shape in s.obstacle_shapes() if shape.kind == "mesh")

    def cell(point) -> bool:
        return bool(walls[tuple(np.floor((np.array(point) - grid.lower) / grid.cell).astype(int))])

    x, y, z = arch.position  # the arch's centre; its posts 3 cm thick at either end of x
    assert cell((x - 0.085, y, z)) and cell((x + 0.085, y, z)) and cell((x, y, z + 0.055))
    assert not cell((x, y, z - 0.02))  # the tunnel
    assert s.target_density()[walls].max() == 0.0


def test_a_detection_on_a_known_mesh_is_the_environments(tmp_path) -> None:
    from test_obstacles import Q_READY, _touching_box

    model = Panda()
    box, point, residual = _touching_box(model, 6)
    cube = replace(box, kind="mesh", size=UNIT, mesh=write_cube(tmp_path / "cube.obj"))
    assert signed_distance(cube, point)[0] == pytest.approx(signed_distance(box, point)[0], abs=1e-4)
    found = builders.contact_isolator(model).isolate(Q_READY, residual)
    assert builders.scene_knowledge(model, obstacles=[cube]).classify(Q_READY, found, residual) == "obstacle"
    assert builders.scene_knowledge(model).classify(Q_READY, found, residual) == "object"


@pytest.mark.slow  # 10 s; the default suite recovers a box's pose so, and checks the mesh's posterior
def test_a_known_bracket_pose_is_recovered_from_synthetic_touches() -> None:
    """Touches on the bracket's outer faces and in its inner corner: its position and its yaw over a full turn."""
    from test_pose import face_touch, make_belief

    model = Panda()
    belief = make_belief(model, "mesh", UNIT, seed=0, particles=4000, mesh=BRACKET)
    assert belief.period == pytest.approx(2 * math.pi)
    truth = Shape("mesh", UNIT, (0.56, 0.02, belief.z0), (0.0, 0.0, 2.4), mesh=BRACKET)
    # the foot spans x -0.06 .. 0.06, y -0.045 .. 0.045 about its centre; its inner corner at (-0.03, -0.015)
    faces = [((0.06, -0.03, 0.0), (1, 0, 0)), ((0.0, -0.045, 0.01), (0, -1, 0)), ((-0.06, 0.0, -0.01), (-1, 0, 0)),
             ((-0.045, 0.045, 0.0), (0, 1, 0)), ((0.03, -0.015, 0.02), (0, 1, 0)), ((-0.03, 0.02, 0.0), (1, 0, 0)),
             ((-0.06, 0.03, 0.02), (-1, 0, 0))]
    for local, normal in faces:
        assert abs(signed_distance(Shape("mesh", UNIT, mesh=BRACKET), np.array([local]))[0]) < 1e-6
        assert belief.add_touch(*face_touch(truth, np.array(local, float), np.array(normal, float)))
    error = np.linalg.norm(belief.mean[:2] - truth.position[:2])
    assert error < 0.004 and belief.angle_error_deg(2.4) < 4.0
    assert belief.contains(np.array(truth.position), 2.4)
    assert belief.angle_error_deg(2.4 + math.pi) > 170.0  # no symmetry: half a turn is wrong


def test_a_grazing_ray_runs_along_a_face_to_the_wall_it_meets() -> None:
    """Along the bracket's inner face, 0.3 mm off it, from 10 cm out: it meets the other leg's inner face."""
    from wbloc.sensing.pose import ray_hits

    kinds, sizes, _, _, field = packed([Shape("mesh", UNIT, mesh=BRACKET)])
    origin = np.array([0.10, -0.015 + 0.0003, 0.2])  # the inner corner at (-0.03, -0.015) about the centre
    t = ray_hits(np.zeros((1, 3)), kinds[0], sizes[0], field, 0.2, origin, np.array([-1.0, 0.0, 0.0]), 0.3)
    assert t[0] == pytest.approx(0.13, abs=mesh_solid(BRACKET, UNIT).spacing)  # the grid's error near a corner


def test_the_compiled_exact_distance_is_numpys() -> None:
    import trimesh

    ball = trimesh.creation.icosphere(subdivisions=2)
    for vertices, faces in ((np.asarray(ball.vertices) * 0.05, np.asarray(ball.faces)),
                            (mesh_solid(BRACKET, UNIT).vertices, mesh_solid(BRACKET, UNIT).faces)):
        points = np.random.default_rng(2).uniform(-0.1, 0.1, (3000, 3))
        np.testing.assert_allclose(mesh_distance_fast(vertices, faces, points), mesh_distance(vertices, faces, points),
                                   rtol=0, atol=1e-12)


def test_a_solid_wound_against_itself_or_inside_out_in_part_is_refused(tmp_path) -> None:
    import trimesh

    cube = trimesh.creation.box((0.1, 0.1, 0.1))
    flipped = cube.faces.copy()
    flipped[:2] = flipped[:2, ::-1]  # one side turned
    inverted = trimesh.creation.box((0.04, 0.04, 0.04))
    inverted.apply_translation((0.2, 0.0, 0.0))
    two = trimesh.util.concatenate([cube, trimesh.Trimesh(inverted.vertices, inverted.faces[:, ::-1])])
    for name, vertices, faces, says in (("side", cube.vertices, flipped, "wound against their neighbours"),
                                        ("two", two.vertices, two.faces, "inside out, or a cavity")):
        path = tmp_path / f"{name}.obj"
        path.write_text("\n".join([f"v {x} {y} {z}" for x, y, z in vertices]
                                  + [f"f {a + 1} {b + 1} {c + 1}" for a, b, c in faces]) + "\n")
        with pytest.raises(ValueError, match=says):
            read_mesh(path)


def test_the_grid_refines_for_a_thin_plate_and_refuses_a_flat_one(tmp_path) -> None:
    import trimesh

    plate = tmp_path / "plate.stl"
    trimesh.creation.box((0.08, 0.08, 0.0015)).export(plate)
    solid = mesh_solid(str(plate), UNIT)
    assert solid.spacing < 0.0015 and solid.signed_distance(np.zeros((1, 3)))[0] < -0.0005
    with pytest.raises(ValueError, match="too thin"):
        mesh_solid(BRACKET, (1.0, 1.0, 1e-9))
    big = mesh_solid(BRACKET, (50.0, 50.0, 50.0))  # 6 m across: a coarser grid, within its bound
    assert big.values.size <= MAX_GRID_NODES and big.spacing > 0.004


def test_a_hidden_part_is_drawn_clear_of_a_known_mesh() -> None:
    """PyBullet finds no contact between two concave meshes: the placement tests the part's hull."""
    from wbloc.experiments.localization import LocalizationTrial
    from wbloc.sensing.pose import object_points
    from wbloc.shapes import scene_distance

    s = load_scenario(SCENARIO_DIR / "parts.toml")
    arch = [shape for shape in s.obstacle_shapes() if shape.kind == "mesh"]
    for trial in (3, 17, 19, 48):  # drawn into the arch when the placement tested the part's own triangles
        with LocalizationTrial(s, "ee", trial) as t:
            inside = object_points(t.solid) @ t.solid.rotation.T + np.array(t.solid.position)
            assert scene_distance(arch, inside).min() > 0.0


def test_the_figures_draw_a_meshs_visible_contour_only() -> None:
    """From above, the arch's contour is the rectangle of its top (the tunnel's edges under it are hidden); from
    below, and from the side along its tunnel, the tunnel's edges are seen too."""
    from wbloc.batch.figures import contour_edges

    arch = Shape("mesh", UNIT, (0.5, 0.0, 0.07), name="arch", mesh=ARCH)
    solid = arch.mesh_data
    world = solid.vertices @ arch.rotation.T + np.array(arch.position)
    lo, hi = world.min(axis=0), world.max(axis=0)

    def inner(u: int, v: int, toward: float) -> np.ndarray:
        seen = contour_edges(world, solid.faces, u, v, toward).reshape(-1, 2)
        assert len(seen)
        return np.all((seen > lo[[u, v]] + 1e-6) & (seen < hi[[u, v]] - 1e-6), axis=1)

    assert not inner(0, 1, 1.0).any()  # from above: the top's rectangle only, and all of it
    for tilt in (0.0, 1e-10, 1e-9, 1e-7):  # a face a hair off edge on, either side of EDGE_ON, leaves no gap
        tilted = arch.moved((0.0, 0.0, 0.0), (tilt, -tilt, 0.3))
        world_t = tilted.mesh_data.vertices @ tilted.rotation.T + np.array(tilted.position)
        seen = contour_edges(world_t, solid.faces, 0, 1, 1.0)
        flat = world_t[:, :2]
        hull = flat[ConvexHull(flat).vertices]
        border = np.concatenate([a + np.linspace(0, 1, 50)[:, None] * (b - a)
                                 for a, b in zip(hull, np.roll(hull, -1, 0))])
        assert np.sqrt(_segment_distance2(border[:, None], seen[None, :, 0], seen[None, :, 1]).min(axis=1)).max() \
            < 1e-6, tilt
    assert inner(0, 1, -1.0).any()  # from below: the tunnel's opening
    tunnel = 1 if np.ptp(world[:, 1]) < np.ptp(world[:, 0]) else 0  # the tunnel runs along the arch's short side
    assert inner(1 - tunnel, 2, 1.0).any() and inner(1 - tunnel, 2, -1.0).any()  # along it, from either end
