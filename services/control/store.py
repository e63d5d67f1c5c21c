"""The control plane's persistence: runs, their metric history and evaluations in SQLite.

    store = Store("sqlite:///runs/swarm.db")      # a real file, WAL mode
    store.insert_run(RunRecord(id=..., name=..., state="pending", config=..., out_dir=...,
                               created_at=time.time()))
    store.append_items(run_id, items); store.items(run_id, after=0)
    store.run(run_id).state                        # rows come back as typed records

Tables (``SCHEMA``):

* ``runs``: one row per submitted run: its config (the RunConfig JSON), state and reason
  (with ``detail``, the traceback of a run that failed with an exception), progress (the
  latest status the run's host reported), timestamps, the host's feed cursor (the last host
  item stored, so a reattached host resends nothing twice) and the host's generation (how
  many hosts the run has had: a resume after the control plane restarts starts a new one).
* ``items``: the run's metric history, one row per item in arrival order (``seq`` numbers
  them per run; Server-Sent Event ids are these numbers): episodes, throughput rows, logs.
* ``evaluations`` and ``crossplays``: requests (head-to-head evaluations, cross-play tables)
  and their results, in tables of the same shape (``JOBS``).

A database written before a column existed gains it when it is opened (``MIGRATIONS``: only
columns are ever added, so no stored run is lost).  Every write is one transaction, so a
crash never leaves a run half-updated; WAL lets the HTTP handlers read while the poller
writes.  Only ``sqlite:///`` URLs are understood.
"""

from __future__ import annotations

import json
import logging
import sqlite3
import threading
from collections.abc import Iterable, Sequence
from dataclasses import asdict, dataclass, field
from dataclasses import fields as columns_of
from pathlib import Path
from typing import Any

logger = logging.getLogger(__name__)

SCHEMA = """
CREATE TABLE IF NOT EXISTS runs (
    id TEXT PRIMARY KEY,
    submission_id TEXT UNIQUE,
    name TEXT NOT NULL,
    state TEXT NOT NULL,
    reason TEXT,
    detail TEXT,
    config TEXT NOT NULL,
    out_dir TEXT NOT NULL,
    progress TEXT NOT NULL DEFAULT '{}',
    created_at REAL NOT NULL,
    started_at REAL,
    ended_at REAL,
    host_cursor INTEGER NOT NULL DEFAULT 0,
    generation INTEGER NOT NULL DEFAULT 0
);
CREATE INDEX IF NOT EXISTS runs_by_state ON runs (state, created_at);
CREATE TABLE IF NOT EXISTS items (
    run_id TEXT NOT NULL REFERENCES runs (id),
    seq INTEGER NOT NULL,
    kind TEXT NOT NULL,
    episode INTEGER,
    data TEXT NOT NULL,
    PRIMARY KEY (run_id, seq)
);
"""

# Evaluations and cross-play tables: jobs of one shape.
JOB_SCHEMA = """
CREATE TABLE IF NOT EXISTS {table} (
    id TEXT PRIMARY KEY,
    state TEXT NOT NULL,
    reason TEXT,
    request TEXT NOT NULL,
    result TEXT,
    created_at REAL NOT NULL,
    ended_at REAL
);
"""

# Columns added after the first release: (table, column, its SQL type), added where missing.
MIGRATIONS = (("runs", "detail", "TEXT"),)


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


def sqlite_path(url: str) -> Path:
    """The file of a ``sqlite:///path`` URL (relative paths from the working directory)."""
    prefix = "sqlite:///"
    if not url.startswith(prefix) or len(url) == len(prefix):
        raise ValueError(
            f"database_url must be a sqlite:///PATH URL (the only database supported), got {url!r}"
        )
    return Path(url[len(prefix) :])


class Store:
    """The control plane's SQLite file: runs, their items, evaluations and cross-plays."""

    def __init__(self, url: str) -> None:
        self.path = sqlite_path(url)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._db = sqlite3.connect(self.path, check_same_thread=False, isolation_level=None)
        self._db.row_factory = sqlite3.Row
        self._lock = threading.Lock()
        with self._lock:
            self._db.execute("PRAGMA journal_mode=WAL")
            self._db.execute("PRAGMA synchronous=NORMAL")
            self._db.execute("PRAGMA foreign_keys=ON")
            self._db.executescript(SCHEMA)
            for table in JOBS:
                self._db.executescript(JOB_SCHEMA.format(table=table))
            self._migrate()

    def _migrate(self) -> None:
        """Add the ``MIGRATIONS`` columns an older database lacks (the caller holds the lock)."""
        for table, column, sql_type in MIGRATIONS:
            have = {r[1] for r in self._db.execute(f"PRAGMA table_info({table})")}
            if column not in have:
                self._db.execute(f"ALTER TABLE {table} ADD COLUMN {column} {sql_type}")
                logger.info("database %s: added column %s.%s", self.path, table, column)

    @property
    def journal_mode(self) -> str:
        """SQLite's journal mode (``wal`` for a file database)."""
        with self._lock:
            return str(self._db.execute("PRAGMA journal_mode").fetchone()[0])

    def close(self) -> None:
        """Close the database connection."""
        with self._lock:
            self._db.close()

    # -- runs ------------------------------------------------------------------------------
    def insert_run(self, record: RunRecord) -> None:
        """Store a new run's row."""
        self._insert("runs", record.as_dict(), RUN_COLUMNS)

    def update_run(self, run_id: str, **fields: Any) -> None:
        """Change some columns of a run's row (unknown columns refused)."""
        self._update("runs", RUN_COLUMNS, run_id, fields)

    def run(self, run_id: str) -> RunRecord | None:
        """A run's row, or None."""
        with self._lock:
            row = self._db.execute("SELECT * FROM runs WHERE id = ?", (run_id,)).fetchone()
        return _run_row(row) if row is not None else None

    def run_by_submission(self, submission_id: str) -> RunRecord | None:
        """The run made for a client's submission id, or None."""
        with self._lock:
            row = self._db.execute(
                "SELECT * FROM runs WHERE submission_id = ?", (submission_id,)
            ).fetchone()
        return _run_row(row) if row is not None else None

    def runs(
        self, *, states: Sequence[str] | None = None, limit: int = 1000, offset: int = 0
    ) -> tuple[list[RunRecord], int]:
        """A page of runs, newest first, and how many match in all."""
        rows, count = self._page("runs", states, limit, offset)
        return [_run_row(r) for r in rows], count

    # -- items (metric history) ------------------------------------------------------------
    def append_items(
        self,
        run_id: str,
        items: Iterable[tuple[int, str, int | None, str]],
        **run_fields: Any,
    ) -> None:
        """Store ``(seq, kind, episode, data_json)`` items and update the run, atomically."""
        sets = ", ".join(f"{k} = ?" for k in run_fields)
        with self._lock:
            self._db.execute("BEGIN")
            try:
                self._db.executemany(
                    "INSERT INTO items (run_id, seq, kind, episode, data) VALUES (?, ?, ?, ?, ?)",
                    [(run_id, *item) for item in items],
                )
                if run_fields:
                    self._db.execute(
                        f"UPDATE runs SET {sets} WHERE id = ?",
                        [*map(_sql, run_fields.values()), run_id],
                    )
                self._db.execute("COMMIT")
            except BaseException:
                self._db.execute("ROLLBACK")
                raise

    def items(self, run_id: str, after: int = 0) -> list[tuple[int, str, int | None, str]]:
        """A run's stored items after ``after``: (seq, kind, episode, JSON data)."""
        with self._lock:
            rows = self._db.execute(
                "SELECT seq, kind, episode, data FROM items WHERE run_id = ? AND seq > ? "
                "ORDER BY seq",
                (run_id, after),
            ).fetchall()
        return [(int(r[0]), str(r[1]), r[2], str(r[3])) for r in rows]

    def drop_episodes_after(self, run_id: str, episode: int) -> int:
        """Forget episodes past ``episode`` (a resume from a checkpoint replays them)."""
        with self._lock:
            cur = self._db.execute(
                "DELETE FROM items WHERE run_id = ? AND kind = 'episode' AND episode > ?",
                (run_id, episode),
            )
        return int(cur.rowcount)

    def last_seq(self, run_id: str) -> int:
        """The number of a run's newest stored item (0 when none)."""
        with self._lock:
            row = self._db.execute(
                "SELECT MAX(seq) FROM items WHERE run_id = ?", (run_id,)
            ).fetchone()
        return int(row[0] or 0)

    # -- evaluations and cross-play tables ----------------------------------------------------
    def insert_job(self, table: str, record: JobRecord) -> None:
        """Store a new evaluation or cross-play job's row in ``table``."""
        self._insert(_job(table), record.as_dict(), EVAL_COLUMNS)

    def update_job(self, table: str, job_id: str, **fields: Any) -> None:
        """Change some columns of a job's row (unknown columns refused)."""
        self._update(_job(table), EVAL_COLUMNS, job_id, fields)

    def job(self, table: str, job_id: str) -> JobRecord | None:
        """A job's row in ``table``, or None."""
        with self._lock:
            row = self._db.execute(
                f"SELECT * FROM {_job(table)} WHERE id = ?", (job_id,)
            ).fetchone()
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
    def _insert(self, table: str, row: dict[str, Any], columns: tuple[str, ...]) -> None:
        with self._lock:
            self._db.execute(
                f"INSERT INTO {table} ({', '.join(columns)}) "
                f"VALUES ({', '.join('?' * len(columns))})",
                [_sql(row[c]) for c in columns],
            )

    def _update(
        self, table: str, columns: tuple[str, ...], row_id: str, fields: dict[str, Any]
    ) -> None:
        unknown = set(fields) - set(columns)
        if unknown:
            raise KeyError(f"not {table} columns: {sorted(unknown)}")
        sets = ", ".join(f"{k} = ?" for k in fields)
        with self._lock:
            self._db.execute(
                f"UPDATE {table} SET {sets} WHERE id = ?", [*map(_sql, fields.values()), row_id]
            )

    def _page(
        self, table: str, states: Sequence[str] | None, limit: int, offset: int
    ) -> tuple[list[sqlite3.Row], int]:
        """Rows newest first (optionally only some states), and how many match in all."""
        where, args = "", []
        if states:
            where = f"WHERE state IN ({', '.join('?' * len(states))})"
            args = list(states)
        with self._lock:
            count = self._db.execute(f"SELECT COUNT(*) FROM {table} {where}", args).fetchone()
            rows = self._db.execute(
                f"SELECT * FROM {table} {where} ORDER BY created_at DESC, id LIMIT ? OFFSET ?",
                [*args, limit, offset],
            ).fetchall()
        return rows, int(count[0])


JOBS = ("evaluations", "crossplays")


def _job(table: str) -> str:
    if table not in JOBS:
        raise KeyError(f"no job table {table!r}; tables: {JOBS}")
    return table


def _sql(value: Any) -> Any:
    return json.dumps(value) if isinstance(value, (dict, list)) else value


def _run_row(row: sqlite3.Row) -> RunRecord:
    out = {c: row[c] for c in RUN_COLUMNS}
    out["config"] = json.loads(out["config"])
    out["progress"] = json.loads(out["progress"] or "{}")
    return RunRecord(**out)


def _eval_row(row: sqlite3.Row) -> JobRecord:
    out = {c: row[c] for c in EVAL_COLUMNS}
    out["request"] = json.loads(out["request"])
    out["result"] = json.loads(out["result"]) if out["result"] else None
    return JobRecord(**out)
