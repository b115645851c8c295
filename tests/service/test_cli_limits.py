"""The command line applies the service's limits and refuses a solve too big for memory."""

from __future__ import annotations

import json
import os
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

import pytest

from planner.errors import InvalidProblem
from planner.resources import check_memory, estimate_memory_bytes

EXAMPLE = Path(__file__).resolve().parents[2] / "planner" / "examples" / "paper.json"


def _request(**horizon: Any) -> dict[str, Any]:
    request: dict[str, Any] = json.loads(EXAMPLE.read_text())
    request["horizon"].update(horizon)
    return request


#: The refusal must come in under 5 s of the child's CPU time (user + system: what the
#: child itself spends, which a machine loaded by other jobs does not inflate); its wall
#: time is bounded more loosely for the same reason.
CPU_LIMIT_S = 5.0
WALL_LIMIT_S = 20.0


def _skycast_measured(
    args: list[str], stdin: str, env: dict[str, str] | None = None
) -> tuple[int, str, float, int]:
    """Run ``skycast`` in a child: (exit code, stderr, CPU seconds, the child's peak RSS bytes).

    Asserts the wall-time bound itself.
    """
    started = time.monotonic()
    child = subprocess.Popen(
        [sys.executable, "-m", "service", *args],
        stdin=subprocess.PIPE,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        env={**os.environ, **(env or {})},
    )
    assert child.stdin is not None and child.stderr is not None and child.stdout is not None
    child.stdin.write(stdin.encode())
    child.stdin.close()
    err = child.stderr.read().decode()
    child.stdout.read()
    _, status, usage = os.wait4(child.pid, 0)
    child.returncode = os.waitstatus_to_exitcode(status)
    assert time.monotonic() - started < WALL_LIMIT_S
    return child.returncode, err, usage.ru_utime + usage.ru_stime, usage.ru_maxrss * 1024


def test_the_100000_slot_request_is_refused_by_the_slot_limit_fast_and_small() -> None:
    code, err, cpu_s, rss = _skycast_measured(["plan", "-"], json.dumps(_request(slots=100_000)))
    assert code == 2, err
    assert err == (
        "error: horizon.slots: at most 1000 slots are allowed "
        "(SKYCAST_MAX_SLOTS or --max-slots), got 100000\n"
    )
    assert cpu_s < CPU_LIMIT_S and rss < 2**30


def test_past_the_slot_limit_the_memory_guard_refuses_it_fast_and_small() -> None:
    code, err, cpu_s, rss = _skycast_measured(
        ["plan", "-", "--max-slots", "200000"],
        json.dumps(_request(slots=100_000)),
        env={"SKYCAST_MEMORY_BUDGET_MB": "4096"},
    )
    assert code == 2, err
    assert err.startswith("error: horizon.slots: a global solve of 100000 slots, 3 groups and 5 ")
    assert "over SKYCAST_MEMORY_BUDGET_MB or --memory-budget-mb of 4,096 MiB" in err
    assert err.count("\n") == 1
    assert cpu_s < CPU_LIMIT_S and rss < 2**30


def test_limits_come_from_the_same_settings_and_flags_override_them(tmp_path: Path) -> None:
    request = tmp_path / "req.json"
    request.write_text(json.dumps(_request(slots=6)))
    env = {**os.environ, "SKYCAST_MAX_GROUPS": "2"}
    run = [sys.executable, "-m", "service", "plan", str(request)]
    done = subprocess.run(run, env=env, capture_output=True, text=True, timeout=120, check=False)
    assert done.returncode == 2
    assert "groups: at most 2 groups are allowed (SKYCAST_MAX_GROUPS or --max-groups)" in (
        done.stderr
    )
    users = subprocess.run(
        [*run, "--max-groups", "3", "--max-users-per-group", "4"],
        env=env,
        capture_output=True,
        text=True,
        timeout=120,
        check=False,
    )
    assert users.returncode == 2
    assert "groups[0].users: at most 4 users per group are allowed (--max-users-per-group)" in (
        users.stderr
    )
    big = subprocess.run(
        [*run, "--max-groups", "3", "--max-body-bytes", "1024"],
        env=env,
        capture_output=True,
        text=True,
        timeout=120,
        check=False,
    )
    assert big.returncode == 2 and "larger than 1024 bytes (--max-body-bytes)" in big.stderr
    bad = subprocess.run(
        run,
        env={**os.environ, "SKYCAST_MAX_SLOTS": "many"},
        capture_output=True,
        text=True,
        timeout=120,
        check=False,
    )
    assert bad.returncode == 2 and bad.stderr.startswith("error: SKYCAST_MAX_SLOTS / --max-slots")


def test_the_estimate_grows_with_slots_groups_and_users_and_the_check_names_the_limit() -> None:
    for method in ("global", "asm", "paper"):
        small = estimate_memory_bytes(method, 10, 2, 3)
        assert estimate_memory_bytes(method, 20, 2, 3) > small
        assert estimate_memory_bytes(method, 10, 3, 3) > small
        assert estimate_memory_bytes(method, 10, 2, 4) > small
    check_memory("asm", 6, 3, 5, 2**30)  # the paper's instance fits in 1 GiB
    with pytest.raises(InvalidProblem) as info:
        check_memory("asm", 10**6, 3, 5, 2**30, "SKYCAST_MEMORY_BUDGET_MB")
    assert info.value.field == "horizon.slots"
    assert "over SKYCAST_MEMORY_BUDGET_MB of 1,024 MiB" in info.value.message


def test_the_plan_commands_default_limits_are_the_settings_defaults(
    monkeypatch: pytest.MonkeyPatch, tmp_path: Path
) -> None:
    """Issue 22: without a flag, a limit variable or a .env file, ``skycast plan`` takes the
    limits without pydantic; they must be exactly what :class:`Limits` would read."""
    import argparse

    from planner.resources import machine_memory_bytes
    from service.cli.plan import LIMIT_DEFAULTS, LIMIT_FLAGS, _default_limits, limits_from
    from service.settings import Limits

    monkeypatch.chdir(tmp_path)
    for _, attr, _, _ in LIMIT_FLAGS:
        monkeypatch.delenv(f"SKYCAST_{attr.upper()}", raising=False)
    read = Limits(_env_file=None)
    for attr, value in LIMIT_DEFAULTS.items():
        assert getattr(read, attr) == value, attr
    assert read.memory_budget_mb is None
    none = argparse.Namespace(**{attr: None for _, attr, _, _ in LIMIT_FLAGS})
    fast, _ = limits_from(none)
    assert fast == _default_limits(vars(none))
    assert fast.memory_budget_bytes == read.memory_budget_bytes == machine_memory_bytes() // 2
    # Anything that could change a limit goes through the settings (and their errors).
    monkeypatch.setenv("skycast_max_slots", "7")
    assert _default_limits(vars(none)) is None
    assert limits_from(none)[0].max_slots == 7
    monkeypatch.delenv("skycast_max_slots")
    (tmp_path / ".env").write_text("SKYCAST_MAX_GROUPS=3\n")
    assert _default_limits(vars(none)) is None
    assert limits_from(none)[0].max_groups == 3


def test_skycast_plan_does_not_import_the_service_stack() -> None:
    """Issue 22: the plan command of a one-shot process loads neither pydantic nor fastapi."""
    script = (
        "import sys, runpy\n"
        f"sys.argv = ['skycast', 'plan', {str(EXAMPLE)!r}, '-o', '/dev/null']\n"
        "from service.cli import main\n"
        "assert main() == 0\n"
        "print(sorted({m.split('.')[0] for m in sys.modules} & "
        "{'pydantic', 'pydantic_settings', 'fastapi', 'sqlalchemy', 'pymavlink'}))\n"
    )
    env = {k: v for k, v in os.environ.items() if not k.upper().startswith("SKYCAST_MAX")}
    done = subprocess.run(
        [sys.executable, "-c", script],
        capture_output=True,
        text=True,
        timeout=600,
        env=env,
        cwd=EXAMPLE.parent,
        check=False,
    )
    assert done.returncode == 0, done.stderr
    assert done.stdout.strip().splitlines()[-1] == "[]"
