"""Wire-temperature observer: the lumped heat equation (thesis eq. 2.1) run beside the loop.

    C dT/dt = R_w I^2 - G (T - T_amb),   I = k_conv * u,

with C = rho c pi d^2 L / 4 (J/K), G = h pi d L (W/K), R_w the wire resistance and k_conv the
voltage-to-current converter gain (1 / 11 ohm). For a voltage held over dt the solution is
exact (first-order exponential), so the estimate is step-size independent. Latent heat is
ignored on purpose: it absorbs energy while heating, so the estimate over-predicts the
temperature on the way up, the direction that matters for protection.

The observer exposes :meth:`max_voltage_v`, the highest voltage that keeps the predicted
temperature at the end of a short horizon at or below the damage limit. The output stage
uses it to derate the command before the wire overheats.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, fields
from typing import Any


@dataclass(frozen=True)
class ObserverParams:
    """Physical parameters of one wire (both wires of a set are electrically in series)."""

    wire_diameter_m: float = 0.2e-3
    wire_length_m: float = 0.066
    density_kg_m3: float = 6450.0
    specific_heat_j_kg_k: float = 837.0
    convection_w_m2_k: float = 80.0
    resistance_ohm_per_m: float = 29.0
    converter_a_per_v: float = 1.0 / 11.0
    ambient_c: float = 20.0

    def __post_init__(self) -> None:
        for f in fields(self):
            v = getattr(self, f.name)
            if not isinstance(v, (int, float)) or not math.isfinite(v):
                raise ValueError(f"ObserverParams.{f.name}: must be a finite number, got {v!r}")
            if f.name != "ambient_c" and v <= 0:
                raise ValueError(f"ObserverParams.{f.name}: must be > 0, got {v!r}")

    @property
    def capacitance_j_per_k(self) -> float:
        d, length = self.wire_diameter_m, self.wire_length_m
        return self.density_kg_m3 * self.specific_heat_j_kg_k * math.pi * d * d / 4.0 * length

    @property
    def conductance_w_per_k(self) -> float:
        return self.convection_w_m2_k * math.pi * self.wire_diameter_m * self.wire_length_m

    @property
    def resistance_ohm(self) -> float:
        return self.resistance_ohm_per_m * self.wire_length_m

    @property
    def time_constant_s(self) -> float:
        return self.capacitance_j_per_k / self.conductance_w_per_k

    def steady_temperature_c(self, voltage_v: float) -> float:
        """Temperature the wire settles at when ``voltage_v`` is held."""
        i = self.converter_a_per_v * voltage_v
        return self.ambient_c + self.resistance_ohm * i * i / self.conductance_w_per_k

    def to_dict(self) -> dict[str, float]:
        return asdict(self)

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> ObserverParams:
        """Build from a config dict; unknown keys are an error naming the key."""
        known = {f.name for f in fields(cls)}
        unknown = sorted(set(d) - known)
        if unknown:
            raise ValueError(f"ObserverParams: unknown key(s) {unknown}; known: {sorted(known)}")
        return cls(**{k: float(v) for k, v in d.items()})

    @classmethod
    def from_thermal(cls, thermal: Any, base: ObserverParams | None = None) -> ObserverParams:
        """Take what a model file's thermal parameters provide (duck-typed by attribute name).

        Recognised attributes (any subset): ``time_constant_s``/``tau_s`` (rescales the
        convection coefficient), ``convection_w_m2_k``/``h_w_m2_k``, ``ambient_c``,
        ``wire_diameter_m``, ``wire_length_m``, ``density_kg_m3``, ``specific_heat_j_kg_k``,
        ``resistance_ohm_per_m``, ``converter_a_per_v``.
        """
        p = asdict(base or cls())
        get = thermal.get if isinstance(thermal, dict) else (lambda k: getattr(thermal, k, None))
        for name in (
            "wire_diameter_m",
            "wire_length_m",
            "density_kg_m3",
            "specific_heat_j_kg_k",
            "resistance_ohm_per_m",
            "converter_a_per_v",
            "ambient_c",
        ):
            v = get(name)
            if isinstance(v, (int, float)) and math.isfinite(v):
                p[name] = float(v)
        h = get("convection_w_m2_k") or get("h_w_m2_k")
        if isinstance(h, (int, float)) and math.isfinite(h) and h > 0:
            p["convection_w_m2_k"] = float(h)
        else:
            tau = get("time_constant_s") or get("tau_s")
            if isinstance(tau, (int, float)) and math.isfinite(tau) and tau > 0:
                tmp = cls(**p)
                p["convection_w_m2_k"] = tmp.convection_w_m2_k * tmp.time_constant_s / tau
        return cls(**p)


class WireTemperatureObserver:
    """Streaming estimate of the wire temperature from the applied voltage (no allocation).

    ``update(voltage_v, dt_s)`` advances the estimate over a tick during which
    ``voltage_v`` is held and returns the temperature at its end. ``max_voltage_v`` is the
    derating ceiling for the next tick.
    """

    __slots__ = (
        "_c",
        "_decay_h",
        "_g",
        "_kr",
        "_last_decay",
        "_last_dt",
        "horizon_s",
        "limit_c",
        "params",
        "temperature_c",
    )

    def __init__(self, params: ObserverParams, limit_c: float, horizon_s: float = 0.5) -> None:
        if not math.isfinite(limit_c) or limit_c <= params.ambient_c:
            raise ValueError(
                f"observer limit_c={limit_c!r} must be finite and above ambient "
                f"{params.ambient_c} C"
            )
        if not math.isfinite(horizon_s) or horizon_s <= 0:
            raise ValueError(f"observer horizon_s={horizon_s!r} must be > 0")
        self.params = params
        self.limit_c = float(limit_c)
        self.horizon_s = float(horizon_s)
        self._c = params.capacitance_j_per_k
        self._g = params.conductance_w_per_k
        # Joule power per volt^2: R_w * k_conv^2
        self._kr = params.resistance_ohm * params.converter_a_per_v**2
        self._decay_h = math.exp(-self.horizon_s * self._g / self._c)
        self._last_dt = -1.0
        self._last_decay = 1.0
        self.temperature_c = params.ambient_c

    def reset(self, temperature_c: float | None = None) -> None:
        """Back to ambient (or a known temperature)."""
        t = self.params.ambient_c if temperature_c is None else float(temperature_c)
        self.temperature_c = t if math.isfinite(t) else self.params.ambient_c

    def update(self, voltage_v: float, dt_s: float) -> float:
        """Advance over ``dt_s`` with ``voltage_v`` held; returns the new estimate (C)."""
        if not (dt_s > 0.0) or dt_s == math.inf:
            return self.temperature_c
        if not math.isfinite(voltage_v):
            voltage_v = 0.0
        if dt_s != self._last_dt:
            self._last_dt = dt_s
            self._last_decay = math.exp(-dt_s * self._g / self._c)
        t_inf = self.params.ambient_c + self._kr * voltage_v * voltage_v / self._g
        self.temperature_c = t_inf + (self.temperature_c - t_inf) * self._last_decay
        return self.temperature_c

    def max_voltage_v(self) -> float:
        """Highest held voltage whose predicted temperature after ``horizon_s`` is <= limit.

        Returns 0.0 when even zero current cannot keep the estimate under the limit within
        the horizon (the wire is already too hot): the caller must cut the current.
        """
        e = self._decay_h
        # T(h) = T_inf + (T - T_inf) e  <=  limit   <=>   T_inf <= (limit - T e) / (1 - e)
        t_inf_max = (self.limit_c - self.temperature_c * e) / (1.0 - e)
        p_max = self._g * (t_inf_max - self.params.ambient_c)
        if p_max <= 0.0:
            return 0.0
        return math.sqrt(p_max / self._kr)
