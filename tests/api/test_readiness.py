"""Honest readiness: a damaged or 0-byte database refuses to start (saying what to do) unless a
new store was asked for; ``/readyz`` fails when a table of the schema stops reading."""

from __future__ import annotations

import sqlite3
from pathlib import Path

import pytest

from api.store import Store, StoreUnusableError, open_store
from tests.api.conftest import make_client, square_map


def _db(tmp_path: Path) -> Path:
    return tmp_path / "data" / "omniplan.sqlite3"


def _filled_store(tmp_path: Path, n_maps: int = 60) -> Path:
    """A store with enough maps to span many pages, checkpointed into the main file."""
    db = _db(tmp_path)
    store = Store(f"sqlite:///{db}")
    for i in range(n_maps):
        store.add_map(f"m{i}", f"{i:064x}", "json", square_map(name=f"m{i}") | {"pad": "x" * 3000})
    store.close()
    with sqlite3.connect(db) as conn:
        conn.execute("PRAGMA wal_checkpoint(TRUNCATE)")
    return db


def _damage_the_middle(db: Path) -> None:
    data = bytearray(db.read_bytes())
    page = 4096
    middle = (len(data) // page // 2) * page
    data[middle : middle + page] = bytes((i * 37 + 11) % 256 for i in range(page))
    db.write_bytes(bytes(data))


def test_damaged_database_refuses_to_start_and_says_what_to_do(tmp_path: Path) -> None:
    db = _filled_store(tmp_path)
    _damage_the_middle(db)
    with pytest.raises(StoreUnusableError) as refused:
        open_store(f"sqlite:///{db}")
    message = str(refused.value)
    assert "damaged" in message and str(db) in message
    assert "OMNIPLAN_NEW_STORE" in message and "backup" in message
    # The service does not start on it either (lifespan fails, so /readyz never says ready).
    with pytest.raises(StoreUnusableError), make_client(tmp_path):
        pass


def test_zero_byte_database_is_refused_not_silently_replaced(tmp_path: Path) -> None:
    db = _db(tmp_path)
    db.parent.mkdir(parents=True)
    db.write_bytes(b"")
    with pytest.raises(StoreUnusableError) as refused:
        open_store(f"sqlite:///{db}")
    assert "0-byte" in str(refused.value) and "--new-store" in str(refused.value)
    assert db.stat().st_size == 0  # nothing was written into it


def test_new_store_moves_the_unusable_file_aside(tmp_path: Path) -> None:
    db = _filled_store(tmp_path)
    _damage_the_middle(db)
    damaged = db.read_bytes()
    with make_client(tmp_path, new_store=True) as c:
        assert c.get("/readyz").status_code == 200
        assert c.get("/v1/maps").json()["total"] == 0
    aside = [p for p in db.parent.iterdir() if ".unusable-" in p.name and "-wal" not in p.name]
    assert len(aside) == 1 and aside[0].read_bytes() == damaged  # kept, byte for byte


def test_readyz_fails_when_a_table_stops_reading(tmp_path: Path) -> None:
    with make_client(tmp_path) as c:
        ready = c.get("/readyz")
        assert ready.status_code == 200
        assert ready.json()["checks"] == {"database": "ok", "store": "ok"}
        with sqlite3.connect(_db(tmp_path)) as conn:
            conn.execute("DROP TABLE batch_items")
        r = c.get("/readyz")
        assert r.status_code == 503
        assert r.json()["checks"]["store"] == "failed"
        assert c.get("/livez").status_code == 200
