"""Feedforward voltage from the inverse set model: ``u_ff = L^-1( H^-1( y_d - y_offset ) )``.

The hysteresis inverse comes first (desired tension -> desired operator input x_d), then the
inverse of the input filter (DESIGN.md sec. 2): the lead ``(tau s+1)/(s+1)`` for a
voltage-input model, or, for a temperature-input model, the exact one-tick inverse of its
temperature estimate: the set's identified thermal model (``model.thermal_input``, the same
``ObserverParams`` the output stage's observer runs with its margin) or, in an old model
file, the linear heat equation. The
result is clamped to [u_min_v, u_max_v] (default [0, 7] V).

State discipline: ``step`` computes u_ff for this tick from the current state. The caller then
reports what it really applied with ``observe(u_applied_v)`` (after gating, feedback, clamping),
which advances the filter with that voltage and re-syncs the hysteresis inverse to the operator
input that voltage really produces. If ``observe`` is not called before the next ``step``, the
last u_ff is taken as applied. ``step`` never raises on finite input; NaN/inf -> (0.0, False);
a singular inverse -> ok False (fall back to feedback).
"""

from __future__ import annotations

import math

import numpy as np

from actuator_agent.hysteresis.lag import LagPair
from actuator_agent.hysteresis.registry import inverse_for
from actuator_agent.hysteresis.thermal import ThermalFilter
from actuator_agent.model.set_model import SetModel
from actuator_agent.model.thermal_input import PhysicalThermalFilter


class Feedforward:
    """Streaming inverse of a SetModel for a fixed sample period."""

    def __init__(
        self, set_model: SetModel, period_s: float, u_min_v: float = 0.0, u_max_v: float = 7.0
    ) -> None:
        if not (math.isfinite(period_s) and period_s > 0):
            raise ValueError(f"feedforward: period_s must be > 0, got {period_s!r}")
        if not (0.0 <= u_min_v <= u_max_v and math.isfinite(u_max_v)):
            raise ValueError(f"feedforward: need 0 <= u_min_v <= u_max_v, got {u_min_v}, {u_max_v}")
        self.model = set_model
        self.period_s = float(period_s)
        self.u_min_v = float(u_min_v)
        self.u_max_v = float(u_max_v)
        self.inverse = inverse_for(set_model.operator)
        self._lag: LagPair | None = None
        self._thermal: ThermalFilter | PhysicalThermalFilter | None = None
        if set_model.input_kind == "voltage":
            self._lag = LagPair(set_model.lag_tau_s, period_s)
        elif set_model.is_physical:
            self._thermal = PhysicalThermalFilter(set_model.thermal, period_s)
        else:
            self._thermal = ThermalFilter(set_model.thermal, period_s)
        self._pending_u: float | None = None
        self.last_reason = ""

    def reset(self) -> None:
        """Back to rest (0 V applied for a long time)."""
        self.inverse.reset()
        if self._lag is not None:
            self._lag.reset()
        if self._thermal is not None:
            self._thermal.reset()
        self._pending_u = None
        self.last_reason = ""

    @property
    def operator_input(self) -> float:
        """Current operator input estimate: lagged volts, or wire temperature (C)."""
        if self._lag is not None:
            return self._lag.x_prev
        return self._thermal.temp_c

    @property
    def temperature_c(self) -> float | None:
        """Wire temperature estimate (temperature-input models), else None."""
        if self._thermal is None:
            return None
        return getattr(self._thermal, "wire_temperature_c", self._thermal.temp_c)

    @property
    def predicted_tension_n(self) -> float:
        """Model tension for the inputs observed so far (NaN if the inverse exposes no output)."""
        out = getattr(self.inverse, "output", None)
        if out is None:
            out = getattr(getattr(self.inverse, "model", None), "output", math.nan)
        return float(out) + self.model.y_offset_n

    def step(self, tension_desired_n: float) -> tuple[float, bool]:
        """Feedforward voltage for the desired tension and whether it can be trusted."""
        if self._pending_u is not None:
            self.observe(self._pending_u)
        try:
            y_d = float(tension_desired_n)
        except (TypeError, ValueError):
            y_d = math.nan
        if not math.isfinite(y_d):
            self.last_reason = "non-finite desired tension"
            self._pending_u = 0.0
            return 0.0, False
        res = self.inverse.step(y_d - self.model.y_offset_n)
        x_d = res.x
        if self._lag is not None:
            u = self._lag.peek_lead(x_d)
        else:
            u = self._thermal.inverse_peek(x_d, self.u_max_v)
        ok = bool(res.ok)
        self.last_reason = res.reason
        if not math.isfinite(u):
            u, ok = 0.0, False
            self.last_reason = "non-finite feedforward"
        u = min(max(u, self.u_min_v), self.u_max_v)
        self._pending_u = u
        return u, ok

    def observe(self, u_applied_v: float) -> None:
        """Record the voltage really applied this tick (non-finite counts as 0 V)."""
        try:
            u = float(u_applied_v)
        except (TypeError, ValueError):
            u = 0.0
        if not math.isfinite(u):
            u = 0.0
        x = self._lag.lag(u) if self._lag is not None else self._thermal.step(u)
        self.inverse.sync(x)
        self._pending_u = None


def warmup() -> None:
    """Compile (or load from cache) every kernel the feedforward path uses (both input kinds)."""
    from actuator_agent.hysteresis.maxwell import MaxwellModel
    from actuator_agent.hysteresis.prandtl_ishlinskii import PrandtlIshlinskiiModel
    from actuator_agent.hysteresis.thermal import ThermalParams
    from actuator_agent.model.set_model import warmup as model_warmup

    model_warmup()
    for sm in (
        SetModel(MaxwellModel.classical([1.0], [1.0]), "voltage", 4.28),
        SetModel(MaxwellModel.classical([0.1], [1.0]), "temperature", None, ThermalParams()),
        SetModel(PrandtlIshlinskiiModel([0.0, 1.0], [1.0, 0.5]), "voltage", 4.28),
    ):
        ff = Feedforward(sm, 0.01)
        u, _ = ff.step(0.5)
        ff.observe(u)
        sm.simulate(np.zeros(4), 0.01)
