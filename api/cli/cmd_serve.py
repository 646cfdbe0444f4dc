"""``omniplan serve``: run the HTTP service with uvicorn (loopback by default)."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from api.cli.options import flag


def register(app: typer.Typer) -> None:
    @app.command("serve")
    def serve(
        host: Annotated[str, typer.Option(help="Interface to bind (0.0.0.0 for all).")] = (
            "127.0.0.1"
        ),
        port: Annotated[int, typer.Option(min=1, max=65535, help="TCP port.")] = 8000,
        data_dir: Annotated[
            Path | None,
            typer.Option(help="Directory of the SQLite database (default: OMNIPLAN_DATA_DIR)."),
        ] = None,
        workers: Annotated[
            int | None, typer.Option(min=0, help="Planning processes (OMNIPLAN_WORKERS).")
        ] = None,
        new_store: Annotated[
            bool,
            flag(
                "--new-store",
                help="If the database is empty (0 bytes) or damaged, move it aside and start a "
                "new, empty store (OMNIPLAN_NEW_STORE).",
            ),
        ] = False,
    ) -> None:
        """Serve the HTTP API; the bundled example map is stored on first start."""
        import uvicorn

        from api.app import create_app
        from api.settings import Settings

        overrides: dict[str, object] = {"load_example": True}
        if data_dir is not None:
            overrides["data_dir"] = data_dir
        if workers is not None:
            overrides["workers"] = workers
        if new_store:
            overrides["new_store"] = True
        settings = Settings(**overrides)
        typer.echo(f"omniplan: data in {settings.data_dir}, listening on http://{host}:{port}")
        uvicorn.run(
            create_app(settings),
            host=host,
            port=port,
            log_level="info",
            timeout_keep_alive=settings.keep_alive_s,
        )
