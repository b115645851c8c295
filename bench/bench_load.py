"""Load and kill (issue 24 section 5): online sessions against ``skycast serve`` replicas.

One asyncio process drives every client (no thread per client).  Half of the sessions
post their slots over HTTP, half over their WebSocket stream.

* **paced**: ``--sessions`` (100) sessions each send one slot per second for
  ``--duration`` (60 s) against two replicas on one database; at ``--kill-at`` (30 s) one
  replica is SIGKILLed and its clients reconnect to the other and re-send the slot they
  were waiting for (idempotent: the same body answers the stored decision).  Printed:
  slots decided, round trip p50 / p99 before and after the kill, errors by kind, and the
  checks: every session's history holds each slot exactly once, every answer a client
  got is in it (nothing lost), no 5xx (connection resets at the kill are counted apart).
* **saturation**: closed-loop clients (each sends its next slot as soon as its answer
  comes), for each of ``--closed`` (10, 50, 100, 200) sessions: slots per second, p99;
  against every replica (the one killed in the paced run is started again first, as the
  service manager restarts it).

Each figure line also prints the replicas' CPU per decided slot (from /proc): the service
process, its main thread (the event loop) apart, and its solver workers; and their database
work per slot (:data:`COUNT_HOOK`: statements, pre-pings, BEGIN/COMMIT pairs, and the round
trips they make).  ``--path old``
runs the slot path as it was before issue 24's CPU work (:data:`OLD_PATH`), ``--path both``
old then new; ``--profile PATH`` writes a cProfile of one replica's event loop over the
closed loops.

Backends: the machine's PostgreSQL (two replicas) and SQLite (one replica: the kill
there is of the only replica, so SQLite runs the saturation only unless ``--sqlite-kill``
gives it a second replica on the same file).

    .venv/bin/python bench/bench_load.py                      # the issue's figures
    .venv/bin/python bench/bench_load.py --path both          # and the old path's, before
    .venv/bin/python bench/bench_load.py --backends sqlite --sessions 10 --duration 10 \\
        --kill-at 5 --closed 10
"""

from __future__ import annotations

import argparse
import asyncio
import functools
import json
import os
import random
import signal
import subprocess
import sys
import tempfile
import time
from collections import Counter
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import httpx
from sqlalchemy import text
from websockets.asyncio.client import ClientConnection, connect

sys.path.insert(0, str(Path(__file__).resolve().parent))
from bench_flight_store import AUTH, TOKEN, Database, paper, serve, slot_update


def session_body(slots: int) -> dict[str, Any]:
    """The paper's greedy session (its horizon and speeds) cut into ``slots`` slots."""
    base = paper()
    body = {k: base[k] for k in ("uav", "horizon", "channel")}
    body["horizon"] = {**base["horizon"], "slots": slots}
    body["groups"] = [{"name": g["name"], "min_rate_bps_hz": g["min_rate_bps_hz"]}
                      for g in base["groups"]]  # fmt: skip
    body["policy"] = "greedy"
    return body


def percentile(values: list[float], q: float) -> float:
    if not values:
        return float("nan")
    ordered = sorted(values)
    return ordered[min(len(ordered) - 1, int(q * len(ordered)))]


CLOCK_TICKS = os.sysconf("SC_CLK_TCK")


def cpu_s(pid: int, thread: int | None = None) -> float:
    """User + system CPU seconds of process ``pid`` (of its thread ``thread``) so far (0 once
    it is gone)."""
    path = f"/proc/{pid}/stat" if thread is None else f"/proc/{pid}/task/{thread}/stat"
    try:
        fields = Path(path).read_text().rsplit(")", 1)[1].split()
    except OSError:
        return 0.0
    return (int(fields[11]) + int(fields[12])) / CLOCK_TICKS  # utime, stime


def children(pid: int) -> list[int]:
    """The live child processes of ``pid`` (a replica's solver workers)."""
    found: list[int] = []
    for task in Path(f"/proc/{pid}/task").glob("*"):  # each thread's own children
        try:
            found.extend(int(c) for c in (task / "children").read_text().split())
        except OSError:
            continue
    return found


@dataclass
class Statements:
    """The replicas' database work (:data:`COUNT_HOOK`) between two readings."""

    statements: int = 0
    pings: int = 0
    ends: int = 0  # explicit COMMIT / ROLLBACK, each with its BEGIN

    @staticmethod
    def read(folder: Path) -> Statements:
        total = Statements()
        for path in folder.glob("*.json"):
            try:
                n = json.loads(path.read_text())
            except (OSError, ValueError):
                continue
            total.statements += n["statements"]
            total.pings += n["pings"]
            total.ends += n["ends"]
        return total

    def __sub__(self, other: Statements) -> Statements:
        return Statements(
            self.statements - other.statements, self.pings - other.pings, self.ends - other.ends
        )

    def per_slot(self, slots: int) -> str:
        n = max(1, slots)
        trips = self.statements + self.pings + 2 * self.ends
        return (f"DB per slot: {self.statements / n:.2f} statements, {self.pings / n:.2f}"
                f" pre-pings, {self.ends / n:.2f} BEGIN/COMMIT pairs;"
                f" {trips / n:.2f} round trips")  # fmt: skip


def postgres_backends(db: Database) -> list[int]:
    """The PostgreSQL backends serving the replicas (their connections name the schema as
    ``application_name``, :func:`replicas_for`); none for SQLite."""
    if db.backend != "postgresql":
        return []
    with db.admin.connect() as conn:
        rows = conn.execute(
            text("SELECT pid FROM pg_stat_activity WHERE application_name = :name"),
            {"name": db.schema},
        )
        return [int(pid) for (pid,) in rows]


@dataclass
class Cpu:
    """CPU seconds of the replicas' own processes (event loop, threads), of their solver
    workers, of their PostgreSQL backends and of this load generator, between two readings.

    The backends are those alive at the later reading (one that exits in between, as the
    killed replica's do, is not counted): a lower bound at a kill.
    """

    service_s: float = 0.0
    loop_s: float = 0.0  # the service's main thread: its event loop
    workers_s: float = 0.0
    db: Statements = field(default_factory=Statements)
    generator_s: float = 0.0  # this process (the clients), all its threads
    postgres: dict[int, float] = field(default_factory=dict)  # backend pid -> CPU s

    @staticmethod
    def read(replicas: list[Replica], database: Database | None = None) -> Cpu:
        cpu = Cpu(generator_s=time.process_time())
        if replicas:
            cpu.db = Statements.read(replicas[0].cwd / "counts")
        for r in replicas:
            if r.alive and r.process is not None:
                pid = r.process.pid
                cpu.service_s += cpu_s(pid)
                cpu.loop_s += cpu_s(pid, pid)
                cpu.workers_s += sum(cpu_s(c) for c in children(pid))
        if database is not None:
            cpu.postgres = {pid: cpu_s(pid) for pid in postgres_backends(database)}
        return cpu

    def __sub__(self, other: Cpu) -> Cpu:
        return Cpu(
            self.service_s - other.service_s,
            self.loop_s - other.loop_s,
            self.workers_s - other.workers_s,
            self.db - other.db,
            self.generator_s - other.generator_s,
            {p: s - other.postgres.get(p, 0.0) for p, s in self.postgres.items() if s > 0},
        )

    def per_slot_ms(self, slots: int) -> str:
        n = max(1, slots)
        postgres = (f", PostgreSQL backends {1e3 * sum(self.postgres.values()) / n:.2f} ms"
                    if self.postgres else "")  # fmt: skip
        return (f"CPU per slot: service {1e3 * self.service_s / n:.2f} ms"
                f" (event loop {1e3 * self.loop_s / n:.2f}),"
                f" solver workers {1e3 * self.workers_s / n:.2f} ms{postgres},"
                f" load generator {1e3 * self.generator_s / n:.2f} ms;"
                f" {self.db.per_slot(slots)}")  # fmt: skip


@dataclass
class Replica:
    env: dict[str, str]
    cwd: Path
    process: subprocess.Popen[str] | None = None
    url: str = ""

    def start(self) -> Replica:
        self.process, self.url = serve(self.env, self.cwd)
        return self

    def signal(self, number: int) -> None:
        assert self.process is not None
        self.process.send_signal(number)

    def kill(self) -> None:
        assert self.process is not None
        self.process.send_signal(signal.SIGKILL)
        self.process.wait(timeout=30)

    def stop(self) -> None:
        if self.process is not None and self.process.poll() is None:
            self.process.send_signal(signal.SIGTERM)
            try:
                self.process.wait(timeout=20)
            except subprocess.TimeoutExpired:
                self.process.kill()

    @property
    def alive(self) -> bool:
        return self.process is not None and self.process.poll() is None


@functools.cache
def slot_text(slot: int) -> str:
    """The JSON of slot ``slot``'s update (the same for every session: encoded once)."""
    return json.dumps(slot_update(slot))


@functools.cache
def slot_bytes(slot: int) -> bytes:
    return slot_text(slot).encode()


class Http1:
    """A keep-alive HTTP/1.1 connection for one client's slot updates: a request is one
    write, its answer read by ``Content-Length``.  A fraction of httpx's CPU per request:
    the load generator shares the cores it measures."""

    def __init__(self) -> None:
        self.reader: asyncio.StreamReader | None = None
        self.writer: asyncio.StreamWriter | None = None
        self.base = ""

    async def post(self, base: str, path: str, body: bytes) -> tuple[int, bytes]:
        """POST ``body`` (JSON) to ``base + path``: the status and the body of the answer."""
        if self.writer is None or base != self.base:
            self.close()
            host, port = base.removeprefix("http://").rsplit(":", 1)
            self.reader, self.writer = await asyncio.open_connection(host, int(port))
            self.base = base
        assert self.reader is not None
        try:
            self.writer.write(
                b"POST %s HTTP/1.1\r\nHost: %s\r\nAuthorization: Bearer %s\r\n"
                b"Content-Type: application/json\r\nContent-Length: %d\r\n\r\n%s"
                % (path.encode(), self.base[7:].encode(), TOKEN.encode(), len(body), body)
            )
            head = (await self.reader.readuntil(b"\r\n\r\n")).lower()
            at = head.index(b"\r\ncontent-length:") + 17
            data = await self.reader.readexactly(int(head[at : head.index(b"\r\n", at)]))
        except BaseException:
            self.close()
            raise
        if b"\r\nconnection: close" in head:
            self.close()
        return int(head[9:12]), data

    def close(self) -> None:
        if self.writer is not None:
            self.writer.close()
        self.reader = self.writer = None


@dataclass
class Client:
    """One session's client: where it sends, what it got back."""

    sid: str
    websocket: bool
    replica: int
    answers: dict[int, list[float]] = field(default_factory=dict)
    ws: ClientConnection | None = None
    http1: Http1 = field(default_factory=Http1)

    async def close(self) -> None:
        if self.ws is not None:
            await self.ws.close()
        self.http1.close()


@dataclass
class Tally:
    rtt_before: list[float] = field(default_factory=list)
    rtt_after: list[float] = field(default_factory=list)
    errors: Counter[str] = field(default_factory=Counter)
    decided: int = 0
    resends: int = 0
    cpu_before: Cpu | None = None  # the replicas' CPU up to the kill (the whole run without)
    decided_before: int = 0


class Load:
    """The clients of one run and the replicas they talk to."""

    def __init__(
        self, replicas: list[Replica], http: httpx.AsyncClient, database: Database | None = None
    ) -> None:
        self.replicas = replicas
        self.http = http
        self.database = database
        self.killed: int | None = None
        self.killed_at: float | None = None

    def cpu(self) -> Cpu:
        """The CPU used so far by the live replicas, their workers and backends, and us."""
        return Cpu.read([r for r in self.replicas if r.alive], self.database)

    def base(self, client: Client) -> str:
        return self.replicas[client.replica].url

    def fail_over(self, client: Client) -> None:
        """After a transport error: the client tries the next replica (as a client that
        knows two addresses does); the WebSocket is opened again."""
        client.replica = (client.replica + 1) % len(self.replicas)
        client.ws = None
        client.http1.close()

    def alive_base(self) -> str:
        return next(r.url for r in self.replicas if r.alive)

    async def new_session(self, index: int, slots: int, websocket: bool) -> Client:
        # Sessions 2k and 2k+1 (one HTTP, one WebSocket) on the same replica: each
        # replica, the killed one too, has both kinds of clients.
        replica = (index // 2) % len(self.replicas)
        made = await self.http.post(
            f"{self.replicas[replica].url}/v1/sessions", json=session_body(slots)
        )
        made.raise_for_status()
        return Client(made.json()["id"], websocket, replica)

    async def send(self, client: Client, slot: int, tally: Tally) -> float:
        """Send one slot until it is answered (re-sent after a reset); its round trip (s)."""
        while True:
            base = self.base(client)
            started = time.perf_counter()
            try:
                if client.websocket:
                    if client.ws is None:
                        ws_url = base.replace("http://", "ws://", 1)
                        client.ws = await connect(
                            f"{ws_url}/v1/sessions/{client.sid}/stream?token={TOKEN}"
                        )
                    await client.ws.send(slot_text(slot))
                    answer = json.loads(await client.ws.recv())
                    status = int(answer.get("status", 200))
                else:
                    path = f"/v1/sessions/{client.sid}/slots"
                    status, data = await client.http1.post(base, path, slot_bytes(slot))
                    answer = json.loads(data)
            except Exception as exc:
                kind = type(exc).__name__ + (" after the kill" if self.killed is not None else "")
                tally.errors[f"{'ws' if client.websocket else 'http'}: {kind}"] += 1
                self.fail_over(client)
                tally.resends += 1
                await asyncio.sleep(0.05)
                continue
            elapsed = time.perf_counter() - started
            if status != 200:
                tally.errors[f"{'ws' if client.websocket else 'http'}: {status}"] += 1
                if status >= 500:
                    await asyncio.sleep(0.05)
                    continue
                return elapsed
            client.answers[slot] = answer["breaking_point_m"]
            tally.decided += 1
            return elapsed


async def paced(load: Load, clients: list[Client], args: argparse.Namespace) -> Tally:
    tally = Tally()
    t0 = time.perf_counter() + 1.0
    slots = int(args.duration)

    async def run(client: Client) -> None:
        phase = random.random()
        for slot in range(1, slots + 1):
            await asyncio.sleep(max(0.0, t0 + slot - 1 + phase - time.perf_counter()))
            rtt = await load.send(client, slot, tally)
            after = load.killed_at is not None
            (tally.rtt_after if after else tally.rtt_before).append(rtt)

    async def killer() -> None:
        await asyncio.sleep(max(0.0, t0 + args.kill_at - time.perf_counter()))
        tally.cpu_before = load.cpu() - cpu
        tally.decided_before = tally.decided
        load.killed = 0
        load.replicas[0].kill()
        load.killed_at = time.perf_counter()

    cpu = load.cpu()
    tasks = [asyncio.create_task(run(c)) for c in clients]
    if args.kill_at and len(load.replicas) > 1:
        tasks.append(asyncio.create_task(killer()))
    await asyncio.gather(*tasks)
    if tally.cpu_before is None:
        tally.cpu_before = load.cpu() - cpu
        tally.decided_before = tally.decided
    return tally


async def check(load: Load, clients: list[Client], slots: int) -> list[str]:
    """Each session's history: every slot once, every answer given in it."""
    problems = []
    base = load.alive_base()
    for client in clients:
        history = (await load.http.get(f"{base}/v1/sessions/{client.sid}")).json()
        points = history["breaking_points_m"][1:]
        if history["slot"] != slots or len(points) != slots:
            problems.append(f"{client.sid}: {len(points)} slots stored, {slots} sent")
        for slot, answer in client.answers.items():
            if slot > len(points) or points[slot - 1] != answer:
                problems.append(f"{client.sid}: slot {slot} answered {answer}, stored otherwise")
        missing = [n for n in range(1, slots + 1) if n not in client.answers]
        if missing:
            problems.append(f"{client.sid}: slots {missing[:5]} never answered")
    return problems


@dataclass
class Closed:
    """One closed-loop run's figures."""

    rate: float
    p99_s: float
    errors: int
    decided: int
    cpu: Cpu


async def closed_loop(load: Load, sessions: int, seconds: float) -> Closed:
    clients = [await load.new_session(i, 1000, i % 2 == 1) for i in range(sessions)]
    tally = Tally()
    end = time.perf_counter() + seconds
    rtts: list[float] = []

    async def run(client: Client) -> None:
        slot = 1
        while time.perf_counter() < end and slot <= 1000:
            rtts.append(await load.send(client, slot, tally))
            slot += 1

    cpu = load.cpu()
    started = time.perf_counter()
    await asyncio.gather(*(run(c) for c in clients))
    elapsed = time.perf_counter() - started
    cpu = load.cpu() - cpu
    for c in clients:
        await c.close()
    return Closed(
        tally.decided / elapsed,
        percentile(rtts, 0.99),
        sum(tally.errors.values()),
        tally.decided,
        cpu,
    )


#: ``--profile``: a ``sitecustomize`` that lets cProfile measure the replica's main thread
#: (its event loop) in CPU time of that thread, from SIGUSR1 (the closed loops' start) to
#: SIGUSR2 (their end), and writes the profile then; the variable is dropped so that the
#: solver workers the replica starts are not profiled.
PROFILE_HOOK = """\
import cProfile, os, signal, time
_out = os.environ.pop("SKYCAST_BENCH_PROFILE", None)
if _out:
    _profile = cProfile.Profile(time.thread_time)
    signal.signal(signal.SIGUSR1, lambda *_: _profile.enable())
    signal.signal(signal.SIGUSR2, lambda *_: (_profile.disable(), _profile.dump_stats(_out)))
"""

#: A ``sitecustomize`` for every replica: counts its database work with SQLAlchemy's
#: events (statements sent, pre-pings, commits and rollbacks outside autocommit: each a
#: BEGIN and its end on the wire) and writes the counts to ``$SKYCAST_BENCH_COUNTS/<pid>.json``
#: every 0.1 s (a replica SIGKILLed keeps its last counts).
COUNT_HOOK = """\
import json, os, threading, time
_dir = os.environ.pop("SKYCAST_BENCH_COUNTS", None)
if _dir:
    from sqlalchemy import event
    from sqlalchemy.engine import Engine
    from sqlalchemy.pool import Pool
    _n = {"statements": 0, "pings": 0, "ends": 0}
    def _st(*_a): _n["statements"] += 1
    def _ck(_c, _record, fairy):
        if getattr(fairy._pool, "_pre_ping", False): _n["pings"] += 1
    def _end(conn, *_a):  # an autocommit connection's end sends nothing
        if not getattr(conn.connection.dbapi_connection, "autocommit", False): _n["ends"] += 1
    event.listen(Engine, "before_cursor_execute", _st)
    event.listen(Pool, "checkout", _ck)
    event.listen(Engine, "commit", _end)
    event.listen(Engine, "rollback", _end)
    def _write():
        path = os.path.join(_dir, f"{os.getpid()}.json")
        while True:
            with open(path + ".tmp", "w") as f: json.dump(_n, f)
            os.replace(path + ".tmp", path)
            time.sleep(0.1)
    threading.Thread(target=_write, daemon=True, name="bench-counts").start()
"""


#: ``--path old``: the settings that restore the slot path as it was before issue 24's
#: CPU work (every decision in a solver process, each written in its own transaction, on
#: asyncio's own event loop).
OLD_PATH = {
    "SKYCAST_SLOT_INLINE_MAX_USERS": "0",
    "SKYCAST_DB_GROUP_COMMIT": "0",
    "SKYCAST_EVENT_LOOP": "asyncio",
    "SKYCAST_SLOT_FAST_PATH": "0",
}


def replicas_for(
    backend: str,
    count: int,
    tmp: Path,
    workers: int,
    profile: str | None = None,
    extra: dict[str, str] | None = None,
) -> tuple[Database, list[Replica]]:
    db = Database(backend, tmp)
    env = dict(
        os.environ,
        **(extra or {}),
        # PostgreSQL: the schema's name as the connections' application_name, which
        # finds the replicas' backends (their CPU, :class:`Cpu`).
        SKYCAST_DATABASE_URL=db.url
        + (f"&application_name={db.schema}" if backend == "postgresql" else ""),
        SKYCAST_API_TOKEN=TOKEN,
        SKYCAST_PLAN_WORKERS="1",
        SKYCAST_SLOT_WORKERS=str(workers),
        SKYCAST_VEHICLES="{}",
    )
    env.pop("SKYCAST_DB_AUTO_UPGRADE", None)
    (tmp / "sitecustomize.py").write_text(PROFILE_HOOK + COUNT_HOOK)
    (tmp / "counts").mkdir(exist_ok=True)
    path = os.pathsep.join(p for p in (str(tmp), env.get("PYTHONPATH", "")) if p)
    env.update(PYTHONPATH=path, SKYCAST_BENCH_COUNTS=str(tmp / "counts"))
    first_env = env
    if profile:  # the first replica (the one killed in the paced run) is profiled
        first_env = dict(env, SKYCAST_BENCH_PROFILE=str(Path(profile).resolve()))
    first = Replica(first_env, tmp).start()  # creates the schema alone, then the others start
    return db, [first, *(Replica(env, tmp).start() for _ in range(count - 1))]


async def run_backend(backend: str, args: argparse.Namespace, old: bool = False) -> dict[str, Any]:
    tmp = Path(tempfile.mkdtemp(prefix="bench_load_"))
    out: dict[str, Any] = {"backend": backend + (" (old path)" if old else "")}
    count = 2 if backend == "postgresql" or args.sqlite_kill else 1
    profile = getattr(args, "profile", None)
    if profile:
        profile = f"{profile}.{backend}{'.old' if old else ''}"
    extra = OLD_PATH if old else None
    if not old and getattr(args, "inline_max_users", None) is not None:
        extra = {"SKYCAST_SLOT_INLINE_MAX_USERS": str(args.inline_max_users)}
    db, replicas = replicas_for(backend, count, tmp, args.slot_workers, profile, extra)
    limits = httpx.Limits(max_connections=1000, max_keepalive_connections=1000)
    try:
        async with httpx.AsyncClient(headers=AUTH, timeout=60, limits=limits) as http:
            load = Load(replicas, http, db)
            if args.duration > 0:
                clients = [
                    await load.new_session(i, int(args.duration), i % 2 == 1)
                    for i in range(args.sessions)
                ]
                tally = await paced(load, clients, args if count > 1 else _no_kill(args))
                for c in clients:
                    await c.close()
                out["paced"] = tally
                out["problems"] = await check(load, clients, int(args.duration))
            out["closed"] = {}
            # The replica killed in the paced run is started again, as the service manager
            # does (deploy/skycast.service: Restart=), so that the saturation measures the
            # deployment of ``count`` replicas, not the one left after the kill.
            restarted = [r.start() for r in replicas if args.closed and not r.alive]
            live = Load(replicas, http, db)
            out["closed_replicas"] = (len(replicas), len(restarted))
            if args.closed:  # warm: connections, caches, a first trial of in-process slots
                await closed_loop(live, 10, 3.0)
            if profile and replicas[0].alive:
                replicas[0].signal(signal.SIGUSR1)
            for n in args.closed:
                out["closed"][n] = await closed_loop(live, n, args.closed_s)
            if profile and replicas[0].alive:
                replicas[0].signal(signal.SIGUSR2)
                await asyncio.sleep(1.0)  # the profile is written
    finally:
        for r in replicas:
            r.stop()
        db.close()
    return out


def _no_kill(args: argparse.Namespace) -> argparse.Namespace:
    return argparse.Namespace(**{**vars(args), "kill_at": 0})


def report(out: dict[str, Any], args: argparse.Namespace) -> bool:
    ok = True
    print(f"== {out['backend']}")
    tally: Tally | None = out.get("paced")
    if tally is not None:
        before, after = tally.rtt_before, tally.rtt_after
        print(f"  paced: {args.sessions} sessions x 1 slot/s for {args.duration:.0f} s:"
              f" {tally.decided} slots decided, {tally.resends} re-sends")  # fmt: skip
        print(
            f"    round trip before the kill: p50 {1e3 * percentile(before, 0.5):.1f} ms,"
            f" p99 {1e3 * percentile(before, 0.99):.1f} ms (n={len(before)}, target p99 <= 25)"
        )
        if after:
            print(f"    round trip after the kill:  p50 {1e3 * percentile(after, 0.5):.1f} ms,"
                  f" p99 {1e3 * percentile(after, 0.99):.1f} ms (n={len(after)})")  # fmt: skip
        if tally.cpu_before is not None:
            print(f"    before the kill: {tally.cpu_before.per_slot_ms(tally.decided_before)}")
        print(f"    errors by kind: {dict(tally.errors) or 'none'}")
        server_errors = {k: v for k, v in tally.errors.items() if k.split(": ")[1][:1] == "5"}
        problems = out["problems"]
        verdict = "every slot exactly once, nothing lost" if not problems else problems[:5]
        print(f"    checks: {verdict}; 5xx: {server_errors or 'none'}")
        ok = not problems and not server_errors
    if out["closed"]:
        count, restarted = out["closed_replicas"]
        again = f", {restarted} killed in the paced run started again" if restarted else ""
        print(f"  closed loops against {count} replica(s){again}:")
    for n, c in out["closed"].items():
        print(f"  closed loop {n:4d} sessions: {c.rate:7.1f} slots/s, p99 {1e3 * c.p99_s:7.1f} ms,"
              f" errors {c.errors}; {c.cpu.per_slot_ms(c.decided)}")  # fmt: skip
    return ok


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--backends", default="postgresql,sqlite")
    parser.add_argument("--sessions", type=int, default=100)
    parser.add_argument("--duration", type=float, default=60.0)
    parser.add_argument("--kill-at", type=float, default=30.0)
    parser.add_argument("--closed", type=lambda s: [int(x) for x in s.split(",") if x],
                        default=[10, 50, 100, 200])  # fmt: skip
    parser.add_argument("--closed-s", type=float, default=10.0)
    parser.add_argument("--slot-workers", type=int, default=2)
    parser.add_argument("--profile", metavar="PATH",
                        help="cProfile the first replica's main thread into PATH.BACKEND"
                             " (.old appended for the old path); read it with pstats")  # fmt: skip
    parser.add_argument("--sqlite-kill", action="store_true",
                        help="two replicas on the SQLite file too, and the kill")  # fmt: skip
    parser.add_argument("--path", choices=("new", "old", "both"), default="new",
                        help="old: the slot path before issue 24's CPU work (OLD_PATH's"
                             " settings); both: old then new, per backend")  # fmt: skip
    parser.add_argument("--inline-max-users", type=int, metavar="N",
                        help="the new path with SKYCAST_SLOT_INLINE_MAX_USERS=N (greedy slots"
                             " decided in the service process; default 32)")  # fmt: skip
    args = parser.parse_args(argv)
    ok = True
    olds = {"new": [False], "old": [True], "both": [True, False]}[args.path]
    for backend in args.backends.split(","):
        for old in olds:
            ok = report(asyncio.run(run_backend(backend, args, old)), args) and ok
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
