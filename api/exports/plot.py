"""PNG plot of a plan: the map view (territory, candidates, path coloured by speed), v(s) and the
nominal min F_z(t) against F_safe.

matplotlib is imported only when a plot is drawn (it is slow to import and most requests never
need it), and only through its object API on the Agg canvas, so no global pyplot state is touched
and the function is safe in threads and worker processes.
"""

from __future__ import annotations

import io
from collections.abc import Mapping

import numpy as np
import shapely
from shapely.geometry import shape

from api.exports.forces import plan_vertical_forces
from api.exports.samples import ExportError, path_samples

# Fill colours by GeoJSON ``properties.role``; roles not listed are drawn as the territory.
_ROLE_STYLE = {
    "territory": {"facecolor": "#dff0d8", "edgecolor": "#8fbf7f"},
    "ezone": {"facecolor": "#f6d5d5", "edgecolor": "#d08080"},
    "obstacle": {"facecolor": "#777777", "edgecolor": "#444444"},
    "boundary": {"facecolor": "none", "edgecolor": "#222222"},
}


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


def _polygon_rings(geometry: shapely.Geometry) -> list[np.ndarray]:
    """Exterior and interior rings of every polygon part. Each Shape (K, 2)."""
    rings = []
    for part in shapely.get_parts(geometry):
        if isinstance(part, shapely.Polygon):
            rings.append(np.asarray(part.exterior.coords))
            rings.extend(np.asarray(r.coords) for r in part.interiors)
    return rings


def plan_to_png(
    plan: Mapping,
    *,
    territory: Mapping | None = None,
    width_px: int = 1200,
    height_px: int = 700,
    dpi: int = 100,
) -> bytes:
    """The plan drawn as a PNG image (bytes).

    Args:
        plan: a stored plan with status ``ok``.
        territory: optional GeoJSON of the map layers (``properties.role`` = territory, ezone,
            obstacle, boundary) drawn beneath the path.
        width_px, height_px, dpi: image size in pixels and resolution.

    Raises:
        ExportError: the plan has no drivable path, or the size is outside 200–4000 px.
    """
    if not (200 <= width_px <= 4000 and 200 <= height_px <= 4000 and 20 <= dpi <= 400):
        raise ExportError("plot size must be 200–4000 px per side at 20–400 dpi")
    samples = path_samples(plan)
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.collections import LineCollection
    from matplotlib.figure import Figure
    from matplotlib.patches import Polygon as PolygonPatch

    fig = Figure(figsize=(width_px / dpi, height_px / dpi), dpi=dpi, layout="constrained")
    FigureCanvasAgg(fig)
    grid = fig.add_gridspec(2, 2, width_ratios=(3, 2))
    ax_map = fig.add_subplot(grid[:, 0])
    ax_v = fig.add_subplot(grid[0, 1])
    ax_f = fig.add_subplot(grid[1, 1])

    if territory is not None:
        for role, geometry in _geometries(territory):
            style = _ROLE_STYLE.get(role, _ROLE_STYLE["territory"])
            for ring in _polygon_rings(geometry):
                ax_map.add_patch(PolygonPatch(ring, closed=True, linewidth=0.8, **style))
            for part in shapely.get_parts(geometry):
                if isinstance(part, shapely.LineString):
                    ax_map.plot(*np.asarray(part.coords).T, color="#999999", linewidth=0.6)

    for candidate in plan.get("candidates") or []:
        pts = (
            np.asarray(candidate.get("points") or [], dtype=float)
            if isinstance(candidate, Mapping)
            else None
        )
        if pts is not None and pts.ndim == 2 and pts.shape[0] >= 2 and pts.shape[1] == 2:
            ax_map.plot(pts[:, 0], pts[:, 1], color="#8888aa", linewidth=1.0, linestyle="--")

    xy = samples.xy_m
    segments = np.stack([xy[:-1], xy[1:]], axis=1)
    v_mid = 0.5 * (samples.v_mps[:-1] + samples.v_mps[1:])
    lines = LineCollection(segments, array=v_mid, cmap="viridis", linewidths=3.0)
    ax_map.add_collection(lines)
    fig.colorbar(lines, ax=ax_map, label="speed v (m/s)", shrink=0.8)
    arrow = 0.03 * max(float(np.ptp(xy[:, 0])), float(np.ptp(xy[:, 1])), 1.0)
    for i, colour in ((0, "#1f77b4"), (-1, "#d62728")):
        ax_map.plot(*xy[i], marker="o", color=colour, markersize=7)
        ax_map.arrow(
            *xy[i],
            arrow * np.cos(samples.yaw_rad[i]),
            arrow * np.sin(samples.yaw_rad[i]),
            width=arrow * 0.15,
            color=colour,
        )
    ax_map.set_aspect("equal", adjustable="datalim")
    ax_map.autoscale_view()
    ax_map.set_xlabel("x (m)")
    ax_map.set_ylabel("y (m)")
    duration = float(samples.t_s[-1] - samples.t_s[0])
    ax_map.set_title(f"{samples.length_m:.2f} m in {duration:.2f} s")

    ax_v.plot(samples.s_m, samples.v_mps, color="#2a6f97")
    ax_v.set_xlabel("arc length s (m)")
    ax_v.set_ylabel("v (m/s)")
    ax_v.set_title("speed profile v(s)")
    ax_v.grid(True, alpha=0.3)
    ax_v.set_ylim(bottom=0.0)

    forces = plan_vertical_forces(plan)
    ax_f.plot(
        forces["t_s"],
        forces["min_vertical_force_n_series"],
        color="#a05a2c",
        label="nominal min F_z",
    )
    ax_f.axhline(forces["f_safe_n"], color="#b00020", linestyle="--", linewidth=1.0, label="F_safe")
    if forces["verified_min_vertical_force_n"] is not None:
        ax_f.axhline(
            forces["verified_min_vertical_force_n"],
            color="#555555",
            linestyle=":",
            linewidth=1.0,
            label="verified min",
        )
    ax_f.set_xlabel("time t (s)")
    ax_f.set_ylabel("min F_z (N)")
    ax_f.set_ylim(bottom=0.0)
    ax_f.grid(True, alpha=0.3)
    ax_f.legend(loc="lower right", fontsize="small")

    buffer = io.BytesIO()
    fig.savefig(buffer, format="png", dpi=dpi)
    return buffer.getvalue()
