"""Service settings, read from the environment (prefix ``OMNIPLAN_``) by pydantic-settings.

The data directory holds the SQLite database (``omniplan.sqlite3``) unless
``OMNIPLAN_DATABASE_URL`` points elsewhere (e.g. ``postgresql+psycopg://user:pw@host/db``). Every
limit here is enforced by the service and surfaces as a 4xx problem+json when exceeded.
"""

from __future__ import annotations

from pathlib import Path

from pydantic import Field, SecretStr, field_validator
from pydantic_settings import BaseSettings, SettingsConfigDict


def default_data_dir() -> Path:
    """``$XDG_DATA_HOME/omniplan`` (``~/.local/share/omniplan`` when unset)."""
    import os

    base = os.environ.get("XDG_DATA_HOME") or str(Path.home() / ".local" / "share")
    return Path(base) / "omniplan"


class Settings(BaseSettings):
    """Configuration of one service process.

    Attributes:
        data_dir: directory for the SQLite database and nothing else; created on start.
        database_url: SQLAlchemy URL; ``None`` means SQLite in ``data_dir``.
        max_body_bytes: largest accepted request body (bytes); larger → 413.
        plan_deadline_s: compute deadline of one plan request (s); exceeded → 504.
        api_key: when set, mutating endpoints need ``Authorization: Bearer <key>`` or
            ``X-API-Key: <key>``; reads too unless ``read_open``.
        read_open: with an API key set, whether GET endpoints stay open.
        workers: processes in the local pool that runs plans and batch items (0: threads of
            this process, for tests and debugging only).
        dask_address: scheduler address of an existing Dask cluster for batch items
            (``tcp://host:8786``); ``None`` runs batches on the local pool.
        max_batch_queries: largest number of queries one batch may expand to.
        max_queued_plans: computations (plans, map parsing, plots) a process accepts at once,
            running or waiting for a worker (a running one counts until it ends, also after its
            request got a 504); more → 503 with ``Retry-After``.
        prepare_workers: processes of the separate pool that prepares maps (territory +
            skeleton), at a lower CPU priority than the plan workers.
        prepare_budget_s: wall time one map preparation may take (s); past it the worker is
            killed and the map answers 422 ``preparation-budget`` (remembered for 10 min).
        max_queued_preparations: preparations running or waiting; more → 503.
        client_max_share: largest share of the plan workers, of the preparation workers and of
            each queue one client may hold (at least one of each); its other requests wait,
            and past its share of a queue it gets 503.
        stored_answers_mb: JSON size (MB) of the plan results the service process keeps to
            answer repeated queries without a worker (``api.answers``); 0 turns that off.
        keep_alive_s: how long ``omniplan serve`` keeps an idle connection open (s); longer
            than clients keep theirs (httpx and most pools: 5 s), so that the server never
            closes a connection as a client sends its next request on it.
        client_header: a request header naming the client (set by a trusted reverse proxy,
            e.g. ``X-Forwarded-For``); unset, a client is its peer IP address.
        key_for_preparing_reads: with an API key set and reads open, a GET that would start a
            map preparation needs the key all the same (reads of prepared maps stay open).
        new_store: when the database is an empty file or damaged, move it aside and create a
            new, empty store instead of refusing to start.
        max_page_size: largest page of batch results.
        load_example: store the bundled example warehouse when the database holds no map.
        warm_up: on start, have every worker process plan a tiny query, so the first real
            request does not pay for importing the planner and loading its compiled kernels.
        vda5050_v3: offer VDA 5050 3.0 orders (``?version=3.0``); off until fleet managers speak it.
    """

    model_config = SettingsConfigDict(env_prefix="OMNIPLAN_", extra="ignore")

    data_dir: Path = Field(default_factory=default_data_dir)
    database_url: str | None = None
    max_body_bytes: int = Field(default=16 * 1024 * 1024, gt=0)
    plan_deadline_s: float = Field(default=30.0, gt=0)
    api_key: SecretStr | None = None
    read_open: bool = True
    workers: int = Field(default=2, ge=0, le=256)
    dask_address: str | None = None
    max_batch_queries: int = Field(default=10_000, ge=1)
    max_queued_plans: int = Field(default=64, ge=1)
    prepare_workers: int = Field(default=1, ge=1, le=64)
    prepare_budget_s: float = Field(default=300.0, gt=0)
    max_queued_preparations: int = Field(default=8, ge=1)
    client_max_share: float = Field(default=0.5, gt=0, le=1)
    client_header: str | None = None
    stored_answers_mb: float = Field(default=32.0, ge=0)
    keep_alive_s: int = Field(default=75, gt=0)
    key_for_preparing_reads: bool = True
    new_store: bool = False
    max_page_size: int = Field(default=1000, ge=1)
    load_example: bool = False
    warm_up: bool = True
    vda5050_v3: bool = False

    @field_validator("api_key", "dask_address", "database_url", "client_header", mode="before")
    @classmethod
    def _empty_is_none(cls, value: object) -> object:
        # An exported-but-empty variable (OMNIPLAN_API_KEY=) means "not configured".
        return None if isinstance(value, str) and not value.strip() else value

    @property
    def resolved_database_url(self) -> str:
        """The SQLAlchemy URL actually used."""
        if self.database_url:
            return self.database_url
        return f"sqlite:///{(self.data_dir / 'omniplan.sqlite3').as_posix()}"
