"""The control plane's persistence: runs, their metric history and evaluations, in SQLite or
PostgreSQL through SQLAlchemy, on a schema that Alembic migrations keep current.

    store = Store("sqlite:///runs/swarm.db")               # a real file, WAL mode (the default)
    store = Store("postgresql://swarm:pw@db:5432/swarm")   # a shared server (psycopg 3)
    store.insert_run(RunRecord(id=..., name=..., state="pending", config=..., out_dir=...,
                               created_at=time.time()))
    store.append_items(run_id, items); store.items(run_id, after=0)
    store.run(run_id).state                                 # rows come back as typed records

Tables (``TABLES``; their history is ``services/control/migrations/versions``):

* ``runs``: one row per submitted run: its config (the RunConfig JSON), state and reason
  (with ``detail``, the traceback of a run that failed with an exception), progress (the
  latest status the run's host reported), timestamps, the host's feed cursor (the last host
  item stored, so a reattached host resends nothing twice) and the host's generation (how
  many hosts the run has had: a resume after the control plane restarts starts a new one).
* ``items``: the run's metric history, one row per item in arrival order (``seq`` numbers
  them per run; Server-Sent Event ids are these numbers): episodes, throughput rows, logs.
* ``evaluations`` and ``crossplays``: requests (head-to-head evaluations, cross-play tables)
  and their results, in tables of the same shape (``JOBS``).

Opening a database applies the migrations it lacks, all in one transaction under a lock (a
PostgreSQL advisory lock, so two control planes starting together migrate once): a database
written before migrations existed is completed in place, a revision that fails leaves the
database as it was, and a database newer than this code is refused (``DatabaseError``), as
is one that cannot be reached.  Every write is one transaction, so a crash never leaves a run
half-updated; SQLite's WAL and PostgreSQL's MVCC let the HTTP handlers read while the poller
writes.
"""

from __future__ import annotations

import json
import logging
import threading
from collections.abc import Iterable, Sequence
from dataclasses import asdict, dataclass, field
from dataclasses import fields as columns_of
from pathlib import Path
from typing import Any

import sqlalchemy as sa
from sqlalchemy.engine import URL, Connection, Engine, make_url

logger = logging.getLogger(__name__)

MIGRATIONS = Path(__file__).with_name("migrations")
# Taken (pg_advisory_xact_lock) by a control plane while it migrates a PostgreSQL database.
MIGRATION_LOCK = 0x5A52_4D01
SCHEMES = ("sqlite", "postgresql")
URL_FORMS = "sqlite:///PATH or postgresql://USER:PASSWORD@HOST[:PORT]/DATABASE"

metadata = sa.MetaData()
runs_table = sa.Table(
    "runs",
    metadata,
    sa.Column("id", sa.Text, primary_key=True),
    sa.Column("submission_id", sa.Text, unique=True),
    sa.Column("name", sa.Text, nullable=False),
    sa.Column("state", sa.Text, nullable=False),
    sa.Column("reason", sa.Text),
    sa.Column("detail", sa.Text),
    sa.Column("config", sa.Text, nullable=False),
    sa.Column("out_dir", sa.Text, nullable=False),
    sa.Column("progress", sa.Text, nullable=False, server_default="{}"),
    sa.Column("created_at", sa.Double, nullable=False),
    sa.Column("started_at", sa.Double),
    sa.Column("ended_at", sa.Double),
    sa.Column("host_cursor", sa.BigInteger, nullable=False, server_default="0"),
    sa.Column("generation", sa.Integer, nullable=False, server_default="0"),
)
items_table = sa.Table(
    "items",
    metadata,
    sa.Column("run_id", sa.Text, sa.ForeignKey("runs.id"), primary_key=True),
    sa.Column("seq", sa.BigInteger, primary_key=True),
    sa.Column("kind", sa.Text, nullable=False),
    sa.Column("episode", sa.BigInteger),
    sa.Column("data", sa.Text, nullable=False),
)


def _job_table(name: str) -> sa.Table:
    return sa.Table(
        name,
        metadata,
        sa.Column("id", sa.Text, primary_key=True),
        sa.Column("state", sa.Text, nullable=False),
        sa.Column("reason", sa.Text),
        sa.Column("request", sa.Text, nullable=False),
        sa.Column("result", sa.Text),
        sa.Column("created_at", sa.Double, nullable=False),
        sa.Column("ended_at", sa.Double),
    )


JOBS = ("evaluations", "crossplays")
TABLES = {"runs": runs_table, "items": items_table, **{t: _job_table(t) for t in JOBS}}


class DatabaseError(RuntimeError):
    """The database cannot be used: unreachable, newer than this code, or a failed migration
    (``swarm serve`` prints it and exits non-zero)."""


@dataclass(frozen=True)
class RunRecord:
    """A row of ``runs``: a submitted run, its state, its latest progress and its host's
    bookkeeping (``config`` and ``progress`` are the JSON objects stored)."""

    id: str
    name: str
    state: str
    config: dict[str, Any]
    out_dir: str
    created_at: float
    submission_id: str | None = None
    reason: str | None = None
    detail: str | None = None  # the traceback of a run that failed with an exception
    progress: dict[str, Any] = field(default_factory=dict)
    started_at: float | None = None
    ended_at: float | None = None
    host_cursor: int = 0  # the last host item stored
    generation: int = 0  # how many hosts the run has had

    def as_dict(self) -> dict[str, Any]:
        """The record's columns by name."""
        return asdict(self)


@dataclass(frozen=True)
class JobRecord:
    """A row of ``evaluations`` or ``crossplays``: a request, its state and its result."""

    id: str
    state: str
    request: dict[str, Any]
    created_at: float
    reason: str | None = None
    result: dict[str, Any] | None = None
    ended_at: float | None = None

    def as_dict(self) -> dict[str, Any]:
        """The record's columns by name."""
        return asdict(self)


RUN_COLUMNS = tuple(f.name for f in columns_of(RunRecord))
EVAL_COLUMNS = tuple(f.name for f in columns_of(JobRecord))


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


class Store:
    """The control plane's database: runs, their items, evaluations and cross-plays."""

    def __init__(self, url: str) -> None:
        self.url = parse_database_url(url)
        self.path = sqlite_path(url)
        self.engine = connect(url)
        shown = self.url.render_as_string(hide_password=True)
        try:
            before, after = migrate(self.engine)
        except DatabaseError:
            self.engine.dispose()
            raise
        except sa.exc.OperationalError as exc:
            self.engine.dispose()
            raise DatabaseError(f"cannot use the database {shown}: {exc.orig}") from exc
        except Exception as exc:
            self.engine.dispose()
            raise DatabaseError(
                f"migrating the database {shown} failed, so it was left as it was: {exc}"
            ) from exc
        if before != after:
            logger.info("database %s: schema revision %s -> %s", shown, before, after)
        # One writer at a time in this process (SQLite allows one; for PostgreSQL it keeps
        # a run's items in the order they were numbered).
        self._writes = threading.Lock()

    @property
    def mode(self) -> str:
        """How the database is kept: SQLite's journal mode (``wal``), or ``postgresql``."""
        if self.engine.dialect.name != "sqlite":
            return self.engine.dialect.name
        with self.engine.connect() as conn:
            return str(conn.exec_driver_sql("PRAGMA journal_mode").scalar())

    @property
    def journal_mode(self) -> str:
        """SQLite's journal mode (``wal`` for a file database)."""
        return self.mode

    def close(self) -> None:
        """Close the database's connections."""
        self.engine.dispose()

    # -- runs ------------------------------------------------------------------------------
    def insert_run(self, record: RunRecord) -> None:
        """Store a new run's row."""
        self._insert(runs_table, record.as_dict(), RUN_COLUMNS)

    def update_run(self, run_id: str, **fields: Any) -> None:
        """Change some columns of a run's row (unknown columns refused)."""
        self._update(runs_table, RUN_COLUMNS, run_id, fields)

    def run(self, run_id: str) -> RunRecord | None:
        """A run's row, or None."""
        row = self._one(sa.select(runs_table).where(runs_table.c.id == run_id))
        return _run_row(row) if row is not None else None

    def run_by_submission(self, submission_id: str) -> RunRecord | None:
        """The run made for a client's submission id, or None."""
        query = sa.select(runs_table).where(runs_table.c.submission_id == submission_id)
        row = self._one(query)
        return _run_row(row) if row is not None else None

    def runs(
        self, *, states: Sequence[str] | None = None, limit: int = 1000, offset: int = 0
    ) -> tuple[list[RunRecord], int]:
        """A page of runs, newest first, and how many match in all."""
        rows, count = self._page(runs_table, states, limit, offset)
        return [_run_row(r) for r in rows], count

    # -- items (metric history) ------------------------------------------------------------
    def append_items(
        self,
        run_id: str,
        items: Iterable[tuple[int, str, int | None, str]],
        **run_fields: Any,
    ) -> None:
        """Store ``(seq, kind, episode, data_json)`` items and update the run, atomically."""
        rows = [
            {"run_id": run_id, "seq": seq, "kind": kind, "episode": episode, "data": data}
            for seq, kind, episode, data in items
        ]
        _known(RUN_COLUMNS, run_fields, "runs")
        with self._writes, self.engine.begin() as conn:
            if rows:
                conn.execute(sa.insert(items_table), rows)
            if run_fields:
                conn.execute(
                    sa.update(runs_table)
                    .where(runs_table.c.id == run_id)
                    .values({k: _sql(v) for k, v in run_fields.items()})
                )

    def items(self, run_id: str, after: int = 0) -> list[tuple[int, str, int | None, str]]:
        """A run's stored items after ``after``: (seq, kind, episode, JSON data)."""
        t = items_table.c
        query = (
            sa.select(t.seq, t.kind, t.episode, t.data)
            .where(t.run_id == run_id, t.seq > after)
            .order_by(t.seq)
        )
        with self.engine.connect() as conn:
            rows = conn.execute(query).all()
        return [(int(r[0]), str(r[1]), r[2], str(r[3])) for r in rows]

    def drop_episodes_after(self, run_id: str, episode: int) -> int:
        """Forget episodes past ``episode`` (a resume from a checkpoint replays them)."""
        t = items_table.c
        query = sa.delete(items_table).where(
            t.run_id == run_id, t.kind == "episode", t.episode > episode
        )
        with self._writes, self.engine.begin() as conn:
            return int(conn.execute(query).rowcount)

    def last_seq(self, run_id: str) -> int:
        """The number of a run's newest stored item (0 when none)."""
        t = items_table.c
        with self.engine.connect() as conn:
            last = conn.execute(sa.select(sa.func.max(t.seq)).where(t.run_id == run_id)).scalar()
        return int(last or 0)

    # -- evaluations and cross-play tables ----------------------------------------------------
    def insert_job(self, table: str, record: JobRecord) -> None:
        """Store a new evaluation or cross-play job's row in ``table``."""
        self._insert(_job(table), record.as_dict(), EVAL_COLUMNS)

    def update_job(self, table: str, job_id: str, **fields: Any) -> None:
        """Change some columns of a job's row (unknown columns refused)."""
        self._update(_job(table), EVAL_COLUMNS, job_id, fields)

    def job(self, table: str, job_id: str) -> JobRecord | None:
        """A job's row in ``table``, or None."""
        jobs = _job(table)
        row = self._one(sa.select(jobs).where(jobs.c.id == job_id))
        return _eval_row(row) if row is not None else None

    def jobs(
        self,
        table: str,
        *,
        limit: int = 1000,
        offset: int = 0,
        states: Sequence[str] | None = None,
    ) -> tuple[list[JobRecord], int]:
        """One page of a job table, newest first, with the total count."""
        rows, count = self._page(_job(table), states, limit, offset)
        return [_eval_row(r) for r in rows], count

    # -- what every table shares --------------------------------------------------------------
    def _one(self, query: sa.Select[Any]) -> sa.RowMapping | None:
        with self.engine.connect() as conn:
            return conn.execute(query).mappings().first()

    def _insert(self, table: sa.Table, row: dict[str, Any], columns: tuple[str, ...]) -> None:
        with self._writes, self.engine.begin() as conn:
            conn.execute(sa.insert(table).values({c: _sql(row[c]) for c in columns}))

    def _update(
        self, table: sa.Table, columns: tuple[str, ...], row_id: str, fields: dict[str, Any]
    ) -> None:
        _known(columns, fields, table.name)
        query = (
            sa.update(table)
            .where(table.c.id == row_id)
            .values({k: _sql(v) for k, v in fields.items()})
        )
        with self._writes, self.engine.begin() as conn:
            conn.execute(query)

    def _page(
        self, table: sa.Table, states: Sequence[str] | None, limit: int, offset: int
    ) -> tuple[list[sa.RowMapping], int]:
        """Rows newest first (optionally only some states), and how many match in all."""
        where = [table.c.state.in_(list(states))] if states else []
        rows_query = (
            sa.select(table)
            .where(*where)
            .order_by(table.c.created_at.desc(), table.c.id)
            .limit(limit)
            .offset(offset)
        )
        with self.engine.connect() as conn:
            count = conn.execute(sa.select(sa.func.count()).select_from(table).where(*where))
            total = int(count.scalar() or 0)
            rows = list(conn.execute(rows_query).mappings().all()) if limit else []
        return rows, total


def _job(table: str) -> sa.Table:
    if table not in JOBS:
        raise KeyError(f"no job table {table!r}; tables: {JOBS}")
    return TABLES[table]


def _known(columns: tuple[str, ...], fields: dict[str, Any], table: str) -> None:
    unknown = set(fields) - set(columns)
    if unknown:
        raise KeyError(f"not {table} columns: {sorted(unknown)}")


def _sql(value: Any) -> Any:
    return json.dumps(value) if isinstance(value, (dict, list)) else value


def _run_row(row: sa.RowMapping) -> RunRecord:
    out = {c: row[c] for c in RUN_COLUMNS}
    out["config"] = json.loads(out["config"])
    out["progress"] = json.loads(out["progress"] or "{}")
    return RunRecord(**out)


def _eval_row(row: sa.RowMapping) -> JobRecord:
    out = {c: row[c] for c in EVAL_COLUMNS}
    out["request"] = json.loads(out["request"])
    out["result"] = json.loads(out["result"]) if out["result"] else None
    return JobRecord(**out)
