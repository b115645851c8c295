"""Position feeds at scale (issue 23): OwnTracks over MQTT into a wall session.

Everything real on loopback: Mosquitto at 127.0.0.1:1883 (``make test`` starts one), the
service in this process (its lifespan: solver process, MQTT listener, wall scheduler, a
temporary SQLite file), paho-mqtt publishers in processes of their own.  ``--users``
simulated users move by random way point (1-2 m/s, in a 200 m square around the origin)
and each publishes one OwnTracks ``location`` at ``--rate-hz`` (QoS 1, each user at its
own phase of the period) to ``bench-<id>/<user>/phone``; one wall session with
``--slot-s`` slots (``--slots`` of them) has them all in its roster, spread over the
paper's three groups.

Printed:

- message-to-stored latency (publish, stamped in the message, to the batch holding it
  committed: both ``time.time()`` in this process), p50 / p99 / max, and where it goes:
  publish -> the listener has it (publisher, broker, the listener's thread), the listener
  -> the writer takes its batch (queue and linger), the batch's parse, its write and
  commit; the writer's batch sizes;
- each deadline's lateness: the users read (``selected_at``, when the read that the
  decision uses starts), the fixes in hand (that read done) and the decision committed,
  minus the deadline, p50 / p99 / max (the decision includes the solver's time with that
  many users); and where the time after the deadline goes, per slot.  On the fast path
  (the default, :mod:`service.api.wallslot`; ``--general-path`` for the other):
  ``deadline_read`` the fixes changed since the last look, ``deadline_select`` the users
  chosen, the body built and its digest, ``deadline_decide`` the solver in the
  scheduler's thread, ``deadline_commit`` the insert and commit, ``deadline_hop`` after
  the commit back to the service's loop; each with the thread's CPU time
  (``deadline_*_cpu``: what a loaded host distorts least).  On the general path:
  ``deadline_read`` the latest fixes read, ``deadline_select`` the users chosen and the
  body built, ``deadline_hop`` back to the loop, ``deadline_decide`` the solver and the
  commit (:func:`online.decide_slot`), with the CPU time of the first two;
- messages published, delivered by the broker to the listener, stored, invalid, and lost
  (delivered but not stored; 0 expected).  Published but not delivered are the broker's
  (Mosquitto drops QoS 1 messages beyond a slow subscriber's queue, 1000 by default);
  the writer's batches, the CPU each part used while the session ran (cores busy: the
  service's loop, the listener and writer threads, the solver worker, the broker, the
  publishers), and the load average at the end.

    .venv/bin/python bench/bench_feeds.py                       # 1,000 users, 20 x 5 s
    .venv/bin/python bench/bench_feeds.py --users 10000 --publishers 4
    .venv/bin/python bench/bench_feeds.py --users 200 --slots 4 --slot-s 2 --json
"""

from __future__ import annotations

import argparse
import asyncio
import contextlib
import json
import math
import multiprocessing
import os
import random
import shutil
import socket
import subprocess
import sys
import tempfile
import threading
import time
import uuid
from pathlib import Path
from typing import Any

import numpy as np
import pymap3d

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

ORIGIN = (48.8566, 2.3522, 35.0)
#: A publisher sleeps only when its next user is due more than this far ahead (s).
TICK_S = 0.005


class Walker:
    """Random way point in a square of ``half_m`` around the origin."""

    def __init__(self, rng: random.Random, half_m: float = 100.0) -> None:
        self.rng, self.half_m = rng, half_m
        self.at = [rng.uniform(-half_m, half_m), rng.uniform(-half_m, half_m)]
        self._pick()

    def _pick(self) -> None:
        self.goal = [self.rng.uniform(-self.half_m, self.half_m) for _ in range(2)]
        self.speed = self.rng.uniform(1.0, 2.0)

    def step(self, dt_s: float) -> list[float]:
        de, dn = self.goal[0] - self.at[0], self.goal[1] - self.at[1]
        dist = math.hypot(de, dn)
        move = self.speed * dt_s
        if dist <= move:
            self.at = list(self.goal)
            self._pick()
        else:
            self.at = [self.at[0] + de / dist * move, self.at[1] + dn / dist * move]
        return self.at


def publisher(
    names: list[str], prefix: str, rate_hz: float, stop: Any, count: Any, port: int
) -> None:
    """One publishing process (the service's process is left to the service)."""
    import paho.mqtt.client as mqtt

    client = mqtt.Client(mqtt.CallbackAPIVersion.VERSION2)
    client.max_inflight_messages_set(1000)
    client.max_queued_messages_set(0)
    client.connect("127.0.0.1", port)
    client.loop_start()

    def wait_until(at: float) -> None:
        time.sleep(max(0.0, at - time.monotonic()))

    rng = random.Random(hash(names[0]))
    walkers = [Walker(rng) for _ in names]
    period = 1.0 / rate_hz
    next_at = time.monotonic()
    published = 0
    while not stop.is_set():
        points = np.array([w.step(period) for w in walkers])
        lat, lon, _ = pymap3d.enu2geodetic(
            points[:, 0], points[:, 1], np.zeros(len(names)), *ORIGIN
        )
        for i, name in enumerate(names):
            # Each user at its own phase of the period, as phones are, not all at once
            # (to the next 5 ms: one sleep per few users, not per message, at 10,000).
            due = next_at + i * period / len(names)
            if due - time.monotonic() > TICK_S:
                wait_until(due)
            now = time.time()
            message = {
                "_type": "location",
                "lat": float(lat[i]),
                "lon": float(lon[i]),
                "alt": 35,
                "acc": 5,
                "tst": int(now),
                "batt": 80,
                "tid": "b",
                "sent_s": now,
            }
            client.publish(f"{prefix}/{name}/phone", json.dumps(message), qos=1)
            published += 1
        count.value = published
        next_at += period
        wait_until(next_at)
    time.sleep(1.0)  # let the in-flight messages reach the broker
    client.loop_stop()
    client.disconnect()
    count.value = published


def percentiles(values: list[float]) -> dict[str, float | None]:
    if not values:
        return {"p50_ms": None, "p99_ms": None, "max_ms": None, "n": 0}
    array = np.asarray(values) * 1000.0
    return {
        "p50_ms": round(float(np.percentile(array, 50)), 2),
        "p99_ms": round(float(np.percentile(array, 99)), 2),
        "max_ms": round(float(array.max()), 2),
        "n": len(values),
    }


class CpuWatch:
    """CPU seconds per wall second over the run: this process by thread, the broker, the
    publishers (psutil; ``/proc`` underneath)."""

    def __init__(self, publisher_pids: list[int]) -> None:
        import psutil

        self.start_s = time.monotonic()
        self.me = psutil.Process()
        brokers = [p for p in psutil.process_iter(["name"]) if p.info["name"] == "mosquitto"]
        self.others = {"broker": brokers, "publishers": [psutil.Process(p) for p in publisher_pids]}
        self.before = self._sample()

    def _sample(self) -> dict[str, float]:
        import psutil

        names = {t.native_id: t.name for t in threading.enumerate()}
        out: dict[str, float] = {}
        for t in self.me.threads():
            name = names.get(t.id, "other")
            name = (
                name
                if name in ("mqtt-listen", "mqtt-writer", "MainThread")
                else ("service-loop" if t.id == LOOP_THREAD[0] else "other (pools, workers)")
            )
            out[name] = out.get(name, 0.0) + t.user_time + t.system_time
        for key, processes in self.others.items():
            total = 0.0
            for process in processes:
                with contextlib.suppress(psutil.Error):
                    times = process.cpu_times()
                    total += times.user + times.system
            out[key] = total
        for child in self.me.children(recursive=True):  # the solver worker
            if child.pid in {p.pid for p in self.others["publishers"]}:
                continue
            with contextlib.suppress(psutil.Error):
                times = child.cpu_times()
                out["solver workers"] = out.get("solver workers", 0.0) + times.user + times.system
        return out

    def used(self) -> dict[str, float]:
        after = self._sample()
        wall = time.monotonic() - self.start_s
        return {k: round((v - self.before.get(k, 0.0)) / wall, 3) for k, v in after.items()}


#: The scheduler's phases after each deadline (:attr:`WallScheduler.phases_s`; ``commit``
#: and the ``*_cpu`` of the last two on the fast path only).
PHASES = (
    "read",
    "select",
    "decide",
    "commit",
    "hop",
    "read_cpu",
    "select_cpu",
    "decide_cpu",
    "commit_cpu",
)
#: The native id of the thread running the service's event loop.
LOOP_THREAD = [0]


def session_body(users: list[str], slots: int, slot_s: float) -> dict[str, Any]:
    from tests.service.conftest import session_request

    body = session_request(slots=6)
    tau_s = body["horizon"]["duration_s"] / 6
    body["horizon"]["slots"] = slots
    body["horizon"]["duration_s"] = tau_s * slots
    body["uav"]["end_m"] = list(body["uav"]["start_m"])  # a loop: any N is reachable
    groups = [g["name"] for g in body["groups"]]
    for group in body["groups"]:
        group["min_rate_bps_hz"] = 0.0  # many users: feasible whatever the positions
    body.update(
        clock="wall",
        clock_speedup=tau_s / slot_s,
        lead_s=slot_s,
        roster=[{"user": f"{u}/phone", "group": groups[i % 3]} for i, u in enumerate(users)],
        max_age_s=3.0,
        origin={"lat_deg": ORIGIN[0], "lon_deg": ORIGIN[1], "alt_m": ORIGIN[2]},
    )
    return body


#: ``--broker tuned``: a Mosquitto of the bench's own that neither limits the QoS 1
#: messages in flight to the listener (20 by default) nor drops beyond 1,000 queued.
TUNED_BROKER = "max_inflight_messages 0\nmax_queued_messages 0\npersistence false\n"


def own_broker(tmp: Path) -> tuple[subprocess.Popen[bytes], int]:
    """``mosquitto -c`` with :data:`TUNED_BROKER` on a free loopback port."""
    with socket.socket() as sock:
        sock.bind(("127.0.0.1", 0))
        port = int(sock.getsockname()[1])
    config = tmp / "mosquitto.conf"
    config.write_text(f"listener {port} 127.0.0.1\nallow_anonymous true\n{TUNED_BROKER}")
    binary = shutil.which("mosquitto") or "/usr/sbin/mosquitto"
    process = subprocess.Popen([binary, "-c", str(config)], stderr=subprocess.DEVNULL)
    end = time.monotonic() + 10
    while time.monotonic() < end:
        with socket.socket() as sock:
            if sock.connect_ex(("127.0.0.1", port)) == 0:
                return process, port
        time.sleep(0.05)
    process.kill()
    raise RuntimeError("mosquitto did not start")


def run(args: argparse.Namespace) -> dict[str, Any]:
    from service.api.app import create_app
    from service.settings import Settings

    prefix = f"bench-{uuid.uuid4().hex[:8]}"
    tmp = Path(tempfile.mkdtemp(prefix="bench-feeds-"))
    broker, port = own_broker(tmp) if args.broker == "tuned" else (None, 1883)
    latencies: list[float] = []
    arrivals: list[float] = []
    queued: list[float] = []  # received -> its batch taken by the writer (queue + linger)
    parse_s: list[float] = []  # per batch: taken -> parsed
    write_s: list[float] = []  # per batch: parsed -> committed
    sizes: list[int] = []

    def observe(batch: Any) -> None:
        parse_s.append(batch.parsed_s - batch.taken_s)
        write_s.append(batch.stored_s - batch.parsed_s)
        sizes.append(len(batch.messages))
        for data, received_s in batch.messages:
            if isinstance(data.get("sent_s"), float):
                latencies.append(batch.stored_s - data["sent_s"])
                arrivals.append(received_s - data["sent_s"])
                queued.append(batch.taken_s - received_s)

    settings = Settings(
        database_url=f"sqlite:///{tmp / 'skycast.db'}",
        plan_workers=1,
        slot_workers=1,
        mqtt_url=f"mqtt://127.0.0.1:{port}",
        mqtt_topics=[f"{prefix}/+/+"],
        max_users_per_group=args.users,
        max_body_bytes=50_000_000,
        slot_timeout_s=60.0,
        wall_fast_path=not args.general_path,
    )
    from service.api import mqtt

    if args.qos is not None:
        mqtt.SUBSCRIBE_QOS = args.qos
    app = create_app(settings)
    loop = asyncio.new_event_loop()

    def serve() -> None:
        LOOP_THREAD[0] = threading.get_native_id()
        loop.run_forever()

    threading.Thread(target=serve, daemon=True).start()

    def call(coro: Any, timeout: float = 180) -> Any:
        return asyncio.run_coroutine_threadsafe(coro, loop).result(timeout)

    lifespan = app.router.lifespan_context(app)
    call(lifespan.__aenter__())
    state = app.state.skycast
    end = time.monotonic() + 10
    while state.feeds.mqtt != "connected" and time.monotonic() < end:
        time.sleep(0.05)
    app.state.mqtt_feed.observe = observe  # the lifespan's listener; watched, not replaced
    if args.flush_ms is not None:
        app.state.mqtt_feed.writer.flush_s = args.flush_ms / 1000.0
    users = [f"u{i:05d}" for i in range(args.users)]
    from service.api import online
    from service.api.schemas import SessionRequest

    body = session_body(users, args.slots, args.slot_s)
    created = call(online.create_session(state, SessionRequest.model_validate(body)))
    sid = created["id"]
    context = multiprocessing.get_context("spawn")
    stop = context.Event()
    counts = [context.Value("q", 0) for _ in range(args.publishers)]
    chunks = [users[i :: args.publishers] for i in range(args.publishers)]
    threads = [
        context.Process(target=publisher, args=(c, prefix, args.rate_hz, stop, counts[k], port))
        for k, c in enumerate(chunks)
    ]
    for thread in threads:
        thread.start()
    cpu = CpuWatch([p.pid for p in threads])
    record = state.repo.get_session(sid)
    deadline_total = args.slot_s * (args.slots + 1) + 60
    end = time.monotonic() + deadline_total
    while time.monotonic() < end and state.repo.get_session(sid).last_slot < args.slots:
        time.sleep(0.2)
    cpu_s = cpu.used()  # while the session ran, before the publishers stop
    stop.set()
    for thread in threads:
        thread.join(30)
    time.sleep(2.0)  # the last deliveries stored
    decided = state.repo.decisions_after(record.pk, 0)
    selected = [float(b["clock"]["late_s"]) for _, b in decided]
    committed = list(app.state.wall_scheduler.late_s)  # commit time - deadline, per slot
    in_hand = list(app.state.wall_scheduler.read_late_s)  # fixes read - deadline, per slot
    phases = list(app.state.wall_scheduler.phases_s)  # after the deadline, per slot
    used = [len(b["clock"]["used"]) for _, b in decided]
    published = sum(int(c.value) for c in counts)
    call(lifespan.__aexit__(None, None, None))  # the listener's last batch is stored
    feeds = state.feeds.as_json()
    batches = app.state.mqtt_feed.writer.batches
    loop.call_soon_threadsafe(loop.stop)
    if broker is not None:
        broker.terminate()
        broker.wait(10)
    return {
        "broker": args.broker,
        "path": "general" if args.general_path else "fast",
        "flush_ms": app.state.mqtt_feed.writer.flush_s * 1000.0,
        "qos": mqtt.SUBSCRIBE_QOS,
        "users": args.users,
        "rate_hz": args.rate_hz,
        "slots": args.slots,
        "slot_s": args.slot_s,
        "publishers": args.publishers,
        "slots_decided": len(decided),
        "users_used_per_slot": {"min": min(used, default=0), "max": max(used, default=0)},
        "message_to_stored": percentiles(latencies),
        "message_to_listener": percentiles(arrivals),
        "listener_to_writer": percentiles(queued),
        "batch_parse": percentiles(parse_s),
        "batch_write_commit": percentiles(write_s),
        "batch_size": {
            "mean": round(float(np.mean(sizes)), 1) if sizes else None,
            "max": max(sizes, default=0),
        },
        "cpu_share": cpu_s,
        "deadline_users_read": percentiles(selected),
        "deadline_fixes_in_hand": percentiles(in_hand),
        "deadline_decision_committed": percentiles(committed),
        "deadline_decision_committed_each_ms": [round(1000.0 * v, 2) for v in committed],
        **{
            f"deadline_{name}": percentiles([p[name] for p in phases if name in p])
            for name in PHASES
        },
        "messages": {
            "published": published,
            "delivered": feeds["received"],
            "stored": feeds["stored"],
            "invalid": feeds["invalid"],
            "lost_after_delivery": feeds["received"] - feeds["stored"] - feeds["invalid"],
            "write_batches": batches,
        },
        "load_average": [round(x, 2) for x in os.getloadavg()],
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--users", type=int, default=1000)
    parser.add_argument("--rate-hz", type=float, default=1.0)
    parser.add_argument("--slots", type=int, default=20)
    parser.add_argument("--slot-s", type=float, default=5.0)
    parser.add_argument("--publishers", type=int, default=1)
    parser.add_argument(
        "--broker",
        choices=("shared", "tuned"),
        default="shared",
        help="shared: the machine's Mosquitto at 127.0.0.1:1883 as configured; tuned: one "
        "of the bench's own without the in-flight and queue limits",
    )
    parser.add_argument(
        "--flush-ms", type=float, default=None, help="the writer's linger (default: the service's)"
    )
    parser.add_argument(
        "--qos", type=int, choices=(0, 1), default=None, help="the listener's subscription QoS"
    )
    parser.add_argument(
        "--general-path",
        action="store_true",
        help="decide every deadline on the general path (SKYCAST_WALL_FAST_PATH=0), to compare",
    )
    parser.add_argument("--json", action="store_true")
    args = parser.parse_args()
    result = run(args)
    if args.json:
        print(json.dumps(result))
        return
    print(
        f"{result['users']} users at {result['rate_hz']} Hz, {result['publishers']} publisher "
        f"process(es), {result['broker']} broker, subscribed at QoS {result['qos']}, "
        f"writer linger {result['flush_ms']:g} ms, the {result['path']} path; "
        f"wall session of {result['slots']} x {result['slot_s']} s slots, "
        f"{result['slots_decided']} decided, users used per slot "
        f"{result['users_used_per_slot']['min']}..{result['users_used_per_slot']['max']}"
    )
    for key in (
        "message_to_stored",
        "message_to_listener",
        "listener_to_writer",
        "batch_parse",
        "batch_write_commit",
        "deadline_users_read",
        "deadline_fixes_in_hand",
        "deadline_decision_committed",
        *(f"deadline_{name}" for name in PHASES),
    ):
        f = result[key]
        print(
            f"  {key:28s} p50 {f['p50_ms']} ms  p99 {f['p99_ms']} ms  max {f['max_ms']} ms"
            f"  (n={f['n']})"
        )
    each = ", ".join(f"{v:g}" for v in result["deadline_decision_committed_each_ms"])
    print(f"  each deadline's decision committed after it (ms, in slot order): {each}")
    m = result["messages"]
    print(
        f"  messages: published {m['published']}, delivered {m['delivered']}, stored "
        f"{m['stored']}, invalid {m['invalid']}, lost after delivery "
        f"{m['lost_after_delivery']}, in {m['write_batches']} write batches"
    )
    print(
        f"  writer batches: mean {result['batch_size']['mean']} messages, max "
        f"{result['batch_size']['max']}"
    )
    shares = ", ".join(f"{k} {v:.2f}" for k, v in sorted(result["cpu_share"].items()))
    print(f"  CPU (cores busy, while the session ran): {shares}")
    print(f"  load average (1, 5, 15 min) at the end: {result['load_average']}")


if __name__ == "__main__":
    main()
