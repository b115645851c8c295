"""The solver process pool: results, planner errors across the process boundary, killable limits."""

from __future__ import annotations

import asyncio
import json
import sqlite3
import threading

import pytest
from sqlalchemy.exc import OperationalError

from planner import Infeasible, InvalidProblem, plan_request
from service.api.errors import ServiceUnavailableError, SolveTimeoutError, error_response
from service.api.tasks import WorkerError, decode_error, encode_error
from service.api.workers import WorkerPool
from tests.service.conftest import paper_request


def test_pool_runs_tasks_kills_a_stuck_one_and_recovers() -> None:
    async def scenario() -> None:
        pool = WorkerPool("test", 1)
        await pool.start()
        try:
            assert pool.ready_count == 1
            assert await pool.run("ping", None, 30) == "pong"
            first_pid = next(iter(pool._workers)).process.pid
            with pytest.raises(SolveTimeoutError):
                await pool.run("sleep", 30.0, 0.3)  # would spin 30 s: killed at 0.3 s
            assert next(iter(pool._workers)).process.pid != first_pid
            assert await pool.run("ping", None, 60) == "pong"  # the replacement serves
            with pytest.raises(InvalidProblem) as caught:
                await pool.run("plan", {"uav": {}}, 30)
            assert caught.value.field == "uav.start_m"
            with pytest.raises(WorkerError):
                await pool.run("slot", {}, 30)  # KeyError: not a planner error
            with pytest.raises(ServiceUnavailableError):
                await pool.run("crash", 3, 30)  # the process dies mid-task: 503, then replaced
            assert await pool.run("ping", None, 60) == "pong"
        finally:
            await pool.close()
        with pytest.raises(ServiceUnavailableError):
            await pool.run("ping", None, 1)

    asyncio.run(asyncio.wait_for(scenario(), 120))


def test_a_timed_out_worker_is_reaped_while_the_event_loop_runs_on() -> None:
    """The kill after a timeout does not wait for the process on the event loop: here its
    reaping cannot end until the loop itself releases it, which it does only if it runs."""
    released = threading.Event()
    reaped_after_release: list[bool] = []

    async def scenario() -> None:
        pool = WorkerPool("test", 1)
        await pool.start()
        try:
            process = next(iter(pool._workers)).process
            real_wait = process.wait

            def slow_wait(timeout: float | None = None) -> int:
                reaped_after_release.append(released.wait(30.0))  # a process slow to go
                return real_wait(timeout)

            process.wait = slow_wait  # type: ignore[method-assign]
            with pytest.raises(SolveTimeoutError):
                await pool.run("sleep", 30.0, 0.3)
            await asyncio.sleep(0)  # the loop runs callbacks again: it was not held
            released.set()
            assert await pool.run("ping", None, 60) == "pong"  # the replacement serves
        finally:
            released.set()
            await pool.close()

    asyncio.run(asyncio.wait_for(scenario(), 120))
    assert reaped_after_release == [True]


def test_queued_request_past_its_limit_is_a_timeout() -> None:
    async def scenario() -> None:
        pool = WorkerPool("test", 1)
        await pool.start()
        try:
            busy = asyncio.create_task(pool.run("sleep", 1.0, 30))
            await asyncio.sleep(0.05)
            with pytest.raises(SolveTimeoutError) as caught:
                await pool.run("ping", None, 0.2)
            assert "waiting for a free solver" in str(caught.value)
            assert await busy == "slept"
        finally:
            await pool.close()

    asyncio.run(asyncio.wait_for(scenario(), 120))


def test_planner_errors_survive_the_process_boundary() -> None:
    request = paper_request()
    for group in request["groups"]:
        group["min_rate_bps_hz"] = 9.0
    with pytest.raises(Infeasible) as caught:
        plan_request(request)
    rebuilt = decode_error(*encode_error(caught.value))
    assert isinstance(rebuilt, Infeasible)
    assert str(rebuilt) == str(caught.value)
    status, body, _ = error_response(rebuilt)
    assert status == 422 and body["infeasible"]["slots"]
    json.dumps(body)  # plain JSON


def test_unexpected_errors_become_structured_500_without_traceback() -> None:
    status, body, _ = error_response(ZeroDivisionError("division by zero"))
    assert status == 500 and body == {
        "error": "internal_error",
        "detail": "internal error (ZeroDivisionError)",
    }


def test_database_errors_are_503_to_retry() -> None:
    error = OperationalError("INSERT ...", {}, sqlite3.OperationalError("database is locked"))
    status, body, _ = error_response(error)
    assert status == 503 and body["error"] == "unavailable"
    assert "INSERT" not in body["detail"]
