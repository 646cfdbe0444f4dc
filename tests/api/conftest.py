"""Fixtures for the service tests: an app on a temporary data directory, maps as JSON."""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path

import pytest
from fastapi.testclient import TestClient

from api import worker
from api.app import create_app
from api.settings import Settings
from tests.api.databases import BACKENDS, Database, database_for


@pytest.fixture(params=BACKENDS)
def database(request: pytest.FixtureRequest, tmp_path: Path) -> Iterator[Database]:
    """The store's database: SQLite in ``tmp_path / "data"``, then PostgreSQL (skipped with the
    reason when no server is given)."""
    with database_for(request.param, tmp_path / "data") as db:
        yield db


def make_client(tmp_path: Path, **overrides: object) -> TestClient:
    """A TestClient (not yet entered) over a fresh app; work runs on threads (workers=0).

    The deadline is generous by default: the first plan in a process may compile numba kernels.
    """
    overrides.setdefault("plan_deadline_s", 300.0)
    overrides.setdefault("workers", 0)
    # Work runs in this process, whose prepared maps (and their stored plans) would otherwise
    # carry over from the previous test's service: each test's service starts cold, as a real
    # one does.
    worker._prepared_cache.clear()
    settings = Settings(data_dir=tmp_path / "data", **overrides)
    return TestClient(create_app(settings), raise_server_exceptions=False)


@pytest.fixture
def client(tmp_path: Path) -> Iterator[TestClient]:
    with make_client(tmp_path) as c:
        yield c


def square_map(side_m: float = 20.0, name: str = "square") -> dict:
    """A GeoJSON map: an empty square hall of ``side_m`` metres, one central pillar."""
    s = side_m
    c0, c1 = 0.45 * s, 0.55 * s
    return {
        "type": "FeatureCollection",
        "properties": {"name": name},
        "features": [
            {
                "type": "Feature",
                "properties": {"role": "boundary"},
                "geometry": {
                    "type": "Polygon",
                    "coordinates": [[[0, 0], [s, 0], [s, s], [0, s], [0, 0]]],
                },
            },
            {
                "type": "Feature",
                "properties": {"role": "obstacle"},
                "geometry": {
                    "type": "Polygon",
                    "coordinates": [[[c0, c0], [c1, c0], [c1, c1], [c0, c1], [c0, c0]]],
                },
            },
        ],
    }
