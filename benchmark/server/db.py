"""Database: SQLAlchemy 2 models, engines for SQLite and PostgreSQL, and the Alembic migrations.

One schema serves both back ends. SQLite (the embedded default) runs in WAL mode with foreign keys
on and a busy timeout; write transactions that must not interleave (quota check + insert, job
claims) start with ``BEGIN IMMEDIATE`` through :func:`write_transaction`. On PostgreSQL
(``postgresql+psycopg://``) the same code takes row locks (``SELECT ... FOR UPDATE [SKIP LOCKED]``).
Every timestamp is timezone-aware UTC in Python (``UTCDateTime``).

The schema is created and changed only by the migrations in ``migrations/``
(:func:`upgrade`); :func:`check_schema` refuses a database at another revision.
"""

from __future__ import annotations

import contextlib
import datetime
import logging
from collections.abc import Iterator
from pathlib import Path
from typing import Any

from sqlalchemy import (
    JSON,
    BigInteger,
    Boolean,
    CheckConstraint,
    DateTime,
    Engine,
    ForeignKey,
    Index,
    Integer,
    MetaData,
    String,
    Text,
    UniqueConstraint,
    create_engine,
    event,
)
from sqlalchemy.engine import Connection
from sqlalchemy.orm import (
    DeclarativeBase,
    Mapped,
    Session,
    SessionTransactionOrigin,
    mapped_column,
    relationship,
    sessionmaker,
)
from sqlalchemy.types import TypeDecorator

from graspnet_planar.errors import ConfigError, GraspnetPlanarError

__all__ = [
    "JOB_STATUSES",
    "SUBMISSION_STATUSES",
    "Base",
    "Job",
    "PhaseState",
    "Result",
    "SchemaError",
    "Submission",
    "Team",
    "Token",
    "Worker",
    "check_schema",
    "current_revision",
    "downgrade",
    "end_autobegun",
    "head_revision",
    "is_empty",
    "make_engine",
    "session_factory",
    "upgrade",
    "utcnow",
    "write_transaction",
]

log = logging.getLogger(__name__)

SUBMISSION_STATUSES = ("queued", "running", "finished", "failed", "cancelled")
JOB_STATUSES = ("queued", "running", "done", "failed", "cancelled")
MIGRATIONS = Path(__file__).resolve().parent / "migrations"


class SchemaError(GraspnetPlanarError):
    """The database is not at the schema revision this code expects."""


def utcnow() -> datetime.datetime:
    """Now, timezone-aware UTC, to the microsecond."""
    return datetime.datetime.now(datetime.UTC)


class UTCDateTime(TypeDecorator[datetime.datetime]):
    """Aware UTC datetimes in, aware UTC datetimes out (SQLite stores them naive, in UTC).

    Naive datetimes are refused: a naive timestamp is a bug, not a guess to make.
    """

    impl = DateTime(timezone=True)
    cache_ok = True

    def process_bind_param(self, value: datetime.datetime | None, dialect: Any) -> datetime.datetime | None:
        if value is None:
            return None
        if value.tzinfo is None:
            raise ValueError(f"naive datetime {value!r}: the server stores timezone-aware UTC only")
        value = value.astimezone(datetime.UTC)
        return value.replace(tzinfo=None) if dialect.name == "sqlite" else value

    def process_result_value(self, value: datetime.datetime | None, dialect: Any) -> datetime.datetime | None:
        if value is None:
            return None
        return value.replace(tzinfo=datetime.UTC) if value.tzinfo is None else value.astimezone(datetime.UTC)


def _in(column: str, values: tuple[str, ...]) -> str:
    return f"{column} IN ({', '.join(repr(v) for v in values)})"


class Base(DeclarativeBase):
    metadata = MetaData(
        naming_convention={
            "ix": "ix_%(table_name)s_%(column_0_N_name)s",
            "uq": "uq_%(table_name)s_%(column_0_N_name)s",
            "ck": "ck_%(table_name)s_%(constraint_name)s",
            "fk": "fk_%(table_name)s_%(column_0_name)s_%(referred_table_name)s",
            "pk": "pk_%(table_name)s",
        }
    )


class Team(Base):
    """A participating team, or the host (``is_host``: excluded from rankings except baselines)."""

    __tablename__ = "teams"
    id: Mapped[int] = mapped_column(Integer, primary_key=True)
    name: Mapped[str] = mapped_column(String(64), unique=True)
    is_admin: Mapped[bool] = mapped_column(Boolean, default=False)
    is_host: Mapped[bool] = mapped_column(Boolean, default=False)
    created_at: Mapped[datetime.datetime] = mapped_column(UTCDateTime, default=utcnow)

    @property
    def privileged(self) -> bool:
        """Admin or host: sees every submission, blind scores and host logs."""
        return bool(self.is_admin or self.is_host)


class Token(Base):
    """An API token: only its SHA-256 is stored; ``prefix`` (its first characters) identifies it in listings."""

    __tablename__ = "tokens"
    id: Mapped[int] = mapped_column(Integer, primary_key=True)
    team_id: Mapped[int] = mapped_column(ForeignKey("teams.id", ondelete="CASCADE"), index=True)
    sha256: Mapped[str] = mapped_column(String(64), unique=True)
    prefix: Mapped[str] = mapped_column(String(16))
    created_at: Mapped[datetime.datetime] = mapped_column(UTCDateTime, default=utcnow)
    last_used_at: Mapped[datetime.datetime | None] = mapped_column(UTCDateTime)
    revoked_at: Mapped[datetime.datetime | None] = mapped_column(UTCDateTime)
    team: Mapped[Team] = relationship()


class Submission(Base):
    """One upload: an immutable artefact, its metadata, and the state of its latest scoring job."""

    __tablename__ = "submissions"
    __table_args__ = (
        CheckConstraint(_in("status", SUBMISSION_STATUSES), name="status"),
        Index(None, "team_id", "phase", "created_at"),
        Index(None, "phase", "camera", "status"),
    )
    id: Mapped[int] = mapped_column(Integer, primary_key=True)
    public_id: Mapped[str] = mapped_column(String(32), unique=True)
    team_id: Mapped[int] = mapped_column(ForeignKey("teams.id"))
    phase: Mapped[str] = mapped_column(String(64))
    camera: Mapped[str] = mapped_column(String(16))
    format: Mapped[str] = mapped_column(String(32))
    sha256: Mapped[str] = mapped_column(String(64), index=True)
    size_bytes: Mapped[int] = mapped_column(BigInteger)
    artefact: Mapped[str] = mapped_column(String(255))
    method: Mapped[str | None] = mapped_column(String(200))
    paper_url: Mapped[str | None] = mapped_column(String(500))
    code_url: Mapped[str | None] = mapped_column(String(500))
    extra_data: Mapped[bool] = mapped_column(Boolean, default=False)
    is_baseline: Mapped[bool] = mapped_column(Boolean, default=False)
    status: Mapped[str] = mapped_column(String(16), default="queued")
    public_error: Mapped[str | None] = mapped_column(Text)
    problems: Mapped[list[dict[str, Any]] | None] = mapped_column(JSON)
    created_at: Mapped[datetime.datetime] = mapped_column(UTCDateTime, default=utcnow)
    started_at: Mapped[datetime.datetime | None] = mapped_column(UTCDateTime)
    finished_at: Mapped[datetime.datetime | None] = mapped_column(UTCDateTime)
    team: Mapped[Team] = relationship()


class Job(Base):
    """One scoring of a submission at one evaluator version; claimed by a worker under a lease."""

    __tablename__ = "jobs"
    __table_args__ = (
        CheckConstraint(_in("status", JOB_STATUSES), name="status"),
        Index(None, "status", "evaluator_version", "priority", "id"),
    )
    id: Mapped[int] = mapped_column(Integer, primary_key=True)
    submission_id: Mapped[int] = mapped_column(ForeignKey("submissions.id"), index=True)
    evaluator_version: Mapped[str] = mapped_column(String(100))
    status: Mapped[str] = mapped_column(String(16), default="queued")
    attempts: Mapped[int] = mapped_column(Integer, default=0)
    max_attempts: Mapped[int] = mapped_column(Integer, default=3)
    priority: Mapped[int] = mapped_column(Integer, default=0)
    worker_id: Mapped[str | None] = mapped_column(String(200))
    lease: Mapped[str | None] = mapped_column(String(32))
    claimed_at: Mapped[datetime.datetime | None] = mapped_column(UTCDateTime)
    heartbeat_at: Mapped[datetime.datetime | None] = mapped_column(UTCDateTime)
    finished_at: Mapped[datetime.datetime | None] = mapped_column(UTCDateTime)
    public_error: Mapped[str | None] = mapped_column(Text)
    host_log: Mapped[str | None] = mapped_column(Text)
    created_at: Mapped[datetime.datetime] = mapped_column(UTCDateTime, default=utcnow)
    submission: Mapped[Submission] = relationship()


class Result(Base):
    """The scores of one submission at one evaluator version (written once: the key is unique)."""

    __tablename__ = "results"
    __table_args__ = (UniqueConstraint("submission_id", "evaluator_version"),)
    id: Mapped[int] = mapped_column(Integer, primary_key=True)
    submission_id: Mapped[int] = mapped_column(ForeignKey("submissions.id"))
    evaluator_version: Mapped[str] = mapped_column(String(100))
    metrics: Mapped[dict[str, float]] = mapped_column(JSON)
    report: Mapped[dict[str, Any]] = mapped_column(JSON)
    created_at: Mapped[datetime.datetime] = mapped_column(UTCDateTime, default=utcnow)


class Worker(Base):
    """A scoring worker as it last reported itself."""

    __tablename__ = "workers"
    id: Mapped[str] = mapped_column(String(200), primary_key=True)
    hostname: Mapped[str] = mapped_column(String(255))
    pid: Mapped[int] = mapped_column(Integer)
    evaluator_version: Mapped[str] = mapped_column(String(100))
    started_at: Mapped[datetime.datetime] = mapped_column(UTCDateTime, default=utcnow)
    heartbeat_at: Mapped[datetime.datetime] = mapped_column(UTCDateTime, default=utcnow)
    stopped_at: Mapped[datetime.datetime | None] = mapped_column(UTCDateTime)
    current_job_id: Mapped[int | None] = mapped_column(Integer)
    jobs_done: Mapped[int] = mapped_column(Integer, default=0)


class PhaseState(Base):
    """What the host changed about a phase at run time: revealed (blind scores shown), frozen (no uploads)."""

    __tablename__ = "phase_state"
    phase: Mapped[str] = mapped_column(String(64), primary_key=True)
    revealed_at: Mapped[datetime.datetime | None] = mapped_column(UTCDateTime)
    frozen: Mapped[bool] = mapped_column(Boolean, default=False)


# ----------------------------------------------------------------------------- engines
def make_engine(url: str, *, echo: bool = False) -> Engine:
    """An engine for an SQLite or PostgreSQL URL.

    SQLite: WAL journal, ``foreign_keys=ON``, 30 s busy timeout, and transactions begun by SQLAlchemy
    (the pysqlite driver's own implicit BEGIN is switched off), so :func:`write_transaction` can
    start them with ``BEGIN IMMEDIATE``. PostgreSQL: psycopg 3 (``postgresql+psycopg://``).

    Raises
    ------
    ConfigError
        Neither an SQLite nor a PostgreSQL URL, or an SQLite file in a missing folder.
    """
    if url.startswith("sqlite"):
        path = url.split(":///", 1)[1] if ":///" in url else ""
        if path and path != ":memory:" and not Path(path).parent.is_dir():
            raise ConfigError(f"database {url}: the folder {Path(path).parent} does not exist")
        engine = create_engine(url, echo=echo, connect_args={"check_same_thread": False, "timeout": 30})

        @event.listens_for(engine, "connect")
        def _connect(dbapi_connection: Any, _record: Any) -> None:
            dbapi_connection.isolation_level = None  # SQLAlchemy emits BEGIN itself (below)
            cursor = dbapi_connection.cursor()
            for pragma in ("journal_mode=WAL", "foreign_keys=ON", "busy_timeout=30000", "synchronous=NORMAL"):
                cursor.execute(f"PRAGMA {pragma}")
            cursor.close()

        @event.listens_for(engine, "begin")
        def _begin(conn: Connection) -> None:
            immediate = conn.get_execution_options().get("sqlite_immediate", False)
            conn.exec_driver_sql("BEGIN IMMEDIATE" if immediate else "BEGIN")

        return engine
    if url.startswith("postgresql"):
        if url.startswith(("postgresql://", "postgresql+psycopg2://")):
            url = "postgresql+psycopg://" + url.split("://", 1)[1]
        return create_engine(url, echo=echo, pool_pre_ping=True)
    raise ConfigError(f"unsupported database URL {url!r}: use sqlite:///FILE or postgresql+psycopg://...")


def session_factory(engine: Engine) -> sessionmaker[Session]:
    """Sessions on ``engine``; objects stay readable after commit (``expire_on_commit=False``)."""
    return sessionmaker(engine, expire_on_commit=False)


def end_autobegun(session: Session) -> None:
    """Commit the transaction SQLAlchemy began implicitly on ``session``, if any (an explicit one is left alone)."""
    trans = session.get_transaction()
    if trans is not None and trans.origin is SessionTransactionOrigin.AUTOBEGIN:
        session.commit()


@contextlib.contextmanager
def write_transaction(session: Session) -> Iterator[Session]:
    """A write transaction that serialises with other writers.

    SQLite: ``BEGIN IMMEDIATE`` (the database's write lock is taken before the first read, so a
    check-then-insert cannot interleave with another writer). PostgreSQL: an ordinary transaction;
    the caller takes row locks (``with_for_update``).

    A transaction SQLAlchemy began implicitly (autobegin) is committed first, then a new one is
    begun and committed on success (rolled back on error). Inside a transaction the caller began
    explicitly (``with session.begin():``) the work joins it and the caller's block commits; on
    SQLite it still starts with ``BEGIN IMMEDIATE`` if the caller has not run SQL yet.
    """
    end_autobegun(session)
    sqlite = session.get_bind().dialect.name == "sqlite"
    trans = session.get_transaction()
    if trans is None:
        with session.begin():
            if sqlite:
                session.connection(execution_options={"sqlite_immediate": True})
            yield session
        return
    if sqlite and session.get_bind() not in getattr(trans, "_connections", {}):
        session.connection(execution_options={"sqlite_immediate": True})
    yield session
    session.flush()  # ids assigned, constraint errors raised here, as a commit would


# ----------------------------------------------------------------------------- migrations
def _alembic_config(url: str) -> Any:
    from alembic.config import Config

    cfg = Config()
    cfg.set_main_option("script_location", str(MIGRATIONS))
    cfg.set_main_option("sqlalchemy.url", url.replace("%", "%%"))
    return cfg


def _with_connection(url_or_engine: str | Engine, fn: Any) -> Any:
    engine = make_engine(url_or_engine) if isinstance(url_or_engine, str) else url_or_engine
    try:
        with engine.begin() as conn:
            return fn(conn)
    finally:
        if isinstance(url_or_engine, str):
            engine.dispose()


def upgrade(url_or_engine: str | Engine, revision: str = "head") -> None:
    """Migrate the database to ``revision`` (default: the newest)."""
    from alembic import command

    def run(conn: Connection) -> None:
        cfg = _alembic_config(str(conn.engine.url.render_as_string(hide_password=False)))
        cfg.attributes["connection"] = conn
        command.upgrade(cfg, revision)

    _with_connection(url_or_engine, run)
    log.info("database migrated to %s", revision)


def downgrade(url_or_engine: str | Engine, revision: str) -> None:
    """Migrate the database down to ``revision`` (``"base"``: drop every table)."""
    from alembic import command

    def run(conn: Connection) -> None:
        cfg = _alembic_config(str(conn.engine.url.render_as_string(hide_password=False)))
        cfg.attributes["connection"] = conn
        command.downgrade(cfg, revision)

    _with_connection(url_or_engine, run)


def head_revision() -> str:
    """The newest migration's revision id (what this code expects)."""
    from alembic.script import ScriptDirectory

    head = ScriptDirectory.from_config(_alembic_config("sqlite://")).get_current_head()
    assert head is not None  # the package ships its migrations
    return head


def current_revision(url_or_engine: str | Engine) -> str | None:
    """The database's revision, or None for an empty database."""
    from alembic.runtime.migration import MigrationContext

    return _with_connection(url_or_engine, lambda conn: MigrationContext.configure(conn).get_current_revision())


def is_empty(url_or_engine: str | Engine) -> bool:
    """No tables of the server (a fresh database; an empty ``alembic_version`` table does not count)."""
    from sqlalchemy import inspect

    return _with_connection(
        url_or_engine, lambda conn: not set(inspect(conn).get_table_names()) & set(Base.metadata.tables)
    )


def check_schema(engine: Engine, *, config_path: str | Path | None = None) -> None:
    """Refuse a database that is not at :func:`head_revision`.

    Raises
    ------
    SchemaError
        "database at revision X, code expects Y: run `graspnet-planar server migrate --config ...`".
    """
    current, head = current_revision(engine), head_revision()
    if current != head:
        where = "an empty database (no schema)" if current is None else f"database at revision {current}"
        raise SchemaError(f"{where}, code expects {head}: run `graspnet-planar server migrate --config "
                          f"{config_path or 'BENCHMARK.toml'}`")  # fmt: skip
