"""api.store: transactional records, SQLite pragmas, idempotent batch item results.

Every test but the SQLite pragma check runs on SQLite and on PostgreSQL (``database`` fixture,
``tests/api/databases.py``; PostgreSQL skips only when no server URL is given).
"""

from __future__ import annotations

import json
import sqlite3
import threading
from pathlib import Path

import pytest
from sqlalchemy import event
from sqlalchemy.exc import SQLAlchemyError

from api.store import Store, cache_token
from tests.api.databases import Database


@pytest.fixture
def store(database: Database) -> Store:
    s = Store(database.url)
    yield s
    s.close()


@pytest.fixture
def sqlite_store(tmp_path: Path) -> Store:
    s = Store(f"sqlite:///{tmp_path / 'db.sqlite3'}")
    yield s
    s.close()


def test_sqlite_file_uses_wal_and_foreign_keys(tmp_path: Path, sqlite_store: Store) -> None:
    store = sqlite_store
    store.add_map("m", "h", "json", {"a": 1})
    with store.engine.connect() as conn:
        raw = conn.connection.dbapi_connection
        assert raw.execute("PRAGMA journal_mode").fetchone()[0].lower() == "wal"
        assert raw.execute("PRAGMA foreign_keys").fetchone()[0] == 1
        assert raw.execute("PRAGMA busy_timeout").fetchone()[0] >= 1000
    # An independent reader (the sqlite3 module, not SQLAlchemy) sees the committed row.
    con = sqlite3.connect(tmp_path / "db.sqlite3")
    assert con.execute("select name, content_hash from maps").fetchall() == [("m", "h")]
    con.close()


def test_map_round_trip_and_delete_cascades(store: Store) -> None:
    row = store.add_map("warehouse", "abc", "geojson", {"boundary": [[0, 0], [1, 0], [1, 1]]})
    got = store.get_map(row.id)
    assert got is not None and got.map_json == {"boundary": [[0, 0], [1, 0], [1, 1]]}
    store.put_prepared("k1", row.id, b"\x00pickle", {"type": "FeatureCollection"}, {"g": 1})
    plan = store.add_plan(row.id, {"start": {}}, {"status": "ok", "duration_s": 3.5})
    assert store.get_plan(plan.id).status == "ok"
    assert store.count_maps() == 1
    assert store.delete_map(row.id) is True
    assert store.get_map(row.id) is None
    # Foreign keys with ON DELETE CASCADE remove what belonged to the map.
    assert store.get_prepared("k1") is None
    assert store.get_plan(plan.id) is None
    assert store.delete_map(row.id) is False


def test_prepared_first_writer_wins(store: Store) -> None:
    row = store.add_map("m", "h", "json", {})
    store.put_prepared("k", row.id, b"first", {}, {})
    store.put_prepared("k", row.id, b"second", {}, {})
    assert store.get_prepared("k").payload == b"first"
    assert store.set_qualification("k", b"qualified", {"edges": 3})
    assert store.get_prepared("k").payload == b"qualified"
    assert store.get_prepared("k").qualification == {"edges": 3}
    assert not store.set_qualification("missing", b"", {})


def test_two_qualified_graphs_of_one_key_never_share_a_token(store: Store) -> None:
    """The token names the payload for workers' caches, kept answers and GeoJSON ETags: a graph
    qualified again after its map was deleted and uploaded again (the version counts from 1
    again) must not get the token of the graph qualified before."""
    tokens = []
    for batch in ("batch-a", "batch-b"):
        row = store.add_map("m", "h", "json", {})
        store.put_prepared("k", row.id, b"quasi-static", {}, {"g": "quasi-static"})
        assert cache_token(store.get_prepared("k")) == "k"
        qualified = {"version": 1, "batch_id": batch}
        assert store.set_qualification("k", batch.encode(), qualified, {"g": batch})
        tokens.append(cache_token(store.get_prepared("k")))
        assert store.delete_map(row.id)
    assert tokens[0] != tokens[1] and all(t.startswith("k:q") for t in tokens)


def test_prepared_without_geojson_reads_the_same_payload(store: Store) -> None:
    row = store.add_map("m", "h", "json", {})
    store.put_prepared("k", row.id, b"payload", {"type": "FeatureCollection"}, {"g": 1})
    assert store.set_qualification("k", b"qualified", {"version": 2})
    full, lean = store.get_prepared("k"), store.get_prepared("k", geojson=False)
    assert (lean.key, lean.payload, lean.qualification) == (
        full.key,
        full.payload,
        full.qualification,
    )
    assert full.graph_geojson == {"g": 1}
    # The GeoJSON columns were not read: touching them is an error, not a silent extra query.
    with pytest.raises(SQLAlchemyError):
        _ = lean.territory_geojson
    assert store.get_prepared("missing", geojson=False) is None
    # One column only: a territory read does not decode the (much larger) graph, and back.
    territory, graph = store.get_prepared("k", "territory"), store.get_prepared("k", "graph")
    assert (
        territory.territory_geojson == full.territory_geojson and territory.payload == b"qualified"
    )
    assert graph.graph_geojson == {"g": 1}
    with pytest.raises(SQLAlchemyError):
        _ = territory.graph_geojson
    with pytest.raises(SQLAlchemyError):
        _ = graph.territory_geojson


def test_prepared_first_writer_wins_across_threads(store: Store) -> None:
    # The HTTP threadpool and the batch thread prepare the same map at once: every writer
    # returns (none sees a UNIQUE violation) and the first payload stays.
    import threading
    from concurrent.futures import ThreadPoolExecutor

    row = store.add_map("m", "h", "json", {})
    keys = [f"k{i}" for i in range(30)]
    barrier = threading.Barrier(4)

    def write(writer: int) -> None:
        barrier.wait()
        for key in keys:
            store.put_prepared(key, row.id, f"{key}-{writer}".encode(), {}, {})

    with ThreadPoolExecutor(4) as pool:
        list(pool.map(write, range(4)))
    for key in keys:
        payload = store.get_prepared(key).payload.decode()
        assert payload.rsplit("-", 1)[0] == key


def test_batch_items_are_recorded_once(store: Store) -> None:
    items = [("m1", {"i": i}) for i in range(5)]
    batch = store.add_batch({"maps": ["m1"]}, items)
    assert store.get_batch(batch.id).status == "queued"
    assert [b.id for b in store.active_batches()] == [batch.id]
    pending = store.pending_items(batch.id)
    assert [p.seq for p in pending] == [0, 1, 2, 3, 4]
    assert store.record_item(pending[1].id, "done", {"status": "ok"})
    # A second delivery of the same result (e.g. after a restart) is refused, not duplicated.
    assert not store.record_item(pending[1].id, "done", {"status": "ok"})
    assert store.record_item(pending[3].id, "failed", {"error": "x"})
    counts = store.batch_counts(batch.id)
    assert (counts.total, counts.pending, counts.done, counts.failed) == (5, 3, 1, 1)
    assert [r.seq for r in store.batch_items(batch.id)] == [1, 3]
    assert [r.seq for r in store.iter_batch_items(batch.id, chunk=1)] == [1, 3]
    assert [p.seq for p in store.pending_items(batch.id)] == [0, 2, 4]


def test_batch_status_transitions_guarded(store: Store) -> None:
    batch = store.add_batch({}, [])
    assert store.set_batch_status(batch.id, "running", only_if=("queued",))
    assert not store.set_batch_status(batch.id, "running", only_if=("queued",))
    assert store.set_batch_status(batch.id, "cancelled", only_if=("queued", "running"))
    # A cancelled batch is final: finishing it later must not resurrect it as done.
    assert not store.set_batch_status(batch.id, "done", only_if=("running",))
    assert store.get_batch(batch.id).status == "cancelled"
    assert store.active_batches() == []


def test_failed_transaction_leaves_nothing(store: Store) -> None:
    # An item referring to a duplicate (batch, seq) breaks the unique constraint mid-insert: the
    # whole batch insert rolls back, so no half-written batch is visible.
    from sqlalchemy.exc import IntegrityError

    from api.store import BatchItemRow, BatchRow

    with pytest.raises(IntegrityError), store._sessions.begin() as s:
        s.add(BatchRow(id="b" * 32, status="queued", spec_json={}, total=2))
        s.flush()
        s.add_all(
            [
                BatchItemRow(batch_id="b" * 32, seq=0, map_id="m", query_json={}),
                BatchItemRow(batch_id="b" * 32, seq=0, map_id="m", query_json={}),
            ]
        )
    assert store.get_batch("b" * 32) is None
    assert store.batch_counts("b" * 32).total == 0


def test_two_stores_share_one_database(database: Database) -> None:
    a, b = Store(database.url), Store(database.url)
    row = a.add_map("m", "h", "json", {})
    assert b.get_map(row.id).name == "m"
    # An independent reader (the backend's own driver) sees the committed row.
    assert database.rows("select name, content_hash from maps") == [("m", "h")]
    a.close()
    b.close()


def test_stores_created_at_once_share_one_schema(database: Database) -> None:
    # Several processes (server, workers) may start on an empty database together: creating
    # the tables must not race (PostgreSQL refuses a second CREATE TABLE of the same name).
    from concurrent.futures import ThreadPoolExecutor

    with ThreadPoolExecutor(4) as pool:
        stores = list(pool.map(lambda _: Store(database.url), range(4)))
    row = stores[0].add_map("m", "h", "json", {})
    assert all(s.get_map(row.id).name == "m" for s in stores)
    for s in stores:
        s.close()


def _impatient(store: Store) -> None:
    """``store``'s SQLite connections give up at once on a locked database (busy timeout 0),
    so a writer let in while another one writes fails instead of polling."""

    def no_wait(dbapi_conn, _record) -> None:
        dbapi_conn.execute("PRAGMA busy_timeout=0")

    event.listen(store.engine, "connect", no_wait)
    store.engine.dispose()  # the connections made so far kept their timeout


def test_this_processs_sqlite_writers_take_turns(sqlite_store: Store) -> None:
    """Writers on several threads queue on the store's write lock, each let in as the previous
    one commits, so none meets SQLite's busy handler ("database is locked" at busy timeout 0)."""
    store = sqlite_store
    _impatient(store)
    with store.engine.connect() as conn:
        assert conn.connection.dbapi_connection.execute("PRAGMA busy_timeout").fetchone() == (0,)
    map_id = store.add_map("m", "h", "json", {"a": 1}).id
    n_threads, n_writes = 8, 25
    at_once = threading.Barrier(n_threads)
    errors: list[BaseException] = []

    def write(i: int) -> None:
        at_once.wait(30)
        try:
            for j in range(n_writes):
                store.add_plan(map_id, {"q": [i, j]}, {"status": "ok", "r": [i, j] * 50})
        except BaseException as exc:  # reported below, with the others
            errors.append(exc)

    threads = [threading.Thread(target=write, args=(i,)) for i in range(n_threads)]
    for t in threads:
        t.start()
    for t in threads:
        t.join(120)
    assert errors == []
    assert store.count_plans(map_id=map_id) == n_threads * n_writes


def test_a_plan_is_serialised_before_the_write_lock(sqlite_store: Store, monkeypatch) -> None:
    """The JSON of a plan's request and result is made before the process-wide SQLite write
    lock is taken, so writers queue only for the write itself (review finding: a result of
    megabytes was serialised inside the lock)."""
    store = sqlite_store
    map_id = store.add_map("m", "h", "json", {"a": 1}).id
    real, in_lock = json.dumps, []

    def dumps(obj, *args, **kwargs):
        in_lock.append(store._write_lock.locked())
        return real(obj, *args, **kwargs)

    monkeypatch.setattr(json, "dumps", dumps)
    request, result = {"start": [1, 2]}, {"status": "ok", "path": [[0.5, 1.5]] * 100}
    row = store.add_plan(map_id, request, result)
    monkeypatch.undo()
    assert in_lock and not any(in_lock)
    got = store.get_plan(row.id)
    assert got.request_json == request and got.result_json == result and got.status == "ok"
