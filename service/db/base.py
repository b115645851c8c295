"""What the stores share: a transaction per call, rows turned into plain records."""

from __future__ import annotations

from collections.abc import Callable
from contextlib import AbstractContextManager
from datetime import UTC, datetime
from typing import Any, Protocol, TypeVar

from sqlalchemy import ColumnElement, Select, select
from sqlalchemy.orm import Session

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
        return self._one(
            select(model).where(condition).order_by(model.pk.desc()).limit(1), record
        )

    def _all(self, statement: Select[Any], record: Callable[[Any], R]) -> list[R]:
        """Every row of ``statement`` as a record."""
        with self._tx() as s:
            return [record(row) for row in s.scalars(statement)]
