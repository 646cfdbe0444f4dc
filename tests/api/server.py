"""Run the service as a real uvicorn subprocess on a free loopback port (for persistence tests)."""

from __future__ import annotations

import contextlib
import os
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import httpx

from api.settings import Settings

REPO_ROOT = Path(__file__).resolve().parents[2]


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


class Server:
    """``uvicorn --factory api.app:create_app`` on 127.0.0.1 with its own data directory."""

    def __init__(self, data_dir: Path, workers: int = 1, **env: str) -> None:
        self.data_dir = data_dir
        self.port = free_port()
        self.env = {
            **os.environ,
            "OMNIPLAN_DATA_DIR": str(data_dir),
            "OMNIPLAN_WORKERS": str(workers),
            # The first plan in a fresh worker process may compile numba kernels.
            "OMNIPLAN_PLAN_DEADLINE_S": "300",
            **env,
        }
        self.proc: subprocess.Popen | None = None
        self.log = data_dir / f"server-{self.port}.log"

    @property
    def url(self) -> str:
        return f"http://127.0.0.1:{self.port}"

    def start(self, timeout_s: float = 60.0) -> Server:
        self.data_dir.mkdir(parents=True, exist_ok=True)
        cmd = [sys.executable, "-m", "uvicorn", "--factory", "api.app:create_app"]
        cmd += ["--host", "127.0.0.1", "--port", str(self.port), "--log-level", "warning"]
        # As ``omniplan serve`` runs it: idle connections outlive the clients' own expiry.
        cmd += ["--timeout-keep-alive", str(Settings.model_fields["keep_alive_s"].default)]
        with self.log.open("ab") as log:
            # Own session: kill() can then take the worker processes down with the server.
            self.proc = subprocess.Popen(
                cmd, cwd=REPO_ROOT, env=self.env, stdout=log, stderr=log, start_new_session=True
            )
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            if self.proc.poll() is not None:
                raise RuntimeError(f"server exited early:\n{self.log.read_text()[-3000:]}")
            try:
                if httpx.get(self.url + "/readyz", timeout=1.0).status_code == 200:
                    return self
            except httpx.HTTPError:
                pass
            time.sleep(0.2)
        self.kill()
        raise RuntimeError(f"server did not become ready:\n{self.log.read_text()[-3000:]}")

    def stop(self, timeout_s: float = 60.0) -> int:
        """SIGTERM the server (uvicorn's graceful shutdown) and wait; returns its exit code."""
        if self.proc is None:
            raise RuntimeError("the server is not running")
        self.proc.send_signal(signal.SIGTERM)
        try:
            code = self.proc.wait(timeout=timeout_s)
        finally:
            self.kill()
        return code

    def kill(self) -> None:
        """SIGKILL the server and its worker processes (no shutdown code runs)."""
        if self.proc is None:
            return
        with contextlib.suppress(ProcessLookupError, PermissionError):
            os.killpg(self.proc.pid, signal.SIGKILL)
        self.proc.wait(timeout=30)
        self.proc = None

    def client(self, timeout_s: float = 120.0) -> httpx.Client:
        return httpx.Client(base_url=self.url, timeout=timeout_s)
