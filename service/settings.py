"""Service configuration: one pydantic-settings class, handed out by :func:`get_settings`.

Every setting is read from the environment with the prefix ``SKYCAST_``
(``SKYCAST_API_TOKEN``, ``SKYCAST_DATABASE_URL``, ``SKYCAST_VEHICLES``, ...)
or from a ``.env`` file in the working directory.  There is no module-level
instance: the application asks :func:`get_settings` (a FastAPI dependency that
tests override through ``app.dependency_overrides``) when it starts.
"""

from __future__ import annotations

import ipaddress
import json
import re
from functools import lru_cache
from typing import Annotated, Any, TypeVar

from pydantic import Field, SecretStr, ValidationError, field_validator
from pydantic_settings import BaseSettings, NoDecode, SettingsConfigDict, SettingsError

from planner.resources import machine_memory_bytes  # (it was defined here; the CLI needs it light)

DEFAULT_DATABASE_URL = "sqlite:///./var/skycast.db"


PREFIX = "SKYCAST_"
_CONFIG = SettingsConfigDict(env_prefix=PREFIX, env_file=".env", extra="ignore", frozen=True)


class Limits(BaseSettings):
    """The bounds on one request, shared by the service and the command line.

    ``skycast plan`` and ``skycast simulate`` read the same ``SKYCAST_*`` variables
    (and accept flags of the same names), so a request the service would refuse is
    refused on the command line too.

    Attributes
    ----------
    max_body_bytes : int
        Largest request body (and WebSocket message, and request file); 413 / exit 2 beyond.
    max_slots, max_groups, max_users_per_group : int
        Limits on ``horizon.slots``, the number of groups and users per group.
    memory_budget_mb : float or None
        The memory one solve may need, as estimated before it starts from N, G,
        the users and the method (:func:`planner.resources.estimate_memory_bytes`);
        unset: half of the machine's memory.
    """

    model_config = _CONFIG

    max_body_bytes: int = Field(default=1_000_000, ge=1024)
    max_slots: int = Field(default=1000, ge=1)
    max_groups: int = Field(default=16, ge=1)
    max_users_per_group: int = Field(default=200, ge=1)
    memory_budget_mb: float | None = Field(default=None, gt=0)

    @property
    def memory_budget_bytes(self) -> int:
        """:attr:`memory_budget_mb` in bytes (half the machine's memory when unset)."""
        if self.memory_budget_mb is None:
            return machine_memory_bytes() // 2
        return int(self.memory_budget_mb * 2**20)


class Settings(Limits):
    """All knobs of the HTTP service.

    Attributes
    ----------
    api_token : SecretStr or None
        Bearer token required by every ``/v1`` route when set
        (``SKYCAST_API_TOKEN``).  Without it, mission upload and start are
        refused unless :attr:`host` is a loopback address.
    database_url : str
        SQLAlchemy URL (``SKYCAST_DATABASE_URL``); SQLite file under ``./var``
        by default (WAL), ``postgresql+psycopg://...`` works too.
    db_auto_upgrade : bool
        ``SKYCAST_DB_AUTO_UPGRADE=1``: the service upgrades a database whose schema
        is behind this release's when it starts.  Without it (the default) it refuses
        to start on one that holds data (``skycast serve`` exits 2 naming ``skycast db
        upgrade``); an empty database, or one without a row, is brought to the newest
        schema either way (nothing can be lost).
    vehicles : dict of str to str
        Vehicle name to MAVLink connection string, as JSON in the environment:
        ``SKYCAST_VEHICLES='{"uav1": "tcp:127.0.0.1:5760"}'``.
    host, port : str, int
        Where ``skycast serve`` binds (also used for the loopback rule).
    plan_timeout_s : float
        Per-request time limit of ``POST /v1/plans`` (queue + solve); 504 past it.
    slot_timeout_s : float
        Time limit of one online slot decision; 504 past it.
    plan_workers, slot_workers : int
        Processes solving offline plans and online slot decisions.
    slot_inline_max_users : int
        Issue 24: a ``greedy`` slot without kinematics or an airspace and with at most this
        many users is decided in the service process (well under a millisecond) instead of
        a solver process, once the planner's kernels are loaded there (a trial in a thread
        while the service starts, before it answers); default 32; 0: always in a solver
        process.  A solver process's hop (pickling, two socket wakeups, its own CPU) costs
        more than such a decision: in process, a slot takes about a millisecond less CPU
        in all, a little more on the event loop.
    event_loop : str
        Issue 24: the event loop of ``skycast serve``: ``auto`` (uvloop when installed, as
        uvicorn chooses), ``asyncio`` or ``uvloop``.
    slot_fast_path : bool
        Issue 24: the common ``POST /v1/sessions/{id}/slots`` is answered by a plain ASGI
        handler (:mod:`service.api.slotpath`) with the route's parts, the same answer to the
        byte for less CPU; anything unusual goes to the route.  False: every request to it.
    db_group_commit : bool
        Issue 24: slot decisions are written by one thread, every decision waiting when
        it is free in one transaction (default); false: each in a transaction of its own.
    plan_worker_nice : int
        Niceness added to plan workers (default 10): long solves yield the CPU
        to the event loop and to online decisions.
    max_body_bytes, max_slots, max_groups, max_users_per_group, memory_budget_mb
        See :class:`Limits`.
    page_size_max : int
        Largest ``limit`` of ``GET /v1/plans``.
    cors_origins : list of str
        Origins allowed by CORS; empty (the default) disables CORS.
    sqlite_synchronous : str
        SQLite ``PRAGMA synchronous``.  ``NORMAL`` (the default, with WAL): a
        committed slot survives any crash or kill of the service, and a commit
        costs no fsync; ``FULL`` also survives power loss or an OS crash, for
        about 5 ms more per slot on this machine's disk (median; 9 ms at p99).
    vehicle_status_wait_s : float
        How long ``GET /v1/vehicles/{name}`` waits for a first heartbeat on a
        freshly opened link.
    flight_arm_timeout_s : float
        Live flight: how long the vehicle may refuse to arm (ArduCopter does for
        about 40 s after boot while its EKF settles) before ``POST .../flight``
        gives up with the vehicle's last reason.
    flight_lease_s : float
        Live flight: an instance renews its vehicle claims every fifth of this;
        a claim not renewed for this long (the instance died) is taken over by
        another instance (or the restarted one), which resumes the flight.
    flight_poll_s : float
        Live flight: how often the driving instance looks in the database for
        slots decided by other replicas and for abort requests.
    flight_late_fraction : float
        A target reached more than this fraction of a slot after its schedule
        counts in ``skycast_flight_targets_late_total``.
    max_origin_offset_m : float
        A mission upload whose origin is farther than this from the vehicle's
        home position is refused (409) unless the request says
        ``"allow_origin_offset": true``.
    mqtt_url : str or None
        Issue 23: ``mqtt://host:port`` (or ``mqtts://``, user and password in the URL) of
        the broker the OwnTracks feed subscribes to; unset: no MQTT feed.
    mqtt_topics : list of str
        The topic filters subscribed to (JSON list or comma-separated; default
        ``owntracks/+/+``).
    feed_history_per_user : int
        How many fixes per user the database keeps for the dashboard.
    clock_lease_s : float
        The longest lease of a wall session's deciding replica (a session's own is at
        most half its slot, so another replica takes over within one slot).
    clock_poll_s : float
        How often a replica lists the wall sessions and renews its leases.
    wall_fast_path : bool
        Issue 23: the replica deciding a wall session keeps its roster's fixes (refreshed
        from the database up to each deadline, only what changed) and decides a cheap
        slot (single UAV, ``greedy``, no kinematics or airspace, a roster without
        ``unknown_users``, not flown here) in the scheduler's thread, with the same
        decision as the general path; false: every deadline takes the general path
        (session re-read, solver process, decision writer).
    """

    model_config = _CONFIG

    api_token: SecretStr | None = None
    database_url: str = DEFAULT_DATABASE_URL
    db_auto_upgrade: bool = False
    vehicles: dict[str, str] = Field(default_factory=dict)
    host: str = "127.0.0.1"
    port: int = Field(default=8000, ge=0, le=65535)
    plan_timeout_s: float = Field(default=60.0, gt=0)
    slot_timeout_s: float = Field(default=10.0, gt=0)
    plan_workers: int = Field(default=2, ge=1, le=64)
    slot_workers: int = Field(default=1, ge=1, le=64)
    slot_inline_max_users: int = Field(default=32, ge=0, le=1000)
    slot_fast_path: bool = True
    db_group_commit: bool = True
    event_loop: str = Field(default="auto", pattern="^(auto|asyncio|uvloop)$")
    plan_worker_nice: int = Field(default=10, ge=0, le=19)
    page_size_max: int = Field(default=100, ge=1)
    cors_origins: list[str] = Field(default_factory=list)
    sqlite_synchronous: str = Field(default="NORMAL", pattern="^(NORMAL|FULL|EXTRA)$")
    vehicle_status_wait_s: float = Field(default=1.0, ge=0)
    flight_arm_timeout_s: float = Field(default=120.0, gt=0)
    flight_lease_s: float = Field(default=5.0, gt=0)
    flight_poll_s: float = Field(default=0.25, gt=0)
    flight_late_fraction: float = Field(default=0.15, ge=0)
    max_origin_offset_m: float = Field(default=500.0, gt=0)
    mqtt_url: str | None = None
    mqtt_topics: Annotated[list[str], NoDecode] = Field(default_factory=lambda: ["owntracks/+/+"])
    feed_history_per_user: int = Field(default=200, ge=1)
    clock_lease_s: float = Field(default=5.0, gt=0)
    clock_poll_s: float = Field(default=0.25, gt=0)
    wall_fast_path: bool = True

    @field_validator("mqtt_topics", mode="before")
    @classmethod
    def _topics_from_text(cls, value: Any) -> Any:
        if isinstance(value, str):
            if value.lstrip().startswith("["):
                return json.loads(value)
            return [t.strip() for t in value.split(",") if t.strip()]
        return value

    @field_validator("api_token")
    @classmethod
    def _blank_token_is_none(cls, value: SecretStr | None) -> SecretStr | None:
        if value is not None and not value.get_secret_value().strip():
            return None
        return value

    @property
    def token(self) -> str | None:
        """The configured bearer token in clear, or None."""
        return self.api_token.get_secret_value() if self.api_token is not None else None

    @property
    def loopback_only(self) -> bool:
        """True when the server is bound to a loopback address only."""
        if self.host in ("localhost", "ip6-localhost"):
            return True
        try:
            return ipaddress.ip_address(self.host).is_loopback
        except ValueError:
            return False


@lru_cache(maxsize=1)
def get_settings() -> Settings:
    """Return the settings read from the environment (cached; tests override the dependency).

    Returns
    -------
    Settings
    """
    return Settings()


class SettingsProblem(Exception):
    """A setting that cannot be used; ``variable`` is its environment name.

    ``str()`` is the one line ``skycast serve`` prints before exiting 2.
    """

    def __init__(self, variable: str, message: str) -> None:
        super().__init__(f"{variable}: {message}")
        self.variable = variable
        self.message = message


_FIELD_IN_ERROR = re.compile(r'field "([^"]+)"')
S = TypeVar("S", bound=BaseSettings)


def load_settings(**overrides: Any) -> Settings:
    """Read :class:`Settings` from the environment; a bad value is a :class:`SettingsProblem`.

    The problem names the variable (``SKYCAST_VEHICLES``) and, for a value that is
    not JSON, the JSON error with its position.
    """
    return _load(Settings, overrides)


def load_limits(**overrides: Any) -> Limits:
    """Read only the :class:`Limits` (the command line's planner commands)."""
    return _load(Limits, overrides)


def _load(cls: type[S], overrides: dict[str, Any]) -> S:
    try:
        return cls(**overrides)
    except ValidationError as exc:
        first = exc.errors()[0]
        loc = [str(p) for p in first.get("loc", ())]
        variable = PREFIX + (loc[0].upper() if loc else "?")
        where = f" (at {'.'.join(loc[1:])})" if len(loc) > 1 else ""
        raise SettingsProblem(variable, f"{first['msg']}{where}") from exc
    except SettingsError as exc:  # a complex value (dict, list) that is not JSON
        match = _FIELD_IN_ERROR.search(str(exc))
        variable = PREFIX + (match.group(1).upper() if match else "?")
        cause = exc.__cause__
        if isinstance(cause, json.JSONDecodeError):
            reason = f"not valid JSON: {cause.msg} at line {cause.lineno} column {cause.colno}"
        else:
            reason = f"cannot be parsed: {cause or exc}"
        raise SettingsProblem(variable, reason) from exc


def check_settings(settings: Settings) -> None:
    """What :class:`Settings` cannot check alone: the database URL, every vehicle's connection.

    Raises
    ------
    SettingsProblem
        naming the variable (and the vehicle).
    """
    from sqlalchemy.engine import make_url
    from sqlalchemy.exc import ArgumentError

    from mavlink_bridge.errors import BridgeError
    from mavlink_bridge.transport import parse_connection

    try:
        make_url(settings.database_url)
    except ArgumentError as exc:
        raise SettingsProblem(f"{PREFIX}DATABASE_URL", f"not a database URL: {exc}") from exc

    for name, connection in sorted(settings.vehicles.items()):
        if not name.strip():
            raise SettingsProblem(f"{PREFIX}VEHICLES", "a vehicle name is empty")
        try:
            parse_connection(connection)
        except BridgeError as exc:
            message = getattr(exc, "message", str(exc))
            raise SettingsProblem(f"{PREFIX}VEHICLES", f"vehicle {name!r}: {message}") from exc
