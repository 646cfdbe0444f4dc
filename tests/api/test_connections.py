"""Connections of the real server (uvicorn, as ``omniplan serve`` runs it): an idle keep-alive
connection outlives the clients' own expiry, so the server never closes one as a client sends
its next request on it (under load that race reset connections: ``ReadError`` in the client)."""

from __future__ import annotations

import re
import socket
import time
from pathlib import Path

import httpx
import pytest

from api.settings import Settings
from tests.api.server import Server

#: httpx's default keep-alive expiry (s): its pool sends on connections idle up to this long.
HTTPX_KEEPALIVE_EXPIRY_S = httpx.Limits().keepalive_expiry


def _get(sock: socket.socket) -> bytes:
    """One ``GET /livez`` on ``sock``: the whole response (b"" if the server closed it)."""
    sock.sendall(b"GET /livez HTTP/1.1\r\nHost: 127.0.0.1\r\n\r\n")
    data = b""
    while True:
        head, sep, body = data.partition(b"\r\n\r\n")
        if sep:
            length = re.search(rb"(?im)^content-length:\s*(\d+)", head)
            if length is not None and len(body) >= int(length.group(1)):
                return data
        try:
            chunk = sock.recv(65536)
        except ConnectionResetError:
            return b""
        if not chunk:
            return data
        data += chunk


def test_keep_alive_outlasts_the_clients_expiry() -> None:
    assert Settings().keep_alive_s > 2 * HTTPX_KEEPALIVE_EXPIRY_S


@pytest.mark.slow
def test_a_connection_idle_past_the_clients_expiry_still_serves(tmp_path: Path) -> None:
    server = Server(tmp_path / "data", workers=1, OMNIPLAN_WARM_UP="false").start(timeout_s=120)
    try:
        with socket.create_connection(("127.0.0.1", server.port), timeout=30) as sock:
            assert _get(sock).startswith(b"HTTP/1.1 200")
            # Idle a little longer than a pool like httpx's reuses a connection (uvicorn's own
            # default keep-alive is exactly that long: the server closed it here).
            time.sleep(HTTPX_KEEPALIVE_EXPIRY_S + 1.0)
            assert _get(sock).startswith(b"HTTP/1.1 200")
    finally:
        server.kill()


@pytest.mark.parametrize("env", [None, "123"])
def test_serve_hands_the_keep_alive_setting_to_uvicorn(tmp_path: Path, monkeypatch, env) -> None:
    """``omniplan serve`` runs uvicorn with ``OMNIPLAN_KEEP_ALIVE_S`` (its default unset)."""
    import uvicorn
    from typer.testing import CliRunner

    from api.cli import app

    seen: dict = {}
    monkeypatch.setattr(uvicorn, "run", lambda _app, **kwargs: seen.update(kwargs))
    if env is None:
        monkeypatch.delenv("OMNIPLAN_KEEP_ALIVE_S", raising=False)
    else:
        monkeypatch.setenv("OMNIPLAN_KEEP_ALIVE_S", env)
    r = CliRunner().invoke(app, ["serve", "--data-dir", str(tmp_path / "data")])
    assert r.exit_code == 0, r.output
    want = Settings.model_fields["keep_alive_s"].default if env is None else int(env)
    assert seen["timeout_keep_alive"] == want
