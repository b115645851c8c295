"""Empty databases for the database tests: a SQLite file, or a schema of its own in the
machine's PostgreSQL (``search_path``), dropped after the test so that other tests sharing
that database are not disturbed."""

from __future__ import annotations

import uuid
from collections.abc import Callable, Iterator
from pathlib import Path

import pytest
from sqlalchemy import Engine, create_engine, text

from service.db import make_engine
from tests.service.flight_helpers import postgres_url

NewDatabase = Callable[[], str]


@pytest.fixture
def new_database(request: pytest.FixtureRequest, tmp_path: Path) -> Iterator[NewDatabase]:
    """Makes empty databases of the test's backend; PostgreSQL schemas are dropped after."""
    backend = request.param
    schemas: list[str] = []
    base = postgres_url() if backend == "postgresql" else ""

    def new() -> str:
        if backend == "sqlite":
            return f"sqlite:///{tmp_path / f'{uuid.uuid4().hex[:8]}.db'}"
        name = f"skycast_test_{uuid.uuid4().hex[:10]}"
        admin = create_engine(base)
        with admin.begin() as conn:
            conn.execute(text(f'CREATE SCHEMA "{name}"'))
        admin.dispose()
        schemas.append(name)
        return f"{base}&options=-csearch_path%3D{name}"

    yield new
    if schemas:
        admin = create_engine(base)
        with admin.begin() as conn:
            for name in schemas:
                conn.execute(text(f'DROP SCHEMA "{name}" CASCADE'))
        admin.dispose()


def open_engine(url: str, engines: list[Engine]) -> Engine:
    engine = make_engine(url)
    engines.append(engine)
    return engine


@pytest.fixture
def engines() -> Iterator[list[Engine]]:
    """Engines a test opened, disposed after it (before its schemas are dropped)."""
    opened: list[Engine] = []
    yield opened
    for engine in opened:
        engine.dispose()


