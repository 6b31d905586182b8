"""Known obstacles: their solids, model files, insulated walls of the heat field, the robot's knowledge of them
and the margin it keeps from them, and the scenarios that hold them."""

from __future__ import annotations

import subprocess
import sys
from dataclasses import replace

import numpy as np
import pytest
from hypothesis import given, settings, strategies as st

from wbloc import Panda, load_scenario
from wbloc.cli import main
from wbloc.errors import ScenarioError
from wbloc.experiments import SCENARIO_DIR, builders
from wbloc.experiments.localization import START_CLEARANCE, SUPPORT_GAP_M, LocalizationTrial, explore
from wbloc.hedac import set_threads
from wbloc.hedac.field import HeatField
from wbloc.hedac.grid import Grid
from wbloc.models import MODEL_DIR, urdf_shapes
from wbloc.sensing.clearance import ObstacleClearance
from wbloc.sensing.isolation import Isolation
from wbloc.sensing.scene import SceneKnowledge
from wbloc.shapes import Shape, packed, rpy_matrix, scene_distance, shape_distance, signed_distance

Q_READY = np.array([0.0, -0.3, 0.0, -2.2, 0.0, 2.0, 0.8])  # [rad] arm raised, hand 0.48 m up
FIELD = dict(alpha=0.003, beta=1.0, sigma=0.013, dt=0.02)

angles = st.floats(-3.0, 3.0)
shapes = st.one_of(
    st.builds(lambda s, r: Shape("box", s, (0.1, -0.2, 0.3), r),
              st.tuples(*[st.floats(0.01, 0.5)] * 3), st.tuples(angles, angles, angles)),
    st.builds(lambda s, r: Shape("cylinder", s, (0.1, -0.2, 0.3), r),
              st.tuples(st.floats(0.01, 0.3), st.floats(0.01, 0.5)), st.tuples(angles, angles, angles)),
    st.builds(lambda s: Shape("sphere", s, (0.1, -0.2, 0.3)), st.tuples(st.floats(0.01, 0.3))))


@settings(max_examples=60, deadline=None)
@given(shapes, st.lists(st.tuples(*[st.floats(-1.0, 1.0)] * 3), min_size=1, max_size=20))
def test_the_compiled_distance_is_the_reference_and_a_true_distance(shape: Shape, points: list) -> None:
    points = np.array(points)
    reference = signed_distance(shape, points)
    kinds, sizes, rotations, positions, field = packed([shape])
    compiled = [shape_distance(kinds[0], sizes[0], rotations[0], positions[0], field, *p) for p in points]
    np.testing.assert_allclose(compiled, reference, rtol=0, atol=1e-12)
    # 1-Lipschitz, as a distance is: two points move it by at most their distance apart
    assert np.all(np.abs(np.diff(reference)) <= np.linalg.norm(np.diff(points, axis=0), axis=1) + 1e-12)


def test_a_box_distance_on_its_axes_and_inside() -> None:
    box = Shape("box", (0.2, 0.4, 0.6), (1.0, 0.0, 0.0), (0.0, 0.0, np.pi / 2))  # its x along the world's y
    got = signed_distance(box, [[1.0, 0.0, 0.0], [1.0, 0.3, 0.0], [1.3, 0.0, 0.0], [1.0, 0.0, 0.5]])
    np.testing.assert_allclose(got, [-0.1, 0.2, 0.1, 0.2], atol=1e-12)
    assert rpy_matrix((0.0, 0.0, np.pi / 2)) @ np.array([1.0, 0.0, 0.0]) == pytest.approx([0.0, 1.0, 0.0], abs=1e-15)


def test_the_bundled_table_is_read_in_its_frame_and_moved() -> None:
    shapes = urdf_shapes(MODEL_DIR / "table.urdf")
    assert [s.kind for s in shapes] == ["box"] * 5
    top = shapes[0].moved((0.55, 0.0, 0.0), (0.0, 0.0, 0.0))
    assert top.position == pytest.approx((0.55, 0.0, 0.185)) and top.size == (0.6, 0.8, 0.03)
    assert scene_distance(shapes, [[0.0, 0.0, 0.25]])[0] == pytest.approx(0.05)  # 5 cm above the top


@pytest.mark.parametrize("text, says", [
    ('<!DOCTYPE r [<!ENTITY a "aaaa">]><robot><link name="l"/></robot>', "document type declaration"),
    ('<robot><link name="a"/><link name="b"/><joint name="j" type="revolute"><parent link="a"/>'
     '<child link="b"/></joint></robot>', "only fixed joints"),
    ('<robot><link name="a"><collision><geometry><mesh filename="x.stl"/></geometry></collision></link></robot>',
     "mesh x.stl: cannot read"),
    ('<robot><link name="a"><collision><geometry><mesh filename="package://p/x.stl"/></geometry></collision>'
     '</link></robot>', "a file relative to the model's folder"),
    ('<robot><link name="a"><collision><geometry><capsule radius="1" length="2"/></geometry></collision></link>'
     '</robot>', "capsule geometry is not supported"),
    ('<robot><link name="a"><collision><geometry><box size="1 2"/></geometry></collision></link></robot>',
     "box size must be 3 numbers"),
    ("<robot><link", "not well-formed XML"),
    ('<robot><link name="a"><collision><geometry><sphere radius="0"/></geometry></collision></link></robot>',
     "link 'a' collision 0: a sphere needs size"),
    ('<robot><link name="a"><collision><geometry><box size="1 1 1e308"/></geometry></collision></link></robot>',
     "within"),
    ('<robot><link name="a"/><link name="a"/></robot>', "link 'a' is named twice"),
    ("<robot/>", "no link"),
    ("<robot>" + "".join(f'<link name="l{i}"/>' for i in range(3000))
     + "".join(f'<joint name="j{i}" type="fixed"><parent link="l{i + 1}"/><child link="l{i}"/></joint>'
               for i in range(2999)) + "</robot>", "no collision shape")])
def test_a_hostile_model_file_is_refused_in_one_line(tmp_path, text: str, says: str) -> None:
    path = tmp_path / "m.urdf"
    path.write_text(text)
    with pytest.raises(ValueError, match=says):
        urdf_shapes(path)


def test_a_model_path_that_is_a_directory_is_refused(tmp_path) -> None:
    with pytest.raises(ValueError):
        urdf_shapes(tmp_path)


def test_cylinder_and_sphere_distances_off_their_axes() -> None:
    lying = Shape("cylinder", (0.1, 0.4), (0.0, 0.0, 1.0), (np.pi / 2, 0.0, 0.0))  # its axis along the world's y
    got = signed_distance(lying, [[0.0, 0.0, 1.0], [0.0, 0.3, 1.0], [0.3, 0.0, 1.0], [0.3, 0.6, 1.0]])
    np.testing.assert_allclose(got, [-0.1, 0.1, 0.2, np.hypot(0.2, 0.4)], atol=1e-12)
    ball = Shape("sphere", (0.2,), (1.0, 1.0, 1.0))
    np.testing.assert_allclose(signed_distance(ball, [[1.0, 1.0, 1.0], [1.0, 1.5, 1.0]]), [-0.2, 0.3], atol=1e-12)


def _board(grid: Grid, gap: bool) -> np.ndarray:
    walls = np.zeros(grid.shape, dtype=bool)
    walls[10] = True
    if gap:
        walls[10, :3] = False  # a way round the board at one side
    return walls


def _warm(field: HeatField, ticks: int = 300) -> None:
    for _ in range(ticks):
        field.step(np.array([[0.05, 0.2, 0.2]]))


@pytest.mark.parametrize("backend", ["numpy", "numba"])
def test_heat_does_not_cross_a_board_but_goes_round_it(backend: str) -> None:
    grid = Grid((0.0, 0.0, 0.0), 0.02, (20, 20, 20))
    target = np.zeros(grid.shape)
    target[2:6, 5:15, 5:15] = 1.0  # the source lies before the board (x < 0.2 m)
    whole = HeatField(grid, target, backend=backend, walls=_board(grid, gap=False), **FIELD)
    _warm(whole)
    assert whole.u[:10].max() > 100.0 and whole.u[11:].max() == 0.0
    holed, open_ = (HeatField(grid, target, backend=backend, walls=w, **FIELD) for w in (_board(grid, True), None))
    _warm(holed)
    _warm(open_)
    behind = holed.u[11:]
    assert behind.max() > 0.0  # round the board's edge
    # behind the board, warmer next to the way round than behind its middle, and cooler than with no board
    assert behind[:, 1].mean() > 10 * behind[:, 15].mean()
    assert holed.u[12, 15].mean() < 0.5 * open_.u[12, 15].mean()


@pytest.mark.parametrize("alpha, threads", [(0.003, 1), (0.003, 2), (0.012, 1), (0.012, 2)])
def test_the_walled_heat_step_conserves_heat_and_the_kernels_agree(alpha: float, threads: int) -> None:
    """One substep and four (alpha), one thread and two (the stamp and the stencil side by side)."""
    grid = Grid((0.0, 0.0, 0.0), 0.02, (14, 12, 10))
    rng = np.random.default_rng(3)
    walls = rng.random(grid.shape) < 0.2
    target = np.where(walls, 0.0, rng.random(grid.shape))
    kw = {**FIELD, "alpha": alpha}
    fields = [HeatField(grid, target, backend=b, walls=walls, **kw) for b in ("numpy", "numba")]
    assert fields[0]._n_sub == (1 if alpha < 0.005 else 4)
    for f in fields:
        f.u[...] = np.where(walls, 0.0, rng.random(grid.shape)) if f is fields[0] else fields[0].u
    points = rng.uniform(0.02, 0.18, (40, 3))
    before = set_threads(threads)
    try:
        for _ in range(20):
            for f in fields:
                f.step(points)
    finally:
        set_threads(before)
    np.testing.assert_allclose(fields[1].u, fields[0].u, rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(*(f.sample(points)[1] for f in fields), rtol=1e-10, atol=1e-10)
    # without a source the free cells keep their heat (insulated walls and border)
    quiet = HeatField(grid, target, backend="numba", walls=walls, **{**kw, "beta": 0.0})
    quiet.u[...] = np.where(walls, 0.0, rng.random(grid.shape))
    before = quiet.u[~walls].sum()
    for _ in range(50):
        quiet.step(points)
    assert quiet.u[~walls].sum() == pytest.approx(before, rel=1e-12)
    assert quiet.target[walls].max() == 0.0


def _touching_box(model: Panda, link: int) -> tuple[Shape, np.ndarray, np.ndarray]:
    """A box whose face touches a surface sample of ``link`` at Q_READY, the sample's point and the residual of
    8 N pressed into the link there."""
    points = builders.panda_surface(model, 0.015)
    pick = np.flatnonzero(points.link == link)[len(np.flatnonzero(points.link == link)) // 2]
    states = model.link_states(Q_READY, [link], points.local[pick][None])
    normal = states.rotation[0] @ points.normal[pick]
    # a 10 cm cube outside the link, one face through the point, facing the link
    box = Shape("box", (0.1, 0.1, 0.1), tuple(states.point[0] + 0.0505 * normal), name="crate")
    box = replace(box, rpy=_facing(normal))
    return box, states.point[0], states.jacobian[0][:3].T @ (-8.0 * normal)


def _facing(normal: np.ndarray) -> tuple[float, float, float]:
    """Roll-pitch-yaw of a frame whose x axis is ``normal``."""
    yaw = np.arctan2(normal[1], normal[0])
    pitch = -np.arcsin(np.clip(normal[2], -1, 1))
    return 0.0, float(pitch), float(yaw)


def test_a_detection_on_a_known_obstacle_is_the_environments_even_mis_isolated() -> None:
    model = Panda()
    box, point, residual = _touching_box(model, 6)
    assert abs(signed_distance(box, point)[0]) < 1e-3
    found = builders.contact_isolator(model).isolate(Q_READY, residual)
    assert found.link == 6
    knows = builders.scene_knowledge(model, obstacles=[box])
    assert knows.classify(Q_READY, found, residual) == "obstacle"
    assert builders.scene_knowledge(model).classify(Q_READY, found, residual) == "object"
    # isolated 10 cm off on another link, a little worse: the box still explains the residual
    wrong = Isolation(5, found.point + [0.0, 0.0, 0.1], found.normal, found.force, found.fit + 0.01)
    assert knows.classify(Q_READY, wrong, residual) == "obstacle"
    assert builders.scene_knowledge(model).classify(Q_READY, wrong, residual) == "object"


def test_the_robot_driven_at_an_obstacle_stops_short_of_it() -> None:
    """Commanded straight at a box for 2 s, the guarded arm ends at the damper's safety distance, not in it."""
    model = Panda()
    box, point, _ = _touching_box(model, 7)
    box = replace(box, position=tuple(np.array(box.position) + 0.08 * (np.array(box.position) - point) /
                                      np.linalg.norm(np.array(box.position) - point)))  # 8 cm off the hand
    guard = ObstacleClearance(model, builders.panda_surface(model, 0.02), [box])
    toward = np.array(box.position) - point
    frame = model.link_states(Q_READY, [7], np.zeros((1, 3)))
    local = frame.rotation[0].T @ (point - frame.origin[0])  # the hand's point nearest the box, in its frame
    q, dt, least = Q_READY.copy(), 0.01, np.inf
    for _ in range(200):
        jacobian = model.link_states(q, [7], local[None]).jacobian[0][:3]
        wanted = np.linalg.pinv(jacobian) @ (0.2 * toward / np.linalg.norm(toward))  # 0.2 m/s at the box
        q = q + dt * guard.guard(q, wanted)
        least = min(least, guard.distances_at(q).min())
    assert guard.safety_m - 0.005 < least < guard.safety_m + 0.01


def test_the_robot_slows_down_towards_an_obstacle_and_stops_short_of_it() -> None:
    model = Panda()
    box, _, _ = _touching_box(model, 7)
    guard = ObstacleClearance(model, builders.panda_surface(model, 0.02), [box])
    rng = np.random.default_rng(0)
    dt, checked, slowed = 1e-4, 0, 0
    while checked < 10:
        q = Q_READY + rng.normal(0, 0.05, 7)
        d = guard.distances_at(q).min()
        if not 0.0 < d < guard.reach:
            continue
        wanted = rng.normal(0, 1.0, 7)
        guarded = guard.guard(q, wanted)
        rate = (guard.distances_at(q + dt * guarded).min() - d) / dt
        assert rate >= -(d - guard.safety_m) / guard.damper_s - 0.05  # the nearest point's rate, linearised
        checked += 1
        slowed += not np.array_equal(guarded, wanted)
    assert slowed > 0


def test_the_table_scenario_hides_a_can_standing_on_the_table_clear_of_its_clutter() -> None:
    s = load_scenario(SCENARIO_DIR / "table.toml")
    assert len(s.obstacle_shapes()) == 8  # the table's top and legs, three objects
    walls = s.wall_cells()
    assert walls.any() and s.target_density()[walls].max() == 0.0
    short = replace(s, world=replace(s.world, budget_s=0.5))
    yaws = []
    for trial in range(3):
        with LocalizationTrial(short, "links5-7", trial) as t:
            world, solid = t.world, t.solid
            assert solid.kind == "cylinder" and solid.position[2] == pytest.approx(0.20 + 0.06 + SUPPORT_GAP_M)
            clutter = [i for i, name in world.obstacles.items() if not name.startswith("table")]
            assert not any(world.closest(t.ball, other, START_CLEARANCE) for other in clutter)
            assert not world.closest(world.robot_id, t.ball, START_CLEARANCE)
            yaws.append(solid.rpy[2])
            if trial == 0:
                explore(t.search, t.policy)
                record = t.record()
                assert record.ball_position == solid.position and record.object_rpy == solid.rpy
                assert record.estimate is None  # one touch implies no centre of an object (no belief here)
    assert len(set(yaws)) == 3


def test_a_free_object_is_drawn_in_any_orientation_inside_the_box() -> None:
    s = load_scenario(SCENARIO_DIR / "table.toml")
    s = replace(s, object=replace(s.object, resting=False), world=replace(s.world, budget_s=0.1),
                variants=tuple(v for v in s.variants if v.target != "belief"))  # a pose belief holds resting ones
    box = s.target_box()
    tilts = []
    for trial in range(4):
        with LocalizationTrial(s, "ee", trial) as t:
            axis = rpy_matrix(t.solid.rpy)[:, 2]
            tilts.append(abs(axis[2]))
            assert box.contains(np.array(t.solid.position)).all()
    assert min(tilts) < 0.99  # not all upright


def test_an_object_inside_an_obstacle_or_free_with_a_belief_is_refused_in_one_line(tmp_path) -> None:
    path = tmp_path / "bad.toml"
    text = (SCENARIO_DIR / "table.toml").read_text().replace('urdf = "../urdf/table.urdf"',
                                                              f'urdf = "{MODEL_DIR / "table.urdf"}"')
    path.write_text(text.replace("resting = true\n", "resting = true\nposition = [0.42, 0.15, 0.27]\n", 1))
    proc = subprocess.run([sys.executable, "-m", "wbloc", "check", str(path)], capture_output=True, text=True)
    assert proc.returncode == 2 and proc.stderr.count("\n") == 1, proc.stderr
    assert "object.position" in proc.stderr and "inside a known obstacle" in proc.stderr
    table = load_scenario(SCENARIO_DIR / "table.toml").to_dict()
    table["object"]["resting"] = False
    with pytest.raises(ScenarioError, match=r"variants\[5\].target: the belief over an object's pose holds a resting"):
        load_scenario(table, base_dir=SCENARIO_DIR)


@pytest.mark.parametrize("scenario,model", [("table", "can.urdf"), ("shelf", "box.urdf"), ("parts", "bracket.urdf")])
def test_an_objects_model_file_is_its_shape_trial_for_trial(scenario: str, model: str) -> None:
    from wbloc.experiments.trial import run_trial

    table = load_scenario(SCENARIO_DIR / f"{scenario}.toml").to_dict()
    table["world"]["budget_s"] = 1.5
    shape = load_scenario(table, base_dir=SCENARIO_DIR)
    for key in ("shape", "size", "mesh"):
        table["object"].pop(key, None)
    table["object"]["urdf"] = f"../urdf/{model}"
    modelled = load_scenario(table, base_dir=SCENARIO_DIR)
    assert modelled.object_solid((0.5, 0.0, 0.3), (0.0, 0.0, 0.4)) == shape.object_solid((0.5, 0.0, 0.3), (0.0, 0.0, 0.4))
    assert run_trial(modelled, "ee", 3).to_dict() == run_trial(shape, "ee", 3).to_dict()


@pytest.mark.parametrize("edit,says", [
    ({"urdf": "../urdf/table.urdf"}, "object.urdf: .* one box, cylinder or mesh, not 5 collision shapes"),
    ({"urdf": "../urdf/can.urdf", "shape": "box"}, "object: give either shape"),
    ({"urdf": "../urdf/can.urdf", "size": [0.1]}, "object.size: size and mesh are the model file's"),
    ({"urdf": "../urdf/none.urdf"}, "object.urdf: .* cannot read"),
    ({"shape": "mesh"}, "object.mesh: shape = \"mesh\" needs its file"),
    ({"shape": "box", "size": [0.1, 0.1, 0.1], "mesh": "part.obj"}, "object.mesh: is a mesh's file: give it with"),
])
def test_a_bad_object_model_is_refused_in_one_line_naming_the_field(edit: dict, says: str) -> None:
    table = load_scenario(SCENARIO_DIR / "table.toml").to_dict()
    for key in ("shape", "size"):
        table["object"].pop(key)
    table["object"].update(edit)
    with pytest.raises(ScenarioError, match=says) as refused:
        load_scenario(table, base_dir=SCENARIO_DIR)
    assert "\n" not in str(refused.value)


def test_a_ball_placed_inside_an_obstacle_is_refused() -> None:
    table = load_scenario(SCENARIO_DIR / "localization.toml").to_dict()
    table["obstacles"] = [{"shape": "box", "size": [0.2, 0.2, 0.2], "position": [0.5, 0.0, 0.3]}]
    table["ball"]["position"] = [0.5, 0.05, 0.35]
    with pytest.raises(ScenarioError, match="ball.position: the ball at .* overlaps a known obstacle"):
        load_scenario(table)
    table["obstacles"][0]["size"] = [0.2, 0.2]
    with pytest.raises(ScenarioError, match=r"obstacles\[0\].size: a box needs size"):
        load_scenario(table)


def test_too_many_obstacles_are_refused_naming_the_first_one_too_many() -> None:
    table = load_scenario(SCENARIO_DIR / "localization.toml").to_dict()
    table["obstacles"] = [{"shape": "sphere", "size": [0.01], "position": [0.5, 0.5, 0.01 + 0.03 * k]}
                          for k in range(201)]
    with pytest.raises(ScenarioError, match=r"obstacles\[200\]: more than 200 solids"):
        load_scenario(table)


def test_a_missing_model_file_is_refused_naming_its_obstacle(tmp_path, capsys) -> None:
    path = tmp_path / "bad.toml"
    path.write_text((SCENARIO_DIR / "table.toml").read_text())  # ../urdf/table.urdf is not beside it
    assert main(["check", str(path)]) == 2
    err = capsys.readouterr().err
    assert "obstacles[0].urdf" in err and err.count("\n") == 1


def test_a_run_among_clutter_draws_the_scene_from_above_and_from_the_side(tmp_path) -> None:
    out = tmp_path / "shelf"
    assert main(["run", str(SCENARIO_DIR / "shelf.toml"), "--trials", "2", "--variant", "ee", "--set",
                 "world.budget_s=2", "--workers", "1", "--out", str(out), "--quiet"]) == 0
    assert (out / "scene.png").stat().st_size > 10_000
    lines = (out / "trials.jsonl").read_text().splitlines()
    assert len(lines) == 2 and all('"object_rpy": [0.0, 0.0, ' in line for line in lines)


def test_with_floor_fit_a_mis_isolated_floor_contact_is_the_floors() -> None:
    model = Panda()
    q = np.array([0.0, 1.6, 0.0, -0.3, 0.0, 2.5, 0.8])  # leaning forward, the fingers low
    points = builders.panda_surface(model, 0.01)
    knows = builders.scene_knowledge(model)
    world = knows._world(q)
    low = int(np.argmin(world[:, 2]))
    floor_z = float(world[low, 2]) - 0.005  # the floor 5 mm under the robot's lowest point
    states = model.link_states(q, [int(points.link[low])], points.local[low][None])
    residual = states.jacobian[0][:3].T @ np.array([0.0, 0.0, 10.0])  # the floor pushes it up
    isolated = builders.contact_isolator(model).isolate(q, residual)
    wrong = Isolation(4, np.array([0.3, 0.0, floor_z + 0.3]), isolated.normal, isolated.force, isolated.fit + 0.01)
    fit, plain = (SceneKnowledge(model, floor_z, knows._points, floor_fit=f) for f in (True, False))
    assert fit.classify(q, wrong, residual) == "floor"
    assert plain.classify(q, wrong, residual) == "object"  # the earlier rule: the point and its link only
    assert fit.classify(q, isolated._replace(fit=0.0), residual) == "floor"  # on the floor itself


def test_the_balls_model_file_is_the_ball_trial_for_trial() -> None:
    from wbloc.experiments.trial import run_trial

    table = load_scenario(SCENARIO_DIR / "localization.toml").to_dict()
    table["world"]["budget_s"] = 1.5
    plain = load_scenario(table, base_dir=SCENARIO_DIR)
    table["ball"].pop("radius", None)
    table["ball"]["urdf"] = "../urdf/ball.urdf"
    modelled = load_scenario(table, base_dir=SCENARIO_DIR)
    assert modelled.ball.radius == plain.ball.radius == 0.0335
    assert run_trial(modelled, "ee", 1).to_dict() == run_trial(plain, "ee", 1).to_dict()
    for edit, says in (({"urdf": "../urdf/can.urdf"}, "ball.urdf: .* a ball's model holds one sphere"),
                       ({"urdf": "../urdf/ball.urdf", "radius": 0.05}, "ball.radius: the model file's sphere"),
                       ({"urdf": "../urdf/none.urdf"}, "ball.urdf: .* cannot read")):
        table["ball"] = {key: value for key, value in table["ball"].items() if key != "radius"} | edit
        with pytest.raises(ScenarioError, match=says):
            load_scenario(table, base_dir=SCENARIO_DIR)
