"""Alembic's environment for skycast: always run on a connection handed in by
:mod:`service.db.schema`, inside the transaction (and lock) it holds.

There is no ``alembic.ini``: ``skycast db upgrade`` / ``current`` / ``downgrade`` build
the configuration from the package and the service's ``SKYCAST_DATABASE_URL``.
"""

from __future__ import annotations

from alembic import context

from service.db.models import Base

connection = context.config.attributes.get("connection")
if connection is None:
    raise RuntimeError(
        "skycast's migrations run through `skycast db upgrade` (service.db.schema), "
        "which hands them a connection; the plain alembic command is not configured"
    )
context.configure(
    connection=connection,
    target_metadata=Base.metadata,
    # SQLite cannot ALTER most things: a later revision changes a table by copying it.
    render_as_batch=connection.dialect.name == "sqlite",
)
with context.begin_transaction():
    context.run_migrations()
