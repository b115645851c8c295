"""The flown rate of a live flight (issue 21): the plan's rate along the path actually flown.

The flight (:mod:`mavlink_bridge.flight`) records the positions it receives
(GLOBAL_POSITION_INT, asked at 10 Hz); this module, in the service because it
needs the planner's channel, turns them into per-slot figures:

``planned_rate_bps_hz``
    the decision's rate, at the breaking point q[n] (the paper's objective);
``path_rate_bps_hz``
    the slot's rate time-averaged over the slot along the planned path: the
    planned trajectory segment with kinematics, else the straight
    constant-speed chord q[n-1] -> q[n];
``flown_rate_bps_hz``
    the same slot's users and powers, the channel at the *flown* positions,
    time-averaged over the slot;
``tracking_error_m``
    ``{"rms", "max"}`` of flown minus planned position at the same times.

Slot n is plan time (n-1) tau .. n tau, plan time ``(wall - t1) * speedup``
(t1: slot 1's decision, the flight's clock).  Both averages are the
trapezoid over the grid t_k = (n-1) tau + k d, k = 0..m (d = tau / m, m the
smallest integer >= 10 with d <= 0.1 s, the trajectories' own rule); the flown
position at t_k is interpolated linearly between the two recorded positions
around it.  A slot whose window is not yet flown to its end is computed over
the part flown (``complete`` false); one with no position in its window has
no figures.  Totals: the sums of the slot rates (as ``total_rate_bps_hz``
sums them), the RMS and max over every slot's grid.
"""

from __future__ import annotations

import bisect
import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from planner import OnlineConfig
from planner.model import normalised_gains, rates_bps_hz
from planner.problem import pack_users

__all__ = ["FlownRates", "SlotPlan", "grid_steps"]

Sample = tuple[float, float, float, float]  # wall s, east, north, up


def grid_steps(tau_s: float) -> int:
    """m: the smallest integer >= 10 with tau / m <= 0.1 s."""
    return max(10, math.ceil(tau_s / 0.1 - 1e-9))


@dataclass(frozen=True)
class SlotPlan:
    """What one decided slot planned: its points, users, powers, rate and path."""

    slot: int
    start_m: tuple[float, float]  # q[n-1]
    end_m: tuple[float, float]  # q[n]
    users: list[list[list[float]]]  # per group, [east, north] per user
    power_w: list[float]
    planned_rate_bps_hz: float
    trajectory: dict[str, Any] | None = None  # the slot's planned segment (kinematics)

    def path(self, tau_s: float) -> tuple[np.ndarray, np.ndarray]:
        """Plan times (0..tau within the slot) and planned positions ``(m+1, 2)``."""
        if self.trajectory is not None:
            pos = np.asarray(self.trajectory["position_m"], dtype=float)
            times = np.arange(len(pos)) * float(self.trajectory["dt_s"])
            return times, pos
        m = grid_steps(tau_s)
        s = np.linspace(0.0, 1.0, m + 1)[:, None]
        start, end = np.asarray(self.start_m), np.asarray(self.end_m)
        return s[:, 0] * tau_s, start + s * (end - start)


def _trapezoid_mean(values: np.ndarray, times: np.ndarray) -> float:
    span = float(times[-1] - times[0])
    if span <= 0:
        return float(values[0])
    return float(np.sum((values[1:] + values[:-1]) * np.diff(times)) / (2.0 * span))


@dataclass
class FlownRates:
    """Per-slot flown-rate figures of one flight (not thread-safe: the caller locks).

    The figures are kept as the positions come (:meth:`update`): a complete slot's are
    computed once and added to the totals, and only the slots not complete yet are
    looked at again, so that a long flight's update costs what a short one's does.

    Parameters
    ----------
    config : dict
        The session's stored request (its channel, altitude and groups).
    slot_duration_s, speedup : float
    """

    config: dict[str, Any]
    slot_duration_s: float
    speedup: float
    plans: dict[int, SlotPlan] = field(default_factory=dict)
    figures: dict[int, dict[str, Any]] = field(default_factory=dict)  # complete slots only
    _online: OnlineConfig | None = None
    _pending: set[int] = field(default_factory=set)  # planned, not complete, may still be
    _public: dict[int, dict[str, Any]] = field(default_factory=dict)  # slot -> public figures
    _changed: set[int] = field(default_factory=set)  # slots whose public figures changed
    _sums: list[float] = field(default_factory=lambda: [0.0, 0.0, 0.0, 0.0, 0.0, 0.0])

    def _channel(self) -> OnlineConfig:
        if self._online is None:
            self._online = OnlineConfig.from_request(self.config)
        return self._online

    def add(self, plan: SlotPlan) -> None:
        """A decided slot (idempotent)."""
        if plan.slot not in self.plans:
            self.plans[plan.slot] = plan
            self._pending.add(plan.slot)

    def rates_at(self, plan: SlotPlan, points_m: np.ndarray) -> np.ndarray:
        """The slot's sum rate (bit/s/Hz) at each of ``points_m`` ``(K, 2)``, its powers."""
        cfg = self._channel()
        arrays = [np.asarray(u, dtype=float).reshape(-1, 2) for u in plan.users]
        users, present = pack_users([arrays])
        gains = normalised_gains(
            points_m, users[0], present[0], cfg.altitude_m, cfg.gamma0, cfg.channel_model
        )
        power = np.asarray(plan.power_w, dtype=float)
        total: np.ndarray = np.asarray(rates_bps_hz(gains, power)).sum(axis=-1)
        return total

    def slot_figures(self, slot: int, t1: float | None, flown: np.ndarray) -> dict[str, Any] | None:
        """Slot ``slot``'s figures from ``flown`` ``(S, 4)`` (wall s, east, north, up), or None."""
        return self._figures(slot, t1, flown)[0]

    def _figures(
        self, slot: int, t1: float | None, flown: np.ndarray
    ) -> tuple[dict[str, Any] | None, bool]:
        """:meth:`slot_figures`, and whether a None is for good (positions began after the
        slot did: none can come for its start any more)."""
        cached = self.figures.get(slot)
        if cached is not None:
            return cached, False
        plan = self.plans.get(slot)
        if plan is None or t1 is None or len(flown) == 0:
            return None, False
        tau = self.slot_duration_s
        offsets, planned = plan.path(tau)
        wall = t1 + ((slot - 1) * tau + offsets) / self.speedup
        times = flown[:, 0]
        if times[0] > wall[0] + 0.5 * tau / self.speedup:
            return None, True  # no position near the slot's start (the record began later)
        usable = wall <= times[-1]
        if not usable.any():
            return None, False
        count = int(np.count_nonzero(usable))
        wall, offsets, planned = wall[:count], offsets[:count], planned[:count]
        flown_m = np.stack(
            [np.interp(wall, times, flown[:, 1]), np.interp(wall, times, flown[:, 2])], axis=1
        )
        path_rate = self.rates_at(plan, planned)
        flown_rate = self.rates_at(plan, flown_m)
        error = np.linalg.norm(flown_m - planned, axis=1)
        complete = count == len(usable)
        figures = {
            "planned_rate_bps_hz": plan.planned_rate_bps_hz,
            # Over the part flown so far while the slot is not over.
            "path_rate_bps_hz": _trapezoid_mean(path_rate, offsets),
            "flown_rate_bps_hz": _trapezoid_mean(flown_rate, offsets),
            "tracking_error_m": {
                "rms": float(np.sqrt(np.mean(error**2))),
                "max": float(error.max()),
            },
            "complete": complete,
            "_sq": (float(np.sum(error**2)), len(error)),
        }
        if complete:
            self.figures[slot] = figures
        return figures, False

    def since(self, t1: float | None) -> float | None:
        """The wall time from which :meth:`update` reads positions (a second before the
        first slot not complete), or None when it reads none."""
        if not self._pending or t1 is None:
            return None
        return t1 + ((min(self._pending) - 1) * self.slot_duration_s) / self.speedup - 1.0

    def update(self, t1: float | None, flown: list[Sample]) -> None:
        """Look at the slots not complete yet with the positions ``flown`` (from the last one
        before :meth:`since` on, at least); a slot that completes joins the totals."""
        since = self.since(t1)
        if since is None or not flown:
            return
        flown = flown[max(bisect.bisect_left(flown, (since,)) - 1, 0) :]
        samples = np.asarray(flown, dtype=float).reshape(-1, 4)
        for slot in sorted(self._pending):
            fig, for_good = self._figures(slot, t1, samples)
            public_fig = None if fig is None else public(fig)
            if public_fig != self._public.get(slot):
                self._changed.add(slot)
                if public_fig is None:
                    del self._public[slot]
                else:
                    self._public[slot] = public_fig
            if fig is not None and fig["complete"]:
                self._pending.discard(slot)
                s, n = fig["_sq"]
                sums = self._sums
                sums[0] += fig["planned_rate_bps_hz"]
                sums[1] += fig["path_rate_bps_hz"]
                sums[2] += fig["flown_rate_bps_hz"]
                sums[3], sums[4] = sums[3] + s, sums[4] + n
                sums[5] = max(sums[5], fig["tracking_error_m"]["max"])
            elif for_good:
                self._pending.discard(slot)  # it never has figures

    def public_of(self, slot: int) -> dict[str, Any]:
        """Slot ``slot``'s figures as the view shows them ({} when it has none)."""
        return self._public.get(slot, {})

    def take_changed(self) -> set[int]:
        """The slots whose figures changed since the last call (then forgotten)."""
        changed, self._changed = self._changed, set()
        return changed

    def totals(self) -> dict[str, Any]:
        """The totals over the complete slots (null before the first)."""
        planned, path, flown_total, sq, count, worst = self._sums
        done = count > 0
        return {
            "planned_rate_bps_hz": planned if done else None,
            "path_rate_bps_hz": path if done else None,
            "flown_rate_bps_hz": flown_total if done else None,
            "tracking_error_m": {"rms": math.sqrt(sq / count), "max": worst} if done else None,
        }

    def view(
        self, t1: float | None, flown: list[Sample]
    ) -> tuple[dict[int, dict[str, Any]], dict[str, Any]]:
        """Per-slot figures (public keys) and the totals over the complete slots."""
        self.update(t1, flown)
        return self.per_slot(), self.totals()

    def per_slot(self) -> dict[int, dict[str, Any]]:
        """Every slot's figures as the view shows them, by slot (those that have some)."""
        return {n: self._public[n] for n in sorted(self._public)}


def public(figures: dict[str, Any]) -> dict[str, Any]:
    """The figures without the private accumulators."""
    return {k: v for k, v in figures.items() if not k.startswith("_")}
