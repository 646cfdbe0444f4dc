"""``omniplan warmup``: compile every kernel now, so later runs (and containers) start warm."""

from __future__ import annotations

import typer


def warmup_command() -> None:
    """Compile and cache every numba kernel (a fresh install's first plan would otherwise)."""
    from api.warmup import warm_all

    report = warm_all()
    typer.echo(f"{len(report.kernels)} kernels ready in {report.seconds:.1f} s")


def register(app: typer.Typer) -> None:
    app.command("warmup")(warmup_command)
