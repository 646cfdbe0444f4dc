"""The one plan plotter (CLI ``--plot`` and ``GET /v1/plans/{id}/plot.png``): the map view
(territory, E-zone, obstacles, skeleton, candidates, the path coloured by speed), v(s) and min
F_z(t) against F_safe, as PNG bytes.

Readability: each layer has its own light tint (territory green, E-zone pink, obstacles mid
grey), so a map that is mostly racks (Moving AI warehouses) stays light and the dark path shows;
the legend sits below the map, outside the axes, so it never hides the start or the goal.

matplotlib is imported only when a plot is drawn, and only through its object API on the Agg
canvas, so no global pyplot state is touched and the function is safe in threads and workers.
"""

from __future__ import annotations

import io
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
import shapely
from shapely.geometry import shape

from api.exports.forces import plan_vertical_forces
from api.exports.samples import ExportError, PathSamples, path_samples, plan_status

#: Fill and edge colours per layer (the tests look for these tints).
STYLE = {
    "territory": {"facecolor": "#dff0d8", "edgecolor": "#8fbf7f"},
    "ezone": {"facecolor": "#f6d5d5", "edgecolor": "#d08080"},
    "obstacle": {"facecolor": "#a6a6a6", "edgecolor": "#7a7a7a"},
    "boundary": {"facecolor": "none", "edgecolor": "#222222"},
}
_LABELS = {"territory": "useful territory", "ezone": "E-zone", "obstacle": "obstacle"}


@dataclass(frozen=True)
class MapLayers:
    """What is drawn beneath the path (metres, map frame); any may be absent.

    Attributes:
        territory, ezone, obstacles, boundary: polygons (the E-zone is drawn where it is not an
            obstacle, so the two tints stay apart).
        skeleton: skeleton edge polylines, each Shape (K, 2).
    """

    territory: shapely.Geometry | None = None
    ezone: shapely.Geometry | None = None
    obstacles: shapely.Geometry | None = None
    boundary: shapely.Geometry | None = None
    skeleton: tuple[np.ndarray, ...] = ()


def layers_from_geojson(*docs: Mapping | None) -> MapLayers:
    """Layers from GeoJSON documents whose features carry ``properties.role`` (territory, ezone,
    obstacle, boundary, skeleton_edge): the territory endpoint's and the map's own GeoJSON."""
    parts: dict[str, list] = {"territory": [], "ezone": [], "obstacle": [], "boundary": []}
    skeleton = []
    for doc in docs:
        if doc is None:
            continue
        for role, geometry in _geometries(doc):
            if role == "skeleton_edge" and isinstance(geometry, shapely.LineString):
                skeleton.append(np.asarray(geometry.coords))
            elif role in parts:
                parts[role].append(geometry)
    merged = {k: shapely.union_all(v) if v else None for k, v in parts.items()}
    return MapLayers(
        territory=merged["territory"],
        ezone=merged["ezone"],
        obstacles=merged["obstacle"],
        boundary=merged["boundary"],
        skeleton=tuple(skeleton),
    )


def layers_from_prepared(prepared: object) -> MapLayers:
    """Layers of a ``planner.pipeline.PreparedMap`` (territory, E-zone, obstacles, skeleton)."""
    terr = prepared.territory
    graph = prepared.graph
    skeleton = (
        tuple(np.asarray(d["polyline"]) for _, _, d in graph.edges(data=True))
        if graph is not None
        else ()
    )
    return MapLayers(
        territory=terr.geometry,
        ezone=terr.ezone,
        obstacles=getattr(terr, "obstacles", None),
        boundary=getattr(terr, "boundary", None),
        skeleton=skeleton,
    )


def _geometries(geojson: Mapping) -> list[tuple[str, shapely.Geometry]]:
    """(role, geometry) pairs of a GeoJSON FeatureCollection, Feature or bare geometry."""
    kind = geojson.get("type")
    if kind == "FeatureCollection":
        out = []
        for feature in geojson.get("features", []):
            out.extend(_geometries(feature))
        return out
    if kind == "Feature":
        if geojson.get("geometry") is None:
            return []
        role = str((geojson.get("properties") or {}).get("role", "territory"))
        return [(role, shape(geojson["geometry"]))]
    try:
        return [("territory", shape(geojson))]
    except (KeyError, ValueError, TypeError, AttributeError) as exc:
        raise ExportError(
            "the territory must be GeoJSON (FeatureCollection, Feature or geometry)"
        ) from exc


def _fill(ax: object, geometry: shapely.Geometry | None, role: str, zorder: float) -> bool:
    """Fill polygons with their holes left open, all in one compound path (one artist, however
    many racks the map has)."""
    from matplotlib.patches import PathPatch
    from matplotlib.path import Path as MplPath
    from shapely.geometry.polygon import orient

    if geometry is None or shapely.is_empty(geometry):
        return False
    rings = []
    for poly in shapely.get_parts(geometry):
        if not isinstance(poly, shapely.Polygon) or poly.is_empty:
            continue
        poly = orient(poly, 1.0)  # holes clockwise, so the nonzero rule leaves them empty
        rings.append(np.asarray(poly.exterior.coords)[:, :2])
        rings += [np.asarray(r.coords)[:, :2] for r in poly.interiors]
    if not rings:
        return False
    path = MplPath.make_compound_path(*(MplPath(r, closed=True) for r in rings))
    ax.add_patch(PathPatch(path, linewidth=0.5, zorder=zorder, **STYLE[role]))
    return True


def draw_layers(ax: object, layers: MapLayers) -> list[str]:
    """Draw the layers on a matplotlib Axes; returns the roles drawn (for the legend)."""
    drawn = []
    ezone = layers.ezone
    if ezone is not None and layers.obstacles is not None:
        ezone = shapely.difference(ezone, layers.obstacles)  # obstacles get their own tint
    for role, geometry, z in (
        ("territory", layers.territory, 1.0),
        ("ezone", ezone, 1.1),
        ("obstacle", layers.obstacles, 1.2),
    ):
        if _fill(ax, geometry, role, z):
            drawn.append(role)
    if layers.boundary is not None and not shapely.is_empty(layers.boundary):
        for poly in shapely.get_parts(layers.boundary):
            if isinstance(poly, shapely.Polygon):
                ax.plot(*np.asarray(poly.exterior.coords)[:, :2].T, color="#222222", lw=1.0)
    if layers.skeleton:
        from matplotlib.collections import LineCollection

        ax.add_collection(LineCollection(layers.skeleton, colors="#6f8fa8", lw=0.6, zorder=2))
    return drawn


def _pose(plan: Mapping, role: str, samples: object | None, index: int) -> tuple | None:
    if samples is not None:
        return (*samples.xy_m[index], samples.yaw_rad[index])
    p = plan.get(role)
    if isinstance(p, Mapping) and "x" in p and "y" in p:
        return float(p["x"]), float(p["y"]), float(p.get("yaw", 0.0))
    return None


def plan_to_png(plan: Mapping, **kwargs: object) -> bytes:
    """The plan drawn as a PNG image (bytes); the arguments are :func:`plan_figure`'s."""
    fig = plan_figure(plan, **kwargs)
    buffer = io.BytesIO()
    fig.savefig(buffer, format="png", dpi=fig.dpi)
    return buffer.getvalue()


def plan_figure(
    plan: Mapping,
    *,
    territory: Mapping | None = None,
    layers: MapLayers | None = None,
    limit_curve: tuple[np.ndarray, np.ndarray] | None = None,
    simulated_min_fz: tuple[np.ndarray, np.ndarray] | None = None,
    skeleton_route: np.ndarray | None = None,
    width_px: int = 1200,
    height_px: int = 700,
    dpi: int = 100,
) -> object:
    """The plan drawn on a matplotlib ``Figure`` (Agg canvas), returned for rendering.

    Args:
        plan: a plan dict (``PlanResult.to_dict()``); one without a path is drawn when it has its
            start and goal (the map, the candidates tried and the reason).
        territory: GeoJSON of the map layers (``properties.role``), when ``layers`` is not given.
        layers: the map layers (:func:`layers_from_geojson`, :func:`layers_from_prepared`).
        limit_curve: (s m, v m/s) of the profile's limit curve, drawn in the v(s) panel.
        simulated_min_fz: (t s, N) of the closed loop's smallest wheel force.
        skeleton_route: the skeleton route the chosen path was bent from (m), Shape (K, 2).
        width_px, height_px, dpi: image size in pixels and resolution.

    Raises:
        ExportError: not a plan, a plan without a path and without poses, a malformed path, or
            a size outside 200–4000 px.
    """
    if not (200 <= width_px <= 4000 and 200 <= height_px <= 4000 and 20 <= dpi <= 400):
        raise ExportError("plot size must be 200–4000 px per side at 20–400 dpi")
    status = plan_status(plan)
    samples = path_samples(plan) if status == "ok" else None
    start, goal = _pose(plan, "start", samples, 0), _pose(plan, "goal", samples, -1)
    if start is None or goal is None:
        raise ExportError(f"plan status is {status!r} and it has no start and goal to draw")
    if layers is None:
        layers = layers_from_geojson(territory) if territory is not None else MapLayers()
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    fig = Figure(figsize=(width_px / dpi, height_px / dpi), dpi=dpi, layout="constrained")
    FigureCanvasAgg(fig)
    grid = fig.add_gridspec(2, 2, width_ratios=(3, 2))
    ax_map = fig.add_subplot(grid[:, 0])
    _map_panel(fig, ax_map, plan, layers, samples, start, goal, skeleton_route)
    ax_v, ax_f = fig.add_subplot(grid[0, 1]), fig.add_subplot(grid[1, 1])
    if samples is None:
        for ax in (ax_v, ax_f):
            reason = str(plan.get("reason") or status)
            ax.text(0.5, 0.5, reason, ha="center", va="center", wrap=True, fontsize=9)
            ax.set_axis_off()
    else:
        _speed_panel(ax_v, samples, limit_curve)
        _force_panel(ax_f, plan, simulated_min_fz)
    return fig


def _map_panel(fig, ax, plan, layers, samples, start, goal, skeleton_route=None) -> None:
    from matplotlib.patches import Patch

    drawn = draw_layers(ax, layers)
    handles = [Patch(label=_LABELS[r], **STYLE[r]) for r in drawn]
    handles += _draw_other_routes(ax, plan, skeleton_route)
    title = f"omniplan plan: {plan.get('status')}"
    if samples is not None:
        title += _draw_speed(fig, ax, samples)
    extent = [start[:2], goal[:2]] + ([] if samples is None else list(samples.xy_m))
    handles += _draw_poses(ax, start, goal, extent)
    if samples is not None:
        handles += _draw_min_force(ax, plan)
    _frame(ax, layers, extent)
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    ax.set_title(title)
    # Below the axes, outside them: the legend can never cover the start or the goal.
    ax.legend(
        handles=handles,
        loc="upper center",
        bbox_to_anchor=(0.5, -0.09),
        ncol=min(4, max(1, len(handles))),
        fontsize="small",
        frameon=False,
    )


def _draw_other_routes(ax, plan: Mapping[str, Any], skeleton_route) -> list:
    """The candidates not chosen (dashed; one legend entry for all) and the chosen route's
    skeleton path (dotted), under the plan; their legend handles."""
    handles = []
    for candidate in plan.get("candidates") or []:
        if not isinstance(candidate, Mapping) or candidate.get("chosen"):
            continue
        pts = np.asarray(candidate.get("points") or [], dtype=float)
        if pts.ndim == 2 and pts.shape[0] >= 2 and pts.shape[1] == 2:
            (line,) = ax.plot(*pts.T, color="#5b5b9a", lw=1.0, ls="--", zorder=3)
            if not handles:
                line.set_label("other candidates")
                handles.append(line)
    if skeleton_route is not None and len(skeleton_route) >= 2:
        (line,) = ax.plot(
            *np.asarray(skeleton_route).T, color="tab:orange", lw=1.5, ls=":", zorder=3
        )
        line.set_label("skeleton route")
        handles.append(line)
    return handles


def _draw_speed(fig, ax, samples: PathSamples) -> str:
    """The plan coloured by speed (m/s) with its colour bar; the title's length and duration."""
    from matplotlib.collections import LineCollection

    xy = samples.xy_m
    lines = LineCollection(
        np.stack([xy[:-1], xy[1:]], axis=1),
        array=0.5 * (samples.v_mps[:-1] + samples.v_mps[1:]),
        cmap="viridis",
        linewidths=3.0,
        zorder=4,
    )
    ax.add_collection(lines)
    fig.colorbar(lines, ax=ax, label="speed v (m/s)", shrink=0.8)
    duration = float(samples.t_s[-1] - samples.t_s[0])
    return f" — {samples.length_m:.1f} m in {duration:.2f} s"


def _draw_poses(ax, start, goal, extent: list) -> list:
    """Start and goal markers with a heading arrow each (3 % of the drawing's span, ≥ 3 cm);
    their legend handles. ``start``, ``goal``: (x m, y m, yaw rad)."""
    span = float(np.ptp(np.asarray(extent), axis=0).max()) if extent else 1.0
    arrow = 0.03 * max(span, 1.0)
    handles = []
    for pose, colour, marker, label in (
        (start, "#1f77b4", "o", "start"),
        (goal, "#d62728", "*", "goal"),
    ):
        (h,) = ax.plot(
            *pose[:2],
            marker=marker,
            color=colour,
            ms=11,
            mec="white",
            mew=1.2,
            ls="",
            zorder=6,
            label=label,
        )
        handles.append(h)
        ax.arrow(
            *pose[:2],
            arrow * np.cos(pose[2]),
            arrow * np.sin(pose[2]),
            width=arrow * 0.15,
            color=colour,
            zorder=6,
        )
    return handles


def _draw_min_force(ax, plan: Mapping[str, Any]) -> list:
    """A cross where the smallest vertical wheel force (N) occurs, if the plan says where."""
    where = plan.get("min_vertical_force_at")
    if not (isinstance(where, Mapping) and "x" in where):
        return []
    (h,) = ax.plot(
        where["x"],
        where["y"],
        "x",
        color="black",
        ms=9,
        mew=2,
        ls="",
        zorder=6,
        label=f"min F_z {float(plan.get('min_vertical_force_n') or 0):.0f} N",
    )
    return [h]


def _frame(ax, layers: MapLayers, points: list) -> None:
    """Fit the view to the territory and E-zone (the map's drivable part and its margin) and the
    plan; obstacles beyond them (a map larger than its territory layers) are cut off."""
    xy = np.asarray(points, dtype=float).reshape(-1, 2)
    boxes = [(*xy.min(axis=0), *xy.max(axis=0))]
    drawn = [
        g for g in (layers.territory, layers.ezone) if g is not None and not shapely.is_empty(g)
    ]
    if not drawn:
        drawn = [
            g
            for g in (layers.boundary, layers.obstacles)
            if g is not None and not shapely.is_empty(g)
        ]
    boxes += [shapely.bounds(g) for g in drawn]
    b = np.asarray(boxes, dtype=float)
    x0, y0 = b[:, 0].min(), b[:, 1].min()
    x1, y1 = b[:, 2].max(), b[:, 3].max()
    pad = 0.03 * max(x1 - x0, y1 - y0, 1.0)
    # The data limits become this box alone (fixed x/y limits would fight the equal aspect).
    ax.ignore_existing_data_limits = True
    ax.update_datalim([(x0 - pad, y0 - pad), (x1 + pad, y1 + pad)])
    ax.set_aspect("equal", adjustable="datalim")
    ax.autoscale_view(tight=True)


def _speed_panel(ax, samples, limit_curve: tuple | None) -> None:
    if limit_curve is not None:
        ax.plot(*limit_curve, color="0.55", lw=1.0, label="limit curve")
    ax.plot(samples.s_m, samples.v_mps, color="#2a6f97", label="verified profile")
    ax.set_xlabel("arc length s (m)")
    ax.set_ylabel("v (m/s)")
    ax.set_title("speed profile v(s)")
    ax.grid(True, alpha=0.3)
    ax.set_ylim(bottom=0.0)
    ax.legend(loc="lower center", fontsize="small")


def _force_panel(ax, plan: Mapping, simulated: Sequence | None) -> None:
    forces = plan_vertical_forces(plan)
    ax.plot(
        forces["t_s"],
        forces["min_vertical_force_n_series"],
        color="#a05a2c",
        label="nominal min F_z",
    )
    if simulated is not None:
        ax.plot(*simulated, color="#2a6f97", lw=0.8, label="closed-loop min F_z")
    ax.axhline(forces["f_safe_n"], color="#b00020", ls="--", lw=1.0, label="F_safe")
    if forces["verified_min_vertical_force_n"] is not None:
        ax.axhline(
            forces["verified_min_vertical_force_n"],
            color="#555555",
            ls=":",
            lw=1.0,
            label="verified min",
        )
    ax.set_xlabel("time t (s)")
    ax.set_ylabel("min F_z (N)")
    ax.set_ylim(bottom=0.0)
    ax.grid(True, alpha=0.3)
    ax.legend(loc="lower right", fontsize="small")


def plot_result(path: object, result: object, prepared: object) -> None:
    """Write the plot of a ``PlanResult`` on its ``PreparedMap`` to ``path`` (the CLI's).

    Raises:
        OSError: the file cannot be written.
    """
    limit = sim = None
    if getattr(result, "profile", None) is not None:
        limit = (result.profile.s, result.profile.limit_sdot)
    simulation = getattr(result, "simulation", None)
    if simulation is not None and simulation.t.size:
        sim = (simulation.t, simulation.vertical.min(axis=1))
    skeleton = getattr(result, "skeleton_spline", None)
    route = None
    if skeleton is not None and getattr(result, "geometry", None) == "time":
        # The skeleton route the chosen path was bent from (its largest-clearance line).
        route = skeleton.sample(0.1)
    png = plan_to_png(
        result.to_dict(),
        skeleton_route=route,
        layers=layers_from_prepared(prepared),
        limit_curve=limit,
        simulated_min_fz=sim,
        width_px=1400,
        height_px=860,
        dpi=110,
    )
    with open(path, "wb") as out:
        out.write(png)
