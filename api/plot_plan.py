"""PNG plot of a plan: territory, skeleton, candidates, the chosen path coloured by speed, and the
speed profile (v(s) against the limit curve) and min F_z(t) against F_safe. matplotlib is
imported lazily (Agg backend), so importing this module is cheap."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np


def plot_plan(path: Path | str, result: Any, prepared: Any) -> None:
    """Write the plot of ``result`` (a ``PlanResult``) on ``prepared`` (its ``PreparedMap``).

    Raises:
        OSError: the file cannot be written.
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import shapely
    from matplotlib.collections import LineCollection

    fig = plt.figure(figsize=(13, 8))
    grid = fig.add_gridspec(2, 2, width_ratios=(1.7, 1.0))
    ax = fig.add_subplot(grid[:, 0])
    ax_v = fig.add_subplot(grid[0, 1])
    ax_f = fig.add_subplot(grid[1, 1])

    terr = prepared.territory
    boundary = getattr(terr, "boundary", None)
    if boundary is not None and not boundary.is_empty:
        ax.plot(*np.asarray(boundary.exterior.coords).T, color="black", lw=1.0)
    for poly in shapely.get_parts(getattr(terr, "obstacles", shapely.Polygon())):
        if isinstance(poly, shapely.Polygon) and not poly.is_empty:
            ax.fill(*np.asarray(poly.exterior.coords).T, color="0.35", lw=0, zorder=1.5)
    for part in shapely.get_parts(terr.geometry):
        ax.fill(*np.asarray(part.exterior.coords).T, color="#dcecc8", lw=0, zorder=1)
        for ring in part.interiors:
            ax.fill(*np.asarray(ring.coords).T, color="white", lw=0, zorder=1)
    if prepared.graph is not None:
        segs = [d["polyline"] for _, _, d in prepared.graph.edges(data=True)]
        ax.add_collection(LineCollection(segs, colors="0.6", lw=0.8, zorder=2))
    for cand in result.candidates:
        pts = np.asarray(cand.get("points") or np.zeros((0, 2)))
        if len(pts) and not cand.get("chosen"):
            ax.plot(
                pts[:, 0],
                pts[:, 1],
                lw=1.0,
                ls="--",
                zorder=3,
                alpha=0.8,
                label=f"#{cand['rank']} {cand['status']}",
            )
    skeleton = getattr(result, "skeleton_spline", None)
    if skeleton is not None and getattr(result, "geometry", None) == "time":
        # The skeleton route the chosen path was bent from (its largest-clearance line).
        route = skeleton.sample(0.1)
        ax.plot(*route.T, color="tab:orange", lw=1.5, ls=":", zorder=3, label="skeleton route")
    ax.plot(result.start.x_m, result.start.y_m, "o", color="tab:green", zorder=5, label="start")
    ax.plot(result.goal.x_m, result.goal.y_m, "*", color="tab:red", ms=12, zorder=5, label="goal")
    title = f"omniplan plan: {result.status}"
    if result.status == "ok" and result.samples is not None:
        sm = result.samples
        xy = np.column_stack([sm.x, sm.y])
        lc = LineCollection(
            np.stack([xy[:-1], xy[1:]], axis=1),
            array=0.5 * (sm.v[:-1] + sm.v[1:]),
            cmap="plasma",
            lw=3.0,
            zorder=4,
        )
        ax.add_collection(lc)
        fig.colorbar(lc, ax=ax, label="speed (m/s)", shrink=0.7)
        if result.min_vertical_force_xy is not None:
            ax.plot(
                *result.min_vertical_force_xy,
                "x",
                color="black",
                ms=10,
                mew=2,
                zorder=6,
                label=f"min F_z {result.min_vertical_force_n:.0f} N",
            )
        title += f" — {result.duration_s:.2f} s, {result.length_m:.1f} m"
        _profile_panels(ax_v, ax_f, result)
    else:
        for a in (ax_v, ax_f):
            a.text(
                0.5,
                0.5,
                result.reason or result.status,
                ha="center",
                va="center",
                wrap=True,
                transform=a.transAxes,
                fontsize=9,
            )
            a.set_axis_off()
    ax.set_aspect("equal")
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    ax.legend(loc="upper left", fontsize=7)
    ax.set_title(title)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def _profile_panels(ax_v, ax_f, result: Any) -> None:
    prof = result.profile
    ax_v.plot(prof.s, prof.limit_sdot, color="0.5", lw=1.0, label="limit curve (any s̈)")
    ax_v.plot(prof.s, prof.sdot, color="tab:blue", lw=1.5, label="verified profile")
    if prof.tightening.min() < 1.0:
        ax_v.plot(
            prof.s,
            np.sqrt(prof.tightening) * prof.limit_sdot,
            color="tab:orange",
            lw=0.8,
            ls=":",
            label="tightened limit",
        )
    ax_v.set_xlabel("s (m)")
    ax_v.set_ylabel("v (m/s)")
    ax_v.set_ylim(bottom=0.0)
    ax_v.legend(fontsize=7)
    ax_v.set_title(f"speed profile (lower bound {result.lower_bound_s:.2f} s)")
    sim = result.simulation
    if sim is not None and sim.t.size:
        ax_f.plot(sim.t, sim.vertical.min(axis=1), color="tab:blue", lw=1.0, label="min F_z (sim)")
    ax_f.axhline(result.f_safe_n, color="tab:red", ls="--", lw=1.0, label="F_safe")
    ax_f.set_xlabel("t (s)")
    ax_f.set_ylabel("N")
    ax_f.set_ylim(bottom=0.0)
    ax_f.legend(fontsize=7)
    ax_f.set_title("smallest vertical wheel force, closed loop")
