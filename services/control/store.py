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
* ``users``: accounts (name, role, the hash of their API token, when revoked), for a server
  with accounts enabled (``services.control.accounts``); a run's ``owner`` names one.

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
from typing import Any

import sqlalchemy as sa

from services.control.database import (
    DatabaseError,
    connect,
    migrate,
    parse_database_url,
)
from services.control.tables import (
    EVAL_COLUMNS,
    JOBS,
    RUN_COLUMNS,
    TABLES,
    USER_COLUMNS,
    JobRecord,
    RunRecord,
    UserRecord,
    items_table,
    runs_table,
    users_table,
)

__all__ = ["JOBS", "DatabaseError", "JobRecord", "RunRecord", "Store", "UserRecord"]

logger = logging.getLogger(__name__)


class Store:
    """The control plane's database: runs, their items, evaluations and cross-plays."""

    def __init__(self, url: str) -> None:
        self.url = parse_database_url(url)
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

    # -- accounts ---------------------------------------------------------------------------
    def insert_user(self, record: UserRecord) -> None:
        """Store a new account (its name must be new)."""
        self._insert(users_table, record.as_dict(), USER_COLUMNS)

    def update_user(self, user_id: str, **fields: Any) -> None:
        """Change some columns of an account (unknown columns refused)."""
        self._update(users_table, USER_COLUMNS, user_id, fields)

    def delete_user(self, user_id: str) -> None:
        """Remove an account (its runs keep their owner's name)."""
        with self._writes, self.engine.begin() as conn:
            conn.execute(sa.delete(users_table).where(users_table.c.id == user_id))

    def user(self, user_id: str) -> UserRecord | None:
        """An account by id, or None."""
        row = self._one(sa.select(users_table).where(users_table.c.id == user_id))
        return UserRecord(**row) if row is not None else None

    def user_named(self, name: str) -> UserRecord | None:
        """An account by name, or None."""
        row = self._one(sa.select(users_table).where(users_table.c.name == name))
        return UserRecord(**row) if row is not None else None

    def users(self) -> list[UserRecord]:
        """Every account, by name."""
        with self.engine.connect() as conn:
            rows = conn.execute(sa.select(users_table).order_by(users_table.c.name)).mappings()
            return [UserRecord(**r) for r in rows]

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
