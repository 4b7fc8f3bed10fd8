"""The temperature input of a set model from the set's identified thermal model (issue 13).

One definition of the set's thermal model: the feedforward's temperature estimate runs the
same :class:`~actuator_agent.model.wire_thermal.ObserverParams` (nominal, no margin) that
the output stage's observer runs with the stated protection margin
(``thermal_identify.PROTECTION_MARGIN``). The hysteresis operator's input is that physical
temperature ``T(u)`` (heat equation with radiation and latent heat, exact for a voltage held
over a tick) passed through an explicit first-order lag ``x_k = a x_{k-1} + (1 - a) T_k``,
``a = exp(-dt / lag_s)``, identified jointly with the hysteresis: the lag is not part of the
wire's heat balance (the observer does not run it), it is what the operator's fit wants on
top of it (a slower input helps the Maxwell operator's concave branches; README, "Plant
family"). ``lag_s`` at its lower bound makes ``x`` the physical temperature itself.

The inverse (feedforward): the lag's lead on the desired input's own history,
``T_d = (x_d - a x_d,prev) / (1 - a)``, gives the temperature the wire must reach this tick,
and the observer's exact one-tick inverse (``voltage_for_v``, from the observer's real state)
the held voltage, clamped to [0, u_max] and cooling-limited (0 V when the wire cannot cool
that fast). The lead runs on the desired history, not on the lag's state: inverting both
stages deadbeat from their states (the lag demanding its whole error back in one tick, the
wire then demanding that in one tick) made the command bang-bang between 0 and 7 V and
tracked the model itself to about 1 N; a clamped tick's error decays with the lag instead.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace
from typing import Any

import numpy as np

from actuator_agent._jit import njit
from actuator_agent.model.wire_thermal import ObserverParams, WireTemperatureObserver

#: the explicit lag's bounds (s); the lower one makes the operator input the wire temperature
LAG_BOUNDS_S = (0.01, 10.0)
#: the lead pulls the lag's state back to the desired history over this time (s); None: not
#: at all (pure lead on the desired history)
LEAD_CORRECTION_S: float | None = None


@dataclass(frozen=True)
class PhysicalThermal:
    """A set model's temperature input: the set's thermal model plus the identified lag."""

    params: ObserverParams
    lag_s: float = LAG_BOUNDS_S[0]

    def __post_init__(self) -> None:
        if not isinstance(self.params, ObserverParams):
            raise ValueError("physical thermal input: params must be ObserverParams")
        v = self.lag_s
        if isinstance(v, bool) or not isinstance(v, int | float) or not math.isfinite(v) or v <= 0:
            raise ValueError(f"physical thermal input: lag_s must be > 0, got {v!r}")

    @property
    def ambient_c(self) -> float:
        return float(self.params.ambient_c)

    @property
    def tau_s(self) -> float:
        """The identified lag (the fit's time constant; named like ThermalParams.tau_s)."""
        return float(self.lag_s)

    def to_dict(self) -> dict[str, Any]:
        """The model file's ``thermal`` entry; the params live in ``thermal_model``."""
        return {"model": "observer", "lag_s": float(self.lag_s)}


def lag_decay(lag_s: float, period_s: float) -> float:
    """a = exp(-T / lag_s), with checks."""
    if not (math.isfinite(period_s) and period_s > 0.0):
        raise ValueError(f"lag: period_s must be a positive finite number, got {period_s!r}")
    if not (math.isfinite(lag_s) and lag_s > 0.0):
        raise ValueError(f"lag: lag_s must be a positive finite number, got {lag_s!r}")
    return math.exp(-period_s / lag_s)


@njit(cache=True)
def lag1_run(temp, a, x0, x, g, da):
    """x_k = a x_{k-1} + (1 - a) T_k from ``x0`` into ``x``, and dx/dlag into ``g``
    (``da`` = da/dlag)."""
    xp = x0
    gp = 0.0
    for k in range(temp.shape[0]):
        t = temp[k]
        gp = da * (xp - t) + a * gp
        xp = a * xp + (1.0 - a) * t
        x[k] = xp
        g[k] = gp


def lag1_run_ref(temp, a, x0, x, g, da):
    """Plain-Python reference of ``lag1_run``."""
    xp, gp = float(x0), 0.0
    for k in range(len(temp)):
        t = float(temp[k])
        gp = da * (xp - t) + a * gp
        xp = a * xp + (1.0 - a) * t
        x[k] = xp
        g[k] = gp


def operator_input(
    pt: PhysicalThermal, u_v: np.ndarray, period_s: float, with_sens: bool = False
) -> tuple[np.ndarray, np.ndarray | None]:
    """The operator input over a record from rest (and dx/dlag when ``with_sens``)."""
    from actuator_agent.model.thermal_identify import run_observer

    temp, _ = run_observer(u_v, period_s, pt.params)
    a = lag_decay(pt.lag_s, period_s)
    da = a * period_s / (pt.lag_s * pt.lag_s)
    x = np.empty_like(temp)
    g = np.empty_like(temp)
    lag1_run(temp, a, pt.params.ambient_c, x, g, da)
    return x, (g if with_sens else None)


class PhysicalThermalFilter:
    """Streaming operator input of a :class:`PhysicalThermal` with its exact one-tick inverse
    (the feedforward's filter; same interface as ``hysteresis.thermal.ThermalFilter``)."""

    def __init__(self, pt: PhysicalThermal, period_s: float) -> None:
        self.period_s = float(period_s)
        self.a = lag_decay(pt.lag_s, period_s)
        self.pt = pt
        self.obs = WireTemperatureObserver(pt.params, limit_c=1e9)
        self.temp_c = pt.params.ambient_c  # the operator input x (lagged temperature)
        self._xd_prev = self.temp_c  # the lead's history: last desired input (or x)
        self._xd_pending: float | None = None

    @property
    def ambient_c(self) -> float:
        return self.pt.ambient_c

    @property
    def wire_temperature_c(self) -> float:
        """The physical wire temperature estimate (before the lag)."""
        return self.obs.temperature_c

    def reset(self) -> None:
        """Rest state: wire (and operator input) at ambient, martensite."""
        self.obs.reset()
        self.temp_c = self.pt.params.ambient_c
        self._xd_prev = self.temp_c
        self._xd_pending = None

    def shift_ambient(self, ambient_c: float) -> None:
        """Move the model to ``ambient_c``, shifting its state with it (online adaptation)."""
        d = float(ambient_c) - self.pt.params.ambient_c
        t, xi = self.obs.temperature_c, self.obs.xi
        self.pt = replace(self.pt, params=replace(self.pt.params, ambient_c=float(ambient_c)))
        self.obs = WireTemperatureObserver(self.pt.params, limit_c=1e9)
        self.obs.temperature_c = t + d
        self.obs.xi = xi
        self.temp_c += d
        self._xd_prev += d

    def step(self, u_v: float) -> float:
        """Advance with voltage ``u_v`` held over the period; returns the new operator input."""
        t = self.obs.update(u_v, self.period_s)
        self.temp_c = self.a * self.temp_c + (1.0 - self.a) * t
        # the lead continues from the desired input it was asked for, else from the state
        xd = self._xd_pending
        self._xd_prev = xd if xd is not None and xd == xd else self.temp_c
        self._xd_pending = None
        return self.temp_c

    def inverse_peek(self, x_d: float, u_max_v: float = 7.0) -> float:
        """Voltage in [0, u_max_v] for the desired operator input ``x_d`` (no state change but
        the lead's pending history, which the next ``step`` commits)."""
        self._xd_pending = float(x_d)
        t_d = (x_d - self.a * self._xd_prev) / (1.0 - self.a)
        if LEAD_CORRECTION_S is not None:
            t_d += (self._xd_prev - self.temp_c) * self.pt.lag_s / LEAD_CORRECTION_S
        return self.obs.voltage_for_v(t_d, self.period_s, u_max_v)


def warmup() -> None:
    """Compile (or load from cache) the kernels here on tiny inputs."""
    z = np.zeros(2)
    lag1_run(np.ones(2), 0.9, 20.0, z, np.zeros(2), 0.01)
