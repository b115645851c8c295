"""Rates and propulsion along the sampled trajectory (issue 21).

Each slot's rate is time-averaged over the slot along :math:`p(t)` with the
slot's powers, by the trapezoid rule over the slot's ``m + 1`` samples; the
propulsion energy integrates :meth:`planner.energy.Propulsion.power_w` of the
sampled speed the same way (the model is that of steady flight at each
instant's speed; the acceleration's own cost is not modelled).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from planner.energy import Propulsion
from planner.model import BoolArray, FloatArray, GainModel, normalised_gains, rates_bps_hz


@dataclass(frozen=True)
class SlotSamples:
    """Every slot's samples, ``(N, m + 1, 2)``, t from (n-1) tau to n tau inclusive."""

    position_m: FloatArray
    velocity_mps: FloatArray


def trapezoid_mean(values: FloatArray) -> FloatArray:
    """Mean over axis 1 of equally spaced samples (first and last half-weighted)."""
    m = values.shape[1] - 1
    return np.asarray((values.sum(axis=1) - 0.5 * (values[:, 0] + values[:, -1])) / m)


def path_rates_bps_hz(
    samples: SlotSamples,
    users_m: FloatArray,
    present: BoolArray,
    altitude_m: float,
    gamma0: float,
    channel: GainModel | None,
    power_w: FloatArray,
) -> FloatArray:
    """(N, G): each slot's rates time-averaged along its samples with its powers."""
    gains = normalised_gains(
        samples.position_m, users_m[:, None], present[:, None], altitude_m, gamma0, channel
    )
    return trapezoid_mean(rates_bps_hz(gains, np.asarray(power_w)[:, None, :]))


def path_propulsion_power_w(samples: SlotSamples, propulsion: Propulsion) -> FloatArray:
    """(N,): each slot's mean propulsion power along its samples (its energy over tau)."""
    speeds = np.linalg.norm(samples.velocity_mps, axis=-1)
    return trapezoid_mean(propulsion.power_w(speeds))
