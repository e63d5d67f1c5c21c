"""Alembic's entry point: run the revisions on the connection the store hands over.

The store opens one transaction, takes the migration lock and passes its connection in
``config.attributes["connection"]``; every pending revision runs inside that transaction, so
a revision that fails leaves the database exactly as it was (SQLite and PostgreSQL both
roll back schema changes).
"""

from __future__ import annotations

from alembic import context

connection = context.config.attributes["connection"]
# transactional_ddl: the store opens SQLite transactions itself (BEGIN), so DDL rolls back.
context.configure(
    connection=connection,
    target_metadata=None,
    transaction_per_migration=False,
    transactional_ddl=True,
)
with context.begin_transaction():
    context.run_migrations()
