"""api.store: transactional records, SQLite pragmas, idempotent batch item results.

Every test but the SQLite pragma check runs on SQLite and on PostgreSQL (``database`` fixture,
``tests/api/databases.py``; PostgreSQL skips only when no server URL is given).
"""

from __future__ import annotations

import json
import sqlite3
import threading
import time
import types
from pathlib import Path

import pytest
from sqlalchemy import event
from sqlalchemy.exc import SQLAlchemyError

from api.store import MapGoneError, Store, cache_token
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


def test_a_plan_for_a_deleted_map_is_refused_naming_the_map(store: Store) -> None:
    row = store.add_map("m", "h", "json", {})
    assert store.delete_map(row.id)
    with pytest.raises(MapGoneError) as gone:
        store.add_plan(row.id, {"q": 1}, {"status": "ok"})
    assert gone.value.map_id == row.id and store.count_plans() == 0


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


def test_a_prepared_token_is_read_without_the_payload(store: Store) -> None:
    """The token a kept answer's key needs equals the one of the full record, before and after
    the graph's qualification, and there is none once the map (and its record) is gone."""
    from api.store import cache_token

    row = store.add_map("m", "h", "json", {"localisation": {"x": 1}})
    assert store.prepared_token("k") is None
    store.put_prepared("k", row.id, b"payload", {"type": "FeatureCollection"}, {"g": 1})
    assert store.prepared_token("k") == cache_token(store.get_prepared("k")) == "k"
    assert store.set_qualification("k", b"qualified", {"version": 3, "batch_id": "b"})
    assert store.prepared_token("k") == cache_token(store.get_prepared("k")) != "k"
    head = store.get_map(row.id, geometry=False)
    assert (head.id, head.content_hash) == (row.id, "h")
    with pytest.raises(SQLAlchemyError):  # not read: touching it is an error, not a query
        _ = head.map_json
    assert store.delete_map(row.id)
    assert store.prepared_token("k") is None and store.get_map(row.id, geometry=False) is None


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


def _dumps_spy(store: Store) -> tuple[list[bool], object]:
    """``json.dumps`` recording, per call, whether the store's write lock was held."""
    real, in_lock = json.dumps, []

    def dumps(obj, *args, **kwargs):
        in_lock.append(store._write_lock.locked())
        return real(obj, *args, **kwargs)

    return in_lock, dumps


def test_a_plan_is_serialised_before_the_write_lock(sqlite_store: Store, monkeypatch) -> None:
    """The JSON of a plan's request and result is made before the process-wide SQLite write
    lock is taken, so writers queue only for the write itself (review finding: a result of
    megabytes was serialised inside the lock)."""
    store = sqlite_store
    map_id = store.add_map("m", "h", "json", {"a": 1}).id
    in_lock, dumps = _dumps_spy(store)
    monkeypatch.setattr(json, "dumps", dumps)
    request, result = {"start": [1, 2]}, {"status": "ok", "path": [[0.5, 1.5]] * 100}
    row = store.add_plan(map_id, request, result)
    monkeypatch.undo()
    assert in_lock and not any(in_lock)
    got = store.get_plan(row.id)
    assert got.request_json == request and got.result_json == result and got.status == "ok"


def test_a_prepared_record_is_serialised_before_the_write_lock(
    sqlite_store: Store, monkeypatch
) -> None:
    """A prepared record's GeoJSON (a 2 km hall's graph is 2 MB of it) and a qualification are
    serialised before the write lock is taken, as a plan's are (hostile-load profile: the
    preparation's write held the lock 255 ms while the other requests' writes waited)."""
    store = sqlite_store
    map_id = store.add_map("m", "h", "json", {"a": 1}).id
    in_lock, dumps = _dumps_spy(store)
    territory, graph = {"type": "FeatureCollection", "n": 1}, {"edges": [[0.5, 1.5]] * 100}
    monkeypatch.setattr(json, "dumps", dumps)
    store.put_prepared("k", map_id, b"payload", territory, graph)
    graph2, figures = {"edges": [[1.5, 2.5]]}, {"verified": 3}
    assert store.set_qualification("k", b"qualified", figures, graph2)
    monkeypatch.undo()
    assert len(in_lock) >= 4 and not any(in_lock)
    got = store.get_prepared("k")
    assert (got.payload, got.territory_geojson, got.graph_geojson) == (
        b"qualified",
        territory,
        graph2,
    )
    assert got.qualification == figures


def _wal_frames(path: Path) -> int:
    """Frames in the WAL, by an independent reader (its own checkpoint copies them: call it
    last)."""
    con = sqlite3.connect(path)
    try:
        _, log, _ = con.execute("PRAGMA wal_checkpoint(PASSIVE)").fetchone()
        return log
    finally:
        con.close()


def _plans_in_database_file(path: Path) -> int:
    """Plan rows in the database file itself: an immutable reader ignores the WAL, so it sees
    only what checkpoints have copied there."""
    con = sqlite3.connect(f"file:{path}?immutable=1", uri=True)
    try:
        tables = {name for (name,) in con.execute("SELECT name FROM sqlite_master")}
        return con.execute("SELECT count(*) FROM plans").fetchone()[0] if "plans" in tables else 0
    finally:
        con.close()


def test_sqlite_commits_do_not_checkpoint_the_wal(tmp_path: Path, monkeypatch) -> None:
    """No commit runs SQLite's automatic checkpoint (it ran in the commit crossing 1000 WAL
    pages, with the write lock held): 4.5 MB of plans leave all their frames in the WAL while
    the store's own checkpointer does not run, and every row is there."""
    import api.store as store_module

    path = tmp_path / "db.sqlite3"
    # A checkpointer that never comes due: only the commits themselves could checkpoint.
    monkeypatch.setattr(store_module.WalCheckpointer, "_checkpointed", lambda self: True)
    store = Store(f"sqlite:///{path}")
    try:
        with store.engine.connect() as conn:
            raw = conn.connection.dbapi_connection
            assert raw.execute("PRAGMA wal_autocheckpoint").fetchone() == (0,)
            assert raw.execute("PRAGMA synchronous").fetchone() == (2,)  # FULL
        map_id = store.add_map("m", "h", "json", {"a": 1}).id
        for i in range(30):  # ~37 pages of 4 kB each
            store.add_plan(map_id, {"q": i}, {"status": "ok", "r": "x" * 150_000})
        # An automatic checkpoint would have let the WAL start again past 1000 frames.
        assert _plans_in_database_file(path) == 0
        assert _wal_frames(path) > 1000
        assert store.count_plans(map_id=map_id) == 30
    finally:
        store.close()


def test_back_to_back_commits_keep_the_wal_bounded(tmp_path: Path) -> None:
    """A stream of plan rows with no pause (a fleet's repeated queries) lets the WAL start again
    from its beginning: its file, which never shrinks, stays a few checkpoint intervals long.
    A checkpoint only beside the writers never reached the WAL's end: it grew by every row."""
    path = tmp_path / "db.sqlite3"
    store = Store(f"sqlite:///{path}")
    try:
        map_id = store.add_map("m", "h", "json", {"a": 1}).id
        row = {"status": "ok", "r": "x" * 100_000}
        for i in range(200):  # 20 MB of rows
            store.add_plan(map_id, {"q": i}, row)
        assert store.checkpointer.checkpoints >= 1
        assert Path(f"{path}-wal").stat().st_size < 8e6
        assert store.count_plans(map_id=map_id) == 200
    finally:
        store.close()


class _CountingLock:
    """A store's write lock that counts who took it (``name`` of the taking thread)."""

    def __init__(self, lock: threading.Lock) -> None:
        self.lock, self.takers = lock, []

    def __enter__(self) -> None:
        self.lock.acquire()
        self.takers.append(threading.current_thread().name)

    def __exit__(self, *exc: object) -> None:
        self.lock.release()


def _quiet_checkpointer(store: Store) -> _CountingLock:
    """The store's checkpointer never comes due on its own; its write lock counted."""
    store.checkpointer.every, store.checkpointer.idle_s = 10**9, 3600.0
    lock = _CountingLock(store._write_lock)
    store.checkpointer.write_lock = lock
    return lock


def test_a_checkpoint_no_writer_races_copies_the_wal_without_the_write_lock(
    tmp_path: Path,
) -> None:
    """With nothing appended meanwhile, the passes beside the writers copy the WAL to its end,
    so the checkpoint takes no write lock (its tail pass held it through SQLite's two syncs
    every time, 18 ms median under hostile load), and the next write starts the WAL again."""
    path = tmp_path / "db.sqlite3"
    store = Store(f"sqlite:///{path}")
    try:
        lock = _quiet_checkpointer(store)
        map_id = store.add_map("m", "h", "json", {"a": 1}).id
        for i in range(20):
            store.add_plan(map_id, {"q": i}, {"status": "ok", "r": "x" * 20_000})
        assert store.checkpointer._checkpointed() is True
        assert lock.takers == [] and store.checkpointer.checkpoints == 1
        assert _plans_in_database_file(path) == 20
        size = Path(f"{path}-wal").stat().st_size
        for i in range(20):  # as much again: written from the WAL's beginning, not past its end
            store.add_plan(map_id, {"q": 20 + i}, {"status": "ok", "r": "x" * 20_000})
        assert Path(f"{path}-wal").stat().st_size <= size
    finally:
        store.close()


def test_a_checkpoint_beside_a_busy_writer_still_copies_the_wal_to_its_end(
    tmp_path: Path,
) -> None:
    """A writer appending all the time: the passes beside it may never find the WAL copied to
    its end, and then the pass with the write lock copies the tail; either way the checkpoint
    ends with every row committed before it in the database file."""
    path = tmp_path / "db.sqlite3"
    store = Store(f"sqlite:///{path}")
    try:
        _quiet_checkpointer(store)
        map_id = store.add_map("m", "h", "json", {"a": 1}).id
        for i in range(10):
            store.add_plan(map_id, {"q": i}, {"status": "ok", "r": "x" * 20_000})
        stop, written = threading.Event(), []

        def write() -> None:
            while not stop.is_set():
                written.append(store.add_plan(map_id, {"w": len(written)}, {"status": "ok"}))

        writer = threading.Thread(target=write)
        writer.start()
        try:
            while len(written) < 5:
                time.sleep(0.001)
            assert store.checkpointer._checkpointed() is True
        finally:
            stop.set()
            writer.join(30)
        assert _plans_in_database_file(path) >= 15
        assert store.count_plans(map_id=map_id) == 10 + len(written)
    finally:
        store.close()


def test_a_failed_checkpoint_is_retried_and_the_thread_lives_on(tmp_path: Path) -> None:
    """Any error of a checkpoint (not only SQLAlchemy's) is logged and retried at the next
    wake-up, with no commit needed: a dead thread would let the WAL grow for good."""
    store = Store(f"sqlite:///{tmp_path / 'db.sqlite3'}")
    checkpointer = store.checkpointer
    checkpointer.idle_s = 0.05
    connect, calls = store.engine.connect, []

    def failing_first() -> object:
        calls.append(None)
        if len(calls) == 1:
            raise RuntimeError("the disk went away")
        return connect()

    checkpointer.engine = types.SimpleNamespace(connect=failing_first)
    try:
        store.add_map("m", "h", "json", {"a": 1})  # one commit: due within idle_s
        deadline = time.monotonic() + 30
        while checkpointer.checkpoints < 1:
            assert time.monotonic() < deadline, "the failed checkpoint was not retried"
            time.sleep(0.01)
        assert len(calls) >= 2 and checkpointer._thread.is_alive()
    finally:
        store.close()


def test_the_wal_checkpointer_runs_beside_the_writers_and_stops_with_the_store(
    tmp_path: Path,
) -> None:
    """The checkpointer's thread starts with the first commit, checkpoints once ``every``
    commits were made (with no write lock held), and ends when the store is closed."""

    def threads() -> list[threading.Thread]:
        return [t for t in threading.enumerate() if t.name == "omniplan-wal-checkpoint"]

    before = threads()
    store = Store(f"sqlite:///{tmp_path / 'db.sqlite3'}")
    try:
        assert threads() == before  # nothing written yet: no thread
        held: list[bool] = []
        real = store.checkpointer._checkpointed

        def checkpoint() -> bool:
            held.append(store._write_lock.locked())
            return real()

        store.checkpointer._checkpointed = checkpoint
        store.checkpointer.idle_s = 60.0  # only the commit count makes it due here
        map_id = store.add_map("m", "h", "json", {"a": 1}).id
        assert len(threads()) == len(before) + 1
        for i in range(store.checkpointer.every - 1):  # with the map's, `every` commits
            store.add_plan(map_id, {"q": i}, {"status": "ok"})
        deadline = time.monotonic() + 30
        while store.checkpointer.checkpoints < 1:
            assert time.monotonic() < deadline, "no checkpoint after `every` commits"
            time.sleep(0.01)
        assert held == [False]  # the bulk is copied beside the writers
        # every plan is in the database file itself, not only in the WAL
        assert _plans_in_database_file(tmp_path / "db.sqlite3") == store.checkpointer.every - 1
    finally:
        store.close()
    assert threads() == before
