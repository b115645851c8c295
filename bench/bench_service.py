"""Service figures: online slot round trip (HTTP, WebSocket), /healthz under load, plans per second.

Runs ``skycast serve`` as a subprocess (the deployment entry point: SQLite in
a temporary directory, 2 plan workers, 1 slot worker) and measures it from
this process over loopback::

    .venv/bin/python bench/bench_service.py [--slots 200] [--plans 24] [--only-slots]

Targets: slot round trip p99 <= 8 ms at G=3, U_g=5, HTTP and WebSocket (issue 11;
issue 4 asked for 20 ms); /healthz p99 <= 10 ms while 2 solves run.  Not a test:
it prints a table.  ``--only-slots`` measures the two round trips alone.
"""

from __future__ import annotations

import argparse
import copy
import json
import os
import re
import statistics
import subprocess
import sys
import tempfile
import threading
import time
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path
from typing import Any

import httpx
import numpy as np
from websockets.sync.client import connect

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
EXAMPLE = json.loads((ROOT / "planner" / "examples" / "paper.json").read_text())


def start_server(tmp: str) -> tuple[subprocess.Popen[str], str]:
    env = dict(
        os.environ,
        SKYCAST_DATABASE_URL=f"sqlite:///{tmp}/bench.db",
        SKYCAST_PLAN_WORKERS="2",
        SKYCAST_SLOT_WORKERS="1",
        SKYCAST_PLAN_TIMEOUT_S="300",
    )  # fmt: skip
    env.pop("SKYCAST_API_TOKEN", None)
    process = subprocess.Popen(
        [sys.executable, "-m", "service", "serve", "--port", "0", "--log-level", "warning"],
        stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True, env=env, cwd=tmp,
    )  # fmt: skip
    assert process.stdout is not None
    deadline = time.monotonic() + 120
    while time.monotonic() < deadline:
        match = re.search(r"serving on (http://\S+)", process.stdout.readline())
        if match:
            return process, match.group(1)
    process.kill()
    raise SystemExit("skycast serve did not start")


def pct(values: list[float], q: float) -> float:
    return float(np.percentile(np.asarray(values), q))


def session_body(slots: int) -> dict[str, Any]:
    body = {k: copy.deepcopy(EXAMPLE[k]) for k in ("uav", "horizon", "channel")}
    body["horizon"] = {"slots": slots, "duration_s": 10.0 * slots / 6}  # the paper's slot length
    body["groups"] = [
        {"name": g["name"], "min_rate_bps_hz": g["min_rate_bps_hz"]} for g in EXAMPLE["groups"]
    ]
    return body


def slot_update(slot: int, rng: np.random.Generator) -> dict[str, Any]:
    groups = []
    for g in EXAMPLE["groups"]:
        users = []
        for u in g["users"]:
            moved = np.asarray(u["position_m"]) + rng.normal(0, 2, 2)
            users.append({"name": u["name"], "position_m": moved.tolist()})  # fmt: skip
        groups.append({"name": g["name"], "users": users})
    return {"slot": slot, "groups": groups}


def bench_http(url: str, slots: int, warmup: int) -> list[float]:
    rng = np.random.default_rng(1)
    with httpx.Client(base_url=url, timeout=60) as client:
        sid = client.post("/v1/sessions", json=session_body(slots)).json()["id"]
        times = []
        for n in range(1, slots + 1):
            body = slot_update(n, rng)
            started = time.perf_counter()
            response = client.post(f"/v1/sessions/{sid}/slots", json=body)
            elapsed = time.perf_counter() - started
            assert response.status_code == 200, response.text
            if n > warmup:
                times.append(elapsed)
    return times


def bench_ws(url: str, slots: int, warmup: int) -> list[float]:
    rng = np.random.default_rng(2)
    sid = httpx.post(f"{url}/v1/sessions", json=session_body(slots)).json()["id"]
    times = []
    with connect(url.replace("http://", "ws://") + f"/v1/sessions/{sid}/stream") as ws:
        for n in range(1, slots + 1):
            text = json.dumps(slot_update(n, rng))
            started = time.perf_counter()
            ws.send(text)
            answer = json.loads(ws.recv(timeout=60))
            elapsed = time.perf_counter() - started
            assert answer.get("slot") == n, answer
            if n > warmup:
                times.append(elapsed)
    return times


HEAVY_SLOTS = 1000
HEAVY_REPEATS = 3


def bench_healthz_under_solves(url: str) -> tuple[list[float], float]:
    """Two clients each solve ``HEAVY_REPEATS`` plans of N=1000 back to back; poll /healthz."""
    request = copy.deepcopy(EXAMPLE)
    request["horizon"] = {"slots": HEAVY_SLOTS, "duration_s": 10.0 * HEAVY_SLOTS / 6}
    done = threading.Event()

    def solve() -> float:
        started = time.perf_counter()
        for _ in range(HEAVY_REPEATS):
            response = httpx.post(f"{url}/v1/plans", json=request, timeout=300)
            assert response.status_code == 201, response.text
        return (time.perf_counter() - started) / HEAVY_REPEATS

    times: list[float] = []
    with ThreadPoolExecutor(2) as pool, httpx.Client(base_url=url, timeout=30) as client:
        futures = [pool.submit(solve) for _ in range(2)]
        threading.Thread(
            target=lambda: ([f.result() for f in futures], done.set()), daemon=True
        ).start()
        time.sleep(0.3)  # let both solves start
        while not done.is_set() and len(times) < 20000:
            started = time.perf_counter()
            client.get("/healthz")
            times.append(time.perf_counter() - started)
            time.sleep(0.005)
        solve_s = max(f.result() for f in futures)
    return times, solve_s


def bench_plans_per_second(url: str, count: int) -> tuple[float, float]:
    rng = np.random.default_rng(3)
    requests = []
    for _ in range(count):
        request = copy.deepcopy(EXAMPLE)
        for group in request["groups"]:
            for user in group["users"]:
                user["position_m"] = (np.asarray(user["position_m"]) + rng.normal(0, 3, 2)).tolist()
        requests.append(request)

    def solve(request: dict[str, Any]) -> None:
        response = httpx.post(f"{url}/v1/plans", json=request, timeout=300)
        assert response.status_code == 201, response.text

    started = time.perf_counter()
    with ThreadPoolExecutor(4) as pool:
        list(pool.map(solve, requests))
    wall = time.perf_counter() - started
    return count / wall, wall


def bench_executors(decisions: int = 40) -> list[tuple[str, float, float]]:
    """Why slot decisions run in a process: event-loop lag while deciding inline / thread / process.

    A probe task sleeps 1 ms in a loop; its overshoot is how long the loop was unavailable.
    """
    import asyncio

    import planner
    from service.api.workers import WorkerPool

    request = session_body(100)
    config = planner.OnlineConfig.from_request(request)
    update = slot_update(1, np.random.default_rng(4))
    users = [[u["position_m"] for u in g["users"]] for g in update["groups"]]
    payload = {"config": request, "slot": 1, "previous_m": config.start_m.tolist(), "users": users}

    def decide() -> object:
        return planner.decide(config, 1, config.start_m, [np.asarray(u) for u in users])

    async def run(mode: str) -> tuple[str, float, float]:
        pool = WorkerPool("slot", 1) if mode == "process" else None
        if pool is not None:
            await pool.start()
        stop, lags = asyncio.Event(), []

        async def probe() -> None:
            while not stop.is_set():
                started = time.perf_counter()
                await asyncio.sleep(0.001)
                lags.append(time.perf_counter() - started - 0.001)

        task = asyncio.create_task(probe())
        started = time.perf_counter()
        for _ in range(decisions):
            if mode == "inline":
                decide()
                await asyncio.sleep(0)
            elif mode == "thread":
                await asyncio.to_thread(decide)
            else:
                assert pool is not None
                await pool.run("slot", payload, 30)
        per_decision = (time.perf_counter() - started) / decisions
        stop.set()
        await task
        if pool is not None:
            await pool.close()
        return mode, per_decision, pct(lags, 99)

    return [asyncio.run(run(mode)) for mode in ("inline", "thread", "process")]


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--slots", type=int, default=200, help="slots per online session")
    parser.add_argument("--plans", type=int, default=24, help="plans for the throughput figure")
    parser.add_argument(
        "--only-slots", action="store_true", help="the slot round trips only (no plans)"
    )
    args = parser.parse_args()
    warmup = 10
    health: list[float] = []
    with tempfile.TemporaryDirectory(prefix="skycast-bench-") as tmp:
        process, url = start_server(tmp)
        try:
            http = bench_http(url, args.slots, warmup)
            ws = bench_ws(url, args.slots, warmup)
            if not args.only_slots:
                health, solve_s = bench_healthz_under_solves(url)
                rate, wall = bench_plans_per_second(url, args.plans)
                executors = bench_executors()
        finally:
            process.terminate()
            process.wait(timeout=30)
    cores = os.cpu_count()
    load = f"{os.getloadavg()[0]:.2f}"
    print(
        f"skycast service benchmark ({cores} cores, load {load}; G=3, U_g=5; greedy policy; "
        "SQLite WAL)"
    )
    print(f"{'figure':<44}{'median':>10}{'p99':>10}{'n':>8}  target")
    rows = [
        ("online slot round trip, HTTP (ms)", http, "p99 <= 8 ms"),
        ("online slot round trip, WebSocket (ms)", ws, "p99 <= 8 ms"),
        ("/healthz while 2 solves run (ms)", health, "p99 <= 10 ms"),
    ]
    for name, values, target in rows:
        if not values:
            continue
        ms = [v * 1e3 for v in values]
        print(f"{name:<44}{statistics.median(ms):>10.2f}{pct(ms, 99):>10.2f}{len(ms):>8}  {target}")
    if args.only_slots:
        return 0
    print(f"  (the solves: 'global', N={HEAVY_SLOTS}, {solve_s:.1f} s each over HTTP)")
    print(
        f"plans per second, 'global' on the paper's scenario, 2 plan workers: {rate:.2f} "
        f"({args.plans} plans in {wall:.1f} s, 4 clients)"
    )
    print(
        "slot decision executor (in-process, 40 decisions): ms per decision, event-loop lag p99 ms"
    )
    for mode, per_decision, lag in executors:
        print(f"  {mode:<8}{per_decision * 1e3:>8.2f}{lag * 1e3:>10.2f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
