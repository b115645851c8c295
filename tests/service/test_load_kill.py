"""The short load-and-kill run (issue 24 section 5): 10 sessions, half over HTTP and half
over WebSocket, one slot a second for 10 s against two ``skycast serve`` replicas on one
SQLite file; one replica is SIGKILLed at 5 s and its clients re-send to the other.  The
correctness checks only (timings are the benchmark's: bench/bench_load.py)."""

from __future__ import annotations

import argparse
import asyncio
import importlib.util
import sys
from pathlib import Path
from types import ModuleType

BENCH = Path(__file__).resolve().parents[2] / "bench"


def _bench() -> ModuleType:
    sys.path.insert(0, str(BENCH))
    spec = importlib.util.spec_from_file_location("bench_load", BENCH / "bench_load.py")
    assert spec is not None and spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    sys.modules["bench_load"] = module  # its dataclasses look their module up
    spec.loader.exec_module(module)
    return module


def test_a_replica_killed_under_load_loses_and_repeats_no_slot() -> None:
    bench = _bench()
    args = argparse.Namespace(
        sessions=10, duration=10.0, kill_at=5.0, closed=[], closed_s=0.0, slot_workers=1,
        sqlite_kill=True,
    )  # fmt: skip
    out = asyncio.run(bench.run_backend("sqlite", args))
    tally = out["paced"]
    assert out["problems"] == []  # each session's history: every slot once, every answer in it
    assert tally.decided == 10 * 10
    assert tally.rtt_after, "no slot was sent after the kill"
    # Only transport errors, and only after the kill (the re-sends); never a 5xx.
    assert all(kind.endswith("after the kill") for kind in tally.errors), tally.errors
    assert tally.resends == sum(tally.errors.values())
    assert tally.resends >= 1, "the killed replica's clients never noticed the kill"
