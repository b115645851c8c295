"""Which schema a database has, and bringing it to this release's: Alembic migrations.

The revisions live in ``service/db/migrations/versions/`` (package data, so that an
installed skycast can upgrade its own database).  A database is in one of five states:

``empty``
    none of skycast's tables: :func:`upgrade` creates them at head, and ``serve``
    does so by itself (nothing can be lost).
``unversioned``
    skycast's tables without ``alembic_version``: written by a release before
    migrations (``create_all``).  Its tables must be the baseline's; :func:`upgrade`
    stamps it as the baseline, then upgrades it.  ``serve`` counts it as behind.
``behind``
    an older revision of this release's history.  ``serve`` refuses to start on a
    database that is behind (or unversioned) and holds rows
    (:class:`SchemaBehindError`, naming ``skycast db upgrade``) unless
    ``SKYCAST_DB_AUTO_UPGRADE=1``; one without a row it upgrades (nothing to lose).
``current``
    at head.
``unknown``
    a revision this release does not know (written by a newer release): nothing
    here touches it (:class:`SchemaUnknownError`).

Every change runs on one connection, in one transaction, holding a lock (SQLite's
write lock by ``BEGIN IMMEDIATE``, a PostgreSQL advisory lock), so that replicas
starting together migrate once and the others then see the result.
"""

from __future__ import annotations

from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass
from functools import lru_cache
from pathlib import Path

from alembic import command
from alembic.config import Config
from alembic.runtime.migration import MigrationContext
from alembic.script import ScriptDirectory
from sqlalchemy import Connection, Engine, inspect, literal, select, text
from sqlalchemy import table as sa_table
from sqlalchemy.engine import make_url

__all__ = [
    "BASELINE",
    "BASELINE_TABLES",
    "UPGRADE_COMMAND",
    "IrreversibleMigrationError",
    "SchemaBehindError",
    "SchemaError",
    "SchemaState",
    "SchemaUnknownError",
    "downgrade",
    "head",
    "prepare",
    "schema_state",
    "upgrade",
]

MIGRATIONS = Path(__file__).resolve().parent / "migrations"
#: The first revision: the schema of the releases before migrations.
BASELINE = "0001_baseline"
UPGRADE_COMMAND = "skycast db upgrade"
#: The baseline's tables and their columns: what an unversioned database must have
#: to be stamped as the baseline (a test checks this against the revision itself).
BASELINE_TABLES: dict[str, frozenset[str]] = {
    table: frozenset(columns.split())
    for table, columns in {
        "plans": "pk id created_at method request result",
        "sessions": "pk id created_at config slots status ended_at",
        "session_slots": "pk session_pk slot body_sha256 body breaking_point_m power_w "
        "rates_bps_hz slot_rate_bps_hz total_rate_bps_hz end_miss_m decided_at",
        "uploads": "pk id created_at vehicle plan_id outcome origin report",
        "flights": "pk id session_pk session_id vehicle created_at updated_at ended_at state "
        "request snapshot view abort_action",
        "vehicle_claims": "vehicle session_id flight_id owner epoch claimed_at renewed_at",
    }.items()
}
#: The PostgreSQL advisory lock that serialises migrations (any constant 64-bit key).
_PG_LOCK_KEY = 0x736B79636173  # "skycas"


class SchemaError(Exception):
    """The database's schema cannot be used or changed as asked."""


class SchemaBehindError(SchemaError):
    """The database is older than this release: ``skycast db upgrade`` first."""

    def __init__(self, state: SchemaState, where: str) -> None:
        super().__init__(
            f"the database {where} is {state.describe()}; run `{UPGRADE_COMMAND}` "
            "(same SKYCAST_DATABASE_URL) first, or start with SKYCAST_DB_AUTO_UPGRADE=1"
        )
        self.state = state


class SchemaUnknownError(SchemaError):
    """The database has a revision this release does not know, or foreign tables."""


class IrreversibleMigrationError(SchemaError):
    """A downgrade that would destroy data: refused (restore a backup instead)."""


@dataclass(frozen=True)
class SchemaState:
    """Where a database stands: ``kind`` (see the module), its revision and the head."""

    kind: str
    revision: str | None
    head: str

    def describe(self) -> str:
        """One phrase, e.g. ``at 0001_baseline (head)``."""
        if self.kind == "empty":
            return f"empty (no skycast tables yet; head is {self.head})"
        if self.kind == "unversioned":
            return (
                "unversioned (written before schema migrations: no alembic_version); "
                f"head is {self.head}"
            )
        if self.kind == "current":
            return f"at {self.revision} (head)"
        if self.kind == "behind":
            return f"at {self.revision}, behind head {self.head}"
        return f"at {self.revision}, which this release does not know (head is {self.head})"


def _config(connection: Connection | None = None) -> Config:
    config = Config()
    config.set_main_option("script_location", str(MIGRATIONS))
    config.attributes["connection"] = connection
    return config


@lru_cache(maxsize=1)
def _scripts() -> ScriptDirectory:
    return ScriptDirectory.from_config(_config())


def head() -> str:
    """This release's newest revision."""
    heads = _scripts().get_heads()
    if len(heads) != 1:  # a merge was forgotten: a packaging error, not an operator's
        raise SchemaError(f"the migrations have {len(heads)} heads: {heads}")
    return heads[0]


def _known(revision: str) -> bool:
    return any(script.revision == revision for script in _scripts().walk_revisions())


def _state(conn: Connection) -> SchemaState:
    tip = head()
    stored = MigrationContext.configure(conn).get_current_heads()
    if not stored:
        ours = set(inspect(conn).get_table_names()) & set(BASELINE_TABLES)
        return SchemaState("unversioned" if ours else "empty", None, tip)
    if len(stored) != 1 or not _known(stored[0]):
        return SchemaState("unknown", ",".join(stored), tip)
    kind = "current" if stored[0] == tip else "behind"
    return SchemaState(kind, stored[0], tip)


def where(engine: Engine) -> str:
    """The engine's URL without its password, for messages."""
    return make_url(str(engine.url)).render_as_string(hide_password=True)


def schema_state(engine: Engine) -> SchemaState:
    """Where the database stands (read only)."""
    with engine.connect() as conn:
        return _state(conn)


@contextmanager
def _locked(engine: Engine) -> Iterator[Connection]:
    """One connection in one transaction that holds the migration lock; committed on exit."""
    with engine.connect() as conn:
        if conn.dialect.name == "sqlite":
            # pysqlite begins lazily (not before DDL): take the write lock now.
            conn.exec_driver_sql("BEGIN IMMEDIATE")
        elif conn.dialect.name == "postgresql":
            conn.execute(text("SELECT pg_advisory_xact_lock(:key)"), {"key": _PG_LOCK_KEY})
        yield conn
        conn.commit()


def _check_baseline(conn: Connection) -> None:
    """An unversioned database must have the baseline's tables and columns to be stamped."""
    inspector = inspect(conn)
    present = set(inspector.get_table_names())
    problems = [f"table {t!r} is missing" for t in sorted(set(BASELINE_TABLES) - present)]
    for table in sorted(set(BASELINE_TABLES) & present):
        columns = {c["name"] for c in inspector.get_columns(table)}
        problems += [f"{table}.{c} is missing" for c in sorted(BASELINE_TABLES[table] - columns)]
    if problems:
        raise SchemaUnknownError(
            "the database has skycast tables but not the baseline schema "
            f"({'; '.join(problems)}): not stamped; upgrade it with the release that wrote it"
        )


def _has_rows(conn: Connection) -> bool:
    """Any row in any of skycast's tables (the ones of this release and of the baseline)."""
    from service.db.models import Base

    present = set(inspect(conn).get_table_names())
    for name in sorted((set(Base.metadata.tables) | set(BASELINE_TABLES)) & present):
        table = sa_table(name)
        if conn.execute(select(literal(1)).select_from(table).limit(1)).first() is not None:
            return True
    return False


def upgrade(
    engine: Engine, revision: str = "head", *, only_if_empty: bool = False
) -> tuple[SchemaState, SchemaState]:
    """Bring the database to ``revision``; the states before and after.

    Parameters
    ----------
    engine : Engine
    revision : str
        Target revision (``head`` by default).
    only_if_empty : bool
        Change only a database that holds no row (no tables, or tables without rows:
        nothing can be lost); one that is behind with rows in it raises
        :class:`SchemaBehindError` (what ``serve`` does without auto-upgrade).

    Raises
    ------
    SchemaBehindError, SchemaUnknownError
    """
    with _locked(engine) as conn:
        before = _state(conn)
        if before.kind == "unknown":
            raise SchemaUnknownError(
                f"the database {where(engine)} is {before.describe()}: written by a newer "
                "skycast? Run that release, or restore a backup"
            )
        if only_if_empty and before.kind in ("behind", "unversioned") and _has_rows(conn):
            raise SchemaBehindError(before, where(engine))
        config = _config(conn)
        if before.kind == "unversioned":
            _check_baseline(conn)
            command.stamp(config, BASELINE)
        command.upgrade(config, revision)
        return before, _state(conn)


def downgrade(engine: Engine, revision: str) -> tuple[SchemaState, SchemaState]:
    """Take the database back to ``revision`` (each step's own downgrade, in one transaction).

    Raises
    ------
    IrreversibleMigrationError
        A step would destroy data (the baseline's: it would drop every table).
    SchemaError
        The database is not versioned by this release.
    """
    with _locked(engine) as conn:
        before = _state(conn)
        if before.kind not in ("current", "behind"):
            raise SchemaError(
                f"the database {where(engine)} is {before.describe()}: nothing to downgrade"
            )
        command.downgrade(_config(conn), revision)
        return before, _state(conn)


def prepare(engine: Engine, *, auto_upgrade: bool) -> SchemaState:
    """What the service does at start: use a database at head, create an empty one at head,
    upgrade one that is behind only when ``auto_upgrade``; the state it ends in.

    Raises
    ------
    SchemaBehindError
        behind (or unversioned) and not ``auto_upgrade``.
    SchemaUnknownError
        a revision this release does not know.
    """
    state = schema_state(engine)  # the common case: at head, no lock taken
    if state.kind == "current":
        return state
    return upgrade(engine, only_if_empty=not auto_upgrade)[1]
