"""Cost of a long live flight's record (issue 24 section 2), on SQLite and PostgreSQL.

A greedy session of ``--slots`` (2,000) one-second slots is flown through ``skycast serve``
(a subprocess) on the mock autopilot at ``--speedup`` (20x); the decisions are posted a
few slots before they are due.  At slot ``--kill-at`` (1,900) the service is SIGKILLed
and started again on the same database; it resumes the flight (after the lease) and the
rest is flown.  Printed for each backend:

* the time to store one flight event (``skycast_flight_store_seconds`` from ``/metrics``):
  the database write alone, and the whole save (view and snapshot taken, then written),
  mean over slots 50-250 and over the last 200 slots before the kill, and their ratio
  (target: within 1.5x);
* the database's size per slot (bytes), from slot 0 to 1,000 and from 1,000 to the kill
  (linear: the two agree);
* PostgreSQL: the ``flights`` row's updates until the kill, the share of them HOT and the
  TOAST tuples written per update (counted; 0 since revision 0006_pgstore_flights_hot);
* the restart: every slot's target flown (sent) once (one re-send of the last target on
  resume allowed), each stored target where its decision put it, the flight ``done``, and
  how long the vehicle waited;
* the pace: decisions posted per second against the ``speedup / slot_s`` the flight's
  clock asks for, and how many slots behind that clock the bench fell at most.  One
  client posts the decisions one after the other, so a host that serves fewer than
  ``speedup / slot_s`` slot updates a second falls behind for good, and the flight stalls
  ("no decision for slot N for 1000 slots") once it is ``stall_slots`` (1,000) behind:
  the bench then stops and says so (lower ``--speedup``), it is not the store's doing.

    .venv/bin/python bench/bench_flight_store.py                     # both backends
    .venv/bin/python bench/bench_flight_store.py --backends sqlite --slots 500 --kill-at 450
    .venv/bin/python bench/bench_flight_store.py --cpu --backends postgresql  # per save only
"""

from __future__ import annotations

import argparse
import functools
import json
import os
import re
import signal
import sqlite3
import subprocess
import sys
import tempfile
import threading
import time
import uuid
from pathlib import Path
from typing import Any

import httpx
from sqlalchemy import Engine, create_engine, text

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from mavlink_bridge import MockAutopilot  # noqa: E402
from mavlink_bridge.mock import DEFAULT_HOME  # noqa: E402
from tests.utils.serve import start_serve, stop_process  # noqa: E402

EXAMPLE = ROOT / "planner" / "examples" / "paper.json"
PG_URL = os.environ.get(
    "SKYCAST_BENCH_PG_URL", "postgresql+psycopg://postgres@127.0.0.1:5432/test?connect_timeout=3"
)
TOKEN = "bench-token"
STALL_SLOTS = 1000  # the flight holds once it waited this many slots for a decision
TERMINAL = ("done", "failed", "stalled", "overridden", "aborted")
AUTH = {"Authorization": f"Bearer {TOKEN}"}
METRIC = re.compile(r'^skycast_flight_store_seconds_(sum|count)\{part="(\w+)"\} (\S+)$', re.M)


@functools.cache
def _paper_text() -> str:
    return EXAMPLE.read_text(encoding="utf-8")


def paper() -> dict[str, Any]:
    """The paper's example request (a fresh copy; the file is read once)."""
    return dict(json.loads(_paper_text()))


def session_body(slots: int, slot_s: float) -> dict[str, Any]:
    base = paper()
    body = {k: base[k] for k in ("uav", "horizon", "channel")}
    body["uav"]["max_speed_mps"] = 5.0
    body["horizon"] = {"duration_s": slots * slot_s, "slots": slots}
    body["groups"] = [{"name": g["name"], "min_rate_bps_hz": g["min_rate_bps_hz"]}
                      for g in base["groups"]]  # fmt: skip
    body["policy"] = "greedy"
    return body


def slot_update(slot: int) -> dict[str, Any]:
    return {"slot": slot, "groups": _groups()}


@functools.cache
def _groups() -> list[dict[str, Any]]:
    groups = [{"name": g["name"], "users": [{"name": u["name"], "position_m": u["position_m"]}
                                            for u in g["users"]]}
              for g in paper()["groups"]]  # fmt: skip
    return groups


def serve(env: dict[str, str], cwd: Path) -> tuple[subprocess.Popen[str], str]:
    """``skycast serve`` started as the tests start it (:mod:`tests.utils.serve`)."""
    try:
        return start_serve(env, cwd, timeout_s=120.0)
    except AssertionError as exc:
        raise SystemExit(f"skycast serve did not start: {exc}") from exc


def store_metrics(client: httpx.Client) -> dict[tuple[str, str], float]:
    return {(part, kind): float(v) for kind, part, v in METRIC.findall(client.get("/metrics").text)}


def mean_ms(a: dict[tuple[str, str], float], b: dict[tuple[str, str], float], part: str) -> float:
    n = b.get((part, "count"), 0.0) - a.get((part, "count"), 0.0)
    s = b.get((part, "sum"), 0.0) - a.get((part, "sum"), 0.0)
    return 1e3 * s / n if n > 0 else float("nan")


class Database:
    """An empty database of the backend (a PostgreSQL schema of its own) and its size."""

    def __init__(self, backend: str, tmp: Path) -> None:
        self.backend = backend
        if backend == "sqlite":
            self.path = tmp / "bench.db"
            self.url = f"sqlite:///{self.path}"
            return
        self.schema = f"skycast_bench_{uuid.uuid4().hex[:10]}"
        self.admin = create_engine(PG_URL)
        with self.admin.begin() as conn:
            conn.execute(text(f'CREATE SCHEMA "{self.schema}"'))
        self.url = f"{PG_URL}&options=-csearch_path%3D{self.schema}"

    def size_bytes(self) -> int:
        if self.backend == "sqlite":
            with sqlite3.connect(self.path) as conn:  # the WAL's pages included
                pages = conn.execute("PRAGMA page_count").fetchone()[0]
                free = conn.execute("PRAGMA freelist_count").fetchone()[0]
                size = conn.execute("PRAGMA page_size").fetchone()[0]
            return int((pages - free) * size)
        with self.admin.connect() as conn:
            return int(conn.scalar(text(
                "SELECT coalesce(sum(pg_total_relation_size(c.oid)), 0) FROM pg_class c "
                "JOIN pg_namespace n ON n.oid = c.relnamespace "
                "WHERE n.nspname = :s AND c.relkind = 'r'"), {"s": self.schema}) or 0)  # fmt: skip

    def flights_row_stats(self) -> dict[str, int] | None:
        """PostgreSQL: the ``flights`` table's updates, HOT updates and the tuples written
        to its TOAST relation (counted: what a loaded host does not distort)."""
        if self.backend != "postgresql":
            return None
        with self.admin.connect() as conn:
            row = conn.execute(text(
                "SELECT t.n_tup_upd, t.n_tup_hot_upd, coalesce(x.n_tup_ins, 0) "
                "FROM pg_class c JOIN pg_namespace n ON n.oid = c.relnamespace "
                "JOIN pg_stat_all_tables t ON t.relid = c.oid "
                "LEFT JOIN pg_stat_all_tables x ON x.relid = c.reltoastrelid "
                "WHERE n.nspname = :s AND c.relname = 'flights'"),
                {"s": self.schema}).one()  # fmt: skip
        return {"updates": int(row[0]), "hot": int(row[1]), "toast_written": int(row[2])}

    def close(self) -> None:
        if self.backend == "postgresql":
            with self.admin.begin() as conn:
                conn.execute(text(f'DROP SCHEMA "{self.schema}" CASCADE'))
            self.admin.dispose()


def start_flight(client: httpx.Client, args: argparse.Namespace) -> str:
    """A new session flown on ``uav1`` (the mock), waited for until it is ready; its id."""
    made = client.post("/v1/sessions", json=session_body(args.slots, args.slot_s))
    made.raise_for_status()
    sid = str(made.json()["id"])
    home = {"lat_deg": DEFAULT_HOME.lat_deg, "lon_deg": DEFAULT_HOME.lon_deg,
            "alt_m": DEFAULT_HOME.alt_m}  # fmt: skip
    body = {"vehicle": "uav1", "origin": home, "takeoff": True, "finish": "hover",
            "acceptance_radius_m": 2, "on_stall": "hold", "stall_slots": STALL_SLOTS,
            "speedup": args.speedup}  # fmt: skip
    client.post(f"/v1/sessions/{sid}/flight", json=body).raise_for_status()
    end = time.monotonic() + 120
    while client.get(f"/v1/sessions/{sid}/flight").json()["state"] != "ready":
        if time.monotonic() > end:
            raise SystemExit("the flight did not become ready")
        time.sleep(0.1)
    return sid


def flown(mock: MockAutopilot, before: int) -> int:
    return sum(1 for t in mock.targets_received() if t["accepted"]) - before


def run(backend: str, args: argparse.Namespace) -> dict[str, Any]:
    tmp = Path(tempfile.mkdtemp(prefix="bench_flight_store_"))
    db = Database(backend, tmp)
    mock = MockAutopilot(listen="tcp:127.0.0.1:0", speedup=args.speedup, boot_time_s=0.3)
    mock.__enter__()
    env = dict(
        os.environ,
        SKYCAST_DATABASE_URL=db.url,
        SKYCAST_API_TOKEN=TOKEN,
        SKYCAST_PLAN_WORKERS="1",
        SKYCAST_SLOT_WORKERS="1",
        SKYCAST_MAX_SLOTS=str(args.slots),
        SKYCAST_VEHICLES=json.dumps({"uav1": mock.connection}),
        SKYCAST_FLIGHT_LEASE_S="1.5",
        SKYCAST_FLIGHT_POLL_S="0.1",
        SKYCAST_FLIGHT_ARM_TIMEOUT_S="30",
    )
    out: dict[str, Any] = {"backend": backend}
    process, url = serve(env, tmp)
    try:
        client = httpx.Client(base_url=url, headers=AUTH, timeout=60)
        sid = start_flight(client, args)
        before = flown(mock, 0)
        decisions: dict[int, list[float]] = {}
        marks: dict[str, Any] = {}
        mid = min(1000, args.kill_at // 2)
        size_at: dict[int, int] = {0: db.size_bytes()}
        # (slot, mark): a list, since the end window may begin where the start one ends.
        windows = [(50, "start0"), (250, "start1"), (args.kill_at - 200, "end0"),
                   (args.kill_at, "end1")]  # fmt: skip
        slot, killed_at, resumed_after, resumed_event = 1, None, None, False
        t0 = time.monotonic()
        # The flight's clock starts with slot 1's decision: slot k is due at
        # t1 + (k - 1) tau; ``behind`` is how many slots late the bench posted one.
        slot_wall_s = args.slot_s / args.speedup
        t1: float | None = None
        behind, looked_at, cut_short = 0.0, t0, None
        while slot <= args.slots:
            n = flown(mock, before)
            if killed_at is None and time.monotonic() - looked_at > 2.0:
                looked_at = time.monotonic()
                state = client.get(f"/v1/sessions/{sid}/flight").json()
                if state["state"] in TERMINAL:
                    cut_short = (slot, state["state"], state.get("reason"))
                    break
            # Paced on the flight's clock, a few slots ahead of it (the controller flies
            # each decision as it comes, so the targets flown cannot pace: they are the
            # decisions posted); a bench behind the clock posts as fast as it can.
            if t1 is not None and time.monotonic() < t1 + (slot - 1 - args.ahead) * slot_wall_s:
                time.sleep(0.005)
            else:
                try:
                    answer = client.post(f"/v1/sessions/{sid}/slots", json=slot_update(slot))
                    answer.raise_for_status()
                except httpx.TransportError:
                    time.sleep(0.05)
                    continue
                decisions[slot] = answer.json()["breaking_point_m"]
                posted = time.monotonic()
                t1 = posted if t1 is None else t1
                behind = max(behind, (posted - t1) / slot_wall_s - (slot - 1))
                slot += 1
            for at, name in windows:
                if name not in marks and n >= at:
                    marks[name] = store_metrics(client)
            if mid not in size_at and n >= mid:
                size_at[mid] = db.size_bytes()
            if killed_at is None and n >= args.kill_at:
                size_at[args.kill_at] = db.size_bytes()
                out["flights_row"] = db.flights_row_stats()
                killed_at = n
                process.send_signal(signal.SIGKILL)
                process.wait(timeout=30)
                kill_time = time.monotonic()
                process, url = serve(env, tmp)
                client.close()
                client = httpx.Client(base_url=url, headers=AUTH, timeout=60)
                # Idempotent re-sends of what was decided last: replayed, not flown again.
                for again in range(max(1, slot - 3), slot):
                    replay = client.post(f"/v1/sessions/{sid}/slots", json=slot_update(again))
                    assert replay.json()["breaking_point_m"] == decisions[again], again
                while flown(mock, before) <= killed_at and time.monotonic() - kill_time < 60:
                    if slot <= args.slots and slot <= flown(mock, before) + args.ahead:
                        answer = client.post(f"/v1/sessions/{sid}/slots", json=slot_update(slot))
                        answer.raise_for_status()
                        decisions[slot] = answer.json()["breaking_point_m"]
                        slot += 1
                    time.sleep(0.01)
                resumed_after = time.monotonic() - kill_time
                events = client.get(f"/v1/sessions/{sid}/flight").json()["events"]
                resumed_event = any("resumed" in str(e.get("text", "")) for e in events)
        posting_s = time.monotonic() - (t1 or t0)
        out["posted_per_s"] = (slot - 2) / posting_s if posting_s > 0 and slot > 2 else 0.0
        out["needed_per_s"] = 1.0 / slot_wall_s
        out["behind_slots"] = behind
        out["cut_short"] = cut_short
        end = time.monotonic() + 120
        view = client.get(f"/v1/sessions/{sid}/flight").json()
        while view["state"] not in TERMINAL and cut_short is None:
            if time.monotonic() > end:
                break
            time.sleep(0.5)
            view = client.get(f"/v1/sessions/{sid}/flight").json()
        out["flight_s"] = time.monotonic() - t0
        out["state"] = view["state"]
        out["reason"] = view.get("reason")
        targets = {t["slot"]: t for t in view["targets"]}
        out["targets_stored"] = len(targets)
        out["targets_where_decided"] = sum(
            1 for n, d in decisions.items() if n in targets and targets[n]["target_m"] == d
        )
        out["targets_reached"] = sum(1 for t in targets.values() if t["reached_at"] is not None)
        out["sent"] = flown(mock, before)
        out["resumed_event"] = resumed_event
        out["killed_at"] = killed_at
        out["resumed_after_s"] = resumed_after
        for part in ("write", "save"):
            start = mean_ms(marks.get("start0", {}), marks.get("start1", {}), part)
            last = mean_ms(marks.get("end0", {}), marks.get("end1", {}), part)
            out[f"{part}_ms"] = (start, last, last / start if start else float("nan"))
        k = args.kill_at
        out["mid"] = mid
        out["bytes_per_slot"] = (
            (size_at[mid] - size_at[0]) / mid if mid in size_at else float("nan"),
            (size_at[k] - size_at[mid]) / (k - mid) if k in size_at and mid in size_at
            else float("nan"),
        )  # fmt: skip
        out["db_bytes_at_kill"] = size_at.get(k)
        client.close()
    finally:
        stop_process(process, signal.SIGTERM)
        mock.__exit__(None, None, None)
        db.close()
    return out


def report(out: dict[str, Any], slots: int) -> bool:
    ok = (
        out["state"] == "done"
        and out["targets_stored"] == slots
        and out["targets_where_decided"] == slots
        and slots <= out["sent"] <= slots + 1
        and out["resumed_event"]
    )
    print(f"== {out['backend']}: {slots} slots, {out['flight_s']:.1f} s wall")
    print(f"  pace: {out['posted_per_s']:.1f} decisions posted per second, the flight's clock"
          f" needs {out['needed_per_s']:.1f}; at most {out['behind_slots']:.0f} slots behind it"
          f" (the flight stalls {STALL_SLOTS} behind)")  # fmt: skip
    if out["cut_short"] is not None:
        at, state, reason = out["cut_short"]
        print(f"  FAILED: the flight went {state} ({reason}) while the bench was posting slot {at}:"
              " the bench fell behind the flight's clock (the host serves too few slot updates"
              " a second for --speedup; lower it)")  # fmt: skip
        return False
    for part in ("write", "save"):
        start, last, ratio = out[f"{part}_ms"]
        print(f"  {part:5s} per event: slots 50-250 {start:.3f} ms, last 200 before the kill "
              f"{last:.3f} ms, ratio {ratio:.2f} (target <= 1.5)")  # fmt: skip
    a, b = out["bytes_per_slot"]
    print(
        f"  database bytes per slot: slots 0-{out['mid']} {a:.0f},"
        f" {out['mid']}-{out['killed_at']} {b:.0f}"
        f" ({out['db_bytes_at_kill']} bytes at the kill)"
    )
    row = out.get("flights_row")
    if row is not None and row["updates"]:
        print(f"  flights row until the kill: {row['updates']} updates,"
              f" {100 * row['hot'] / row['updates']:.1f} % HOT,"
              f" {row['toast_written'] / row['updates']:.2f} TOAST tuples written per"
              " update")  # fmt: skip
    after = out["resumed_after_s"]
    waited = f"{after:.1f} s" if after is not None else "(no kill: the vehicle never got there)"
    print(f"  SIGKILL at slot {out['killed_at']}: flying after {waited};"
          f" state {out['state']}, {out['targets_stored']} targets stored,"
          f" {out['targets_where_decided']} where decided, {out['targets_reached']} reached,"
          f" {out['sent']} sent (allowed {slots}..{slots + 1}), resumed event"
          f" {out['resumed_event']}: {'OK' if ok else 'FAILED'}")  # fmt: skip
    if out["state"] == "stalled":
        why = ("the bench fell behind its clock (lower --speedup)"
               if out["behind_slots"] >= STALL_SLOTS
               else "with the bench on time: not its pace, look at the flight")  # fmt: skip
        print(f"  the flight stalled ({out['reason']}) {why}")
    return ok


def cpu_per_save(args: argparse.Namespace, backend: str) -> bool:
    """``--cpu``: the same flight, its service in this process (no kill), and per save of
    the writer thread: its CPU time (``time.thread_time``, waits excluded: a figure a
    loaded machine distorts less than the wall times), its wall time and the SQL
    statements it issued, slots 50-250 against the last 200."""
    from sqlalchemy import event

    from service.api import flights
    from service.api.app import create_app
    from service.api.server import ServerThread
    from service.settings import Settings

    cpu: list[tuple[int, float, float, int]] = []  # slot, CPU s, wall s, statements
    save = flights.FlightManager._save
    counting = threading.local()

    def count(*_: Any) -> None:
        if getattr(counting, "on", False):
            counting.n += 1

    event.listen(Engine, "before_cursor_execute", count)

    def timed(manager: flights.FlightManager, live: flights.LiveFlight) -> None:
        slot = live.guided.slot if live.guided is not None else 0
        counting.on, counting.n = True, 0
        started, wall = time.thread_time(), time.perf_counter()
        try:
            save(manager, live)
        finally:
            counting.on = False
        cpu.append((slot, time.thread_time() - started, time.perf_counter() - wall, counting.n))

    flights.FlightManager._save = timed  # type: ignore[method-assign]
    tmp = Path(tempfile.mkdtemp(prefix="bench_flight_store_cpu_"))
    db = Database(backend, tmp)
    with MockAutopilot(listen="tcp:127.0.0.1:0", speedup=args.speedup, boot_time_s=0.3) as mock:
        settings = Settings(
            database_url=db.url, api_token=TOKEN, plan_workers=1,
            slot_workers=1, max_slots=args.slots, vehicles={"uav1": mock.connection},
            flight_lease_s=1.5, flight_poll_s=0.1, flight_arm_timeout_s=30,
        )  # fmt: skip
        server = ServerThread(create_app(settings)).start()
        try:
            client = httpx.Client(base_url=server.url, headers=AUTH, timeout=60)
            sid = start_flight(client, args)
            slot_wall_s = args.slot_s / args.speedup
            t1: float | None = None
            for slot in range(1, args.slots + 1):
                while t1 is not None and time.monotonic() < t1 + (slot - 1 - args.ahead) * (
                    slot_wall_s
                ):
                    time.sleep(0.003)
                client.post(f"/v1/sessions/{sid}/slots", json=slot_update(slot)).raise_for_status()
                t1 = time.monotonic() if t1 is None else t1
            end = time.monotonic() + 120
            state = client.get(f"/v1/sessions/{sid}/flight").json()["state"]
            while state not in TERMINAL and time.monotonic() < end:
                time.sleep(0.2)
                state = client.get(f"/v1/sessions/{sid}/flight").json()["state"]
            client.close()
        finally:
            server.stop()
            flights.FlightManager._save = save  # type: ignore[method-assign]
            event.remove(Engine, "before_cursor_execute", count)
            db.close()

    def mean(column: int, a: int, b: int) -> float:
        part = [row[column] for row in cpu if a <= row[0] < b]
        return sum(part) / len(part) if part else float("nan")

    print(f"== in process, {backend}: {args.slots} slots, flight {state}, {len(cpu)} saves")
    ok = state == "done"
    for column, what, scale, unit in ((1, "writer CPU per save", 1e3, " ms"),
                                      (2, "wall per save      ", 1e3, " ms"),
                                      (3, "statements per save", 1, "")):  # fmt: skip
        start, last = mean(column, 50, 250), mean(column, args.slots - 200, args.slots)
        print(f"  {what}: slots 50-250 {scale * start:.3f}{unit}, last 200 {scale * last:.3f}"
              f"{unit}, ratio {last / start:.2f} (target <= 1.5)")  # fmt: skip
        ok = ok and (column == 2 or last <= 1.5 * start)
    return ok


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--slots", type=int, default=2000)
    parser.add_argument("--kill-at", type=int, default=1900)
    parser.add_argument("--slot-s", type=float, default=1.0)
    parser.add_argument("--speedup", type=float, default=20.0)
    parser.add_argument(
        "--ahead", type=int, default=5, help="decisions posted this many slots before they are due"
    )
    parser.add_argument("--backends", default="sqlite,postgresql")
    parser.add_argument(
        "--cpu", action="store_true",
        help="only the writer's CPU, wall and statements per save, in process (each backend)",
    )
    args = parser.parse_args(argv)
    if not 450 <= args.kill_at < args.slots:
        parser.error("--kill-at must be at least 450 and below --slots")
    ok = True
    if args.cpu:
        for backend in args.backends.split(","):
            ok = cpu_per_save(args, backend) and ok
        return 0 if ok else 1
    for backend in args.backends.split(","):
        ok = report(run(backend, args), args.slots) and ok
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
