"""Functions that run inside solver worker processes (plain data in, plain data out).

A worker process imports this module, then loops over tasks received on its
pipe.  Planner exceptions do not pickle reliably (their constructors take
keyword fields), so :func:`encode_error` turns them into tuples and
:func:`decode_error` rebuilds them in the service process, where the one
error handler maps them to HTTP answers.
"""

from __future__ import annotations

import dataclasses
import json
import os
import signal
import threading
import time
from collections import OrderedDict
from collections.abc import Callable
from multiprocessing.connection import Connection
from typing import Any

import numpy as np

from planner import (
    AirspaceInfeasible,
    Infeasible,
    InvalidProblem,
    OnlineConfig,
    PlannerError,
    SlotInfeasibility,
    SolverFailed,
    decide,
    plan_request,
    warm_up,
)
from planner.errors import KinematicsInfeasible, SeparationInfeasible
from planner.fleet.online import fleet_slot_json
from planner.online.decision import SlotDecision
from planner.online.hold import hold

ErrorTuple = tuple[str, dict[str, Any]]


class WorkerError(Exception):
    """A task failed inside a worker with an exception that is not a planner error."""

    def __init__(self, kind: str, message: str) -> None:
        super().__init__(f"{kind}: {message}")
        self.kind = kind
        self.message = message


def solve_plan(request: dict[str, Any]) -> dict[str, Any]:
    """Validate and solve an offline plan request; the result JSON."""
    return plan_request(request)


#: Issue 24: the parsed configurations of the sessions seen last (by their canonical JSON).
CONFIG_CACHE_SIZE = 256
_configs: OrderedDict[str, OnlineConfig] = OrderedDict()
_configs_lock = threading.Lock()  # the service's in-process slots and its trial thread


def online_config(request: dict[str, Any]) -> OnlineConfig:
    """:meth:`OnlineConfig.from_request` of a session's stored request, parsed once per
    distinct request (a session's is the same at every slot): its canonical JSON, the key,
    costs a fifth of the parse.  The cached configuration's arrays are read-only, so that
    a decision cannot change the next one's.
    """
    try:
        key = json.dumps(request, sort_keys=True)
    except (TypeError, ValueError):  # not plain JSON: parsed every time
        return OnlineConfig.from_request(request)
    with _configs_lock:
        config = _configs.get(key)
        if config is not None:
            _configs.move_to_end(key)
            return config
    config = OnlineConfig.from_request(request)  # an invalid request raises every time
    for f in dataclasses.fields(config):
        value = getattr(config, f.name)
        if isinstance(value, np.ndarray):
            value.setflags(write=False)
    with _configs_lock:
        _configs[key] = config
        if len(_configs) > CONFIG_CACHE_SIZE:
            _configs.popitem(last=False)
    return config


def decide_slot(payload: dict[str, Any]) -> dict[str, Any]:
    """One online decision from ``config``, ``slot``, ``previous_m`` and ``users``.

    ``config`` is the stored session request.

    ``users`` holds one list of ``[east_m, north_m]`` per group, in the
    configuration's group order.
    """
    config = online_config(payload["config"])
    users = [np.asarray(u, dtype=np.float64).reshape(-1, 2) for u in payload["users"]]
    previous = np.asarray(payload["previous_m"], dtype=np.float64)
    # Issue 21: the previous decided state's velocity and acceleration (kinematics only).
    velocity = payload.get("previous_velocity_mps")
    accel = payload.get("previous_accel_mps2")
    decision = decide(
        config,
        int(payload["slot"]),
        previous,
        users,
        None if velocity is None else np.asarray(velocity, dtype=np.float64),
        None if accel is None else np.asarray(accel, dtype=np.float64),
    )
    return slot_json(decision)


def cheap_slot(payload: dict[str, Any], max_users: int) -> bool:
    """Issue 24: whether :func:`decide_slot` of ``payload`` is known to be cheap (well under
    a millisecond): the ``greedy`` policy, no kinematics, no airspace, at most ``max_users``.

    Such a decision may run in the service process; any other stays in a solver process,
    where its time limit can kill it.
    """
    config = payload["config"]
    return (
        config.get("policy", "greedy") == "greedy"
        and "airspace" not in config
        and "max_accel_mps2" not in config["uav"]
        and sum(len(group) for group in payload["users"]) <= max_users
    )


def hold_slot(payload: dict[str, Any]) -> dict[str, Any]:
    """Issue 23: the slot held (zero power, :func:`planner.online.hold.hold`), no solver.

    Cheap enough to run in the service process, so a slot whose solve timed out is still
    decided when the solver workers are what is slow.
    """
    config = OnlineConfig.from_request(payload["config"])
    previous = np.asarray(payload["previous_m"], dtype=np.float64)
    return slot_json(hold(config, int(payload["slot"]), previous))


def slot_json(decision: SlotDecision) -> dict[str, Any]:
    """A slot decision as plain data (what :func:`decide_slot` answers)."""
    kinematic: dict[str, Any] = {}
    if decision.velocity_mps is not None and decision.trajectory is not None:
        kinematic = {
            "velocity_mps": [float(v) for v in decision.velocity_mps],
            "trajectory": decision.trajectory.to_dict(),
        }
    return {
        **kinematic,
        "slot": decision.slot,
        "breaking_point_m": [float(v) for v in decision.breaking_point_m],
        "power_w": [float(v) for v in decision.power_w],
        "rates_bps_hz": [float(v) for v in decision.rates_bps_hz],
        "slot_rate_bps_hz": decision.total_rate_bps_hz,
        "end_miss_m": float(decision.end_miss_m),
    }


def decide_fleet_slot(payload: dict[str, Any]) -> dict[str, Any]:
    """Issue 25: one fleet decision from ``config`` (a stored fleet session request),
    ``slot``, ``previous_m`` (one point per UAV), ``users`` and ``previous_association``
    (the previous slot's UAV names per group, or None); the slot answer's fleet fields."""
    return fleet_slot_json(
        payload["config"],
        int(payload["slot"]),
        payload["previous_m"],
        payload["users"],
        payload.get("previous_association"),
        payload.get("previous_velocity_mps"),  # issue 21: kinematic UAVs only
        payload.get("previous_accel_mps2"),
    )


def ping(_payload: Any) -> str:
    """A no-op task (tests and warm-up)."""
    return "pong"


def sleep(seconds: float) -> str:
    """Busy-wait ``seconds`` (tests of the time limit: a stuck solve must be killed)."""
    end = time.perf_counter() + float(seconds)
    while time.perf_counter() < end:
        pass
    return "slept"


def crash(code: int) -> None:
    """Exit the worker at once (tests of a worker dying mid-task)."""
    os._exit(int(code))


TASKS: dict[str, Callable[[Any], Any]] = {
    "plan": solve_plan,
    "slot": decide_slot,
    "hold": hold_slot,
    "fleet_slot": decide_fleet_slot,
    "ping": ping,
    "sleep": sleep,
    "crash": crash,
}


def encode_error(exc: BaseException) -> ErrorTuple:
    """Turn an exception into picklable plain data."""
    if isinstance(exc, InvalidProblem):
        return "invalid", {"field": exc.field, "message": exc.message}
    if isinstance(exc, Infeasible):
        return "infeasible", {
            "slots": [[s.slot, list(s.groups), float(s.required_power_w)] for s in exc.slots],
            "max_common_min_rate_bps_hz": float(exc.max_common_min_rate_bps_hz),
            "detail": exc.detail,
            "least_energy_j": exc.least_energy_j,
            # issue 9: the zones leave no path (shortest allowed path vs N * S_max)
            "airspace": [exc.shortest_path_m, exc.max_path_m]
            if isinstance(exc, AirspaceInfeasible)
            else None,
            # issue 21: the kinematic limits cannot hold (the field, the reason)
            "kinematics": [exc.field_name, exc.reason]
            if isinstance(exc, KinematicsInfeasible)
            else None,
            "separation": isinstance(exc, SeparationInfeasible),  # issue 25
        }
    if isinstance(exc, SolverFailed):
        return "solver_failed", {"message": str(exc)}
    if isinstance(exc, PlannerError):
        return "planner", {"message": str(exc)}
    return "crash", {"kind": type(exc).__name__, "message": " ".join(str(exc).split())}


def decode_error(kind: str, data: dict[str, Any]) -> Exception:
    """Rebuild the exception :func:`encode_error` described."""
    if kind == "invalid":
        return InvalidProblem(data["field"], data["message"])
    if kind == "infeasible":
        slots = [SlotInfeasibility(int(s), tuple(g), float(p)) for s, g, p in data["slots"]]
        if data.get("kinematics") is not None:
            return KinematicsInfeasible(*data["kinematics"])
        if data.get("separation"):
            return SeparationInfeasible(slots, 0.0, data.get("detail", ""))
        if data.get("airspace") is not None:
            shortest, longest = data["airspace"]
            return AirspaceInfeasible(
                slots,
                float(data["max_common_min_rate_bps_hz"]),
                data.get("detail", ""),
                shortest_path_m=float(shortest),
                max_path_m=float(longest),
            )
        return Infeasible(
            slots,
            float(data["max_common_min_rate_bps_hz"]),
            data.get("detail", ""),
            least_energy_j=data.get("least_energy_j"),
        )
    if kind == "solver_failed":
        return SolverFailed(data["message"])
    if kind == "planner":
        return PlannerError(data["message"])
    return WorkerError(data.get("kind", "Exception"), data.get("message", ""))


def worker_main(conn: Connection) -> None:
    """Serve tasks from ``conn`` until it closes or receives None.

    Sends ``("ready", None)`` once imports are done and the planner's compiled
    kernels are loaded (:func:`planner.warm_up`: no request waits for the
    compiler), then for each ``(task, payload)`` one of ``("ok", result)`` or
    ``("error", (kind, data))``.
    """
    warm_up()
    conn.send(("ready", None))
    while True:
        try:
            message = conn.recv()
        except (EOFError, OSError):
            return
        if message is None:
            return
        task, payload = message
        try:
            reply: tuple[str, Any] = ("ok", TASKS[task](payload))
        except Exception as exc:  # every failure goes back as data, never kills the worker
            reply = ("error", encode_error(exc))
        try:
            conn.send(reply)
        except (BrokenPipeError, OSError):
            return


def main(argv: list[str]) -> int:
    """``python -m service.api.tasks FD [NICE]``: serve tasks on the inherited socket ``FD``.

    SIGINT and SIGTERM are ignored: a Ctrl-C in the terminal (sent to the whole
    process group) or a service manager's SIGTERM to every process must not kill
    workers under the service, which tells them to stop (``None`` on the socket)
    during its own orderly shutdown, or kills them past its grace time.  A worker
    whose service is gone sees its socket close and exits.
    """
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    signal.signal(signal.SIGTERM, signal.SIG_IGN)
    if len(argv) > 1 and int(argv[1]) > 0:
        os.nice(int(argv[1]))
    conn = Connection(int(argv[0]))
    try:
        worker_main(conn)
    except KeyboardInterrupt:
        pass
    finally:
        conn.close()
    return 0


if __name__ == "__main__":
    import sys

    sys.exit(main(sys.argv[1:]))
