"""``omniplan maps convert`` and ``omniplan maps show``: map files in, own JSON / GeoJSON / PNG out.

Errors in the input are printed as one line on stderr with exit code 2 (no traceback).
"""

from __future__ import annotations

import json
import math
import warnings
from pathlib import Path
from typing import Annotated, Any

import typer

from api.cli.options import ERROR_PREFIX, UnknownFreeOption, flag

maps_app = typer.Typer(
    name="maps",
    help="Convert and inspect maps (own JSON, GeoJSON, ROS map_server YAML, Moving AI .map).",
    no_args_is_help=True,
)

CellSize = Annotated[
    float | None,
    typer.Option(
        "--cell-size", help="Moving AI cell size in metres (3.0 fits the shared warehouse)."
    ),
]
UnknownFree = UnknownFreeOption


def _fail(message: str) -> None:
    typer.echo(f"{ERROR_PREFIX}{message}", err=True)
    raise typer.Exit(code=2)


def _load(path: Path | None, example: bool, cell_size_m: float | None, unknown_is_free: bool):
    from planner.maps import MapError, load_example, load_map

    if example == (path is not None):
        _fail("give exactly one of MAP or --example")
    try:
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always")
            m = load_example() if example else load_map(path, cell_size_m, None, unknown_is_free)
        for w in caught:
            typer.echo(f"omniplan: warning: {w.message}", err=True)
        return m
    except MapError as exc:
        _fail(str(exc))


def _polygon_path(poly) -> Any:
    import numpy as np
    from matplotlib.path import Path as MplPath

    rings = [np.asarray(poly.exterior.coords)] + [np.asarray(r.coords) for r in poly.interiors]
    return MplPath.make_compound_path(*(MplPath(r[:, :2], closed=True) for r in rings))


def _add_geometry(ax, geometry, **style) -> None:
    import shapely
    from matplotlib.patches import PathPatch

    for part in shapely.get_parts(geometry):
        if isinstance(part, shapely.Polygon) and not part.is_empty:
            ax.add_patch(PathPatch(_polygon_path(part), **style))


def plot_map(m, terr, out: Path) -> None:
    """Map, markers, σ heat map, E-zone and territory as a PNG."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    xmin, ymin, xmax, ymax = m.boundary.bounds
    aspect = (ymax - ymin) / max(xmax - xmin, 1e-9)
    fig, ax = plt.subplots(figsize=(11, max(3.0, min(11 * aspect, 16)) + 0.6))
    precision = terr.settings.required_precision_m
    if terr.sigma_grid is not None:
        _draw_sigma(fig, ax, terr.sigma_grid, precision)
    _draw_territory(ax, m, terr)
    query = _draw_markers_and_query(ax, m)
    ax.set_xlim(xmin - 0.5, xmax + 0.5)
    ax.set_ylim(ymin - 0.5, ymax + 0.5)
    ax.set_aspect("equal")
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    ax.set_title(
        f"{m.name}: territory (green) {terr.area_m2:.0f} m², {terr.n_components} piece(s); "
        f"E-zone (red, hatched: σ > {precision:g} m); R = {terr.swept_radius_m:.3f} m"
    )
    if m.markers or query:
        ax.legend(loc="upper right", fontsize=8, framealpha=0.8)
    fig.tight_layout()
    fig.savefig(out, dpi=110)
    plt.close(fig)


def _draw_sigma(fig, ax, g, precision_m: float) -> None:
    """The localisation error σ (m) over the grid ``g``, saturated at twice ``precision_m``."""
    import numpy as np

    # Too few markers (inf) shows saturated; outside the free space (NaN) stays blank.
    shown = np.ma.masked_invalid(np.where(np.isinf(g.sigma_m), 2 * precision_m, g.sigma_m))
    mesh = ax.pcolormesh(
        g.x_m,
        g.y_m,
        np.ma.minimum(shown, 2 * precision_m),
        shading="nearest",
        cmap="magma_r",
        vmin=0.0,
        vmax=2 * precision_m,
        zorder=0,
    )
    fig.colorbar(mesh, ax=ax, label="localisation error σ (m); ≥ 2× precision: saturated")


def _draw_territory(ax, m, terr) -> None:
    """E-zone (red; hatched where localisation is the cause), territory, obstacles, boundary."""
    _add_geometry(ax, terr.ezone, facecolor="tab:red", alpha=0.25, edgecolor="none", zorder=1)
    _add_geometry(
        ax,
        terr.ezone_localisation,
        facecolor="none",
        edgecolor="tab:red",
        hatch="//",
        linewidth=0.0,
        zorder=2,
    )
    _add_geometry(
        ax,
        terr.geometry,
        facecolor="tab:green",
        alpha=0.35,
        edgecolor="darkgreen",
        linewidth=0.8,
        zorder=3,
    )
    _add_geometry(ax, terr.obstacles, facecolor="0.15", edgecolor="black", zorder=4)
    _add_geometry(ax, m.boundary, facecolor="none", edgecolor="black", linewidth=1.5, zorder=5)


def _draw_markers_and_query(ax, m) -> Any:
    """The map's markers and its example query's start and goal; the ``example_query``
    metadata (whatever it is, for the legend decision)."""
    if m.markers:
        xy = m.marker_xy
        ax.plot(xy[:, 0], xy[:, 1], "^", color="tab:blue", markersize=6, label="markers", zorder=6)
    query = m.metadata.get("example_query")
    if isinstance(query, dict):
        for key, marker in (("start", "o"), ("goal", "*")):
            pose = query.get(key) or {}
            if "x" in pose and "y" in pose:
                ax.plot(
                    pose["x"],
                    pose["y"],
                    marker,
                    color="gold",
                    markeredgecolor="black",
                    markersize=11,
                    label=f"example {key}",
                    zorder=7,
                )
    return query


def _summary(m, terr) -> dict[str, Any]:
    from planner.maps import map_content_hash

    return {
        "name": m.name,
        "content_hash": map_content_hash(m),
        "bounds_m": list(m.boundary.bounds),
        "n_obstacles": len(m.obstacles),
        "n_vertices": m.n_vertices,
        "n_markers": len(m.markers),
        "swept_radius_m": terr.swept_radius_m,
        "required_precision_m": terr.settings.required_precision_m,
        "territory_area_m2": terr.area_m2,
        "ezone_area_m2": float(terr.ezone.area),
        "n_components": terr.n_components,
        "narrowest_passage_m": terr.narrowest_passage_m,
        "example_query": m.metadata.get("example_query"),
    }


@maps_app.command("convert")
def convert(
    src: Annotated[Path, typer.Argument(metavar="IN", help="Any supported map file.")],
    out: Annotated[
        Path, typer.Argument(metavar="OUT", help="Output: .json (own format) or .geojson.")
    ],
    cell_size: CellSize = None,
    unknown_is_free: UnknownFree = False,
) -> None:
    """Convert a map to omniplan's own JSON (OUT.json) or GeoJSON (OUT.geojson)."""
    from planner.maps import map_to_geojson, map_to_json

    suffix = out.suffix.lower()
    if suffix not in (".json", ".geojson"):
        _fail(f"OUT must end in .json (own format) or .geojson, got {out.name!r}")
    m = _load(src, False, cell_size, unknown_is_free)
    doc = map_to_geojson(m) if suffix == ".geojson" else map_to_json(m)
    try:
        out.write_text(json.dumps(doc, indent=1, allow_nan=False) + "\n", encoding="utf-8")
    except OSError as exc:
        _fail(f"cannot write {str(out)!r}: {exc.strerror}")
    typer.echo(
        f"wrote {out} ({len(m.obstacles)} obstacles, {len(m.markers)} markers, "
        f"{m.n_vertices} vertices)"
    )


@maps_app.command("show")
def show(
    src: Annotated[
        Path | None, typer.Argument(metavar="MAP", help="Any supported map file.")
    ] = None,
    example: Annotated[bool, flag("--example", help="Use the bundled example warehouse.")] = False,
    plot: Annotated[Path | None, typer.Option("--plot", help="Write a PNG here.")] = None,
    as_json: Annotated[bool, flag("--json", help="Print the summary as JSON.")] = False,
    precision: Annotated[
        float | None, typer.Option("--precision", help="Required localisation precision (m).")
    ] = None,
    resolution: Annotated[
        float | None, typer.Option("--resolution", help="σ grid resolution (m).")
    ] = None,
    cell_size: CellSize = None,
    unknown_is_free: UnknownFree = False,
) -> None:
    """Summarise a map's territory for the seed vehicle; optionally plot map, σ, E-zone."""
    from dataclasses import replace

    from planner.maps import LocalisationSettings
    from planner.space.ezone import territory

    m = _load(src, example, cell_size, unknown_is_free)
    settings = m.localisation or LocalisationSettings()
    try:
        if precision is not None:
            settings = replace(settings, required_precision_m=precision)
        if resolution is not None:
            settings = replace(settings, grid_resolution_m=resolution)
    except ValueError as exc:
        _fail(str(exc))
    try:
        terr = territory(m, None, settings)
    except ValueError as exc:  # MapError included: e.g. a σ grid over the size limit
        _fail(str(exc))
    summary = _summary(m, terr)
    if as_json:
        typer.echo(json.dumps(summary, indent=1))
    else:
        for key, value in summary.items():
            if isinstance(value, float):
                value = f"{value:.3f}" if math.isfinite(value) else str(value)
            typer.echo(f"{key:>22}: {value}")
    if plot is not None:
        if plot.suffix.lower() != ".png":
            _fail(f"--plot writes PNG; give a .png file name, got {plot.name!r}")
        try:
            plot_map(m, terr, plot)
        except OSError as exc:
            _fail(f"cannot write {str(plot)!r}: {exc.strerror}")
        if not as_json:
            typer.echo(f"wrote {plot}")


def register(app: typer.Typer) -> None:
    """Add the ``maps`` command group."""
    app.add_typer(maps_app, name="maps")
