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
        max_queued_plans: computations (plans, map parsing, preparation) a process accepts at
            once, running or waiting for a worker; more → 503 with ``Retry-After``.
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
    max_page_size: int = Field(default=1000, ge=1)
    load_example: bool = False
    warm_up: bool = True
    vda5050_v3: bool = False

    @field_validator("api_key", "dask_address", "database_url", mode="before")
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
