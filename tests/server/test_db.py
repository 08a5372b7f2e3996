"""Database: migrations on SQLite and PostgreSQL, the ORM matches the migrated schema, UTC timestamps,
SQLite's pragmas and BEGIN IMMEDIATE."""

from __future__ import annotations

import datetime as dt
import sqlite3

import pytest
from alembic.autogenerate import compare_metadata
from alembic.runtime.migration import MigrationContext
from sqlalchemy import inspect, text

from benchmark.server import db
from graspnet_planar.errors import ConfigError

TABLES = {"teams", "tokens", "submissions", "jobs", "results", "workers", "phase_state"}


def test_upgrade_downgrade_round_trip(db_url):
    assert db.current_revision(db_url) is None and db.is_empty(db_url)
    engine = db.make_engine(db_url)
    try:
        with pytest.raises(db.SchemaError, match=r"empty database .* code expects 0001: run `graspnet-planar server "
                                                 r"migrate --config x.toml`"):  # fmt: skip
            db.check_schema(engine, config_path="x.toml")
        db.upgrade(engine)
        assert db.current_revision(engine) == db.head_revision() == "0001"
        db.check_schema(engine)
        assert TABLES <= set(inspect(engine).get_table_names())
        db.downgrade(engine, "base")
        assert db.current_revision(engine) is None and db.is_empty(engine)
        assert not TABLES & set(inspect(engine).get_table_names())
        db.upgrade(engine)
        assert db.current_revision(engine) == "0001"
        # the ORM's metadata is exactly the migrated schema: autogenerate finds nothing to do
        with engine.connect() as conn:
            diff = compare_metadata(MigrationContext.configure(conn, opts={"compare_type": True}), db.Base.metadata)
        assert diff == []
    finally:
        engine.dispose()


def test_schema_at_another_revision_is_refused(db_url):
    engine = db.make_engine(db_url)
    try:
        db.upgrade(engine)
        with engine.begin() as conn:
            conn.execute(text("UPDATE alembic_version SET version_num = '0000'"))
        with pytest.raises(db.SchemaError, match="database at revision 0000, code expects 0001"):
            db.check_schema(engine)
    finally:
        engine.dispose()


def test_timestamps_are_aware_utc(db_url):
    db.upgrade(db_url)
    engine = db.make_engine(db_url)
    sessions = db.session_factory(engine)
    try:
        paris = dt.timezone(dt.timedelta(hours=1))
        with sessions() as s, s.begin():
            s.add(
                db.Team(name="t", is_admin=False, is_host=False, created_at=dt.datetime(2026, 1, 1, 13, tzinfo=paris))
            )
        with sessions() as s:
            team = s.query(db.Team).one()
            assert team.created_at == dt.datetime(2026, 1, 1, 12, tzinfo=dt.UTC) and team.created_at.tzinfo == dt.UTC
        with sessions() as s, pytest.raises(Exception, match="naive datetime"):
            s.add(db.Team(name="u", is_admin=False, is_host=False, created_at=dt.datetime(2026, 1, 1)))
            s.commit()
    finally:
        engine.dispose()


def test_sqlite_pragmas_and_begin_immediate(tmp_path):
    url = f"sqlite:///{tmp_path / 'b.db'}"
    db.upgrade(url)
    engine = db.make_engine(url)
    sessions = db.session_factory(engine)
    try:
        with engine.connect() as conn:
            assert conn.exec_driver_sql("PRAGMA journal_mode").scalar() == "wal"
            assert conn.exec_driver_sql("PRAGMA foreign_keys").scalar() == 1
            assert conn.exec_driver_sql("PRAGMA busy_timeout").scalar() == 30000
        other = sqlite3.connect(tmp_path / "b.db", timeout=0, isolation_level=None)
        try:
            with sessions() as s, db.write_transaction(s):
                # no statement yet, but the write lock is already held: another writer cannot begin
                with pytest.raises(sqlite3.OperationalError, match="database is locked"):
                    other.execute("BEGIN IMMEDIATE")
            other.execute("BEGIN IMMEDIATE")  # released at commit
            other.execute("ROLLBACK")
            with sessions() as s:
                s.scalar(text("SELECT 1"))  # an ordinary (deferred) read transaction takes no write lock
                other.execute("BEGIN IMMEDIATE")
                other.execute("ROLLBACK")
        finally:
            other.close()
        with sessions() as s, pytest.raises(Exception, match="FOREIGN KEY"):
            s.add(db.Token(team_id=999, sha256="0" * 64, prefix="gpp_x", created_at=db.utcnow()))
            s.commit()
    finally:
        engine.dispose()


def test_write_transaction_joins_an_explicit_one(db_url):
    db.upgrade(db_url)
    engine = db.make_engine(db_url)
    sessions = db.session_factory(engine)
    try:
        with sessions() as s:
            with s.begin():
                with db.write_transaction(s):
                    s.add(db.Team(name="a", is_admin=False, is_host=False, created_at=db.utcnow()))
                assert s.in_transaction()  # still the caller's transaction
            with pytest.raises(RuntimeError), s.begin():  # the caller's rollback undoes the joined work
                with db.write_transaction(s):
                    s.add(db.Team(name="b", is_admin=False, is_host=False, created_at=db.utcnow()))
                raise RuntimeError
            s.scalar(text("SELECT 1"))  # autobegun: committed by the next write_transaction
            with db.write_transaction(s):
                s.add(db.Team(name="c", is_admin=False, is_host=False, created_at=db.utcnow()))
            assert not s.in_transaction()
        with sessions() as s:
            assert sorted(t.name for t in s.query(db.Team)) == ["a", "c"]
    finally:
        engine.dispose()


def test_bad_urls(tmp_path):
    with pytest.raises(ConfigError, match="unsupported database URL"):
        db.make_engine("mysql://x/y")
    with pytest.raises(ConfigError, match="does not exist"):
        db.make_engine(f"sqlite:///{tmp_path / 'missing' / 'b.db'}")
