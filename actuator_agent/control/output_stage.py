"""The output stage: the single last stage before the DAQ, and the safety invariant.

Whatever the controller asks for, :meth:`OutputStage.apply` returns a finite voltage in
``[0, u_max]``: 0 V when not armed (or when the request is NaN/inf, or the wire temperature
estimate says it is already too hot), ``[u_min, u_max]`` while armed, moving at most
``slew_v_per_s * dt`` per tick while armed, and never above the thermal observer's ceiling
(thesis eq. 2.1 run as an observer, :mod:`actuator_agent.model.wire_thermal`). Below u_min = 1 V
nothing happens in the wire (thesis 3.2), 7 V / 11 ohm = 636 mA stays under the 660 mA wire
limit (thesis Table 1.1).

Priorities, strongest first: not armed / bad request -> 0 V; hard ceiling u_max; thermal
ceiling (cuts to 0 V when even u_min would overheat); slew limit; u_min floor. Going to 0 V
(disarm, estop, cut) is never slew limited; arming starts the slew from u_min.

Over-temperature is handled in two stages, like a drive's I^2t protection: the thermal
ceiling first *derates* the command so the estimate cannot pass ``max_temperature_c``
(fault ``thermal_derate``, the loop keeps running); if the estimate then stays within
``THERMAL_TRIP_BAND_C`` of the limit for ``thermal_trip_s`` (a setpoint the wire cannot hold
within its temperature limit, or a wire heated by something else), the stage cuts to 0 V
with fault ``over_temperature``, which the loop turns into the safe state and an event. The
cut latches until the estimate has cooled ``THERMAL_RESET_C`` below the limit, so the stage
never pulses the wire at its limit even on its own.
Holding an SMA wire at its thermal limit for long is what ages it, so derating alone is not
a safe steady state.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, fields
from typing import Any

import numpy as np

from actuator_agent.model.wire_thermal import ObserverParams, WireTemperatureObserver

#: 660 mA wire limit (thesis Table 1.1) through the 11 ohm converter: no configuration may
#: set u_max above it.
HARD_MAX_V = 0.660 * 11.0

FAULT_BAD_COMMAND = "bad_command"
FAULT_THERMAL_DERATE = "thermal_derate"
FAULT_OVER_TEMPERATURE = "over_temperature"

#: how close to ``max_temperature_c`` counts as "at the limit" for the trip timer
THERMAL_TRIP_BAND_C = 1.0
#: after a trip, the estimate must fall this far below ``max_temperature_c`` before current
#: may flow again
THERMAL_RESET_C = 10.0


@dataclass(frozen=True)
class OutputLimits:
    """Limits of one channel. ``max_temperature_c=None`` disables the thermal observer;
    ``thermal_trip_s`` (s at the limit before the cut to 0 V) is off by default: with the
    default observer parameters (latent heat ignored, so it over-predicts) a 5 s trip fired
    on the demo's sine phase near the top of the tension range; enable it once the observer
    is calibrated for the set."""

    u_min_v: float = 1.0
    u_max_v: float = 7.0
    slew_v_per_s: float = 600.0
    max_temperature_c: float | None = 150.0
    thermal_horizon_s: float = 0.5
    thermal_trip_s: float | None = None

    def __post_init__(self) -> None:
        for name in ("u_min_v", "u_max_v", "slew_v_per_s", "thermal_horizon_s"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
                raise ValueError(f"OutputLimits.{name}: must be a finite number, got {v!r}")
        if not 0.0 <= self.u_min_v <= self.u_max_v:
            raise ValueError(
                f"OutputLimits: need 0 <= u_min_v <= u_max_v, got u_min_v={self.u_min_v!r}, "
                f"u_max_v={self.u_max_v!r}"
            )
        if self.u_max_v > HARD_MAX_V:
            raise ValueError(
                f"OutputLimits.u_max_v={self.u_max_v!r} exceeds the wire limit {HARD_MAX_V:.2f} V "
                "(660 mA through 11 ohm)"
            )
        if self.slew_v_per_s <= 0 or self.thermal_horizon_s <= 0:
            raise ValueError(
                f"OutputLimits: slew_v_per_s={self.slew_v_per_s!r} and thermal_horizon_s="
                f"{self.thermal_horizon_s!r} must be > 0"
            )
        trip = self.thermal_trip_s
        if trip is not None and (
            isinstance(trip, bool)
            or not isinstance(trip, (int, float))
            or not math.isfinite(trip)
            or trip <= 0
        ):
            raise ValueError(f"OutputLimits.thermal_trip_s: a number > 0 or None, got {trip!r}")
        t = self.max_temperature_c
        if t is not None and (
            isinstance(t, bool) or not isinstance(t, (int, float)) or not math.isfinite(t)
        ):
            raise ValueError(f"OutputLimits.max_temperature_c: finite number or None, got {t!r}")

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> OutputLimits:
        known = {f.name for f in fields(cls)}
        unknown = sorted(set(d) - known)
        if unknown:
            raise ValueError(f"OutputLimits: unknown key(s) {unknown}; known: {sorted(known)}")
        return cls(**d)


@dataclass(frozen=True, slots=True)
class ThermalState:
    """The part of an output stage that follows the physical wire, not the control law.

    A stage rebuilt for the same wire (``configure``, a new model after identification) takes
    it over with :meth:`OutputStage.carry_thermal`: the wire may be hot, and a fresh observer
    would start at ambient and let the next command overheat it.
    """

    temperature_c: float  # the observer's estimate (NaN without an observer)
    tripped: bool  # the over-temperature cut is latched
    hot_s: float  # how long the estimate has been at the limit


_NO_FAULTS: tuple[str, ...] = ()
_F_BAD = (FAULT_BAD_COMMAND,)
_F_DERATE = (FAULT_THERMAL_DERATE,)
_F_OVER = (FAULT_OVER_TEMPERATURE,)


class OutputStage:
    """Clamp, slew-limit and thermally derate one channel's command (see module doc)."""

    __slots__ = (
        "_assumed_s",
        "_hot_s",
        "_reset_c",
        "_trip_c",
        "_trip_s",
        "_tripped",
        "faults",
        "limits",
        "observer",
        "voltage_v",
    )

    def __init__(self, limits: OutputLimits, observer_params: ObserverParams | None = None) -> None:
        self.limits = limits
        self.observer: WireTemperatureObserver | None = None
        if limits.max_temperature_c is not None:
            self.observer = WireTemperatureObserver(
                observer_params or ObserverParams(),
                limits.max_temperature_c,
                limits.thermal_horizon_s,
            )
        self.voltage_v = 0.0
        self.faults: tuple[str, ...] = _NO_FAULTS
        self._hot_s = 0.0  # how long the estimate has been at the limit
        self._trip_c = (
            math.inf
            if limits.max_temperature_c is None or limits.thermal_trip_s is None
            else limits.max_temperature_c - THERMAL_TRIP_BAND_C
        )
        self._trip_s = math.inf if limits.thermal_trip_s is None else limits.thermal_trip_s
        self._reset_c = self._trip_c + THERMAL_TRIP_BAND_C - THERMAL_RESET_C
        self._tripped = False
        self._assumed_s = 0.0

    @property
    def temperature_c(self) -> float:
        """The observer's wire temperature estimate (NaN without an observer)."""
        return self.observer.temperature_c if self.observer is not None else math.nan

    def thermal_state(self) -> ThermalState:
        """What a stage rebuilt for the same wire must start from (:meth:`carry_thermal`)."""
        return ThermalState(self.temperature_c, self._tripped, self._hot_s)

    def carry_thermal(self, state: ThermalState) -> None:
        """Start from another stage's :class:`ThermalState` (same wire): its temperature
        estimate (when both stages observe it), its trip latch and its time at the limit."""
        if self.observer is not None and math.isfinite(state.temperature_c):
            self.observer.reset(state.temperature_c)
        self._tripped = bool(state.tripped)
        self._hot_s = float(state.hot_s)

    def reset(self) -> None:
        """0 V, estimate back to ambient (use only when the wire is known to be cold)."""
        self.voltage_v = 0.0
        self.faults = _NO_FAULTS
        self._hot_s = 0.0
        self._tripped = False
        if self.observer is not None:
            self.observer.reset()

    def ceiling_v(self) -> float:
        """The highest voltage this tick may use (u_max and the thermal ceiling)."""
        hi = self.limits.u_max_v
        if self.observer is not None:
            c = self.observer.max_voltage_v()
            if c < hi:
                hi = c
        return hi

    def held_for(self, actual_s: float, written_v: float | None = None) -> None:
        """The last output, ``written_v`` (what the loop really wrote; default: this stage's
        last output), was held ``actual_s`` (the loop's measured time between two writes):
        advance the thermal estimate over what :meth:`apply` did not count. A late tick
        leaves the wire heating longer than the nominal period, and on ticks that skip the
        controller (safe, identification) the loop writes what apply never saw; without this
        the estimate falls behind the wire exactly when the host is starved (found in a
        starved demo run; the figures are in the README's results)."""
        extra = actual_s - self._assumed_s
        self._assumed_s = 0.0
        if not extra > 0.0 or extra == math.inf or self.observer is None:
            return
        v = self.voltage_v if written_v is None else written_v
        if not (v == v and 0.0 <= v <= self.limits.u_max_v):
            v = self.limits.u_max_v  # unknown: assume the worst for the wire
        self.observer.update(v, extra)
        if self.observer.temperature_c >= self._trip_c:
            self._hot_s += extra

    def apply(self, u_request_v: float, armed: bool, dt_s: float) -> float:
        """The voltage to write to the DAQ for the next ``dt_s`` (see module doc)."""
        lim = self.limits
        faults = _NO_FAULTS
        if dt_s != dt_s or dt_s < 0.0 or dt_s == math.inf:
            dt_s = 0.0
        v = 0.0
        if armed is True or (isinstance(armed, np.bool_) and bool(armed)):
            u = u_request_v
            if isinstance(u, (int, float)) and math.isfinite(u):
                u = float(u)
                lo, hi = lim.u_min_v, lim.u_max_v
                if self.observer is not None:
                    c = self.observer.max_voltage_v()
                    if c < hi:
                        hi = c
                        faults = _F_DERATE
                if hi < lo or self._tripped or self._hot_s >= self._trip_s:
                    # even u_min would overheat the wire, or it sat at the limit too long
                    v = 0.0
                    faults = _F_OVER
                    self._tripped = True
                else:
                    prev = self.voltage_v if self.voltage_v > lo else lo
                    step = lim.slew_v_per_s * dt_s
                    s_lo = prev - step
                    s_hi = prev + step
                    if s_lo > lo:
                        lo = s_lo
                    if s_hi < hi:
                        hi = s_hi
                    if lo > hi:  # thermal ceiling below the slew window: ceiling wins
                        lo = hi
                    v = u if u < hi else hi
                    if v < lo:
                        v = lo
            else:
                faults = _F_BAD
        # belt and braces: whatever happened above, never leave [0, u_max]
        if not (0.0 <= v <= lim.u_max_v):
            v = 0.0
        self.voltage_v = v
        self.faults = faults
        self._assumed_s = dt_s
        if self.observer is not None:
            self.observer.update(v, dt_s)
            t_c = self.observer.temperature_c
            if t_c >= self._trip_c:
                self._hot_s += dt_s
            else:
                self._hot_s = 0.0
            if self._tripped and t_c < self._reset_c:
                self._tripped = False
        return v
