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


@app.callback()
def _root() -> None:
    """Fastest non-rollover paths for omnidirectional AGVs."""
    # A callback keeps ``omniplan <command>`` a command group even while only one command exists
    # (typer would otherwise run that lone command directly and reject its name as an argument).


def _register_commands() -> None:
    for info in sorted(pkgutil.iter_modules(__path__), key=lambda m: m.name):
        if info.name.startswith("cmd_"):
            importlib.import_module(f"{__name__}.{info.name}").register(app)


_register_commands()


def main() -> None:
    """Console-script entry point."""
    from api.compile_notice import install

    notice = install()
    try:
        app()
    finally:
        notice.finish()
