"""Wire temperature from the lumped heat equation (thesis eq. 2.1), the physical operator input.

With Joule power proportional to u^2 and the constants lumped, eq. 2.1 becomes
``dT/dt = (gain * u^2 - (T - T_amb)) / tau``: steady state ``T = T_amb + gain u^2``.
Discretisation is exact for an input held constant over each sample period T (zero-order
hold): with ``p = exp(-T/tau)``,

    T_k = T_amb + p (T_{k-1} - T_amb) + (1 - p) gain u_k^2

where u_k is the voltage held over the interval that ends at sample k (so T_k already reflects
u_k; the hysteresis output y_k = H(T_k) then has the same one-sample alignment as the lag
filter). The inverse solves this exactly for u_k given a desired T_k:
``u_k = sqrt(max(0, (T_d - T_amb - p (T_{k-1} - T_amb)) / ((1 - p) gain)))``, which tends to the
continuous ``sqrt(max(0, (T_d - T_amb + tau dT_d/dt)/gain))`` as T -> 0; the result is clamped
to [0, u_max]. A wire can only cool by convection: a falling T_d faster than that gives u = 0.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from actuator_agent._jit import njit
from actuator_agent.hysteresis.base import require_keys


@dataclass(frozen=True)
class ThermalParams:
    """Lumped thermal model of one set: time constant, steady-state gain (C/V^2), ambient."""

    tau_s: float = 3.0
    gain_c_per_v2: float = 5.0
    ambient_c: float = 20.0

    def __post_init__(self) -> None:
        for name in ("tau_s", "gain_c_per_v2", "ambient_c"):
            v = getattr(self, name)
            if not isinstance(v, int | float) or not math.isfinite(v):
                raise ValueError(f"thermal: {name} must be a finite number, got {v!r}")
        if self.tau_s <= 0.0:
            raise ValueError(f"thermal: tau_s must be > 0, got {self.tau_s!r}")
        if self.gain_c_per_v2 <= 0.0:
            raise ValueError(f"thermal: gain_c_per_v2 must be > 0, got {self.gain_c_per_v2!r}")

    def to_dict(self) -> dict[str, float]:
        """JSON-ready dict."""
        return {
            "tau_s": float(self.tau_s),
            "gain_c_per_v2": float(self.gain_c_per_v2),
            "ambient_c": float(self.ambient_c),
        }

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> ThermalParams:
        """Inverse of ``to_dict``; ModelDictError (a ValueError) naming a missing key."""
        require_keys(d, "thermal", ("tau_s", "gain_c_per_v2", "ambient_c"))
        return cls(float(d["tau_s"]), float(d["gain_c_per_v2"]), float(d["ambient_c"]))


def decay(tau_s: float, period_s: float) -> float:
    """p = exp(-T/tau), with checks."""
    if not (math.isfinite(period_s) and period_s > 0.0):
        raise ValueError(f"thermal: period_s must be a positive finite number, got {period_s!r}")
    if not (math.isfinite(tau_s) and tau_s > 0.0):
        raise ValueError(f"thermal: tau_s must be a positive finite number, got {tau_s!r}")
    return math.exp(-period_s / tau_s)


@njit(cache=True)
def thermal_run(u, p, gain, ambient, state, temp):
    """Temperature over the array ``u`` into ``temp``; ``state = [T_prev]`` updated in place."""
    tp = state[0]
    q = 1.0 - p
    for k in range(u.shape[0]):
        tp = ambient + p * (tp - ambient) + q * gain * u[k] * u[k]
        temp[k] = tp
    state[0] = tp


@njit(cache=True)
def thermal_run_sens(u, p, dp_dtau, gain, ambient, temp, g_tau, g_gain):
    """Temperature from ambient over ``u`` with exact dT/dtau and dT/dgain."""
    tp = ambient
    gt = 0.0
    gg = 0.0
    q = 1.0 - p
    for k in range(u.shape[0]):
        u2 = u[k] * u[k]
        gt = dp_dtau * (tp - ambient) + p * gt - dp_dtau * gain * u2
        gg = p * gg + q * u2
        tp = ambient + p * (tp - ambient) + q * gain * u2
        temp[k] = tp
        g_tau[k] = gt
        g_gain[k] = gg


def thermal_run_ref(u, p, gain, ambient, state, temp):
    """Plain-Python reference of ``thermal_run``."""
    for k in range(len(u)):
        state[0] = ambient + p * (float(state[0]) - ambient) + (1.0 - p) * gain * float(u[k]) ** 2
        temp[k] = state[0]


@njit(cache=True)
def thermal_inverse_run(temp_d, p, gain, ambient, u_max, state, u):
    """Voltage for each desired temperature (exact discrete inverse, clamped to [0, u_max]).

    ``state = [T_prev]`` advances with the temperature the clamped voltage really gives.
    """
    tp = state[0]
    q = 1.0 - p
    for k in range(temp_d.shape[0]):
        need = (temp_d[k] - ambient - p * (tp - ambient)) / (q * gain)
        uk = math.sqrt(need) if need > 0.0 else 0.0
        if uk > u_max:
            uk = u_max
        u[k] = uk
        tp = ambient + p * (tp - ambient) + q * gain * uk * uk
    state[0] = tp


def thermal_inverse_run_ref(temp_d, p, gain, ambient, u_max, state, u):
    """Plain-Python reference of ``thermal_inverse_run``."""
    for k in range(len(temp_d)):
        tp = float(state[0])
        need = (float(temp_d[k]) - ambient - p * (tp - ambient)) / ((1.0 - p) * gain)
        uk = min(math.sqrt(need) if need > 0.0 else 0.0, u_max)
        u[k] = uk
        state[0] = ambient + p * (tp - ambient) + (1.0 - p) * gain * uk * uk


class ThermalFilter:
    """Streaming wire-temperature estimate for a fixed period, with its exact inverse."""

    def __init__(self, params: ThermalParams, period_s: float) -> None:
        self.params = params
        self.period_s = float(period_s)
        self.p = decay(params.tau_s, period_s)
        self.temp_c = params.ambient_c

    def reset(self) -> None:
        """Rest state: wire at ambient temperature."""
        self.temp_c = self.params.ambient_c

    @property
    def ambient_c(self) -> float:
        return float(self.params.ambient_c)

    def shift_ambient(self, ambient_c: float) -> None:
        """Move the model to ``ambient_c``, shifting its state with it (online adaptation)."""
        d = float(ambient_c) - self.params.ambient_c
        self.params = ThermalParams(self.params.tau_s, self.params.gain_c_per_v2, float(ambient_c))
        self.temp_c += d

    def peek(self, u_v: float) -> float:
        """Temperature that holding ``u_v`` over the next period gives (no state change)."""
        pr = self.params
        return (
            pr.ambient_c
            + self.p * (self.temp_c - pr.ambient_c)
            + (1.0 - self.p) * pr.gain_c_per_v2 * (u_v * u_v)
        )

    def step(self, u_v: float) -> float:
        """Advance with voltage ``u_v``; returns the new temperature (C)."""
        self.temp_c = self.peek(u_v)
        return self.temp_c

    def inverse_peek(self, temp_d_c: float, u_max_v: float = 7.0) -> float:
        """Voltage in [0, u_max_v] that brings the wire to ``temp_d_c`` (no state change)."""
        pr = self.params
        need = (temp_d_c - pr.ambient_c - self.p * (self.temp_c - pr.ambient_c)) / (
            (1.0 - self.p) * pr.gain_c_per_v2
        )
        if not need > 0.0:  # also catches NaN
            return 0.0
        return min(math.sqrt(need), u_max_v)

    def run(self, u_v: np.ndarray) -> np.ndarray:
        """Batch temperature from the current state (numba); the state advances."""
        ua = np.ascontiguousarray(u_v, dtype=np.float64).reshape(-1)
        out = np.empty_like(ua)
        st = np.array([self.temp_c])
        pr = self.params
        thermal_run(ua, self.p, pr.gain_c_per_v2, pr.ambient_c, st, out)
        self.temp_c = float(st[0])
        return out

    def run_inverse(self, temp_d_c: np.ndarray, u_max_v: float = 7.0) -> np.ndarray:
        """Batch inverse from the current state (numba); the state follows the clamped voltage."""
        ta = np.ascontiguousarray(temp_d_c, dtype=np.float64).reshape(-1)
        out = np.empty_like(ta)
        st = np.array([self.temp_c])
        pr = self.params
        thermal_inverse_run(ta, self.p, pr.gain_c_per_v2, pr.ambient_c, u_max_v, st, out)
        self.temp_c = float(st[0])
        return out


def warmup() -> None:
    """Compile (or load from cache) the kernels here on tiny inputs."""
    z = np.zeros(2)
    thermal_run(np.ones(2), 0.9, 1.0, 20.0, np.array([20.0]), z)
    thermal_inverse_run(np.array([21.0, 22.0]), 0.9, 1.0, 20.0, 7.0, np.array([20.0]), z)
    thermal_run_sens(np.ones(2), 0.9, 0.01, 1.0, 20.0, z, np.zeros(2), np.zeros(2))
