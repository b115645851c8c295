"""Prometheus metrics of one application instance.

Each app has its own registry, so that tests can build many apps in one process.
"""

from __future__ import annotations

from prometheus_client import CollectorRegistry, Counter, Gauge, Histogram, generate_latest

LATENCY_BUCKETS_S = (
    0.001,
    0.0025,
    0.005,
    0.01,
    0.02,
    0.05,
    0.1,
    0.25,
    0.5,
    1.0,
    2.5,
    5.0,
    10.0,
    30.0,
)
SOLVE_BUCKETS_S = (
    0.001,
    0.005,
    0.01,
    0.02,
    0.05,
    0.1,
    0.25,
    0.5,
    1.0,
    2.5,
    5.0,
    10.0,
    30.0,
    60.0,
    120.0,
)


class Metrics:
    """The service's instruments.

    Attributes
    ----------
    request_seconds : Histogram
        ``skycast_http_request_duration_seconds{method, route, status}``; ``route``
        is the route template (``/v1/plans/{plan_id}``), never the raw path.
    solve_seconds : Histogram
        ``skycast_solve_duration_seconds{kind, method}``: ``kind`` is ``plan`` or
        ``slot``; ``method`` the solver method or the online policy.
    solves : Counter
        ``skycast_solves_total{kind, outcome}`` (``ok``, ``infeasible``,
        ``invalid``, ``timeout``, ``error``).
    uploads : Counter
        ``skycast_mission_uploads_total{vehicle, outcome}`` (``verified``,
        ``timeout``, ``rejected``, ``mismatch``, ``link_error``, ``error``).
    websocket_messages : Counter
        ``skycast_websocket_messages_total{outcome}``.
    workers_ready : Gauge
        ``skycast_workers_ready{pool}``.
    flight_targets_sent, flight_targets_reached, flight_targets_late : Counter
        ``skycast_flight_targets_{sent,reached,late}_total{vehicle}``: live-flight
        targets sent to the vehicle, reached within the acceptance radius, and
        reached later than ``SKYCAST_FLIGHT_LATE_FRACTION`` of a slot after schedule.
    flight_command_seconds : Histogram
        ``skycast_flight_command_latency_seconds{vehicle}``: from the slot update's
        arrival (HTTP or WebSocket) to its SET_POSITION_TARGET leaving the service.
    flight_store_seconds : Histogram
        ``skycast_flight_store_seconds{part}``: one stored flight state, ``part``
        ``write`` (the database transaction) or ``save`` (the controller's view and
        snapshot taken, then written); ``bench/bench_flight_store.py`` reads it.
    """

    def __init__(self) -> None:
        self.registry = CollectorRegistry()
        self.request_seconds = Histogram(
            "skycast_http_request_duration_seconds",
            "HTTP request latency by route template",
            ["method", "route", "status"],
            buckets=LATENCY_BUCKETS_S,
            registry=self.registry,
        )
        self.solve_seconds = Histogram(
            "skycast_solve_duration_seconds",
            "Plan and slot solve wall time (incl. IPC)",
            ["kind", "method"],
            buckets=SOLVE_BUCKETS_S,
            registry=self.registry,
        )
        self.solves = Counter(
            "skycast_solves_total",
            "Plans and slot decisions by outcome",
            ["kind", "outcome"],
            registry=self.registry,
        )
        self.uploads = Counter(
            "skycast_mission_uploads_total",
            "Mission uploads by outcome",
            ["vehicle", "outcome"],
            registry=self.registry,
        )
        self.websocket_messages = Counter(
            "skycast_websocket_messages_total",
            "WebSocket slot messages by outcome",
            ["outcome"],
            registry=self.registry,
        )
        self.workers_ready = Gauge(
            "skycast_workers_ready", "Solver processes ready", ["pool"], registry=self.registry
        )

        self.flight_targets_sent = Counter(
            "skycast_flight_targets_sent_total",
            "Live-flight targets sent to the vehicle",
            ["vehicle"],
            registry=self.registry,
        )
        self.flight_targets_reached = Counter(
            "skycast_flight_targets_reached_total",
            "Live-flight targets reached within the acceptance radius",
            ["vehicle"],
            registry=self.registry,
        )
        self.flight_targets_late = Counter(
            "skycast_flight_targets_late_total",
            "Live-flight targets reached late (beyond the tolerated fraction of a slot)",
            ["vehicle"],
            registry=self.registry,
        )
        self.flight_command_seconds = Histogram(
            "skycast_flight_command_latency_seconds",
            "Slot update received -> its position target sent to the vehicle",
            ["vehicle"],
            buckets=LATENCY_BUCKETS_S,
            registry=self.registry,
        )
        # Issue 23: position feeds and wall-clock sessions.
        self.feed_messages = Counter(
            "skycast_feed_messages_total",
            "Position messages by feed (owntracks_mqtt, owntracks, osmand, traccar, positions) "
            "and outcome (stored, ignored, invalid, rejected)",
            ["feed", "outcome"],
            registry=self.registry,
        )
        self.feed_queue = Gauge(
            "skycast_feed_queue_messages",
            "MQTT messages received and not yet stored (the listener's queue to its writer)",
            registry=self.registry,
        )
        self.feed_queue_full_seconds = Counter(
            "skycast_feed_queue_full_seconds_total",
            "Time the MQTT listener waited for room in its full queue (the broker holds the "
            "messages meanwhile)",
            registry=self.registry,
        )
        self.feed_store_seconds = Histogram(
            "skycast_feed_store_seconds",
            "An MQTT batch: its oldest message received -> the batch committed",
            buckets=LATENCY_BUCKETS_S,
            registry=self.registry,
        )
        self.wall_decisions = Counter(
            "skycast_wall_decisions_total",
            "Slots of wall sessions decided at their deadline by this instance",
            registry=self.registry,
        )
        self.wall_fallbacks = Counter(
            "skycast_wall_fallbacks_total",
            "Slots of wall sessions not decided as asked, by kind (degraded, skipped) and "
            "reason (infeasible, timeout, error)",
            ["kind", "reason"],
            registry=self.registry,
        )
        self.wall_decision_late_seconds = Histogram(
            "skycast_wall_decision_late_seconds",
            "A wall session's slot: its deadline -> its decision committed",
            buckets=LATENCY_BUCKETS_S,
            registry=self.registry,
        )
        self.flight_store_seconds = Histogram(
            "skycast_flight_store_seconds",
            "One flight state stored: the database write, or the whole save",
            ["part"],
            buckets=LATENCY_BUCKETS_S,
            registry=self.registry,
        )

    def render(self) -> bytes:
        """The text exposition format."""
        return generate_latest(self.registry)
