"""The ``omniplan`` command line (typer).

Each ``api/cli/cmd_*.py`` module contributes its commands through ``register(app)``; this keeps the
command groups (simulate, maps, routes, plan, serve, batch) in small modules of their own.
"""

from __future__ import annotations

import importlib
import pkgutil

import typer

app = typer.Typer(
    name="omniplan",
    help="Fastest non-rollover paths for omnidirectional AGVs.",
    no_args_is_help=True,
    add_completion=False,
    pretty_exceptions_enable=False,
)


def _register_commands() -> None:
    for info in sorted(pkgutil.iter_modules(__path__), key=lambda m: m.name):
        if info.name.startswith("cmd_"):
            importlib.import_module(f"{__name__}.{info.name}").register(app)


_register_commands()


def main() -> None:
    """Console-script entry point."""
    app()
