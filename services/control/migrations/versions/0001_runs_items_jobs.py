"""The store's tables as the control plane kept them before Alembic: made, or completed.

A database written by a release before migrations has these tables but no
``alembic_version``; so this revision creates only the tables that are missing and adds the
one column added since the first release (``runs.detail``), keeping every row.  On an empty
database it creates them all.

Revision ID: 0001
Revises:
"""

from __future__ import annotations

import logging

import sqlalchemy as sa
from alembic import op

revision = "0001"
down_revision = None
branch_labels = None
depends_on = None

logger = logging.getLogger("services.control.store")


def _runs() -> None:
    op.create_table(
        "runs",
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
    op.create_index("runs_by_state", "runs", ["state", "created_at"])


def _items() -> None:
    op.create_table(
        "items",
        sa.Column("run_id", sa.Text, sa.ForeignKey("runs.id"), nullable=False),
        sa.Column("seq", sa.BigInteger, nullable=False),
        sa.Column("kind", sa.Text, nullable=False),
        sa.Column("episode", sa.BigInteger),
        sa.Column("data", sa.Text, nullable=False),
        sa.PrimaryKeyConstraint("run_id", "seq"),
    )


def _job(table: str) -> None:
    op.create_table(
        table,
        sa.Column("id", sa.Text, primary_key=True),
        sa.Column("state", sa.Text, nullable=False),
        sa.Column("reason", sa.Text),
        sa.Column("request", sa.Text, nullable=False),
        sa.Column("result", sa.Text),
        sa.Column("created_at", sa.Double, nullable=False),
        sa.Column("ended_at", sa.Double),
    )


def upgrade() -> None:
    """Create the missing tables; add ``runs.detail`` to a runs table without it."""
    inspector = sa.inspect(op.get_bind())
    have = set(inspector.get_table_names())
    if "runs" not in have:
        _runs()
    elif "detail" not in {c["name"] for c in inspector.get_columns("runs")}:
        op.add_column("runs", sa.Column("detail", sa.Text))
        logger.info("added column runs.detail")
    if "items" not in have:
        _items()
    for table in ("evaluations", "crossplays"):
        if table not in have:
            _job(table)
