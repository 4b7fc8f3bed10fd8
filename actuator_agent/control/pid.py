"""Feedback law: PI, PI-P3, PID, PID-P3 (thesis eq. 3.1) with anti-windup and bumpless start.

    u_fb = Kp e + I + D + Kt e^3,    I = sum(Ki e dt),   D = filtered -Kd dy/dt

* The integral is stored in volts (``I`` already includes Ki), so changing Ki online does
  not bump the output.
* The derivative acts on the measurement, not the error (no kick on setpoint steps), through
  a first-order filter with time constant ``derivative_tau_s``; the first sample after a
  reset contributes no derivative (bumpless start).
* Anti-windup works on what the output stage really applied: after the stage has clamped
  the command, the controller calls :meth:`Pid.unwind` with the excess
  ``u_request - u_applied``. ``"conditional"`` undoes this tick's integration when it pushed
  further into saturation; ``"back-calculation"`` bleeds the integral by
  ``excess * dt / tracking_tau_s``.
* Huge errors are clipped at ``error_clip_n`` before the cubic term, so the output stays
  finite for any finite input.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, fields
from typing import Any

ANTIWINDUP_MODES = ("conditional", "back-calculation")


@dataclass(frozen=True)
class PidGains:
    """Gains and options of the feedback law (units in the names)."""

    kp_v_per_n: float = 0.0
    ki_v_per_ns: float = 0.0
    kd_v_s_per_n: float = 0.0
    kt_v_per_n3: float = 0.0
    derivative_tau_s: float = 0.05
    antiwindup: str = "conditional"
    tracking_tau_s: float = 1.0
    integral_limit_v: float = 10.0
    error_clip_n: float = 100.0

    def __post_init__(self) -> None:
        for f in fields(self):
            if f.name == "antiwindup":
                continue
            v = getattr(self, f.name)
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
                raise ValueError(f"PidGains.{f.name}: must be a finite number, got {v!r}")
            if v < 0:
                raise ValueError(f"PidGains.{f.name}: must be >= 0, got {v!r}")
        for name in ("derivative_tau_s", "tracking_tau_s", "error_clip_n"):
            if getattr(self, name) <= 0:
                raise ValueError(f"PidGains.{name}: must be > 0, got {getattr(self, name)!r}")
        if self.antiwindup not in ANTIWINDUP_MODES:
            raise ValueError(
                f"PidGains.antiwindup={self.antiwindup!r}: one of {list(ANTIWINDUP_MODES)}"
            )

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)


class Pid:
    """Streaming PI(D)(-P3) on a fixed period; plain floats only on the hot path."""

    __slots__ = (
        "_a",
        "_b",
        "_d",
        "_dt",
        "_last_di",
        "_y_prev",
        "clip",
        "gains",
        "i_limit",
        "integral_v",
        "kd",
        "ki",
        "kp",
        "kt",
        "mode_bc",
        "track_k",
    )

    def __init__(self, gains: PidGains, period_s: float) -> None:
        if not math.isfinite(period_s) or period_s <= 0:
            raise ValueError(f"Pid period_s={period_s!r} must be > 0")
        self._dt = float(period_s)
        self.set_gains(gains)
        self.reset()

    def set_gains(self, gains: PidGains) -> None:
        """Swap gains without a bump (the integral is kept in volts)."""
        self.gains = gains
        self.kp = gains.kp_v_per_n
        self.ki = gains.ki_v_per_ns
        self.kd = gains.kd_v_s_per_n
        self.kt = gains.kt_v_per_n3
        self.clip = gains.error_clip_n
        self.i_limit = gains.integral_limit_v
        self.mode_bc = gains.antiwindup == "back-calculation"
        self.track_k = min(1.0, self._dt / gains.tracking_tau_s)
        # filtered derivative of the measurement: D = a D + b (y_prev - y)
        tau = gains.derivative_tau_s
        self._a = tau / (tau + self._dt)
        self._b = gains.kd_v_s_per_n / (tau + self._dt)

    def reset(self, u_fb_v: float = 0.0) -> None:
        """Bumpless start: the next output with zero error equals ``u_fb_v``."""
        i = float(u_fb_v) if math.isfinite(u_fb_v) else 0.0
        self.integral_v = max(-self.i_limit, min(self.i_limit, i))
        self._d = 0.0
        self._last_di = 0.0
        self._y_prev = math.nan

    def update(self, error_n: float, measurement_n: float) -> float:
        """One tick: returns u_fb (V). Inputs must be finite (the controller checks)."""
        e = error_n
        c = self.clip
        if e > c:
            e = c
        elif e < -c:
            e = -c
        di = self.ki * e * self._dt
        i = self.integral_v + di
        lim = self.i_limit
        if i > lim:
            i = lim
        elif i < -lim:
            i = -lim
        self._last_di = i - self.integral_v
        self.integral_v = i
        u = self.kp * e + i + self.kt * e * e * e
        if self.kd != 0.0:
            yp = self._y_prev
            if yp == yp:  # not NaN: a previous sample exists
                self._d = self._a * self._d + self._b * (yp - measurement_n)
            u += self._d
        self._y_prev = measurement_n
        return u

    def unwind(self, excess_v: float) -> None:
        """Anti-windup after the output stage: ``excess_v = u_request - u_applied``."""
        if excess_v == 0.0 or excess_v != excess_v:
            return
        if self.mode_bc:
            self.integral_v -= excess_v * self.track_k
        elif (excess_v > 0.0 and self._last_di > 0.0) or (excess_v < 0.0 and self._last_di < 0.0):
            self.integral_v -= self._last_di
            self._last_di = 0.0
