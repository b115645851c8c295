"""Schema migrations, on a SQLite file and on the machine's PostgreSQL (a schema of its own,
dropped afterwards): the migrated schema is the models' schema, a database written by
0.1.0 (before migrations) upgrades and reads back unchanged through the API, ``serve``
refuses a database that is behind, replicas migrate once, and the baseline's downgrade
is refused.
"""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
import threading
from pathlib import Path
from typing import Any

import pytest
from alembic.autogenerate import compare_metadata
from alembic.runtime.migration import MigrationContext
from sqlalchemy import Engine, MetaData, create_engine, func, inspect, select, text

from service.cli import main
from service.db import make_engine, schema
from service.db.models import Base
from tests.service.data.make_release_db import serve_and_read, stored_ids
from tests.service.db_helpers import NewDatabase, engines, new_database, open_engine

DATA = Path(__file__).parent / "data"
RELEASE_DB = DATA / "release-0.1.0.db"
#: What 0.1.0's GET routes answered over RELEASE_DB, and the DDL its create_all emits on
#: PostgreSQL (both made with that release's code: make_release_db read / ddl).
RELEASE_ANSWERS = DATA / "release-0.1.0.json"

#: Keys that views gained after 0.1.0, with what they say of a record 0.1.0 wrote.  Every
#: other key must read back exactly as 0.1.0 answered it; a new key must be listed here.
ADDED_SINCE_0_1_0: dict[str, dict[str, Any]] = {
    "/flight": {
        "target_confirmation": None,  # issue 19: how targets were confirmed
        "fence": None,  # issue 24 §3: the geofence read back before take-off
        "transits": None,  # issue 24 §3: the planned hop and way home
        "vehicle_limits": None,  # issue 21: the vehicle's limits read before take-off
        # issue 21: the flown rate's totals (per slot: in the target rows of new flights)
        "planned_rate_bps_hz": None,
        "path_rate_bps_hz": None,
        "flown_rate_bps_hz": None,
        "tracking_error_m": None,
    },
}


def release_answers() -> dict[str, Any]:
    """0.1.0's GET answers, with the keys added since (``ADDED_SINCE_0_1_0``) as they read."""
    answers: dict[str, Any] = json.loads(RELEASE_ANSWERS.read_text())
    for path, answer in answers.items():
        for suffix, added in ADDED_SINCE_0_1_0.items():
            if path.endswith(suffix) and answer["status"] == 200:
                answer["body"].update(added)
    return answers


RELEASE_PG_DDL = DATA / "release-0.1.0.postgresql.sql"
BACKENDS = ["sqlite", "postgresql"]
__all__ = ["engines", "new_database"]  # fixtures


def _reflected(engine: Engine) -> dict[str, Any]:
    """Tables, columns (type, nullability), keys, indexes and constraints, as reflected."""
    inspector = inspect(engine)
    shape: dict[str, Any] = {}
    for table in sorted(set(inspector.get_table_names()) - {"alembic_version"}):
        shape[table] = {
            "columns": [
                (c["name"], str(c["type"]), c["nullable"]) for c in inspector.get_columns(table)
            ],
            "pk": inspector.get_pk_constraint(table)["constrained_columns"],
            "indexes": sorted(
                (i["name"], tuple(i["column_names"]), bool(i["unique"]))
                for i in inspector.get_indexes(table)
            ),
            "unique": sorted(
                tuple(u["column_names"]) for u in inspector.get_unique_constraints(table)
            ),
            "foreign_keys": sorted(
                (
                    tuple(f["constrained_columns"]),
                    f["referred_table"],
                    tuple(f["referred_columns"]),
                    (f.get("options") or {}).get("ondelete"),
                )
                for f in inspector.get_foreign_keys(table)
            ),
        }
    return shape


def _counts(engine: Engine) -> dict[str, int]:
    tables = MetaData()
    tables.reflect(engine, only=list(schema.BASELINE_TABLES))
    with engine.connect() as conn:
        return {
            name: int(conn.scalar(select(func.count()).select_from(table)) or 0)
            for name, table in tables.tables.items()
        }


@pytest.mark.parametrize("new_database", BACKENDS, indirect=True)
def test_migrated_schema_equals_the_models_metadata(
    new_database: NewDatabase, engines: list[Engine]
) -> None:
    """A model changed without a revision fails here (autogenerate finds the difference)."""
    migrated = open_engine(new_database(), engines)
    before, after = schema.upgrade(migrated)
    assert (before.kind, after.kind) == ("empty", "current")
    with migrated.connect() as conn:
        difference = compare_metadata(MigrationContext.configure(conn), Base.metadata)
    assert difference == [], f"the models differ from the migrations' head: {difference}"
    created = open_engine(new_database(), engines)
    Base.metadata.create_all(created)
    assert _reflected(migrated) == _reflected(created)
    assert set(inspect(migrated).get_table_names()) == {*Base.metadata.tables, "alembic_version"}


def test_the_baseline_tables_constant_is_the_baseline_revision(tmp_path: Path) -> None:
    engine = make_engine(f"sqlite:///{tmp_path / 'baseline.db'}")
    schema.upgrade(engine, schema.BASELINE)
    inspector = inspect(engine)
    found = {
        t: frozenset(c["name"] for c in inspector.get_columns(t))
        for t in inspector.get_table_names()
        if t != "alembic_version"
    }
    engine.dispose()
    assert found == schema.BASELINE_TABLES


def _release_database(url: str, engines: list[Engine]) -> Engine:
    """``url`` (empty) made into 0.1.0's database: the fixture file, or on PostgreSQL 0.1.0's
    DDL and every row of the fixture file copied in."""
    engine = open_engine(url, engines)
    if engine.dialect.name == "sqlite":
        assert engine.url.database is not None
        shutil.copy(RELEASE_DB, engine.url.database)
        return engine
    source = create_engine(f"sqlite:///{RELEASE_DB}")
    rows = MetaData()
    rows.reflect(source)
    with engine.begin() as conn:
        conn.execute(text("SET TIME ZONE 'UTC'"))  # the file's naive times are UTC
        for statement in RELEASE_PG_DDL.read_text().split(";\n"):
            if statement.strip():
                conn.exec_driver_sql(statement)
        target = MetaData()
        target.reflect(conn)
        with source.connect() as read:
            for table in rows.sorted_tables:
                values = [dict(r._mapping) for r in read.execute(select(table))]
                if values:
                    conn.execute(target.tables[table.name].insert(), values)
                if "pk" in table.c:
                    conn.execute(text(f"SELECT setval(pg_get_serial_sequence('{table.name}', "
                                      f"'pk'), (SELECT max(pk) FROM {table.name}))"))  # fmt: skip
    source.dispose()
    return engine


@pytest.mark.parametrize("new_database", BACKENDS, indirect=True)
def test_a_database_written_by_0_1_0_upgrades_and_reads_back_unchanged(
    new_database: NewDatabase, engines: list[Engine], tmp_path: Path
) -> None:
    url = new_database()
    engine = _release_database(url, engines)
    counts = _counts(engine)
    assert counts["plans"] == 2 and counts["sessions"] == 2 and counts["flights"] == 1
    assert schema.schema_state(engine).kind == "unversioned"
    with pytest.raises(schema.SchemaBehindError, match="skycast db upgrade"):
        schema.prepare(engine, auto_upgrade=False)
    assert schema.schema_state(engine).kind == "unversioned"  # refused: nothing written
    before, after = schema.upgrade(engine)
    assert (before.kind, after.kind, after.revision) == ("unversioned", "current", schema.head())
    assert _counts(engine) == counts
    expected = release_answers()
    answers = serve_and_read(url, tmp_path, *stored_ids(RELEASE_DB))
    assert answers.keys() == expected.keys()
    for path, answer in expected.items():
        assert answers[path] == answer, path
    finished = expected[f"/v1/sessions/{stored_ids(RELEASE_DB)[1][0]}/flight"]["body"]
    assert finished["state"] == "done" and len(finished["targets"]) >= 6


@pytest.mark.parametrize("new_database", BACKENDS, indirect=True)
def test_auto_upgrade_lets_the_service_start_on_a_database_that_is_behind(
    new_database: NewDatabase, engines: list[Engine], tmp_path: Path
) -> None:
    url = new_database()
    engine = _release_database(url, engines)
    answers = serve_and_read(url, tmp_path, *stored_ids(RELEASE_DB), db_auto_upgrade=True)
    assert answers == release_answers()
    assert schema.schema_state(engine).kind == "current"


@pytest.mark.parametrize("new_database", BACKENDS, indirect=True)
def test_an_empty_database_is_created_at_head_by_the_service(
    new_database: NewDatabase, engines: list[Engine], tmp_path: Path
) -> None:
    url = new_database()
    answers = serve_and_read(url, tmp_path, [], [])
    assert answers["/v1/plans?limit=100"]["body"]["total"] == 0
    state = schema.schema_state(open_engine(url, engines))
    assert (state.kind, state.revision) == ("current", schema.head())


@pytest.mark.parametrize("new_database", BACKENDS, indirect=True)
def test_replicas_starting_together_on_an_empty_database_migrate_it_once(
    new_database: NewDatabase, engines: list[Engine]
) -> None:
    url = new_database()
    replicas = [open_engine(url, engines) for _ in range(3)]
    barrier = threading.Barrier(len(replicas))
    outcomes: list[str] = []

    def start(engine: Engine) -> None:
        barrier.wait(timeout=30)
        try:
            outcomes.append(schema.prepare(engine, auto_upgrade=False).kind)
        except Exception as exc:  # reported in the assertion below
            outcomes.append(repr(exc))

    threads = [threading.Thread(target=start, args=(e,)) for e in replicas]
    for thread in threads:
        thread.start()
    for thread in threads:
        thread.join(timeout=60)
    assert outcomes == ["current"] * len(replicas)
    with replicas[0].connect() as conn:
        assert conn.scalar(text("SELECT count(*) FROM alembic_version")) == 1


def test_db_commands_upgrade_the_0_1_0_database_and_refuse_the_baseline_downgrade(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    db = tmp_path / "release.db"
    shutil.copy(RELEASE_DB, db)
    monkeypatch.chdir(tmp_path)
    monkeypatch.setenv("SKYCAST_DATABASE_URL", f"sqlite:///{db}")
    assert main(["db", "current"]) == 0
    assert "unversioned (written before schema migrations" in capsys.readouterr().out
    assert main(["db", "upgrade"]) == 0
    out = capsys.readouterr().out
    assert "was unversioned" in out and f"now at {schema.head()} (head)" in out
    assert main(["db", "upgrade"]) == 0  # at head: nothing to do, no error
    assert f"was at {schema.head()} (head)" in capsys.readouterr().out
    engine = make_engine(f"sqlite:///{db}")
    counts = _counts(engine)
    assert main(["db", "downgrade", "base"]) == 2
    err = capsys.readouterr().err
    assert "would drop every table" in err and "restore a backup" in err
    assert main(["db", "downgrade", "no-such-revision"]) == 2
    assert "revision:" in capsys.readouterr().err
    assert main(["db", "current"]) == 0
    assert f"at {schema.head()} (head)" in capsys.readouterr().out
    assert _counts(engine) == counts  # the refused downgrade was rolled back whole
    engine.dispose()


def test_serve_refuses_a_database_that_is_behind_with_exit_2(tmp_path: Path) -> None:
    db = tmp_path / "release.db"
    shutil.copy(RELEASE_DB, db)
    env = {**os.environ, "SKYCAST_DATABASE_URL": f"sqlite:///{db}", "SKYCAST_API_TOKEN": "t"}
    env.pop("SKYCAST_DB_AUTO_UPGRADE", None)
    done = subprocess.run(
        [sys.executable, "-m", "service", "serve", "--port", "0"],
        env=env, cwd=tmp_path, capture_output=True, text=True, timeout=120, check=False,
    )  # fmt: skip
    assert done.returncode == 2, done.stderr
    assert "run `skycast db upgrade`" in done.stderr and "SKYCAST_DB_AUTO_UPGRADE=1" in done.stderr
    assert "serving on" not in done.stdout
    engine = make_engine(f"sqlite:///{db}")
    assert schema.schema_state(engine).kind == "unversioned"
    engine.dispose()


@pytest.mark.parametrize("new_database", ["sqlite"], indirect=True)
def test_tables_without_a_row_are_upgraded_at_start_like_an_empty_database(
    new_database: NewDatabase, engines: list[Engine]
) -> None:
    """0.1.0's tables, every row deleted: nothing can be lost, so the start upgrades it."""
    engine = _release_database(new_database(), engines)
    with engine.begin() as conn:
        for name in ("session_slots", "flights", "vehicle_claims", "uploads", "sessions", "plans"):
            conn.execute(text(f"DELETE FROM {name}"))
    assert schema.prepare(engine, auto_upgrade=False).kind == "current"


@pytest.mark.parametrize("new_database", ["sqlite"], indirect=True)
def test_a_revision_this_release_does_not_know_is_left_alone(
    new_database: NewDatabase, engines: list[Engine]
) -> None:
    engine = open_engine(new_database(), engines)
    schema.upgrade(engine)
    with engine.begin() as conn:
        conn.execute(text("UPDATE alembic_version SET version_num = '9999_from_the_future'"))
    assert schema.schema_state(engine).kind == "unknown"
    for step in (lambda: schema.prepare(engine, auto_upgrade=True), lambda: schema.upgrade(engine)):
        with pytest.raises(schema.SchemaUnknownError, match="9999_from_the_future"):
            step()


@pytest.mark.parametrize("new_database", ["sqlite"], indirect=True)
def test_skycast_tables_that_are_not_the_baseline_are_not_stamped(
    new_database: NewDatabase, engines: list[Engine]
) -> None:
    engine = open_engine(new_database(), engines)
    with engine.begin() as conn:
        conn.execute(text("CREATE TABLE plans (pk INTEGER PRIMARY KEY, id VARCHAR(32))"))
    assert schema.schema_state(engine).kind == "unversioned"
    with pytest.raises(schema.SchemaUnknownError, match=r"plans\.method is missing"):
        schema.upgrade(engine)
    assert schema.schema_state(engine).kind == "unversioned"


def _flight_blobs(engine: Engine) -> list[tuple[Any, Any]]:
    """Every flight's view and snapshot as JSON values (SQLite gives text, PostgreSQL JSON)."""

    def value(v: Any) -> Any:
        return json.loads(v) if isinstance(v, str) else v

    with engine.connect() as conn:
        rows = conn.execute(text("SELECT view, snapshot FROM flights ORDER BY pk"))
        return [(value(v), value(s)) for v, s in rows]


@pytest.mark.parametrize("new_database", BACKENDS, indirect=True)
def test_a_downgrade_to_the_baseline_keeps_every_row_and_upgrades_again_unchanged(
    new_database: NewDatabase, engines: list[Engine], tmp_path: Path
) -> None:
    """Every revision after the baseline has a downgrade that keeps the data (0005 writes a
    flight's rows back into its blobs): 0.1.0's database, upgraded to head and taken back to
    the baseline, holds 0.1.0's rows and tables again, and upgraded once more every GET
    answers as 0.1.0 answered -- on SQLite and on the machine's PostgreSQL."""
    url = new_database()
    engine = _release_database(url, engines)
    counts, blobs = _counts(engine), _flight_blobs(engine)
    schema.upgrade(engine)
    before, after = schema.downgrade(engine, schema.BASELINE)
    assert before.revision == schema.head()
    assert (after.kind, after.revision) == ("behind", schema.BASELINE)
    assert _counts(engine) == counts
    assert _flight_blobs(engine) == blobs
    assert set(inspect(engine).get_table_names()) == {*schema.BASELINE_TABLES, "alembic_version"}
    schema.upgrade(engine)
    answers = serve_and_read(url, tmp_path, *stored_ids(RELEASE_DB))
    assert answers == release_answers()


def _flights_options(engine: Engine) -> list[str]:
    with engine.connect() as conn:
        options = conn.scalar(
            text("SELECT reloptions FROM pg_class WHERE oid = 'flights'::regclass")
        )
    return sorted(options or [])


@pytest.mark.parametrize("new_database", ["postgresql"], indirect=True)
def test_the_flights_row_is_kept_inline_with_room_for_hot_updates_on_postgresql(
    new_database: NewDatabase, engines: list[Engine]
) -> None:
    """The row stored on every flight event is neither toasted nor left without room for its
    next version (0006): migrated or created from the models, and reset by the downgrade."""
    wanted = ["fillfactor=50", "toast_tuple_target=8160"]
    migrated = open_engine(new_database(), engines)
    schema.upgrade(migrated)
    assert _flights_options(migrated) == wanted
    schema.downgrade(migrated, "0005_store_flight_rows")
    assert _flights_options(migrated) == []
    schema.upgrade(migrated)
    assert _flights_options(migrated) == wanted
    created = open_engine(new_database(), engines)
    Base.metadata.create_all(created)
    assert _flights_options(created) == wanted
