"""``omniplan vehicles show FILE``: what a vehicle profile implies (geometry, loads, accelerations).

Exit codes: 0 shown; 2 a profile that cannot be used, one line on stderr naming the field.
"""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Annotated

import typer

from api.cli.options import fail, load_vehicle

vehicles_app = typer.Typer(help="Vehicle profiles (YAML or JSON).", no_args_is_help=True)


def _fmt(value: float) -> str:
    return "unlimited" if not math.isfinite(value) else f"{value:.2f}"


@vehicles_app.command("show")
def show(
    path: Annotated[Path, typer.Argument(metavar="FILE", help="Vehicle profile file.")],
    as_json: Annotated[bool, typer.Option("--json", help="Print the figures as JSON.")] = False,
) -> None:
    """Validate a profile and print its derived figures."""
    from dynamics.profile import derived_figures

    try:
        profile = load_vehicle(path, label="")
    except typer.BadParameter as exc:
        fail(str(exc))
    figures = derived_figures(profile.vehicle)
    if as_json:
        out = {"name": profile.name, "content_hash": profile.content_hash, **figures}
        typer.echo(json.dumps(out, default=lambda v: None))
        return
    com = figures["center_of_mass_m"]
    op = profile.vehicle.operating
    lines = [
        f"vehicle profile {profile.name!r} (sha256 {profile.content_hash[:12]})",
        f"circumradius: {figures['circumradius_m']:.3f} m; swept radius about the mass centre "
        f"{figures['swept_radius_m']:.3f} m",
        f"total mass: {figures['total_mass_kg']:.1f} kg; mass centre "
        f"({com[0]:.3f}, {com[1]:.3f}) m, height {com[2]:.3f} m",
        "static wheel loads A, B, C: "
        + ", ".join(f"{f:.1f}" for f in figures["static_wheel_loads_n"])
        + f" N (F_safe {figures['f_safe_n']:.1f} N)",
        f"operating limits: speed {_fmt(op.speed_cap_mps)} m/s, accel {_fmt(op.accel_cap_mps2)} "
        f"/ decel {_fmt(op.decel_cap_mps2)} m/s², yaw rate {_fmt(op.yaw_rate_cap_radps)} rad/s, "
        f"traction {op.traction_fraction:.2f} of μ F_z",
        "quasi-static acceleration limits (m/s²), body frame:",
    ]
    for key in figures["tip_over_accel_mps2"]:
        lines.append(
            f"  {key:<16} tip-over {_fmt(figures['tip_over_accel_mps2'][key]):>8}   "
            f"friction {_fmt(figures['friction_accel_mps2'][key]):>8}"
        )
    typer.echo("\n".join(lines))


def register(app: typer.Typer) -> None:
    """Add the ``vehicles`` command group."""
    app.add_typer(vehicles_app, name="vehicles")
