"""The store's tables (SQLAlchemy Core) and the typed records their rows come back as.

The tables' history, how each came to be, is ``services/control/migrations/versions``; these
definitions are what the newest revision makes, and what the queries of
``services.control.store`` are written against.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, field
from dataclasses import fields as columns_of
from typing import Any

import sqlalchemy as sa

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
    sa.Column("owner", sa.Text),
)
users_table = sa.Table(
    "users",
    metadata,
    sa.Column("id", sa.Text, primary_key=True),
    sa.Column("name", sa.Text, nullable=False, unique=True),
    sa.Column("role", sa.Text, nullable=False),
    sa.Column("token_hash", sa.Text, nullable=False),
    sa.Column("created_at", sa.Double, nullable=False),
    sa.Column("revoked_at", sa.Double),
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
TABLES = {
    "runs": runs_table,
    "items": items_table,
    "users": users_table,
    **{t: _job_table(t) for t in JOBS},
}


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
    owner: str | None = None  # the account that submitted it (None: no accounts)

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


@dataclass(frozen=True)
class UserRecord:
    """A row of ``users``: an account, its role and the SHA-256 of its API token's secret
    (``services.control.accounts``); ``revoked_at`` set: its token is refused."""

    id: str
    name: str
    role: str
    token_hash: str
    created_at: float
    revoked_at: float | None = None

    def as_dict(self) -> dict[str, Any]:
        """The record's columns by name."""
        return asdict(self)


RUN_COLUMNS = tuple(f.name for f in columns_of(RunRecord))
EVAL_COLUMNS = tuple(f.name for f in columns_of(JobRecord))
USER_COLUMNS = tuple(f.name for f in columns_of(UserRecord))
