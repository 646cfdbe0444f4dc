"""Persistent storage (SQLAlchemy 2): maps, their prepared territory/graph, plans, batches.

SQLite in the data directory by default (WAL journal, busy timeout, foreign keys on), PostgreSQL
by URL (``postgresql+psycopg://...``, the ``postgres`` extra; the tests run on both). Every write
is one transaction, so a process killed mid-request leaves either the whole record or nothing.
Batch items are written one row per query, and a result is recorded only on a still-pending item,
so an interrupted batch resumes without losing or duplicating results.
"""

from __future__ import annotations

import contextlib
import json
import logging
import threading
import time
import uuid
from collections.abc import Iterator, Sequence
from dataclasses import dataclass
from datetime import UTC, datetime
from pathlib import Path
from typing import Any, Literal

from sqlalchemy import (
    JSON,
    DateTime,
    ForeignKey,
    Integer,
    LargeBinary,
    String,
    Text,
    TypeDecorator,
    UniqueConstraint,
    create_engine,
    event,
    func,
    inspect,
    select,
    text,
    update,
)
from sqlalchemy.engine import Engine
from sqlalchemy.exc import IntegrityError, OperationalError, SQLAlchemyError
from sqlalchemy.orm import DeclarativeBase, Mapped, Session, defer, mapped_column, sessionmaker

log = logging.getLogger("omniplan.api")

#: Batch states. ``queued``/``running`` are resumed on start; the others are final.
BATCH_ACTIVE = ("queued", "running")


def _now() -> datetime:
    return datetime.now(UTC)


def new_id() -> str:
    """A fresh opaque resource id (32 hex characters)."""
    return uuid.uuid4().hex


class UTCDateTime(TypeDecorator):
    """Timestamps stored as UTC and read back timezone-aware (SQLite drops the offset)."""

    impl = DateTime(timezone=True)
    cache_ok = True

    def process_bind_param(self, value: datetime | None, dialect: Any) -> datetime | None:
        if value is not None and value.tzinfo is not None:
            value = value.astimezone(UTC)
        return value

    def process_result_value(self, value: datetime | None, dialect: Any) -> datetime | None:
        if value is not None and value.tzinfo is None:
            value = value.replace(tzinfo=UTC)
        return value


class Base(DeclarativeBase):
    type_annotation_map = {dict[str, Any]: JSON}


class MapRow(Base):
    __tablename__ = "maps"

    id: Mapped[str] = mapped_column(String(32), primary_key=True)
    name: Mapped[str] = mapped_column(String(200))
    content_hash: Mapped[str] = mapped_column(String(128), index=True)
    source_format: Mapped[str] = mapped_column(String(32))
    # The map in the own JSON format (planner.maps.map_to_json), metres in the map frame.
    map_json: Mapped[dict[str, Any]] = mapped_column(JSON)
    # bounds_m, n_obstacles, n_markers: what a listing shows without parsing the map.
    summary: Mapped[dict[str, Any] | None] = mapped_column(JSON, nullable=True)
    created_at: Mapped[datetime] = mapped_column(UTCDateTime(), default=_now)


class VehicleRow(Base):
    """A stored vehicle profile (``dynamics.profile``), validated before it is written."""

    __tablename__ = "vehicles"

    id: Mapped[str] = mapped_column(String(32), primary_key=True)
    name: Mapped[str] = mapped_column(String(200))
    content_hash: Mapped[str] = mapped_column(String(128), index=True)
    # The resolved profile (VehicleProfile.to_mapping): every value written out.
    profile_json: Mapped[dict[str, Any]] = mapped_column(JSON)
    created_at: Mapped[datetime] = mapped_column(UTCDateTime(), default=_now)


class PreparedRow(Base):
    """Per-map work (territory + weighted skeleton) keyed by a hash of map + vehicle + settings."""

    __tablename__ = "prepared"

    key: Mapped[str] = mapped_column(String(128), primary_key=True)
    map_id: Mapped[str] = mapped_column(ForeignKey("maps.id", ondelete="CASCADE"), index=True)
    # Pickled planner.pipeline.PreparedMap; written and read only by this service.
    payload: Mapped[bytes] = mapped_column(LargeBinary)
    territory_geojson: Mapped[dict[str, Any]] = mapped_column(JSON)
    graph_geojson: Mapped[dict[str, Any]] = mapped_column(JSON)
    # Graph qualification: per-edge / per-turn safe speeds found by simulation (None until done).
    qualification: Mapped[dict[str, Any] | None] = mapped_column(JSON, nullable=True)
    created_at: Mapped[datetime] = mapped_column(UTCDateTime(), default=_now)


#: Which GeoJSON columns of a prepared record a read decodes (``Store.get_prepared``).
GeoJSONColumns = bool | Literal["territory", "graph"]


def cache_token(row: PreparedRow) -> str:
    """Key of a prepared payload in the workers' caches, the service's kept answers and the
    GeoJSON ETags: changes whenever the graph is qualified. The version alone could repeat for
    another graph (it starts again once a deleted map's prepared row is recreated, and two
    qualifications of one key may both read the same version), so the qualifying batch's id
    is part of it."""
    return _token(row.key, row.qualification)


def _token(key: str, qualification: dict[str, Any] | None) -> str:
    """``cache_token`` of the record ``key`` with ``qualification``."""
    from planner.prepared_key import cache_token as token

    q = qualification
    return token(key, None if q is None else f"{int(q.get('version', 0))}-{q.get('batch_id', '')}")


#: A map row's columns that only planning and its GeoJSON need (``Store.get_map``).
_HEAVY_MAP_COLUMNS = (
    defer(MapRow.map_json, raiseload=True),
    defer(MapRow.summary, raiseload=True),
)


class PlanRow(Base):
    __tablename__ = "plans"

    id: Mapped[str] = mapped_column(String(32), primary_key=True)
    map_id: Mapped[str] = mapped_column(ForeignKey("maps.id", ondelete="CASCADE"), index=True)
    status: Mapped[str] = mapped_column(String(32))
    request_json: Mapped[dict[str, Any]] = mapped_column(JSON)
    result_json: Mapped[dict[str, Any]] = mapped_column(JSON)
    created_at: Mapped[datetime] = mapped_column(UTCDateTime(), default=_now)


class BatchRow(Base):
    __tablename__ = "batches"

    id: Mapped[str] = mapped_column(String(32), primary_key=True)
    kind: Mapped[str] = mapped_column(String(32), default="plans")
    status: Mapped[str] = mapped_column(String(16), index=True)
    spec_json: Mapped[dict[str, Any]] = mapped_column(JSON)
    total: Mapped[int] = mapped_column(Integer)
    aggregates_json: Mapped[dict[str, Any] | None] = mapped_column(JSON, nullable=True)
    error: Mapped[str | None] = mapped_column(Text, nullable=True)
    created_at: Mapped[datetime] = mapped_column(UTCDateTime(), default=_now)
    updated_at: Mapped[datetime] = mapped_column(UTCDateTime(), default=_now)


class BatchItemRow(Base):
    __tablename__ = "batch_items"
    __table_args__ = (UniqueConstraint("batch_id", "seq"),)

    id: Mapped[int] = mapped_column(Integer, primary_key=True, autoincrement=True)
    batch_id: Mapped[str] = mapped_column(ForeignKey("batches.id", ondelete="CASCADE"), index=True)
    seq: Mapped[int] = mapped_column(Integer)
    map_id: Mapped[str] = mapped_column(String(32))
    query_json: Mapped[dict[str, Any]] = mapped_column(JSON)
    status: Mapped[str] = mapped_column(String(16), default="pending", index=True)
    result_json: Mapped[dict[str, Any] | None] = mapped_column(JSON, nullable=True)
    attempts: Mapped[int] = mapped_column(Integer, default=0)


def _sqlite_pragmas(dbapi_conn: Any, _record: Any) -> None:
    cur = dbapi_conn.cursor()
    # WAL lets readers proceed during a write; FULL sync makes a committed row survive kill -9
    # and power loss alike, and visible to readers only once it is on disk (a store's own fsync
    # after a NORMAL commit was measured and not taken: readers could answer from a commit not
    # yet on disk, and a failed fsync left the commit visible); the busy timeout rides out short
    # locks held by other processes.
    cur.execute("PRAGMA journal_mode=WAL")
    cur.execute("PRAGMA synchronous=FULL")
    cur.execute("PRAGMA busy_timeout=10000")
    cur.execute("PRAGMA foreign_keys=ON")
    # No automatic checkpoint: SQLite runs it in the commit that crosses 1000 WAL pages, with
    # this process's write lock held (every 27th 134 kB plan row took 20-37 ms instead of ~12,
    # bench/hostile_load.py); the store's own checkpointer runs most of it beside the writers
    # (``WalCheckpointer``). The WAL is the durable log, a checkpoint only moves its pages.
    cur.execute("PRAGMA wal_autocheckpoint=0")
    cur.close()


#: SQLite's checkpoint that waits for no reader or writer and copies what no reader needs.
_PASSIVE = "PRAGMA wal_checkpoint(PASSIVE)"


class WalCheckpointer:
    """Moves a SQLite store's WAL into the database file on a thread of its own: once
    ``every`` commits were made since the last checkpoint, or within ``idle_s`` of a commit.

    PASSIVE checkpoints (they wait for no reader or writer and copy what no reader still
    needs): without the write lock, the bulk, then what the writers appended meanwhile, up to
    ``beside`` times until one finds nothing new (``_caught_up``); if the writers kept
    appending, one with the lock (``write_lock``, the store's), copying only the few commits
    written meanwhile. Only a WAL copied to its end lets the next writer start it again from
    its beginning: with the first pass alone, back-to-back commits kept it growing (61 MB after
    400 plan rows of 134 kB, every page ever written after 1200; SQLite's automatic checkpoint
    held it at 4.3 MB).
    Started by the first commit; ``stop`` ends the thread (``Store.close``). A failed
    checkpoint is retried at the next wake-up; the WAL keeps every commit meanwhile.

    Attributes:
        checkpoints: checkpoints that copied the whole WAL so far.
    """

    def __init__(
        self,
        engine: Engine,
        write_lock: contextlib.AbstractContextManager[Any],
        every: int = 16,
        idle_s: float = 1.0,
        beside: int = 3,
    ) -> None:
        self.engine = engine
        self.write_lock = write_lock
        self.every = every
        self.idle_s = idle_s
        self.beside = beside
        self.checkpoints = 0
        self._pending = 0
        self._lock = threading.Lock()
        self._due = threading.Event()
        self._stopping = False
        self._thread: threading.Thread | None = None

    def committed(self) -> None:
        """Count a commit; start the thread at the first, wake it at every ``every``-th."""
        with self._lock:
            if self._stopping:
                return
            self._pending += 1
            if self._thread is None:
                self._thread = threading.Thread(
                    target=self._run, name="omniplan-wal-checkpoint", daemon=True
                )
                self._thread.start()
            if self._pending >= self.every:
                self._due.set()

    def stop(self, timeout_s: float = 10.0) -> None:
        """End the thread (after the checkpoint it may be running) and wait for it."""
        with self._lock:
            self._stopping = True
            thread = self._thread
        self._due.set()
        if thread is not None:
            thread.join(timeout_s)

    def _run(self) -> None:
        while True:
            self._due.wait(self.idle_s)
            with self._lock:
                if self._stopping:
                    return
                self._due.clear()
                pending, self._pending = self._pending, 0
            if pending and not self._checkpointed():
                with self._lock:  # due again: the next wake-up retries
                    self._pending += pending

    def _checkpointed(self) -> bool:
        """Run the checkpoints; whether the WAL was copied to its end. Never raises: the
        thread must outlive any one failure, or the WAL would grow for good."""
        try:
            with self.engine.connect() as conn:
                if self._caught_up(conn):
                    self.checkpoints += 1
                    return True
                with self.write_lock:  # the tail written meanwhile, this process's writers held
                    busy, frames, moved = conn.exec_driver_sql(_PASSIVE).one()
        except Exception:  # noqa: BLE001 - logged; the thread carries on
            log.warning("SQLite WAL checkpoint failed", exc_info=True)
            return False
        if busy or moved < frames:  # a reader of another process still needs part of it
            return False
        self.checkpoints += 1
        return True

    def _caught_up(self, conn: Any) -> bool:
        """PASSIVE checkpoints beside the writers (the bulk, then what they appended meanwhile,
        at most ``beside`` times): whether one found nothing appended since the pass before,
        all copied, or the WAL started again (a writer found it copied to its end). Then the
        tail pass needs no write lock: it held the lock through SQLite's two syncs (WAL, then
        database file), 18 ms median every 16 commits under hostile load, 11 % of the time the
        other requests' writes waited for the lock."""
        busy, frames, moved = conn.exec_driver_sql(_PASSIVE).one()
        for _ in range(self.beside):
            if busy:
                return False
            busy, again, moved = conn.exec_driver_sql(_PASSIVE).one()
            if not busy and (again < frames or moved == again == frames):
                return True
            frames = again
        return False


class JSONWithText(dict[str, Any]):
    """A JSON object that carries its own JSON text, which the store writes as it is.

    A stored answer's result (``api.answers``) is written again for every repeated query; for a
    long route that is megabytes of JSON, and serialising it again was most of the service
    process's time per repeated query. ``text`` must be the JSON of this mapping.
    """

    __slots__ = ("text",)

    def __init__(self, mapping: dict[str, Any], text: str) -> None:
        super().__init__(mapping)
        self.text = text


def _json_serializer(value: Any) -> str:
    """The JSON columns' text of ``value`` (a ``JSONWithText``'s own text, not made again)."""
    return value.text if isinstance(value, JSONWithText) else json.dumps(value)


def _with_text(value: dict[str, Any]) -> JSONWithText:
    """``value`` with its JSON text, made now: before a write takes the store's write lock."""
    if isinstance(value, JSONWithText):
        return value
    # The engine's serialiser, so the text is made one way whether made here or by the engine.
    return JSONWithText(value, _json_serializer(value))


def make_engine(url: str) -> Engine:
    """An engine for ``url``; SQLite files get WAL, busy timeout and foreign keys. JSON columns
    take a ``JSONWithText``'s text without serialising it again."""
    if url.startswith("sqlite"):
        path = url.split(":///", 1)[-1]
        if path and path != ":memory:":
            Path(path).parent.mkdir(parents=True, exist_ok=True)
        engine = create_engine(
            url,
            connect_args={"check_same_thread": False, "timeout": 10.0},
            pool_pre_ping=True,
            json_serializer=_json_serializer,
        )
        event.listen(engine, "connect", _sqlite_pragmas)
        return engine
    return create_engine(url, pool_pre_ping=True, json_serializer=_json_serializer)


#: Key of the PostgreSQL advisory lock held while creating the tables (any constant will do).
_SCHEMA_LOCK_KEY = 0x6F6D6E69  # "omni"
#: How long (s) a SQLite store starting beside others keeps retrying the table creation.
_SCHEMA_RETRY_S = 10.0


def create_schema(engine: Engine) -> None:
    """Create the tables that are missing, safely when several processes start at once.

    ``create_all`` checks then creates, so two stores starting together on an empty database
    both try to create a table and one fails ("already exists"). PostgreSQL: the check and the
    creation run in one transaction under an advisory lock (its DDL is transactional). SQLite:
    the loser of a race ("already exists", or "database is locked" where SQLite refuses a read
    lock's upgrade at once rather than wait) looks again, for up to ``_SCHEMA_RETRY_S``.
    """
    if engine.dialect.name == "postgresql":
        with engine.begin() as conn:
            conn.execute(text("SELECT pg_advisory_xact_lock(:key)"), {"key": _SCHEMA_LOCK_KEY})
            Base.metadata.create_all(conn)
        return
    give_up = time.monotonic() + _SCHEMA_RETRY_S
    while True:
        try:
            Base.metadata.create_all(engine)
            return
        except OperationalError as exc:
            why = str(exc.orig)
            racing = "already exists" in why or "database is locked" in why
            if not racing or time.monotonic() > give_up:
                raise
            time.sleep(0.02)


@dataclass(frozen=True)
class BatchCounts:
    """Item counts of one batch by state."""

    total: int
    pending: int
    done: int
    failed: int

    @property
    def finished(self) -> int:
        return self.done + self.failed


class MapGoneError(LookupError):
    """A record written for a map deleted since the request read it (its foreign key failed)."""

    def __init__(self, map_id: str) -> None:
        super().__init__(f"map {map_id} was deleted")
        self.map_id = map_id


class StoreUnusableError(RuntimeError):
    """The configured database is not a usable omniplan store (the message says what to do)."""


def _sqlite_path(url: str) -> Path | None:
    if not url.startswith("sqlite"):
        return None
    path = url.split(":///", 1)[-1]
    return Path(path) if path and path != ":memory:" else None


def open_store(url: str, new_store: bool = False) -> Store:
    """The store at ``url``, refused (``StoreUnusableError``) when it is empty or damaged.

    A 0-byte SQLite file is not a store (a failed copy, a full disk): it is refused rather than
    silently becoming an empty one. With ``new_store`` (``OMNIPLAN_NEW_STORE``) such a file, or a
    damaged database, is moved aside to ``<name>.unusable-<time>`` and a new, empty store is
    created in its place; nothing is deleted.
    """
    path = _sqlite_path(url)
    what = f"the database {path}" if path else "the database"
    fix = (
        "Restore it from a backup (sqlite3 .backup / .recover), or start with "
        "OMNIPLAN_NEW_STORE=true (omniplan serve --new-store) to move it aside and create a "
        "new, empty store."
    )
    if path is not None and path.is_file() and path.stat().st_size == 0:
        if not new_store:
            raise StoreUnusableError(
                f"{what} is an empty (0-byte) file, not an omniplan store. {fix}"
            )
        _move_aside(path)
    try:
        store = Store(url)
        problems = store.problems(deep=True)
    except SQLAlchemyError as exc:
        store, problems = None, [f"{type(exc.orig or exc).__name__}: {exc.orig or exc}"]
    if not problems:
        return store  # type: ignore[return-value]
    if store is not None:
        store.close()
    if not (new_store and path is not None):
        raise StoreUnusableError(f"{what} is damaged ({'; '.join(problems)}). {fix}")
    _move_aside(path)
    return Store(url)


def _move_aside(path: Path) -> None:
    stamp = datetime.now(UTC).strftime("%Y%m%dT%H%M%SZ")
    for suffix in ("", "-wal", "-shm"):
        part = Path(f"{path}{suffix}")
        if part.exists():
            part.rename(f"{part}.unusable-{stamp}")


class Store:
    """Transactional access to the service's records. Thread-safe (one session per call)."""

    def __init__(self, url: str) -> None:
        self.engine = make_engine(url)
        create_schema(self.engine)
        self._sessions = sessionmaker(self.engine, expire_on_commit=False)
        sqlite = self.engine.dialect.name == "sqlite"
        self._write_lock: contextlib.AbstractContextManager[Any] = (
            threading.Lock() if sqlite else contextlib.nullcontext()
        )
        self.checkpointer = WalCheckpointer(self.engine, self._write_lock) if sqlite else None

    @contextlib.contextmanager
    def _writing(self) -> Iterator[Session]:
        """A write transaction. SQLite lets one writer in at a time, and a writer that finds
        the database locked polls it, sleeping 1, 2, 5, 10, 15, 20, 25... ms between tries (its
        busy handler): two plans written at once took 41 ms instead of 11 (bench/hostile_load.py).
        This process's SQLite writers queue on a lock instead, each let in as the previous one
        commits; writers of other processes still meet the busy timeout. PostgreSQL writers do
        not lock each other out and take no lock here."""
        with self._write_lock, self._sessions.begin() as s:
            yield s
        if self.checkpointer is not None:
            self.checkpointer.committed()

    def close(self) -> None:
        """Stop the WAL checkpointer and close the connections."""
        if self.checkpointer is not None:
            self.checkpointer.stop()
        self.engine.dispose()

    def ping(self) -> bool:
        """Whether the database answers a trivial query."""
        with self._sessions() as s:
            return s.execute(select(1)).scalar_one() == 1

    def problems(self, deep: bool = False) -> list[str]:
        """What is wrong with the database, in the operator's terms (empty: nothing found).

        Checks that every table of the schema exists with its columns and answers a read of
        one row; ``deep`` adds SQLite's ``PRAGMA quick_check`` (reads every page: at start).
        """
        found: list[str] = []
        try:
            with self.engine.connect() as conn:
                if deep and conn.dialect.name == "sqlite":
                    verdicts = [r[0] for r in conn.execute(text("PRAGMA quick_check")).fetchall()]
                    if verdicts != ["ok"]:
                        found.append("SQLite quick_check: " + "; ".join(verdicts[:5]))
                tables = set(inspect(conn).get_table_names())
                for table in Base.metadata.sorted_tables:
                    if table.name not in tables:
                        found.append(f"table {table.name!r} is missing")
                        continue
                    cols = {c["name"] for c in inspect(conn).get_columns(table.name)}
                    missing = sorted({c.name for c in table.columns} - cols)
                    if missing:
                        found.append(f"table {table.name!r} lacks columns {missing}")
                        continue
                    conn.execute(select(*table.columns).limit(1)).all()
        except SQLAlchemyError as exc:
            found.append(
                f"the database cannot be read: {type(exc.orig or exc).__name__}: {exc.orig or exc}"
            )
        return found

    # maps -----------------------------------------------------------------------------------

    def add_map(
        self,
        name: str,
        content_hash: str,
        source_format: str,
        map_json: dict[str, Any],
        summary: dict[str, Any] | None = None,
    ) -> MapRow:
        row = MapRow(
            id=new_id(),
            name=name,
            content_hash=content_hash,
            source_format=source_format,
            map_json=map_json,
            summary=summary,
            created_at=_now(),
        )
        with self._writing() as s:
            s.add(row)
        return row

    def get_map(self, map_id: str, geometry: bool = True) -> MapRow | None:
        """The map ``map_id``. ``geometry=False`` reads neither its map JSON nor its summary
        (the returned row must not touch them): a repeated plan's look-up needs only the map's
        id and content hash, and decoding the example warehouse's JSON was ~0.6 ms of it."""
        options = () if geometry else _HEAVY_MAP_COLUMNS
        with self._sessions() as s:
            return s.get(MapRow, map_id, options=options)

    def find_map(self, content_hash: str) -> MapRow | None:
        """The oldest stored map with this content hash (an upload of the same content)."""
        with self._sessions() as s:
            stmt = (
                select(MapRow)
                .where(MapRow.content_hash == content_hash)
                .order_by(MapRow.created_at, MapRow.id)
                .limit(1)
            )
            return s.scalars(stmt).first()

    def list_maps(self, limit: int = 100, offset: int = 0) -> list[MapRow]:
        with self._sessions() as s:
            stmt = select(MapRow).order_by(MapRow.created_at, MapRow.id).limit(limit).offset(offset)
            return list(s.scalars(stmt))

    def count_maps(self) -> int:
        with self._sessions() as s:
            return s.execute(select(func.count()).select_from(MapRow)).scalar_one()

    def delete_map(self, map_id: str) -> bool:
        with self._writing() as s:
            row = s.get(MapRow, map_id)
            if row is None:
                return False
            s.delete(row)
        return True

    # prepared territory / graph -------------------------------------------------------------

    def add_vehicle(self, name: str, content_hash: str, profile_json: dict[str, Any]) -> VehicleRow:
        row = VehicleRow(
            id=new_id(),
            name=name,
            content_hash=content_hash,
            profile_json=profile_json,
            created_at=_now(),
        )
        with self._writing() as s:
            s.add(row)
        return row

    def get_vehicle(self, vehicle_id: str) -> VehicleRow | None:
        with self._sessions() as s:
            return s.get(VehicleRow, vehicle_id)

    def list_vehicles(self, limit: int = 100, offset: int = 0) -> list[VehicleRow]:
        with self._sessions() as s:
            stmt = (
                select(VehicleRow)
                .order_by(VehicleRow.created_at, VehicleRow.id)
                .limit(limit)
                .offset(offset)
            )
            return list(s.scalars(stmt))

    def get_prepared(self, key: str, geojson: GeoJSONColumns = True) -> PreparedRow | None:
        """The prepared record of ``key``. ``geojson``: which GeoJSON columns to read (``True``
        both, ``False`` neither, ``"territory"`` or ``"graph"`` that one); the returned row must
        not touch the others. Decoding them is most of a read (~25 ms of ~27 ms for the example
        warehouse; a 2 km hall's graph is 2 MB of JSON, 94% of a territory read): planning needs
        only the payload, a territory read only the territory."""
        options = [
            defer(column, raiseload=True)
            for name, column in (
                ("territory", PreparedRow.territory_geojson),
                ("graph", PreparedRow.graph_geojson),
            )
            if geojson is not True and geojson != name
        ]
        with self._sessions() as s:
            return s.get(PreparedRow, key, options=options)

    def prepared_token(self, key: str) -> str | None:
        """The cache token (``cache_token``) of the prepared record ``key``, or ``None`` when
        there is none; read without its payload and GeoJSON (a kept answer's key needs only the
        token: reading the example's 243 kB payload was ~0.9 ms of a repeated plan)."""
        stmt = select(PreparedRow.key, PreparedRow.qualification).where(PreparedRow.key == key)
        with self._sessions() as s:
            found = s.execute(stmt).first()
        return None if found is None else _token(found.key, found.qualification)

    def put_prepared(
        self,
        key: str,
        map_id: str,
        payload: bytes,
        territory_geojson: dict[str, Any],
        graph_geojson: dict[str, Any],
    ) -> None:
        """Insert the prepared record unless one with that key exists (first writer wins).

        Nothing is stored when the map is gone. Writers on other threads or processes may
        insert between the check and the insert; the key's or the map's constraint then
        refuses this row, which is the same outcome. The GeoJSON is serialised before the write
        lock is taken, as a plan's is (a 2 km hall's: the lock was held 255 ms, every other
        writer of the process waiting, bench/hostile_load.py).
        """
        territory_geojson, graph_geojson = _with_text(territory_geojson), _with_text(graph_geojson)
        try:
            with self._writing() as s:
                if s.get(PreparedRow, key) is not None:
                    return
                if s.get(MapRow, map_id) is None:
                    return
                s.add(
                    PreparedRow(
                        key=key,
                        map_id=map_id,
                        payload=payload,
                        territory_geojson=territory_geojson,
                        graph_geojson=graph_geojson,
                        created_at=_now(),
                    )
                )
        except IntegrityError:
            return

    def set_qualification(
        self,
        key: str,
        payload: bytes,
        qualification: dict[str, Any],
        graph_geojson: dict[str, Any] | None = None,
    ) -> bool:
        """Replace the prepared payload by its qualified version and record the figures (JSON
        made before the write lock, as in ``put_prepared``)."""
        qualification = _with_text(qualification)
        graph_geojson = None if graph_geojson is None else _with_text(graph_geojson)
        with self._writing() as s:
            row = s.get(PreparedRow, key)
            if row is None:
                return False
            row.payload = payload
            row.qualification = qualification
            if graph_geojson is not None:
                row.graph_geojson = graph_geojson
        return True

    # plans ----------------------------------------------------------------------------------

    def add_plan(
        self, map_id: str, request_json: dict[str, Any], result_json: dict[str, Any]
    ) -> PlanRow:
        """A new plan row. Its JSON is made before the write lock is taken: a long route's
        result is megabytes of it, and every writer of this process would wait for it.
        ``MapGoneError`` if the map was deleted meanwhile."""
        row = PlanRow(
            id=new_id(),
            map_id=map_id,
            status=str(result_json.get("status", "")),
            request_json=_with_text(request_json),
            result_json=_with_text(result_json),
            created_at=_now(),
        )
        try:
            with self._writing() as s:
                s.add(row)
        except IntegrityError:
            if self.get_map(map_id, geometry=False) is None:
                raise MapGoneError(map_id) from None  # deleted after the request read it
            raise
        return row

    def get_plan(self, plan_id: str) -> PlanRow | None:
        with self._sessions() as s:
            return s.get(PlanRow, plan_id)

    def _plan_filter(self, stmt: Any, map_id: str | None, status: str | None) -> Any:
        if map_id is not None:
            stmt = stmt.where(PlanRow.map_id == map_id)
        if status is not None:
            stmt = stmt.where(PlanRow.status == status)
        return stmt

    def list_plans(
        self,
        limit: int = 100,
        offset: int = 0,
        map_id: str | None = None,
        status: str | None = None,
    ) -> list[PlanRow]:
        """Plans oldest first, optionally of one map and/or one status."""
        with self._sessions() as s:
            stmt = self._plan_filter(select(PlanRow), map_id, status)
            stmt = stmt.order_by(PlanRow.created_at, PlanRow.id).limit(limit).offset(offset)
            return list(s.scalars(stmt))

    def count_plans(self, map_id: str | None = None, status: str | None = None) -> int:
        with self._sessions() as s:
            stmt = self._plan_filter(select(func.count()).select_from(PlanRow), map_id, status)
            return s.execute(stmt).scalar_one()

    # batches --------------------------------------------------------------------------------

    def add_batch(
        self,
        spec_json: dict[str, Any],
        items: Sequence[tuple[str, dict[str, Any]]],
        kind: str = "plans",
    ) -> BatchRow:
        """Create a batch and all its items (``(map_id, query_json)``, in order) atomically."""
        batch_id = new_id()
        row = BatchRow(
            id=batch_id,
            kind=kind,
            status="queued",
            spec_json=spec_json,
            total=len(items),
            created_at=_now(),
            updated_at=_now(),
        )
        with self._writing() as s:
            s.add(row)
            s.flush()
            s.add_all(
                BatchItemRow(batch_id=batch_id, seq=i, map_id=m, query_json=q, status="pending")
                for i, (m, q) in enumerate(items)
            )
        return row

    def get_batch(self, batch_id: str) -> BatchRow | None:
        with self._sessions() as s:
            return s.get(BatchRow, batch_id)

    def set_batch_status(
        self,
        batch_id: str,
        status: str,
        *,
        only_if: Sequence[str] | None = None,
        aggregates: dict[str, Any] | None = None,
        error: str | None = None,
    ) -> bool:
        """Move a batch to ``status`` (optionally only from the states ``only_if``)."""
        values: dict[str, Any] = {"status": status, "updated_at": _now()}
        if aggregates is not None:
            values["aggregates_json"] = aggregates
        if error is not None:
            values["error"] = error
        stmt = update(BatchRow).where(BatchRow.id == batch_id).values(**values)
        if only_if is not None:
            stmt = stmt.where(BatchRow.status.in_(list(only_if)))
        with self._writing() as s:
            return s.execute(stmt).rowcount > 0

    def active_batches(self) -> list[BatchRow]:
        """Batches not yet finished, oldest first (to resume on start)."""
        with self._sessions() as s:
            stmt = (
                select(BatchRow)
                .where(BatchRow.status.in_(BATCH_ACTIVE))
                .order_by(BatchRow.created_at, BatchRow.id)
            )
            return list(s.scalars(stmt))

    def pending_items(self, batch_id: str) -> list[BatchItemRow]:
        with self._sessions() as s:
            stmt = (
                select(BatchItemRow)
                .where(BatchItemRow.batch_id == batch_id, BatchItemRow.status == "pending")
                .order_by(BatchItemRow.seq)
            )
            return list(s.scalars(stmt))

    def record_item(self, item_id: int, status: str, result_json: dict[str, Any]) -> bool:
        """Store an item's result if it is still pending; False if it was already recorded."""
        stmt = (
            update(BatchItemRow)
            .where(BatchItemRow.id == item_id, BatchItemRow.status == "pending")
            .values(status=status, result_json=result_json, attempts=BatchItemRow.attempts + 1)
        )
        with self._writing() as s:
            return s.execute(stmt).rowcount > 0

    def batch_counts(self, batch_id: str) -> BatchCounts:
        with self._sessions() as s:
            rows = s.execute(
                select(BatchItemRow.status, func.count())
                .where(BatchItemRow.batch_id == batch_id)
                .group_by(BatchItemRow.status)
            ).all()
        by = {status: n for status, n in rows}
        pending = by.get("pending", 0)
        done = by.get("done", 0)
        failed = by.get("failed", 0)
        return BatchCounts(total=pending + done + failed, pending=pending, done=done, failed=failed)

    def batch_items(
        self,
        batch_id: str,
        offset: int = 0,
        limit: int | None = None,
        finished_only: bool = True,
        after_seq: int | None = None,
    ) -> list[BatchItemRow]:
        """Items in query order; ``after_seq`` (a keyset cursor) is stable while the batch
        runs, unlike ``offset``, because items finish out of order."""
        with self._sessions() as s:
            stmt = select(BatchItemRow).where(BatchItemRow.batch_id == batch_id)
            if finished_only:
                stmt = stmt.where(BatchItemRow.status != "pending")
            if after_seq is not None:
                stmt = stmt.where(BatchItemRow.seq > after_seq)
            stmt = stmt.order_by(BatchItemRow.seq).offset(offset)
            if limit is not None:
                stmt = stmt.limit(limit)
            return list(s.scalars(stmt))

    def iter_batch_items(
        self,
        batch_id: str,
        chunk: int = 500,
        offset: int = 0,
        limit: int | None = None,
        after_seq: int | None = None,
    ) -> Iterator[BatchItemRow]:
        """Finished items of a batch in order, read in chunks (for streaming): from the
        ``offset``-th (after ``after_seq`` when given), at most ``limit`` of them."""
        after = -1 if after_seq is None else after_seq
        left = limit
        while left is None or left > 0:
            size = chunk if left is None else min(chunk, left)
            rows = self.batch_items(batch_id, offset=offset, limit=size, after_seq=after)
            if not rows:
                return
            yield from rows
            offset, after = 0, rows[-1].seq  # only the first chunk skips; then a keyset cursor
            if left is not None:
                left -= len(rows)


def dumps(obj: Any) -> str:
    """Compact JSON used for NDJSON lines."""
    return json.dumps(obj, separators=(",", ":"), allow_nan=False)
