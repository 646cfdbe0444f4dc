"""The databases the store, persistence and kill -9 tests run against.

SQLite always; PostgreSQL when ``OMNIPLAN_TEST_POSTGRES_URL`` names a server (a SQLAlchemy URL
such as ``postgresql+psycopg://postgres@/postgres?host=/tmp/pg``; ``.ci/run`` starts one and sets
it). Each PostgreSQL test gets a database of its own, dropped afterwards. ``Database.rows`` reads
with the backend's own driver (sqlite3, psycopg), not through the store's SQLAlchemy code.
"""

from __future__ import annotations

import os
import sqlite3
import uuid
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path

import pytest

POSTGRES_ENV = "OMNIPLAN_TEST_POSTGRES_URL"
BACKENDS = ("sqlite", "postgresql")
NO_POSTGRES = (
    f"no PostgreSQL server: set {POSTGRES_ENV} to a SQLAlchemy URL of one "
    "(e.g. postgresql+psycopg://postgres@/postgres?host=/tmp/pg); .ci/run starts one"
)


@dataclass(frozen=True)
class Database:
    """One test database: ``url`` for the store, ``server_env`` for a service subprocess."""

    backend: str
    url: str
    sqlite_path: Path | None = None

    @property
    def server_env(self) -> dict[str, str]:
        """Environment for ``tests.api.server.Server`` (SQLite: the data directory's default)."""
        return {} if self.backend == "sqlite" else {"OMNIPLAN_DATABASE_URL": self.url}

    @property
    def settings(self) -> dict[str, str]:
        """``Settings`` overrides (SQLite: the data directory's default)."""
        return {} if self.backend == "sqlite" else {"database_url": self.url}

    def rows(self, sql: str) -> list[tuple]:
        """Run a read-only query with the backend's own driver."""
        if self.backend == "sqlite":
            con = sqlite3.connect(self.sqlite_path)
            try:
                return con.execute(sql).fetchall()
            finally:
                con.close()
        import psycopg

        with psycopg.connect(_conninfo(self.url)) as con:
            return [tuple(r) for r in con.execute(sql).fetchall()]


def _conninfo(url: str) -> str:
    """libpq connection string of a SQLAlchemy PostgreSQL URL."""
    from psycopg.conninfo import make_conninfo
    from sqlalchemy.engine import make_url

    u = make_url(url)
    parts = {
        "host": u.query.get("host") or u.host,
        "port": u.port,
        "user": u.username,
        "password": u.password,
        "dbname": u.database,
    }
    return make_conninfo(**{k: str(v) for k, v in parts.items() if v})


@contextmanager
def postgres_database() -> Iterator[Database]:
    """A fresh, empty database on the server of ``OMNIPLAN_TEST_POSTGRES_URL``."""
    base = os.environ.get(POSTGRES_ENV)
    if not base:
        pytest.skip(NO_POSTGRES)
    pytest.importorskip("psycopg", reason="the postgres extra is not installed (psycopg)")
    from sqlalchemy import create_engine, text
    from sqlalchemy.engine import make_url

    name = f"omniplan_test_{uuid.uuid4().hex[:12]}"
    admin = create_engine(base, isolation_level="AUTOCOMMIT")
    try:
        with admin.connect() as conn:
            conn.execute(text(f'CREATE DATABASE "{name}"'))
        url = make_url(base).set(database=name).render_as_string(hide_password=False)
        yield Database("postgresql", url)
    finally:
        with admin.connect() as conn:
            # FORCE: a SIGKILLed server's sessions may not have been reaped yet.
            conn.execute(text(f'DROP DATABASE IF EXISTS "{name}" WITH (FORCE)'))
        admin.dispose()


@contextmanager
def database_for(backend: str, data_dir: Path) -> Iterator[Database]:
    """The test database of ``backend``; SQLite is the service's default file in ``data_dir``."""
    if backend == "sqlite":
        path = data_dir / "omniplan.sqlite3"
        yield Database("sqlite", f"sqlite:///{path}", path)
    else:
        with postgres_database() as db:
            yield db
