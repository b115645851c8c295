"""Engines opened at once on a new SQLite file all enter WAL (replicas starting together)."""

from __future__ import annotations

import threading
from pathlib import Path

from sqlalchemy import text

from service.db import make_engine

ENGINES = 4


def _open_at_once(url: str) -> list[str]:
    """The journal mode each of ``ENGINES`` engines opened at the same moment ends in."""
    barrier = threading.Barrier(ENGINES)
    modes: list[str] = []

    def open_one() -> None:
        engine = make_engine(url)
        barrier.wait(timeout=10)
        try:
            with engine.connect() as conn:
                modes.append(str(conn.execute(text("PRAGMA journal_mode")).scalar()))
        except Exception as exc:  # reported in the assertion of the caller
            modes.append(repr(exc))
        finally:
            engine.dispose()

    threads = [threading.Thread(target=open_one) for _ in range(ENGINES)]
    for t in threads:
        t.start()
    for t in threads:
        t.join(timeout=30)
    return modes


def test_engines_opened_at_once_on_a_new_file_all_switch_to_wal(tmp_path: Path) -> None:
    # A bare PRAGMA journal_mode=WAL from several connections at once fails with "database
    # is locked" (the switch does not wait for a busy timeout): this failed without the retry.
    for round_ in range(150):
        modes = _open_at_once(f"sqlite:///{tmp_path / f'new-{round_}.db'}")
        assert modes == ["wal"] * ENGINES, (round_, modes)
