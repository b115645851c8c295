r"""Issue 12: the channel models, ``channel.model``.

``free_space`` (default, the paper's eq. ``pathlossmodel``)
    :math:`h = \mu_0 / (H^2 + r^2)`.
``probabilistic_los`` (A. Al-Hourani, S. Kandeepan, S. Lardner, "Optimal LAP
Altitude for Maximum Coverage", IEEE WCL 3(6), 2014)
    the mean gain over line-of-sight and non-line-of-sight links,

    .. math:: P_{LoS}(\theta) = \frac{1}{1 + a\, e^{-b(\theta - a)}}, \qquad
              \theta = \frac{180}{\pi}\arctan\frac{H}{r} \ \text{(degrees)},

    .. math:: h = \frac{\mu_0}{H^2 + r^2}\,
              10^{-\left(\eta_{LoS} P_{LoS} + \eta_{NLoS} (1 - P_{LoS})\right)/10},

    so that ``ref_gain_db`` keeps its meaning (the free-space gain at 1 m) and
    the excess losses :math:`\eta` are in dB.  ``channel.environment`` picks
    :math:`(a, b, \eta_{LoS}, \eta_{NLoS})` from :data:`ENVIRONMENTS`, or
    ``channel.los`` gives ``a``, ``b``, ``eta_los_db``, ``eta_nlos_db``.

The planner represents a group by its worst user, the one with the least
gain.  With :math:`a, b > 0` and :math:`\eta_{NLoS} \ge \eta_{LoS}` (checked
on input; every environment of the paper has it) the gain at a given
altitude falls with the horizontal distance (a farther user sees a lower
elevation, hence a lower LoS probability, hence a larger excess loss), so
the least gain of a group is that of its farthest user and every bound of
:mod:`planner.certificate.bnb` (the gain is largest where the distance is least) stays
valid.  Gains are functions of the altitude and of the squared slant range
:math:`L = H^2 + r^2`, as in the rest of the planner.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np

from planner.errors import InvalidProblem
from planner.model import FloatArray

MODELS = ("free_space", "probabilistic_los")
#: (a, b, eta_LoS dB, eta_NLoS dB) of Al-Hourani et al. (2014), as the issue lists them.
ENVIRONMENTS: dict[str, tuple[float, float, float, float]] = {
    "suburban": (4.88, 0.43, 0.1, 21.0),
    "urban": (9.61, 0.16, 1.0, 20.0),
    "dense_urban": (12.08, 0.11, 1.6, 23.0),
    "highrise": (27.23, 0.08, 2.3, 34.0),
}
LOS_FIELDS = ("a", "b", "eta_los_db", "eta_nlos_db")
_DB = math.log(10.0) / 10.0


@dataclass(frozen=True)
class ChannelModel:
    """The channel model; ``free_space`` ignores the LoS parameters."""

    model: str = "free_space"
    a: float = 0.0
    b: float = 0.0
    eta_los_db: float = 0.0
    eta_nlos_db: float = 0.0
    environment: str | None = None

    @property
    def free_space(self) -> bool:
        return self.model == "free_space"

    def los_probability(self, elevation_deg: FloatArray | float) -> FloatArray:
        r""":math:`P_{LoS}(\theta) = 1 / (1 + a e^{-b(\theta - a)})`, ``theta`` in degrees."""
        theta = np.asarray(elevation_deg, dtype=np.float64)
        return np.asarray(1.0 / (1.0 + self.a * np.exp(-self.b * (theta - self.a))))

    def excess_loss_db(self, altitude_m: FloatArray | float, sq_range_m2: FloatArray) -> FloatArray:
        """Mean excess loss (dB) at altitude ``H`` and squared slant range ``L = H^2 + r^2``."""
        h = np.asarray(altitude_m, dtype=np.float64)
        r = np.sqrt(np.maximum(np.asarray(sq_range_m2) - h * h, 0.0))
        p = self.los_probability(np.degrees(np.arctan2(h, r)))
        return np.asarray(self.eta_nlos_db + (self.eta_los_db - self.eta_nlos_db) * p)

    def gains(
        self, gamma0: float, altitude_m: FloatArray | float, sq_range_m2: FloatArray
    ) -> FloatArray:
        """Normalised gains :math:`h / \\sigma^2` from squared slant ranges ``L``."""
        free = gamma0 / np.asarray(sq_range_m2)
        if self.free_space:
            return np.asarray(free)
        return np.asarray(free * np.exp(-_DB * self.excess_loss_db(altitude_m, sq_range_m2)))

    def inverse_gain_slope(
        self, gamma0: float, altitude_m: FloatArray | float, sq_range_m2: FloatArray
    ) -> tuple[FloatArray, FloatArray]:
        r"""``u = 1 / a(L)`` and :math:`du/dL` at fixed altitude (the ``asm`` step's tangent).

        With :math:`u = L\,10^{\ell/10} / \gamma_0`,
        :math:`du/dL = u\,(1/L + \tfrac{\ln 10}{10}\,d\ell/dL)` and
        :math:`d\ell/dL = (\eta_{LoS} - \eta_{NLoS})\, b P (1 - P)\, d\theta/dL`,
        :math:`d\theta/dL = -\frac{180}{\pi}\frac{H}{2 r L}` (``r`` kept above
        ``1e-3 H``: the slope is unbounded right under the UAV).
        """
        big_l = np.asarray(sq_range_m2, dtype=np.float64)
        h = np.asarray(altitude_m, dtype=np.float64)
        u = 1.0 / self.gains(gamma0, h, big_l)
        if self.free_space:
            return u, np.full_like(big_l, 1.0 / gamma0)
        r = np.maximum(np.sqrt(np.maximum(big_l - h * h, 0.0)), 1e-3 * h)
        p = self.los_probability(np.degrees(np.arctan2(h, r)))
        dtheta = -(180.0 / math.pi) * h / (2.0 * r * big_l)
        dloss = (self.eta_los_db - self.eta_nlos_db) * self.b * p * (1.0 - p) * dtheta
        return u, np.asarray(u * (1.0 / big_l + _DB * dloss))

    def sq_range_for_inverse_gain(
        self, gamma0: float, altitude_m: FloatArray | float, target: FloatArray
    ) -> FloatArray:
        """Largest ``L`` with ``1 / a(L) <= target`` at fixed altitude (bisection; monotone)."""
        target = np.asarray(target, dtype=np.float64)
        h2 = np.asarray(altitude_m, dtype=np.float64) ** 2 * np.ones_like(target)
        if self.free_space:
            return np.asarray(target * gamma0)
        lo = h2.copy()
        # 1/a(L) >= L / gamma0 (losses are >= 0 dB when eta >= 0): L <= gamma0 * target.
        hi = np.maximum(gamma0 * target * np.exp(-_DB * min(self.eta_los_db, 0.0)), h2)
        for _ in range(100):
            mid = 0.5 * (lo + hi)
            ok = 1.0 / self.gains(gamma0, np.sqrt(h2), mid) <= target
            lo = np.where(ok, mid, lo)
            hi = np.where(ok, hi, mid)
        return np.asarray(np.where(1.0 / self.gains(gamma0, np.sqrt(h2), h2) <= target, lo, -1.0))

    def to_dict(self) -> dict[str, Any]:
        if self.free_space:
            return {"model": self.model}
        return {
            "model": self.model,
            "environment": self.environment,
            "los": dict(
                zip(LOS_FIELDS, (self.a, self.b, self.eta_los_db, self.eta_nlos_db), strict=True)
            ),
        }


FREE_SPACE = ChannelModel()


def _number(value: Any, path: str) -> float:
    if isinstance(value, bool) or not isinstance(value, int | float):
        raise InvalidProblem(path, f"must be a number, got {type(value).__name__}")
    number = float(value)
    if not math.isfinite(number):
        raise InvalidProblem(path, "must be finite")
    return number


def parse_channel_model(channel: Mapping[str, Any]) -> ChannelModel:
    """``channel.model`` with ``channel.environment`` or ``channel.los`` (see module docstring)."""
    model = channel.get("model", "free_space")
    if model not in MODELS:
        raise InvalidProblem("channel.model", f"must be one of {', '.join(MODELS)}, got {model!r}")
    has_env, has_los = "environment" in channel, "los" in channel
    if model == "free_space":
        for key in ("environment", "los"):
            if key in channel:
                raise InvalidProblem(
                    f"channel.{key}", 'applies only with channel.model "probabilistic_los"'
                )
        return FREE_SPACE
    if has_env == has_los:
        raise InvalidProblem(
            "channel.environment",
            "probabilistic_los needs exactly one of channel.environment "
            f"({', '.join(ENVIRONMENTS)}) or channel.los",
        )
    if has_env:
        env = channel["environment"]
        if env not in ENVIRONMENTS:
            raise InvalidProblem(
                "channel.environment", f"must be one of {', '.join(ENVIRONMENTS)}, got {env!r}"
            )
        a, b, eta_los, eta_nlos = ENVIRONMENTS[env]
        return ChannelModel(model, a, b, eta_los, eta_nlos, environment=str(env))
    los = channel["los"]
    if not isinstance(los, Mapping):
        raise InvalidProblem("channel.los", "must be an object with " + ", ".join(LOS_FIELDS))
    unknown = sorted(set(los) - set(LOS_FIELDS))
    if unknown:
        raise InvalidProblem(f"channel.los.{unknown[0]}", "is not a LoS parameter")
    values: dict[str, float] = {}
    for name in LOS_FIELDS:
        if name not in los:
            raise InvalidProblem(f"channel.los.{name}", "is required")
        values[name] = _number(los[name], f"channel.los.{name}")
    for name in ("a", "b"):
        if values[name] <= 0.0:
            raise InvalidProblem(f"channel.los.{name}", f"must be positive, got {values[name]:g}")
    if values["eta_los_db"] < 0.0:
        raise InvalidProblem("channel.los.eta_los_db", "must not be negative (an excess loss)")
    if values["eta_nlos_db"] < values["eta_los_db"]:
        raise InvalidProblem(
            "channel.los.eta_nlos_db",
            "must be at least eta_los_db (NLoS links lose more than LoS links)",
        )
    return ChannelModel(
        model, values["a"], values["b"], values["eta_los_db"], values["eta_nlos_db"]
    )
