"""The ``omniplan`` command line (typer).

Each ``api/cli/cmd_*.py`` module contributes its commands through ``register(app)``; this keeps the
command groups (simulate, maps, routes, plan, export, serve, batch) in small modules of their own.

Conventions: ``-h``/``--help`` everywhere, ``--version``; every error is one line on stderr,
``omniplan: error: <what>`` (usage errors too, see :func:`main`), exit code 2 for bad input.
"""

from __future__ import annotations

import importlib
import pkgutil
import sys
from importlib import metadata
from types import SimpleNamespace
from typing import Annotated, Any

import typer

from api.cli.options import ERROR_PREFIX

app = typer.Typer(
    name="omniplan",
    help="Fastest non-rollover paths for omnidirectional AGVs.",
    no_args_is_help=True,
    add_completion=False,
    pretty_exceptions_enable=False,
    context_settings={"help_option_names": ["-h", "--help"]},
)


def version_string() -> str:
    """``omniplan <version>`` of the installed distribution, or of ``pyproject.toml`` in a tree."""
    try:
        return f"omniplan {metadata.version('omniplan')}"
    except metadata.PackageNotFoundError:
        import tomllib
        from pathlib import Path

        pyproject = Path(__file__).resolve().parents[2] / "pyproject.toml"
        return f"omniplan {tomllib.loads(pyproject.read_text())['project']['version']}"


def _show_version(value: bool) -> None:
    if value:
        typer.echo(version_string())
        raise typer.Exit()


@app.callback()
def _root(
    version: Annotated[
        bool,
        typer.Option(
            "--version",
            help="Print the version and exit.",
            callback=_show_version,
            is_eager=True,
            metavar="",
        ),
    ] = False,
) -> None:
    """Fastest non-rollover paths for omnidirectional AGVs."""
    # A callback keeps ``omniplan <command>`` a command group even while only one command exists
    # (typer would otherwise run that lone command directly and reject its name as an argument).


def _register_commands() -> None:
    for info in sorted(pkgutil.iter_modules(__path__), key=lambda m: m.name):
        if info.name.startswith("cmd_"):
            importlib.import_module(f"{__name__}.{info.name}").register(app)


_register_commands()


def _plain_help_flags(command: Any) -> None:
    """Give every command's help option an empty metavar (typer would show it as ``<bool>``)."""
    names = SimpleNamespace(help_option_names=app.info.context_settings["help_option_names"])
    help_option = command.get_help_option(names)  # built once and cached by the command
    if help_option is not None:
        help_option.metavar = ""
    for sub in getattr(command, "commands", {}).values():
        _plain_help_flags(sub)


def main(argv: list[str] | None = None) -> int:
    """Console-script entry point: click's usage errors in the same one-line form as ours, and a
    line when numba compiles the kernels (``api.compile_notice``)."""
    from api.compile_notice import install

    command = typer.main.get_command(app)
    _plain_help_flags(command)
    notice = install()
    try:
        code = command.main(args=argv, prog_name="omniplan", standalone_mode=False)
    except typer.TyperException as exc:  # click's errors (typer vendors click)
        ctx = getattr(exc, "ctx", None)  # usage errors know their command
        if type(exc).__name__ == "NoArgsIsHelpError" and ctx is not None:
            typer.echo(ctx.get_help())
            code = 2
        else:
            hint = f" (see '{ctx.command_path} -h')" if ctx is not None else ""
            typer.echo(f"{ERROR_PREFIX}{exc.format_message()}{hint}", err=True)
            code = int(getattr(exc, "exit_code", 2))
    except typer.Exit as exc:
        code = exc.exit_code
    except typer.Abort:
        typer.echo(f"{ERROR_PREFIX}interrupted", err=True)
        code = 130
    finally:
        notice.finish()
    code = code if isinstance(code, int) else 0
    if argv is None:
        sys.exit(code)
    return code
