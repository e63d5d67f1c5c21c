"""Which databases the store runs on, how it connects, and how it migrates their schema.

    engine = connect("sqlite:///runs/swarm.db")    # or postgresql://USER:PASSWORD@HOST/DB
    migrate(engine)                                 # to the newest revision, in one transaction

``parse_database_url`` is the one check of a ``database_url`` setting; ``migrate`` applies the
Alembic revisions of ``services/control/migrations`` under a lock (``docs/control_plane.md``).
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import sqlalchemy as sa
from sqlalchemy.engine import URL, Connection, Engine, make_url

MIGRATIONS = Path(__file__).with_name("migrations")
# Taken (pg_advisory_xact_lock) by a control plane while it migrates a PostgreSQL database.
MIGRATION_LOCK = 0x5A52_4D01
SCHEMES = ("sqlite", "postgresql")
URL_FORMS = "sqlite:///PATH or postgresql://USER:PASSWORD@HOST[:PORT]/DATABASE"


class DatabaseError(RuntimeError):
    """The database cannot be used: unreachable, newer than this code, or a failed migration
    (``swarm serve`` prints it and exits non-zero)."""


def parse_database_url(url: str) -> URL:
    """The SQLAlchemy URL of a ``database_url`` setting: ``sqlite:///PATH`` (relative paths
    from the working directory) or ``postgresql://...`` (driven by psycopg 3)."""
    try:
        parsed = make_url(url)
    except sa.exc.ArgumentError:
        raise ValueError(f"database_url must be {URL_FORMS}, got {url!r}") from None
    backend, _, driver = parsed.drivername.partition("+")
    if backend not in SCHEMES:
        raise ValueError(
            f"database_url scheme {parsed.drivername!r} is not supported: use {URL_FORMS}"
        )
    if backend == "sqlite":
        if driver not in ("", "pysqlite") or not parsed.database or parsed.database == ":memory:":
            raise ValueError(f"database_url must be a sqlite:///PATH file URL, got {url!r}")
        return parsed.set(drivername="sqlite")
    if driver not in ("", "psycopg"):
        raise ValueError(f"database_url driver {driver!r} is not supported: use postgresql://")
    if not parsed.database:
        raise ValueError(f"database_url must name a database: postgresql://.../NAME, got {url!r}")
    return parsed.set(drivername="postgresql+psycopg")


def sqlite_path(url: str) -> Path | None:
    """The file of a ``sqlite:///path`` URL; None for a server database."""
    parsed = parse_database_url(url)
    return Path(str(parsed.database)) if parsed.drivername == "sqlite" else None


def connect(url: str) -> Engine:
    """An engine for ``url``; SQLite in WAL mode, with transactions SQLite really opens (so
    that schema changes roll back like rows)."""
    parsed = parse_database_url(url)
    if parsed.drivername != "sqlite":
        return sa.create_engine(
            parsed, pool_pre_ping=True, connect_args={"connect_timeout": 10}, future=True
        )
    path = Path(str(parsed.database))
    path.parent.mkdir(parents=True, exist_ok=True)
    engine = sa.create_engine(
        parsed, connect_args={"check_same_thread": False, "timeout": 30.0}, future=True
    )

    @sa.event.listens_for(engine, "connect")
    def _pragmas(dbapi: Any, _: Any) -> None:
        dbapi.isolation_level = None  # the driver's implicit BEGIN skips DDL: ours does not
        for pragma in ("journal_mode=WAL", "synchronous=NORMAL", "foreign_keys=ON"):
            dbapi.execute(f"PRAGMA {pragma}")

    @sa.event.listens_for(engine, "begin")
    def _begin(conn: Connection) -> None:
        conn.exec_driver_sql("BEGIN")

    return engine


def migrate(engine: Engine, scripts: Path = MIGRATIONS) -> tuple[str | None, str]:
    """Bring the database to the newest revision of ``scripts`` in one transaction; the
    revisions before and after.  Refuses a database whose revision this code does not know."""
    from alembic import command
    from alembic.config import Config
    from alembic.runtime.migration import MigrationContext
    from alembic.script import ScriptDirectory

    config = Config()
    config.set_main_option("script_location", str(scripts))
    directory = ScriptDirectory.from_config(config)
    head = directory.get_current_head()
    assert head is not None, f"no revisions in {scripts}"
    known = {r.revision for r in directory.walk_revisions()}
    with engine.begin() as conn:
        if conn.dialect.name == "postgresql":
            conn.execute(sa.text("SELECT pg_advisory_xact_lock(:key)"), {"key": MIGRATION_LOCK})
        current = MigrationContext.configure(conn).get_current_revision()
        if current is not None and current not in known:
            raise DatabaseError(
                f"the database's schema is at revision {current!r}, newer than this code "
                f"(which knows up to {head!r}): run a newer uav-swarm against it"
            )
        if current != head:
            config.attributes["connection"] = conn
            command.upgrade(config, "head")
    return current, head
