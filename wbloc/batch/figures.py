"""The figures of a batch, as matplotlib Figures: metric curves with their paired significance, the
curves in the paper's form (Figs. 5-6), planar trajectories (Fig. 4), agents on the Panda (Fig. 1),
time to touch, and the map of a sweep.

Figures are made without pyplot and without touching matplotlib's global
state: each is drawn inside :data:`STYLE` (``matplotlib.rc_context``) and
rendered by the Agg canvas, so it works without a display.
"""

from __future__ import annotations

import functools
from typing import IO, Any, Callable, ContextManager, NamedTuple, Sequence, TypeVar

import matplotlib
import numpy as np
from matplotlib.figure import Figure
from matplotlib.axes import Axes
from matplotlib.lines import Line2D
from matplotlib.ticker import MaxNLocator
from mpl_toolkits.mplot3d.art3d import Poly3DCollection

from wbloc.experiments import builders
from wbloc.experiments.records import Record
from wbloc.experiments.scenario import Scenario
from wbloc.robots.panda import N_LINKS, Panda
from wbloc.shapes import Shape

#: The look of every figure (applied while it is drawn and saved).
STYLE = {"figure.dpi": 150, "savefig.bbox": "tight", "font.size": 9, "axes.grid": True, "grid.alpha": 0.3}

# Paper Fig. 1: blue, turquoise and purple agents on links 5, 6 and 7.
LINK_COLOURS = {5: "#1f4fd8", 6: "#20c0b8", 7: "#8e44ad"}
OTHER_COLOUR = "#e67e22"
FRAME_AXIS = 0.06  # [m] length of the drawn link-frame axes

F = TypeVar("F", bound=Callable[..., Figure])


def _styled(make: F) -> F:
    """Draw the figure inside STYLE."""
    @functools.wraps(make)
    def styled(*args, **kwargs):  # noqa: ANN002, ANN003, ANN202
        with matplotlib.rc_context(STYLE):
            return make(*args, **kwargs)
    return styled  # type: ignore[return-value]


def _axes(figsize: tuple[float, float] = (4.5, 3.2)):  # noqa: ANN202
    fig = Figure(figsize=figsize)
    return fig, fig.subplots()


#: Robot time [s] below which time axes of touches are linear (logarithmic above: touches under a second
#: are not squashed at 0 beside a budget of minutes).
LINEAR_TIME_S = 1.0


def _time_axis(ax, budget: float) -> None:  # noqa: ANN001
    """Robot time from 0 to the budget, linear to LINEAR_TIME_S and logarithmic beyond."""
    ax.set_xscale("symlog", linthresh=LINEAR_TIME_S, linscale=0.5)
    ax.set_xlim(0, budget)
    ax.set_xlabel(f"robot time [s] (linear to {LINEAR_TIME_S:g} s, logarithmic beyond)")


def _legend_below(ax, ncol: int = 2) -> None:  # noqa: ANN001
    """The legend under the axes, where it covers no curve."""
    ax.legend(frameon=False, loc="upper center", bbox_to_anchor=(0.5, -0.2), ncol=ncol, fontsize=7)


def save(fig: Figure, open_file: Callable[[str], ContextManager[IO[bytes]]], stem: str,
         formats: Sequence[str] = ("png", "pdf")) -> list[str]:
    """Write ``fig`` as ``stem.<format>`` for each format through ``open_file(name)``, in STYLE."""
    names = [f"{stem}.{fmt}" for fmt in formats]
    with matplotlib.rc_context(STYLE):
        for name, fmt in zip(names, formats):
            with open_file(name) as f:
                fig.savefig(f, format=fmt)
    return names


@_styled
def metric_curves(curves: dict[str, np.ndarray], variants: list[str], dt: float, title: str,
                  paired: dict | None = None) -> Figure:
    """Mean +- std of the ergodic metric against the tick, one band per variant.

    ``paired`` (the summary's paired comparisons) adds a strip under the curves: one row per pair,
    marked in the colour of the variant that is lower where the difference is significant.
    """
    pairs = paired["pairs"] if paired else []
    fig = Figure(figsize=(4.5, 3.2 + 0.18 * len(pairs)))
    if pairs:
        ax, strip = fig.subplots(2, 1, sharex=True, height_ratios=[3.2, 0.18 * len(pairs) + 0.1])
    else:
        ax, strip = fig.subplots(), None
    colour = {name: f"C{k}" for k, name in enumerate(variants)}
    for name in variants:
        if name not in curves:
            continue
        c = curves[name]  # localization trials end early: NaN past their end
        mean, std = np.nanmean(c, axis=0), np.nanstd(c, axis=0)
        steps = np.arange(1, c.shape[1] + 1)
        ax.plot(steps, mean, label=f"{name} (n={len(c)})", lw=1.4, color=colour[name])
        ax.fill_between(steps, mean - std, mean + std, alpha=0.2, color=colour[name])
    ax.set_ylabel("normalised ergodic metric")
    ax.set_ylim(bottom=0)
    ax.set_title(title)
    if ax.get_legend_handles_labels()[0]:  # no curve when every trial failed
        ax.legend(frameon=False)
    (strip or ax).set_xlabel(f"timestep (dt = {dt:g} s)")
    if strip is not None:
        _significance_strip(strip, pairs, colour, paired["significance"])
    return fig


def _significance_strip(ax, pairs: list[dict], colour: dict[str, str], level: float) -> None:  # noqa: ANN001
    """One row per pair (a vs b): bars where a, or b, is lower with p < level, in its colour."""
    for row, pair in enumerate(pairs):
        for key, name in (("a_lower", pair["a"]), ("b_lower", pair["b"])):
            spans = [(first - 0.5, last - first + 1) for first, last in pair[key]]
            ax.broken_barh(spans, (row - 0.35, 0.7), color=colour.get(name, "0.5"))
    ax.set_yticks(range(len(pairs)), [f"{p['a']} vs {p['b']}" for p in pairs], fontsize=6)
    ax.set_ylim(len(pairs) - 0.5, -0.5)
    ax.grid(False)
    ax.set_title(f"lower with p < {level:g} (Wilcoxon, paired)", fontsize=7, loc="left")


@_styled
def planar_trajectories(scenario: Scenario, target: np.ndarray, paths: dict[str, np.ndarray],
                        snapshots: int = 8) -> Figure:
    """Agent trajectories over the target, the arm drawn at equally spaced ticks (red -> blue)."""
    names = [v.name for v in scenario.variants if v.name in paths]
    fig = Figure(figsize=(3.2 * len(names), 3.3))
    axes = fig.subplots(1, len(names), squeeze=False)
    grid = scenario.grid.grid()
    extent = (grid.lower[0], grid.upper[0], grid.lower[1], grid.upper[1])
    robot = builders.make_robot(scenario.robot)
    for ax, name in zip(axes[0], names):
        agents = builders.make_agents(robot, scenario.variant(name), scenario.run.seed)
        q_path = paths[name]
        xs = np.stack([agents.world_positions(robot.link_states(q, agents.links, agents.coms)) for q in q_path])
        ax.imshow(target.T, origin="lower", extent=extent, cmap="Greys")
        colours = matplotlib.colormaps["viridis"](np.linspace(0, 1, xs.shape[1]))
        for i in range(xs.shape[1]):
            ax.plot(xs[:, i, 0], xs[:, i, 1], lw=1.2 if xs.shape[1] == 1 else 0.5, color=colours[i], alpha=0.8)
        for k, idx in enumerate(np.linspace(0, len(q_path) - 1, snapshots).astype(int)):
            _, joints = robot.joints(q_path[idx])
            ax.plot(joints[:, 0], joints[:, 1], "--", lw=0.8,
                    color=matplotlib.colormaps["coolwarm"](1 - k / max(1, snapshots - 1)))
        ax.set_xlim(extent[:2])
        ax.set_ylim(extent[2:])
        ax.set_aspect("equal")
        ax.grid(False)
        ax.set_title(name)
    return fig


@_styled
def survival(summary: dict) -> Figure:
    """Kaplan-Meier curves of time-to-touch (unfound trials censored at the budget), 95 % bands."""
    fig, ax = _axes()
    budget = summary["budget_s"]
    for name, v in summary["variants"].items():
        t = np.concatenate([[0.0], v["km_times"], [budget]])
        s = np.concatenate([[1.0], v["km_survival"], [v["km_survival"][-1] if v["km_survival"] else 1.0]])
        (line,) = ax.step(t, s, where="post", label=f"{name} ({v['found']}/{v['trials']} found)")
        if v["km_times"]:
            lo = np.array([np.nan if x is None else x for x in v["km_lower"]], dtype=float)
            hi = np.array([np.nan if x is None else x for x in v["km_upper"]], dtype=float)
            ax.fill_between(v["km_times"], lo, hi, step="post", alpha=0.15, color=line.get_color())
    _time_axis(ax, budget)
    ax.set_ylabel("P(ball not yet touched)")
    ax.set_ylim(0, 1.02)
    ax.set_title(f"{summary['scenario']}: time to touch ({summary['detector']} detector)")
    _legend_below(ax)
    return fig


@_styled
def touch_times(records: list[Record], variants: list[str], budget: float) -> Figure:
    """Distribution of time-to-touch over found trials, one box and strip per variant."""
    fig, ax = _axes((max(4.5, 0.7 * len(variants) + 1.5), 3.4))
    data = [[r.time_s for r in records if r.variant == v and getattr(r, "found", False) and r.time_s > 0]
            for v in variants]
    ax.boxplot([d if d else [np.nan] for d in data], showfliers=False)
    ax.set_xticks(range(1, len(variants) + 1), variants, rotation=30, ha="right", rotation_mode="anchor")
    rng = np.random.default_rng(0)
    for k, d in enumerate(data, start=1):
        ax.scatter(k + rng.uniform(-0.15, 0.15, len(d)), d, s=6, alpha=0.5)
    ax.set_ylabel("time to touch [s]")
    if any(data):  # a log axis needs a positive time
        ax.set_yscale("log")
    ax.set_title(f"found trials (budget {budget:g} s)")
    return fig


@_styled
def agents_figure(
    panda: Panda,
    q: np.ndarray,
    bodies_points: dict[int, np.ndarray],
    box: tuple[Sequence[float], Sequence[float]] | None = None,
) -> Figure:
    """A 3-D picture of agents on the Panda at configuration ``q`` (7,) [rad] (cf. paper Fig. 1).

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
    return fig


@_styled
def residuals(curves: dict[str, np.ndarray], records: list[Record], variants: list[str],
              thresholds: np.ndarray) -> Figure:
    """Each joint's momentum-observer residual over the detector's last samples of trial 0, one panel per
    variant, with the thresholds (dashed), the last detection on the ball they hold (solid; a belief
    variant's trial goes on after its first touch, so its samples end at a later touch) and the first real
    contact (dotted) when it falls among them."""
    names = [v for v in variants if f"residual/{v}" in curves]
    fig = Figure(figsize=(5.0, 2.2 * len(names)), layout="constrained")
    axes = fig.subplots(len(names), 1, squeeze=False)[:, 0]
    colours = matplotlib.colormaps["tab10"](np.arange(7))
    for ax, name in zip(axes, names):
        trace = curves[f"residual/{name}"]
        record = next((r for r in records if r.variant == name and r.trial == 0 and r.ok), None)
        touches = list(curves.get(f"belief_touches/{name}", np.zeros((0, 7)))[:, 0])
        if record is not None and record.time_s is not None:
            touches.append(record.time_s)
        within = [t for t in touches if trace[0, 0] <= t <= trace[-1, 0] + 1e-9]
        t0 = max(within) if within else trace[-1, 0]
        for j in range(7):
            ax.plot(trace[:, 0] - t0, trace[:, j + 1], color=colours[j], lw=1.0, label=f"joint {j + 1}")
            ax.axhline(thresholds[j], color=colours[j], ls="--", lw=0.6)
            ax.axhline(-thresholds[j], color=colours[j], ls="--", lw=0.6)
        if within:
            ax.axvline(0.0, color="k", lw=0.8)
        if record is not None and record.true_touch_s is not None and trace[0, 0] <= record.true_touch_s <= t0:
            ax.axvline(record.true_touch_s - t0, color="k", ls=":", lw=0.8)
        ax.set_xlim(trace[0, 0] - t0, trace[-1, 0] - t0)
        ax.set_title(f"{name}, trial 0: " + (f"the detection at {t0:.2f} s" if within else
                                             f"the last samples, to {t0:.2f} s (no detection among them)"))
        ax.set_ylabel("residual [N m]")
        ax.set_xlabel("time from it [s]")
    axes[0].legend(ncol=4, fontsize=6, frameon=False)
    return fig


@_styled
def contact_points(records: list[Record], panda: Panda) -> Figure:
    """Estimated (x) against true (o) contact points on each touched link, in its frame (the link's collision
    mesh behind them, seen along its least extended axis)."""
    by_link: dict[int, list[tuple[np.ndarray, np.ndarray]]] = {}
    for r in records:
        if getattr(r, "q_detection", None) is None or r.true_contact_point is None or r.contact_point is None:
            continue
        link = r.true_body if r.true_body is not None else r.body
        states = panda.link_states(np.array(r.q_detection), [link], np.zeros((1, 3)))
        rot, origin = states.rotation[0], states.origin[0]
        estimate, truth = (rot.T @ (np.asarray(p) - origin) for p in (r.contact_point, r.true_contact_point))
        by_link.setdefault(link, []).append((estimate, truth))
    links = sorted(by_link)
    fig = Figure(figsize=(3.2 * max(1, len(links)), 3.8), layout="constrained")
    axes = fig.subplots(1, max(1, len(links)), squeeze=False)[0]
    meshes = {link: panda.mesh(link).vertices for link in links}
    spread = sum((m.std(axis=0) for m in meshes.values()), np.zeros(3))
    u, v = sorted(np.argsort(spread)[::-1][:2])  # the same two axes for every link: the most extended overall
    for ax, link in zip(axes, links):
        vertices = meshes[link]
        ax.scatter(vertices[:, u], vertices[:, v], s=1, color="0.8")
        for estimate, truth in by_link[link]:
            ax.plot([truth[u], estimate[u]], [truth[v], estimate[v]], color="0.4", lw=0.6)
            ax.scatter(truth[u], truth[v], s=14, facecolors="none", edgecolors="tab:green")
            ax.scatter(estimate[u], estimate[v], s=14, marker="x", color="tab:red")
        ax.set_aspect("equal")
        ax.set_title(f"{panda.link_name(link)} ({len(by_link[link])} touches)")
        ax.xaxis.set_major_locator(MaxNLocator(4))
        ax.set_xlabel(f"{'xyz'[u]} in the link's frame [m]")
        ax.set_ylabel(f"{'xyz'[v]} in the link's frame [m]")
    marks = [Line2D([], [], ls="", marker="o", markerfacecolor="none", markeredgecolor="tab:green",
                    label="true contact"),
             Line2D([], [], ls="", marker="x", color="tab:red", label="estimated"),
             Line2D([], [], ls="", marker=".", color="0.8", label="the link's mesh")]
    fig.legend(handles=marks, loc="outside lower center", ncol=3, frameon=False, fontsize=7)
    return fig


def _outline(shape: Shape, u: int, v: int) -> np.ndarray:
    """The outline (K, 2) of a solid seen along the axis other than u and v: its hull's projection."""
    from scipy.spatial import ConvexHull

    half = shape.half_extents
    if shape.kind == "box":
        local = np.array(np.meshgrid(*[(-h, h) for h in half], indexing="ij")).reshape(3, -1).T
    else:
        turn = np.linspace(0.0, 2 * np.pi, 48, endpoint=False)
        ring = np.stack([np.cos(turn), np.sin(turn), np.zeros_like(turn)], axis=1) * half[0]
        local = np.concatenate([ring + [0, 0, -half[2]], ring + [0, 0, half[2]]]) if shape.kind == "cylinder" \
            else np.concatenate([ring, ring[:, [0, 2, 1]], ring[:, [2, 0, 1]]])
    points = (local @ shape.rotation.T + np.array(shape.position))[:, [u, v]]
    return points[ConvexHull(points).vertices]


#: A mesh's face is edge on in a view when its normal's component along the view is at most this share of it.
EDGE_ON = 1e-9


def contour_edges(world: np.ndarray, faces: np.ndarray, u: int, v: int, toward: float,
                  pieces: int = 8) -> np.ndarray:
    """The parts of a triangle mesh's contour edges (between faces turned towards and away from the view, or
    edge on) that no face hides, seen along the axis other than u and v from its ``toward`` side (+1 or -1):
    segments (S, 2, 2) in (u, v). Each edge is cut into ``pieces`` and a piece is hidden when a face covers
    its middle nearer the viewer (by more than 1e-6 of the mesh's extent). A face within :data:`EDGE_ON` of
    edge on is edge on, and hides nothing."""
    w = 3 - u - v
    a, b, c = (world[faces[:, k]] for k in range(3))
    normal = np.cross(b - a, c - a)
    edge_on = np.abs(normal[:, w]) <= EDGE_ON * np.linalg.norm(normal, axis=1)
    facing = np.where(edge_on, 0.0, np.sign(normal[:, w]))
    sides: dict[tuple[int, int], set[float]] = {}
    for f, tri in enumerate(faces):
        for i in range(3):
            sides.setdefault(tuple(sorted((int(tri[i]), int(tri[(i + 1) % 3])))), set()).add(facing[f])
    edges = np.array([e for e, signs in sides.items() if len(signs) > 1], dtype=np.int64).reshape(-1, 2)
    if not len(edges):
        return np.zeros((0, 2, 2))
    t = np.linspace(0.0, 1.0, pieces + 1)
    ends = world[edges[:, 0], None] + t[None, :, None] * (world[edges[:, 1]] - world[edges[:, 0]])[:, None]
    mids = ((ends[:, :-1] + ends[:, 1:]) / 2).reshape(-1, 3)
    # barycentric coordinates of each middle in each face's (u, v) projection, and the face's depth there
    a, b, c = a[~edge_on], b[~edge_on], c[~edge_on]
    p0, e1, e2 = a[:, [u, v]], (b - a)[:, [u, v]], (c - a)[:, [u, v]]
    aw, e1w, e2w = a[:, w], (b - a)[:, w], (c - a)[:, w]
    det = e1[:, 0] * e2[:, 1] - e1[:, 1] * e2[:, 0]
    corners = np.stack([p0, p0 + e1, p0 + e2])
    low, high = corners.min(axis=0), corners.max(axis=0)
    eps = 1e-6 * float(np.ptp(world, axis=0).max())
    hidden = np.zeros(len(mids), dtype=bool)
    for start in range(0, len(mids), 128):  # 128 middles against the faces whose (u, v) box meets theirs
        m = mids[start:start + 128]
        mu = m[:, [u, v]]
        near = np.flatnonzero(np.all(high >= mu.min(axis=0) - eps, axis=1) & np.all(low <= mu.max(axis=0) + eps,
                                                                                      axis=1))
        d = mu[:, None] - p0[near][None]
        l1 = (d[..., 0] * e2[near, 1] - d[..., 1] * e2[near, 0]) / det[near]
        l2 = (e1[near, 0] * d[..., 1] - e1[near, 1] * d[..., 0]) / det[near]
        inside = (l1 >= -1e-12) & (l2 >= -1e-12) & (l1 + l2 <= 1 + 1e-12)
        depth = toward * (aw[near] + l1 * e1w[near] + l2 * e2w[near])
        hidden[start:start + 128] = (inside & (depth > toward * m[:, None, w] + eps)).any(axis=1)
    hidden = hidden.reshape(len(edges), pieces)
    segments = np.stack([ends[:, :-1], ends[:, 1:]], axis=2)[..., [u, v]]
    return segments[~hidden]


def _draw_solid(ax: Axes, shape: Shape, u: int, v: int, toward: float, facecolor: Any, edgecolor: Any,
                lw: float) -> None:
    """A solid seen along the axis other than u and v from its ``toward`` side: a box, cylinder or sphere by its
    hull's outline; a mesh by its triangles (filled) and the visible parts of its contour edges
    (:func:`contour_edges`), so that a concave part shows its true outline."""
    from matplotlib.collections import LineCollection, PolyCollection
    from matplotlib.patches import Polygon

    if shape.kind != "mesh":
        ax.add_patch(Polygon(_outline(shape, u, v), closed=True, facecolor=facecolor, edgecolor=edgecolor, lw=lw,
                             fill=facecolor is not None))
        return
    solid = shape.mesh_data
    world = solid.vertices @ shape.rotation.T + np.array(shape.position)
    if facecolor is not None:
        ax.add_collection(PolyCollection(world[solid.faces][:, :, [u, v]], facecolors=facecolor, edgecolors="none"))
    ax.add_collection(LineCollection(contour_edges(world, solid.faces, u, v, toward), colors=[edgecolor],
                                     linewidths=lw))
    ax.update_datalim(world[:, [u, v]])


@_styled
def scene_views(scenario: Scenario, records: list[Record]) -> Figure:
    """The scene from above and from the side: the known obstacles, the target box, the hidden object's
    centre in each trial (o) and the robot's first touch on it (x: on the object by the simulator, grey: not);
    with a belief over an object's pose, the object where the belief put it at the end (an outline; a line to
    the true centre)."""
    from matplotlib.patches import Rectangle

    obstacles = scenario.obstacle_shapes()
    box = scenario.target_box()
    fig = Figure(figsize=(8.6, 4.0), layout="constrained")
    axes = fig.subplots(1, 2)
    centres = np.array([r.ball_position for r in records if hasattr(r, "ball_position")]).reshape(-1, 3)
    touched = [r for r in records if getattr(r, "contact_point", None) is not None]
    believed = [r for r in records if getattr(r, "estimate_rpy", None) is not None and r.estimate is not None] \
        if scenario.object is not None else []
    for ax, (u, v), toward, title in zip(axes, ((0, 1), (0, 2)), (1.0, -1.0),
                                         ("from above", "from the side (looking along +y)")):
        for shape in obstacles:
            _draw_solid(ax, shape, u, v, toward, (0.55, 0.45, 0.35, 0.35), (0.45, 0.35, 0.25), 0.8)
        ax.add_patch(Rectangle((box.lower[u], box.lower[v]), box.upper[u] - box.lower[u],
                               box.upper[v] - box.lower[v], fill=False, edgecolor="tab:red", lw=0.8, ls="--"))
        ax.scatter(centres[:, u], centres[:, v], s=10, facecolors="none", edgecolors="tab:blue", lw=0.6)
        for r in touched:
            on = r.true_body is not None
            ax.scatter(r.contact_point[u], r.contact_point[v], s=12, marker="x",
                       color="tab:green" if on else "0.5", lw=0.8)
        for r in believed:
            _draw_solid(ax, scenario.object_solid(r.estimate, r.estimate_rpy), u, v, toward, None, "tab:orange", 0.6)
            ax.plot([r.estimate[u], r.ball_position[u]], [r.estimate[v], r.ball_position[v]], color="tab:orange",
                    lw=0.6)
        ax.scatter([scenario.robot.base[u]], [scenario.robot.base[v]], s=40, marker="s", color="0.2")
        ax.set_aspect("equal")
        ax.autoscale_view()
        ax.set_title(title)
        ax.set_xlabel(f"{'xyz'[u]} [m]")
        ax.set_ylabel(f"{'xyz'[v]} [m]")
    marks = [Line2D([], [], ls="", marker="o", markerfacecolor="none", markeredgecolor="tab:blue",
                    label="the hidden object's centre (per trial)"),
             Line2D([], [], ls="", marker="x", color="tab:green", label="first touch, on the object"),
             Line2D([], [], ls="", marker="x", color="0.5", label="first touch, not on it"),
             Line2D([], [], ls="--", color="tab:red", label="target box"),
             Line2D([], [], ls="", marker="s", color="0.2", label="the robot's base")]
    if believed:
        marks.append(Line2D([], [], color="tab:orange", label="the belief's final pose (to the true centre)"))
    fig.legend(handles=marks, loc="outside lower center", ncol=3, frameon=False, fontsize=7)
    return fig


@_styled
def calibration_figure(fit: list[np.ndarray], check: list[np.ndarray], thresholds: np.ndarray) -> Figure:
    """How often each joint's free-motion |residual| exceeds a level, on the calibration and the held-out
    runs, with the chosen threshold."""
    fig = Figure(figsize=(9.0, 4.6), layout="constrained")
    axes = fig.subplots(2, 4).ravel()
    for j in range(7):
        ax = axes[j]
        for traces, label, colour in ((fit, "calibration", "tab:blue"), (check, "held out", "tab:orange")):
            if not traces:
                continue
            values = np.sort(np.abs(np.concatenate([t[:, j] for t in traces])))
            exceed = 1.0 - np.arange(len(values)) / len(values)
            ax.semilogy(values, exceed, color=colour, lw=1.0, label=label)
        ax.axvline(thresholds[j], color="k", ls="--", lw=0.8)
        ax.set_title(f"joint {j + 1}: {thresholds[j]:.2f} N m")
        ax.set_xlabel("|residual| [N m]")
    axes[0].set_ylabel("fraction of samples above")
    axes[0].legend(fontsize=6, frameon=False)
    axes[-1].axis("off")
    return fig


def _stars(p: float, level: float) -> str:
    return "**" if p < level else "*" if p < 5 * level else ""


@_styled
def sweep_map(keys: list[str], values: list[tuple], differences: list[tuple[float, float, float, float]],
              title: str, level: float = 0.01) -> Figure:
    """A paired difference over a sweep's grid: a heat map over the first two keys (one panel per value
    of the others), or a curve with its 95 % CI over a single key.

    ``values`` holds each point's values (one per key) and ``differences`` its (mean, CI low, CI high,
    p); ``**`` marks p < level, ``*`` p < 5 level.
    """
    mean = np.array([d[0] for d in differences], dtype=float)
    pvals = np.array([d[3] for d in differences], dtype=float)
    if len(keys) == 1:
        fig, ax = _axes()
        x = [v[0] for v in values]
        low = mean - np.array([d[1] for d in differences], dtype=float)
        high = np.array([d[2] for d in differences], dtype=float) - mean
        ax.errorbar(range(len(x)), mean, yerr=[low, high], fmt="-", color="C0", capsize=2)
        strong = pvals < level
        ax.plot(np.flatnonzero(strong), mean[strong], "o", color="C0", label=f"p < {level:g}")
        ax.plot(np.flatnonzero(~strong), mean[~strong], "o", mfc="white", color="C0", label="not significant")
        ax.axhline(0.0, color="0.3", lw=0.8)
        ax.set_xticks(range(len(x)), [_tick(v) for v in x])
        ax.set_xlabel(keys[0])
        ax.set_ylabel("mean paired difference")
        ax.legend(frameon=False)
        ax.set_title(title)
        return fig
    axis_values = [list(dict.fromkeys(v[k] for v in values)) for k in range(2)]
    panels = list(dict.fromkeys(v[2:] for v in values))
    fig = Figure(figsize=(1.0 + 0.75 * len(axis_values[0]) * len(panels), 1.2 + 0.55 * len(axis_values[1])))
    axes = fig.subplots(1, len(panels), squeeze=False)[0]
    top = float(np.nanmax(np.abs(mean))) if np.isfinite(mean).any() else 1.0
    image = None
    for ax, panel in zip(axes, panels):
        grid = np.full((len(axis_values[1]), len(axis_values[0])), np.nan)
        for v, m, p in zip(values, mean, pvals):
            if v[2:] != panel:
                continue
            i, j = axis_values[1].index(v[1]), axis_values[0].index(v[0])
            grid[i, j] = m
            ax.text(j, i, f"{m:+.3f}\n{_stars(p, level)}", ha="center", va="center", fontsize=6.5,
                    color="white" if abs(m) > 0.6 * top else "black")
        image = ax.imshow(grid, origin="lower", cmap="RdBu_r", vmin=-top, vmax=top, aspect="auto")
        ax.set_xticks(range(len(axis_values[0])), [_tick(v) for v in axis_values[0]], rotation=45)
        ax.set_yticks(range(len(axis_values[1])), [_tick(v) for v in axis_values[1]])
        ax.set_xlabel(keys[0])
        ax.set_ylabel(keys[1])
        ax.grid(False)
        if panel:
            ax.set_title(", ".join(f"{k}={_tick(v)}" for k, v in zip(keys[2:], panel)), fontsize=7)
    fig.colorbar(image, ax=list(axes), shrink=0.9, label="mean paired difference")
    fig.suptitle(f"{title}\n** p < {level:g}, * p < {5 * level:g} (Wilcoxon signed-rank, paired)", fontsize=8)
    return fig


def _tick(v: object) -> str:
    return f"{v:g}" if isinstance(v, float) else str(v)


class PaperPanel(NamedTuple):
    """One panel of a paper-form figure: its title, the run's curves, the variants drawn and the
    target to draw in its corner (a 2-D density, or None)."""

    title: str
    curves: dict[str, np.ndarray]
    variants: list[str]
    target: np.ndarray | None


@_styled
def paper_figure(panels: list[PaperPanel]) -> Figure:
    """Figs. 5-6 of the paper: per panel the normalised ergodic metric against the timestep, mean +- std
    over the trials of each variant, the target in the bottom right corner (below the curves); panels side by side, (a), (b)..."""
    fig = Figure(figsize=(3.6 * len(panels), 3.0))
    axes = fig.subplots(1, len(panels), squeeze=False, sharey=True)[0]
    for k, (ax, panel) in enumerate(zip(axes, panels)):
        for i, name in enumerate(panel.variants):
            if name not in panel.curves:
                continue
            c = panel.curves[name]
            mean, std = np.nanmean(c, axis=0), np.nanstd(c, axis=0)
            steps = np.arange(1, c.shape[1] + 1)
            ax.plot(steps, mean, color=f"C{i}", lw=1.4, label=name)
            ax.fill_between(steps, mean - std, mean + std, color=f"C{i}", alpha=0.2, lw=0)
        if panel.target is not None:
            inset = ax.inset_axes((0.68, 0.04, 0.3, 0.33))
            inset.imshow(panel.target.T, origin="lower", cmap="Greys")
            inset.set_xticks([])
            inset.set_yticks([])
            inset.grid(False)
        n = max((len(panel.curves[v]) for v in panel.variants if v in panel.curves), default=0)
        ax.set_title(f"({chr(ord('a') + k)}) {panel.title}", fontsize=9)
        ax.set_xlabel("timestep")
        ax.set_ylim(0, 1.05)
        ax.legend(frameon=False, loc="lower left", fontsize=7, title=f"mean +- std, {n} trials",
                  title_fontsize=7)
    axes[0].set_ylabel("normalised ergodic metric")
    return fig


@_styled
def predicted_touch(curves: dict[str, np.ndarray], summary: dict, variants: list[str], dt: float) -> Figure:
    """Predicted against observed first touches, per variant: the belief's prediction as a survival curve
    (solid: each tick's predicted chance of a first touch, given none yet, averaged over the trials still
    searching) beside the Kaplan-Meier estimate of the observed first touches (dashed)."""
    fig, ax = _axes((5.0, 3.4))
    budget = summary["budget_s"]
    for name in variants:
        key = f"predicted/{name}"
        if key not in curves:
            continue
        touched = curves[key]  # per trial and tick: P(touched by then), NaN once the trial has touched
        before = np.concatenate([np.zeros((len(touched), 1)), touched[:, :-1]], axis=1)
        with np.errstate(invalid="ignore", divide="ignore"):
            hazard = (touched - before) / (1.0 - before)
        at_risk = ~np.isnan(hazard)
        mean_hazard = np.where(at_risk.any(axis=0), np.nansum(hazard, axis=0) / np.maximum(at_risk.sum(axis=0), 1), 0)
        t = dt * np.arange(1, touched.shape[1] + 1)
        (line,) = ax.plot(t, 1.0 - np.cumprod(1.0 - np.clip(mean_hazard, 0.0, 1.0)), lw=1.3,
                          label=f"{name}: predicted")
        v = summary["variants"][name]
        km_t = np.concatenate([[0.0], v["km_times"], [budget]])
        km_s = np.concatenate([[1.0], v["km_survival"], [v["km_survival"][-1] if v["km_survival"] else 1.0]])
        ax.step(km_t, 1.0 - km_s, where="post", ls="--", lw=1.0, color=line.get_color(), label=f"{name}: observed")
    _time_axis(ax, budget)
    ax.set_ylabel("P(ball touched by then)")
    ax.set_ylim(0, 1.02)
    ax.set_title("first touch: the belief's prediction and the observation")
    _legend_below(ax)
    return fig


@_styled
def belief_calibration(records: list[Record], variants: list[str]) -> Figure:
    """Observed against nominal coverage of the belief's credible balls, over each variant's localized
    trials: at level p, the share of trials whose ``truth_level`` is at most p (the diagonal: calibrated;
    below it: over-confident), with the 95 % Wilson band."""
    from wbloc.batch.statistics import proportion_interval

    fig, ax = _axes((4.0, 3.6))
    nominal = np.linspace(0.0, 1.0, 101)
    ax.plot([0, 1], [0, 1], color="0.5", lw=0.8, ls=":", label="calibrated")
    for name in variants:
        levels = np.array([r.truth_level for r in records if r.variant == name and r.ok
                           and getattr(r, "time_localized_s", None) is not None and r.truth_level is not None])
        if not len(levels):
            continue
        counts = [int(np.count_nonzero(levels <= p)) for p in nominal]
        band = np.array([proportion_interval(k, len(levels)) for k in counts], dtype=float)
        (line,) = ax.plot(nominal, np.array(counts) / len(levels), lw=1.3, label=f"{name} ({len(levels)} localized)")
        ax.fill_between(nominal, band[:, 0], band[:, 1], color=line.get_color(), alpha=0.15, lw=0)
    ax.set_xlabel("credible level")
    ax.set_ylabel("share of localized trials with the truth inside")
    ax.set_xlim(0, 1)
    ax.set_ylim(0, 1)
    ax.set_title("calibration of the belief at the claim")
    _legend_below(ax, ncol=1)
    return fig


@_styled
def belief_touches(curves: dict[str, np.ndarray], variant: str, tolerance: float) -> Figure:
    """Trial 0's touches in order: the belief's 95 % credible radius after each (filled: new evidence;
    open: a repeat of an earlier touch's point), the tolerance it must reach, and the angle between the
    directions, from the belief's mean, of each touch and the one before (where the probes went)."""
    history = curves.get(f"belief_history/{variant}", np.zeros((0, 6)))
    fig = Figure(figsize=(5.0, 4.4))
    top, bottom = fig.subplots(2, 1, sharex=True)
    k = np.arange(1, len(history) + 1)
    new = history[:, 2] > 0.5 if len(history) else np.zeros(0, dtype=bool)
    top.semilogy(k, 1000 * history[:, 1], color="0.6", lw=0.8)
    top.semilogy(k[new], 1000 * history[new, 1], "o", ms=4, label="new evidence")
    top.semilogy(k[~new], 1000 * history[~new, 1], "o", ms=4, mfc="none", label="a repeat")
    top.axhline(1000 * tolerance, color="k", ls="--", lw=0.8, label="tolerance")
    top.set_ylabel("95 % credible radius [mm]")
    top.set_title(f"{variant}, trial 0: the belief touch by touch")
    top.legend(fontsize=7)
    if len(history) > 1:
        u = history[:, 3:6]
        angle = np.degrees(np.arccos(np.clip(np.sum(u[1:] * u[:-1], axis=1), -1.0, 1.0)))
        bottom.plot(k[1:], angle, "o-", ms=3, lw=0.8)
    bottom.set_ylim(0, 180)
    bottom.set_ylabel("turn from the last touch [deg]")
    bottom.set_xlabel("touch")
    bottom.xaxis.set_major_locator(MaxNLocator(integer=True))
    return fig


#: Half-width [m] of the last panel of belief_slices, about the belief's mean.
ZOOM_M = 0.05


@_styled
def belief_slices(curves: dict[str, np.ndarray], variant: str, record: Record | None) -> Figure:
    """One trial's belief over the ball's centre, seen from above (summed over z): at a few moments before
    the first touch (free space carves it), then the particles that hold 99 % of its weight at the end,
    with the touches (x) and the true centre (star)."""
    cells, grid = curves[f"belief_cells/{variant}"], curves[f"belief_grid/{variant}"]
    touches = curves.get(f"belief_touches/{variant}", np.zeros((0, 7)))
    particles = curves.get(f"belief_particles/{variant}")
    grid = grid[np.argsort(grid[:, 0], kind="stable")] if len(grid) else grid
    picks = np.unique(np.linspace(0, len(grid) - 1, min(3, len(grid))).astype(int)) if len(grid) else []
    panels = len(picks) + (particles is not None)
    fig = Figure(figsize=(3.0 * panels, 3.2), layout="constrained")
    axes = fig.subplots(1, panels, squeeze=False)[0]
    xs, ys = np.unique(cells[:, 0]), np.unique(cells[:, 1])
    truth = np.asarray(record.ball_position) if record is not None else None
    tops = []
    for k in picks:
        top = np.zeros((len(xs), len(ys)))
        np.add.at(top, (np.searchsorted(xs, cells[:, 0]), np.searchsorted(ys, cells[:, 1])), grid[k, 1:])
        tops.append(top)
    vmax = max((t.max() for t in tops), default=1.0) or 1.0  # one scale for the snapshots
    image = None
    for ax, k, top in zip(axes, picks, tops):
        image = ax.imshow(top.T, origin="lower", extent=(xs[0], xs[-1], ys[0], ys[-1]), cmap="viridis",
                          aspect="equal", vmin=0.0, vmax=vmax)
        ax.set_title(f"t = {grid[k, 0]:.1f} s")
    if particles is not None:
        ax = axes[-1]
        order = np.argsort(particles[:, 3])[::-1]  # the particles that hold 99 % of the weight
        held = order[:np.searchsorted(np.cumsum(particles[order, 3]), 0.99) + 1]
        dots = ax.scatter(particles[held, 0], particles[held, 1], s=2, c=particles[held, 3], cmap="magma")
        fig.colorbar(dots, ax=ax, shrink=0.8, label="particle weight")
        centre = particles[:, 3] @ particles[:, :2] / particles[:, 3].sum()  # zoomed on the belief's mean
        ax.set_xlim(centre[0] - ZOOM_M, centre[0] + ZOOM_M)
        ax.set_ylim(centre[1] - ZOOM_M, centre[1] + ZOOM_M)
        ax.set_aspect("equal")
        ax.set_title(f"end: {len(touches)} touches (zoomed)")
        if len(touches):
            ax.scatter(touches[:, 1], touches[:, 2], s=10, marker="x", color="tab:red")
    for ax in axes:
        if truth is not None:
            ax.scatter([truth[0]], [truth[1]], s=60, marker="*", color="w", edgecolors="k", linewidths=0.6)
        ax.set_xlabel("x [m]")
    axes[0].set_ylabel("y [m]")
    if image is not None:
        fig.colorbar(image, ax=list(axes[:len(picks)]), shrink=0.8, label="belief mass per (x, y) column")
    marks = [Line2D([], [], ls="", marker="*", markersize=9, markerfacecolor="w", markeredgecolor="k",
                    label="true centre"),
             Line2D([], [], ls="", marker="x", color="tab:red", label="touches (contact points)"),
             Line2D([], [], ls="", marker=".", color="k", label="particles holding 99 % of the weight")]
    fig.legend(handles=marks, loc="outside lower center", ncol=3, frameon=False, fontsize=7)
    return fig
