"""Which control-plane replica polls the runs' hosts: the one that holds the poll lease.

    lease = PollLease(store)
    if lease.renew():          # every poll round: keep it, or try to take it
        ...poll the hosts...   # this replica is the poller
    else:
        ...follow the store... # another replica polls; this one answers reads

On PostgreSQL the lease is a session-level advisory lock (``pg_try_advisory_lock``) held by a
connection of its own.  A poller that dies, even by SIGKILL, closes that connection, the
server releases the lock, and the next ``renew()`` of another replica (within one poll
interval) takes it.  A poller whose connection is lost stops polling at its next round, so
two replicas never poll at once.  A SQLite file has one control plane: its lease is always
held.
"""

from __future__ import annotations

import logging

import sqlalchemy as sa

from services.control.store import Store

logger = logging.getLogger(__name__)

POLL_LOCK = 0x5A52_5001  # the advisory lock's key (the migration lock is another)


class PollLease:
    """The poll lease of one replica (``held``: whether it polls now)."""

    def __init__(self, store: Store) -> None:
        self.shared = store.engine.dialect.name == "postgresql"
        self.held = not self.shared
        # One connection outside the pool, in autocommit: the lock lives as long as it does.
        self._engine = (
            sa.create_engine(store.url, poolclass=sa.pool.NullPool) if self.shared else None
        )
        self._conn: sa.Connection | None = None

    def renew(self) -> bool:
        """Keep the lease or try to take it; whether this replica polls now."""
        if not self.shared:
            return True
        if self._conn is not None:
            try:
                self._conn.exec_driver_sql("SELECT 1")
                return True
            except sa.exc.DBAPIError as exc:  # the lock went with the connection
                logger.warning("lost the poll lease with the database connection: %s", exc)
                self._close()
        assert self._engine is not None
        try:
            conn = self._engine.connect().execution_options(isolation_level="AUTOCOMMIT")
        except sa.exc.DBAPIError as exc:
            logger.warning("cannot reach the database to take the poll lease: %s", exc)
            return False
        got = conn.execute(sa.text("SELECT pg_try_advisory_lock(:k)"), {"k": POLL_LOCK}).scalar()
        if not got:
            conn.close()
            return False
        self._conn, self.held = conn, True
        logger.info("this control plane holds the poll lease: it polls the runs' hosts")
        return True

    def release(self) -> None:
        """Give the lease up (at shutdown), so another replica takes it at once."""
        if self._conn is not None:
            try:
                self._conn.execute(sa.text("SELECT pg_advisory_unlock(:k)"), {"k": POLL_LOCK})
            except sa.exc.DBAPIError as exc:  # the connection is gone: so is the lock
                logger.info("the poll lease went with its connection: %s", exc)
            self._close()

    def _close(self) -> None:
        if self._conn is not None:
            self._conn.close()
        self._conn, self.held = None, False
