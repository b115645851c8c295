"""What the stores share: a transaction per call, rows turned into plain records."""

from __future__ import annotations

from collections.abc import Callable
from contextlib import AbstractContextManager
from datetime import UTC, datetime
from typing import Any, Protocol, TypeVar

from sqlalchemy import ColumnElement, DateTime, Select, literal, select
from sqlalchemy.ext.compiler import compiles
from sqlalchemy.orm import Session
from sqlalchemy.sql.compiler import SQLCompiler
from sqlalchemy.sql.functions import FunctionElement

R = TypeVar("R")


class Transactions(Protocol):
    """Returns a context manager yielding a session inside a transaction."""

    def __call__(self) -> AbstractContextManager[Session]: ...


def aware(moment: datetime) -> datetime:
    """SQLite returns naive datetimes: they were stored as UTC."""
    return moment if moment.tzinfo is not None else moment.replace(tzinfo=UTC)


def aware_or_none(moment: datetime | None) -> datetime | None:
    """:func:`aware`, None staying None."""
    return aware(moment) if moment is not None else None


class db_now(FunctionElement[datetime]):  # noqa: N801 (an SQL function, named like one)
    """The database's clock, read in the statement that uses it.

    Replicas on several machines disagree about the time; the database is one.  On
    PostgreSQL ``now()`` (the transaction's start; the transactions here are short); on
    SQLite, whose one writer is one machine, ``'now'`` to the millisecond, in the text
    form SQLAlchemy stores times in (so that stored times compare as text).
    """

    type = DateTime(timezone=True)
    inherit_cache = True


class db_now_minus(FunctionElement[datetime]):  # noqa: N801
    """The database's clock less ``seconds`` (see :class:`db_now`)."""

    type = DateTime(timezone=True)
    inherit_cache = True

    def __init__(self, seconds: float) -> None:
        super().__init__(literal(float(seconds)))


_SQLITE_TIME = "'%Y-%m-%d %H:%M:%f000'"  # SQLAlchemy's text form: microseconds, 6 digits


@compiles(db_now)
def _now(element: db_now, compiler: SQLCompiler, **kw: Any) -> str:
    return "CURRENT_TIMESTAMP"


@compiles(db_now, "postgresql")
def _now_postgresql(element: db_now, compiler: SQLCompiler, **kw: Any) -> str:
    return "now()"


@compiles(db_now, "sqlite")
def _now_sqlite(element: db_now, compiler: SQLCompiler, **kw: Any) -> str:
    return f"strftime({_SQLITE_TIME}, 'now')"


@compiles(db_now_minus)
def _now_minus(element: db_now_minus, compiler: SQLCompiler, **kw: Any) -> str:
    return f"(now() - {compiler.process(element.clauses, **kw)} * interval '1 second')"


@compiles(db_now_minus, "sqlite")
def _now_minus_sqlite(element: db_now_minus, compiler: SQLCompiler, **kw: Any) -> str:
    seconds = compiler.process(element.clauses, **kw)
    return f"strftime({_SQLITE_TIME}, julianday('now') - {seconds} / 86400.0)"


class Store:
    """Blocking data access, one transaction per call.

    Parameters
    ----------
    tx : Transactions
    """

    def __init__(self, tx: Transactions) -> None:
        self._tx = tx

    def _one(self, statement: Select[Any], record: Callable[[Any], R]) -> R | None:
        """The first row of ``statement`` as a record, or None."""
        with self._tx() as s:
            row = s.scalar(statement)
            return record(row) if row is not None else None

    def _newest(
        self, model: Any, condition: ColumnElement[bool], record: Callable[[Any], R]
    ) -> R | None:
        """The newest row of ``model`` (highest ``pk``) meeting ``condition``, or None."""
        return self._one(select(model).where(condition).order_by(model.pk.desc()).limit(1), record)

    def _all(self, statement: Select[Any], record: Callable[[Any], R]) -> list[R]:
        """Every row of ``statement`` as a record."""
        with self._tx() as s:
            return [record(row) for row in s.scalars(statement)]
