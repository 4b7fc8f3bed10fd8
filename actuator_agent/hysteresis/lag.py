"""The thesis' dynamic compensator as discrete streaming filters (sec. 3.2.1, eq. 3.2).

``L(s) = (s + 1)/(tau s + 1)`` is the thermal lag in front of the hysteresis operator
(x = L(u)); its inverse ``L^-1(s) = (tau s + 1)/(s + 1)`` is a proper lead (u = L^-1(x)).
Both are discretised for a sample period T with the bilinear (Tustin) transform
``s = (2/T)(z - 1)/(z + 1)``, which keeps DC gain 1, maps the stable pole inside the unit
circle for every T > 0 and makes the discrete lead the exact algebraic inverse of the
discrete lag:

    x_k = b0 u_k + b1 u_{k-1} - a1 x_{k-1}        (lag)
    u_k = (x_k - b1 u_{k-1} + a1 x_{k-1}) / b0    (lead)

with a = 2/T, b0 = (a + 1)/(tau a + 1), b1 = (1 - a)/(tau a + 1), a1 = (1 - tau a)/(tau a + 1).
Both share the state pair (u_{k-1}, x_{k-1}), so a feedforward can run the lead and then
re-align the pair with what was really applied (``LagPair.observe``). The rest state is
(0, 0). Batch kernels are numba; each has a plain-Python reference.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from actuator_agent._jit import njit


def lag_coefficients(tau_s: float, period_s: float) -> tuple[float, float, float]:
    """Tustin coefficients (b0, b1, a1) of (s+1)/(tau s+1); ValueError on non-positive input."""
    if not (math.isfinite(tau_s) and tau_s > 0.0):
        raise ValueError(f"lag: tau_s must be a positive finite number, got {tau_s!r}")
    if not (math.isfinite(period_s) and period_s > 0.0):
        raise ValueError(f"lag: period_s must be a positive finite number, got {period_s!r}")
    a = 2.0 / period_s
    den = tau_s * a + 1.0
    return (a + 1.0) / den, (1.0 - a) / den, (1.0 - tau_s * a) / den


@njit(cache=True)
def lag_run(u, b0, b1, a1, state, x):
    """Lag over the array ``u`` into ``x``; ``state = [u_prev, x_prev]`` updated in place."""
    up = state[0]
    xp = state[1]
    for k in range(u.shape[0]):
        xk = b0 * u[k] + b1 * up - a1 * xp
        x[k] = xk
        up = u[k]
        xp = xk
    state[0] = up
    state[1] = xp


def lag_coefficients_dtau(tau_s: float, period_s: float) -> tuple[float, float, float]:
    """d(b0, b1, a1)/d tau of the Tustin coefficients."""
    lag_coefficients(tau_s, period_s)
    a = 2.0 / period_s
    den2 = (tau_s * a + 1.0) ** 2
    return -(a + 1.0) * a / den2, -(1.0 - a) * a / den2, -2.0 * a / den2


@njit(cache=True)
def lag_run_dtau(u, b0, b1, a1, db0, db1, da1, x, g):
    """Lag from rest over ``u`` into ``x`` and its exact derivative dx/dtau into ``g``."""
    up = 0.0
    xp = 0.0
    gp = 0.0
    for k in range(u.shape[0]):
        xk = b0 * u[k] + b1 * up - a1 * xp
        gk = db0 * u[k] + db1 * up - da1 * xp - a1 * gp
        x[k] = xk
        g[k] = gk
        up = u[k]
        xp = xk
        gp = gk


def lag_run_ref(u, b0, b1, a1, state, x):
    """Plain-Python reference of ``lag_run``."""
    for k in range(len(u)):
        xk = b0 * float(u[k]) + b1 * float(state[0]) - a1 * float(state[1])
        x[k] = xk
        state[0] = float(u[k])
        state[1] = xk


@njit(cache=True)
def lead_run(x, b0, b1, a1, state, u):
    """Lead (inverse lag) over the array ``x`` into ``u``; same shared ``state`` layout."""
    up = state[0]
    xp = state[1]
    for k in range(x.shape[0]):
        uk = (x[k] - b1 * up + a1 * xp) / b0
        u[k] = uk
        up = uk
        xp = x[k]
    state[0] = up
    state[1] = xp


def lead_run_ref(x, b0, b1, a1, state, u):
    """Plain-Python reference of ``lead_run``."""
    for k in range(len(x)):
        uk = (float(x[k]) - b1 * float(state[0]) + a1 * float(state[1])) / b0
        u[k] = uk
        state[0] = uk
        state[1] = float(x[k])


@dataclass
class LagPair:
    """Streaming lag and lead sharing one state (u_prev, x_prev) for a fixed period and tau."""

    tau_s: float
    period_s: float

    def __post_init__(self) -> None:
        self.b0, self.b1, self.a1 = lag_coefficients(self.tau_s, self.period_s)
        self.u_prev = 0.0
        self.x_prev = 0.0

    def reset(self) -> None:
        """Rest state: u = 0, x = 0."""
        self.u_prev = 0.0
        self.x_prev = 0.0

    def peek_lag(self, u: float) -> float:
        """x that input ``u`` would produce now (no state change)."""
        return self.b0 * u + self.b1 * self.u_prev - self.a1 * self.x_prev

    def peek_lead(self, x: float) -> float:
        """u that makes the lag output ``x`` now (no state change)."""
        return (x - self.b1 * self.u_prev + self.a1 * self.x_prev) / self.b0

    def lag(self, u: float) -> float:
        """Advance the lag with input ``u``; returns x."""
        x = self.peek_lag(u)
        self.u_prev, self.x_prev = float(u), x
        return x

    def lead(self, x: float) -> float:
        """Advance the lead with desired lag output ``x``; returns u."""
        u = self.peek_lead(x)
        self.u_prev, self.x_prev = u, float(x)
        return u

    def observe(self, u_applied: float) -> float:
        """Alias of ``lag``: record the input actually applied; returns the resulting x."""
        return self.lag(u_applied)

    def run_lag(self, u: np.ndarray) -> np.ndarray:
        """Batch lag from the current state (numba); the state advances."""
        ua = np.ascontiguousarray(u, dtype=np.float64).reshape(-1)
        x = np.empty_like(ua)
        st = np.array([self.u_prev, self.x_prev])
        lag_run(ua, self.b0, self.b1, self.a1, st, x)
        self.u_prev, self.x_prev = float(st[0]), float(st[1])
        return x

    def run_lead(self, x: np.ndarray) -> np.ndarray:
        """Batch lead from the current state (numba); the state advances."""
        xa = np.ascontiguousarray(x, dtype=np.float64).reshape(-1)
        u = np.empty_like(xa)
        st = np.array([self.u_prev, self.x_prev])
        lead_run(xa, self.b0, self.b1, self.a1, st, u)
        self.u_prev, self.x_prev = float(st[0]), float(st[1])
        return u


def lag_batch(u: np.ndarray, tau_s: float, period_s: float) -> np.ndarray:
    """Lag of a whole record from rest (numba)."""
    return LagPair(tau_s, period_s).run_lag(u)


def warmup() -> None:
    """Compile (or load from cache) the kernels here on tiny inputs."""
    b0, b1, a1 = lag_coefficients(1.0, 0.1)
    z = np.zeros(2)
    lag_run(np.ones(2), b0, b1, a1, np.zeros(2), z)
    lead_run(np.ones(2), b0, b1, a1, np.zeros(2), z)
    lag_run_dtau(np.ones(2), b0, b1, a1, 0.1, 0.1, 0.1, z, np.zeros(2))
