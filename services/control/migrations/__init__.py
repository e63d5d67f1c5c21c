"""The control plane's database schema as Alembic revisions (``versions/``).

``services.control.store.Store`` applies them when it opens a database, so ``swarm serve``
always runs on the schema of its code.  A new revision: write ``versions/NNNN_what.py`` with
``revision``, ``down_revision`` and ``upgrade()`` (``script.py.mako`` is its template, for
``alembic -c`` users), using ``alembic.op`` only, so that SQLite and PostgreSQL both run it.
"""
