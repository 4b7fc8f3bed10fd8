"""Wire temperature of one set: the lumped heat equation (thesis eq. 2.1) run beside the loop.

    C dT/dt = R_w I^2 - G (T - T_amb),   I = k_conv * u,

with C = rho c pi d^2 L / 4 (J/K), G = h pi d L (W/K), R_w the wire resistance and k_conv the
voltage-to-current converter gain (1 / 11 ohm). For a voltage held over dt the solution is
exact (first-order exponential), so the estimate is step-size independent. Two optional terms make it the set's own model (``sma.model/2`` files carry them, identified
by ``actuator_agent.model.thermal_identify``):

* radiation, ``emissivity * sigma_SB * A (T^4 - T_amb^4)``, folded into the conductance as
  its secant ``eps sigma A (T^2 + Ta^2)(T + Ta)`` (kelvin) at the tick's start temperature; in
  vacuum it is the only loss;
* latent heat (``latent_heat_j_kg`` > 0): a martensite fraction with linear kinetics between
  the (stress-shifted) transformation temperatures, solved implicitly each tick like the
  simulator's ``T = T* + lambda (xi_new - xi)``. Without it the estimate over-predicts on the
  way up (the direction that matters for protection) and under-predicts on the way down.

With both off (the defaults) it is the plain linear model above.

The observer exposes :meth:`max_voltage_v`, the highest voltage that keeps the predicted
temperature at the end of a short horizon at or below the damage limit. The output stage
uses it to derate the command before the wire overheats.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, fields, replace
from typing import Any

SIGMA_SB = 5.670374419e-8  # Stefan-Boltzmann, W/(m2 K4)
KELVIN = 273.15
#: fields that may be zero or negative (every other field must be > 0)
_SIGNED = {
    "ambient_c",
    "emissivity",
    "latent_heat_j_kg",
    "austenite_start_c",
    "austenite_finish_c",
    "martensite_start_c",
    "martensite_finish_c",
    "stress_shift_c",
}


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
    emissivity: float = 0.0
    latent_heat_j_kg: float = 0.0
    austenite_start_c: float = 70.0
    austenite_finish_c: float = 80.0
    martensite_start_c: float = 70.0
    martensite_finish_c: float = 60.0
    stress_shift_c: float = 0.0

    def __post_init__(self) -> None:
        for f in fields(self):
            v = getattr(self, f.name)
            if not isinstance(v, (int, float)) or not math.isfinite(v):
                raise ValueError(f"ObserverParams.{f.name}: must be a finite number, got {v!r}")
            if f.name not in _SIGNED and v <= 0:
                raise ValueError(f"ObserverParams.{f.name}: must be > 0, got {v!r}")
        if not 0.0 <= self.emissivity <= 1.0:
            raise ValueError(f"ObserverParams.emissivity: must be in [0, 1], got {self.emissivity}")
        if self.latent_heat_j_kg < 0.0:
            raise ValueError("ObserverParams.latent_heat_j_kg: must be >= 0")
        if not (
            self.martensite_finish_c < self.martensite_start_c
            and self.austenite_start_c < self.austenite_finish_c
        ):
            raise ValueError(
                "ObserverParams: need martensite_finish_c < martensite_start_c and "
                "austenite_start_c < austenite_finish_c"
            )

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
    def surface_m2(self) -> float:
        return math.pi * self.wire_diameter_m * self.wire_length_m

    @property
    def radiation_w_per_k4(self) -> float:
        """``eps sigma A``: radiated power = this * (T^4 - T_amb^4) in kelvin."""
        return self.emissivity * SIGMA_SB * self.surface_m2

    def loss_conductance_w_per_k(self, temperature_c: float) -> float:
        """Convection plus the secant radiation conductance at ``temperature_c``."""
        g = self.conductance_w_per_k
        if self.emissivity > 0.0:
            t = max(temperature_c, -KELVIN) + KELVIN
            ta = self.ambient_c + KELVIN
            g += self.radiation_w_per_k4 * (t * t + ta * ta) * (t + ta)
        return g

    @property
    def time_constant_s(self) -> float:
        """C / G at 100 C (convection plus radiation)."""
        return self.capacitance_j_per_k / self.loss_conductance_w_per_k(100.0)

    def with_margin(self, loss_factor: float, ambient_add_c: float) -> ObserverParams:
        """A copy that over-predicts: loss conductances times ``loss_factor`` (< 1) and the
        ambient raised by ``ambient_add_c`` (the protection's conservative margin)."""
        return replace(
            self,
            convection_w_m2_k=max(self.convection_w_m2_k * loss_factor, 1e-9),
            emissivity=self.emissivity * loss_factor,
            ambient_c=self.ambient_c + ambient_add_c,
        )

    def steady_temperature_c(self, voltage_v: float) -> float:
        """Temperature the wire settles at when ``voltage_v`` is held (radiation included)."""
        i = self.converter_a_per_v * voltage_v
        p = self.resistance_ohm * i * i
        t = self.ambient_c + p / self.conductance_w_per_k if self.emissivity == 0.0 else 0.0
        if self.emissivity > 0.0:  # fixed point on the secant conductance (monotone)
            t = self.ambient_c
            for _ in range(200):
                t_new = self.ambient_c + p / self.loss_conductance_w_per_k(t)
                if abs(t_new - t) < 1e-9:
                    break
                t = 0.5 * (t + t_new)
        return t

    def steady_voltage_v(self, temperature_c: float) -> float:
        """The held voltage whose steady state is ``temperature_c`` (0 at or below ambient)."""
        dt = temperature_c - self.ambient_c
        if not dt > 0.0:
            return 0.0
        p = self.loss_conductance_w_per_k(temperature_c) * dt
        return math.sqrt(p / self.resistance_ohm) / self.converter_a_per_v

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
    def conservative(cls) -> ObserverParams:
        """The stated model for a set without an identified thermal model: a bare wire in
        vacuum (radiation only, emissivity 0.1, a third below oxidised NiTi's 0.3) at 45 C
        ambient. It over-predicts in every environment from vacuum to forced air, so it
        protects any set, and derates sets in air hard (re-identify them)."""
        return cls(
            convection_w_m2_k=1e-6, emissivity=CONSERVATIVE_EMISSIVITY, ambient_c=UNSTATED_AMBIENT_C
        )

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
        "_da",
        "_decay_h",
        "_dm",
        "_g",
        "_heating",
        "_kr",
        "_lam",
        "_last_decay",
        "_last_dt",
        "_rad",
        "_ta_k",
        "_xa",
        "_xm",
        "horizon_s",
        "limit_c",
        "params",
        "temperature_c",
        "xi",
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
        self._rad = params.radiation_w_per_k4
        self._ta_k = params.ambient_c + KELVIN
        self._lam = params.latent_heat_j_kg / params.specific_heat_j_kg_k
        sh = params.stress_shift_c
        self._xa = params.austenite_finish_c + sh  # xi = 0 above this (heating)
        self._da = params.austenite_finish_c - params.austenite_start_c
        self._xm = params.martensite_start_c + sh  # xi starts rising below this (cooling)
        self._dm = params.martensite_start_c - params.martensite_finish_c
        self._heating = True
        self.xi = 1.0
        self.temperature_c = params.ambient_c
        self.reset()

    def reset(self, temperature_c: float | None = None) -> None:
        """Back to ambient (or a known temperature); the martensite fraction follows it."""
        t = self.params.ambient_c if temperature_c is None else float(temperature_c)
        self.temperature_c = t if math.isfinite(t) else self.params.ambient_c
        self.xi = min(1.0, max(0.0, (self._xm - self.temperature_c) / self._dm))
        self._heating = False

    def update(self, voltage_v: float, dt_s: float) -> float:
        """Advance over ``dt_s`` with ``voltage_v`` held; returns the new estimate (C)."""
        if not (dt_s > 0.0) or dt_s == math.inf:
            return self.temperature_c
        if not math.isfinite(voltage_v):
            voltage_v = 0.0
        t0 = self.temperature_c
        if self._rad > 0.0:
            g = self._radiating_conductance(t0)
            decay = math.exp(-dt_s * g / self._c)
        else:
            g = self._g
            if dt_s != self._last_dt:
                self._last_dt = dt_s
                self._last_decay = math.exp(-dt_s * g / self._c)
            decay = self._last_decay
        t_inf = self.params.ambient_c + self._kr * voltage_v * voltage_v / g
        t_star = t_inf + (t0 - t_inf) * decay
        if self._lam > 0.0:
            t_star = self._latent(t0, t_star)
        self.temperature_c = t_star
        return t_star

    def _radiating_conductance(self, t0: float) -> float:
        """Convection plus radiation's secant at the tick's start temperature ``t0`` (W/K)."""
        tk = t0 + KELVIN if t0 > -KELVIN else 0.0
        ta = self._ta_k
        return self._g + self._rad * (tk * tk + ta * ta) * (tk + ta)

    def _latent(self, t0: float, t_star: float) -> float:
        """Martensite fraction by linear kinetics, solved implicitly with the latent heat:
        heating ``xi = (A_f' - T)/dA`` with ``T = T* + lam (xi_new - xi)``; cooling likewise
        with M_s'. ``xi`` only falls while heating and only rises while cooling."""
        xi, lam = self.xi, self._lam
        if t_star > t0:
            x = (self._xa - t_star + lam * xi) / (self._da + lam)
            x = 0.0 if x < 0.0 else (xi if x > xi else x)
        elif t_star < t0:
            x = (self._xm - t_star + lam * xi) / (self._dm + lam)
            x = 1.0 if x > 1.0 else (xi if x < xi else x)
        else:
            return t_star
        self.xi = x
        return t_star + lam * (x - xi)

    def voltage_for_v(self, temperature_c: float, dt_s: float, u_max_v: float = 7.0) -> float:
        """The held voltage whose ``update(., dt_s)`` ends at ``temperature_c`` (no state
        change): the exact inverse of one tick, latent heat included, clamped to
        [0, u_max_v]; 0 V when the wire cannot cool that fast (cooling-limited)."""
        if temperature_c != temperature_c or not (dt_s > 0.0) or dt_s == math.inf:
            return 0.0
        if temperature_c == math.inf:
            return float(u_max_v)
        t0 = self.temperature_c
        g = self._radiating_conductance(t0) if self._rad > 0.0 else self._g
        decay = math.exp(-dt_s * g / self._c)
        ts = temperature_c if self._lam <= 0.0 else self._latent_inverse(t0, temperature_c)
        t_inf = (ts - t0 * decay) / (1.0 - decay)
        p = g * (t_inf - self.params.ambient_c)
        if not p > 0.0:
            return 0.0
        return min(math.sqrt(p / self._kr), float(u_max_v))

    def _latent_inverse(self, t0: float, t: float) -> float:
        """The heat-equation temperature ``T*`` whose latent step (``_latent``) from the
        current state ends at ``t`` (the step is continuous and increasing in ``T*``)."""
        xi, lam = self.xi, self._lam
        heating = t > t0
        if heating:  # xi falls from xi towards 0
            xc, d = self._xa, self._da
        elif t < t0:  # xi rises from xi towards 1
            xc, d = self._xm, self._dm
        else:
            return t

        def raw(ts: float) -> float:
            return (xc - ts + lam * xi) / (d + lam)

        if (raw(t) >= xi) if heating else (raw(t) <= xi):
            return t  # the fraction does not move (still outside the transformation)
        if heating:
            ts = t + lam * xi  # fully transformed: x = 0
            if raw(ts) <= 0.0:
                return ts
        else:
            ts = t - lam * (1.0 - xi)  # fully martensite: x = 1
            if raw(ts) >= 1.0:
                return ts
        # inside the transformation: t = T* d / (d + lam) + lam (xc + lam xi) / (d + lam) - lam xi
        return (t + lam * xi - lam * (xc + lam * xi) / (d + lam)) * (d + lam) / d

    def max_voltage_v(self) -> float:
        """Highest held voltage whose predicted temperature after ``horizon_s`` is <= limit.

        Returns 0.0 when even zero current cannot keep the estimate under the limit within
        the horizon (the wire is already too hot): the caller must cut the current.
        """
        e = self._decay_h
        g = self._g
        if self._rad > 0.0:  # the secant conductance at the current estimate: it only grows
            g = self._radiating_conductance(self.temperature_c)
            e = math.exp(-self.horizon_s * g / self._c)
        # T(h) = T_inf + (T - T_inf) e  <=  limit   <=>   T_inf <= (limit - T e) / (1 - e)
        # (latent heat ignored here: it only slows the heating, so this stays conservative)
        t_inf_max = (self.limit_c - self.temperature_c * e) / (1.0 - e)
        p_max = g * (t_inf_max - self.params.ambient_c)
        if p_max <= 0.0:
            return 0.0
        return math.sqrt(p_max / self._kr)


#: the convection classes a lab can state for a set (W/m2K of a 0.2 mm wire): vacuum is
#: radiation only; still air is natural convection up to a breeze; forced air is a fan
CONVECTION_CLASSES: dict[str, tuple[float, float]] = {
    "vacuum": (0.0, 0.0),
    "still-air": (50.0, 150.0),
    "forced-air": (150.0, 1000.0),
}
#: the emissivity the conservative models assume (a third below oxidised NiTi's 0.3)
CONSERVATIVE_EMISSIVITY = 0.1
#: the ambient the vacuum conservative model assumes when nothing is stated
UNSTATED_AMBIENT_C = 45.0


@dataclass(frozen=True)
class StatedEnvironment:
    """Where the lab says a set runs (its local config's ``[environment]`` table): a
    convection range and an ambient range. The set's conservative observer, used while it
    has no identified thermal model, takes the lowest stated loss and the highest stated
    ambient: it over-predicts the wire anywhere inside the statement (the user's claim)."""

    convection_w_m2_k: tuple[float, float]
    ambient_c: tuple[float, float]
    stated: str = ""

    def __post_init__(self) -> None:
        for name in ("convection_w_m2_k", "ambient_c"):
            r = getattr(self, name)
            if (
                not isinstance(r, tuple)
                or len(r) != 2
                or not all(isinstance(v, int | float) and math.isfinite(v) for v in r)
                or r[0] > r[1]
            ):
                raise ValueError(
                    f"environment.{name}: need [low, high] with low <= high, got {r!r}"
                )
        if self.convection_w_m2_k[0] < 0.0:
            raise ValueError("environment.convection_w_m2_k: must be >= 0 W/m2K")
        if not (self.ambient_c[0] >= -150.0 and self.ambient_c[1] <= 100.0):
            raise ValueError("environment.ambient_c: must lie within -150 .. 100 C")

    @classmethod
    def from_dict(cls, d: Any, where: str = "environment") -> StatedEnvironment:
        """From a config table: ``convection`` (a class name or a list of them, see
        ``CONVECTION_CLASSES``) or ``convection_w_m2_k = [low, high]``, and
        ``ambient_c = [low, high]`` (required). ValueError naming the key."""
        if not isinstance(d, dict):
            raise ValueError(f"{where}: must be a table, got {d!r}")
        known = {"convection", "convection_w_m2_k", "ambient_c"}
        unknown = sorted(set(d) - known)
        if unknown:
            raise ValueError(f"{where}: unknown key(s) {unknown} (known: {sorted(known)})")
        if ("convection" in d) == ("convection_w_m2_k" in d):
            raise ValueError(
                f"{where}: state exactly one of 'convection' (one or more of "
                f"{', '.join(CONVECTION_CLASSES)}) or 'convection_w_m2_k' = [low, high]"
            )

        def pair(key: str) -> tuple[float, float]:
            v = d[key]
            if (
                not isinstance(v, list | tuple)
                or len(v) != 2
                or not all(isinstance(x, int | float) and not isinstance(x, bool) for x in v)
            ):
                raise ValueError(f"{where}.{key}: need [low, high] (two numbers), got {v!r}")
            return (float(v[0]), float(v[1]))

        if "convection" in d:
            names = d["convection"]
            names = [names] if isinstance(names, str) else names
            if (
                not isinstance(names, list)
                or not names
                or not all(isinstance(n, str) for n in names)
            ):
                raise ValueError(
                    f"{where}.convection: a class name or a list of them, got {names!r}"
                )
            bad = [n for n in names if n not in CONVECTION_CLASSES]
            if bad:
                raise ValueError(
                    f"{where}.convection: unknown class(es) {bad} (known: "
                    f"{', '.join(CONVECTION_CLASSES)})"
                )
            h = (
                min(CONVECTION_CLASSES[n][0] for n in names),
                max(CONVECTION_CLASSES[n][1] for n in names),
            )
            stated = "/".join(names)
        else:
            h = pair("convection_w_m2_k")
            stated = f"{h[0]:g}-{h[1]:g} W/m2K"
        if "ambient_c" not in d:
            raise ValueError(f"{where}: missing 'ambient_c' = [low, high] (C)")
        try:
            return cls(h, pair("ambient_c"), stated)
        except ValueError as e:
            raise ValueError(f"{where}: {e}") from None

    @classmethod
    def of_simulated_plant(cls, p: Any, source: str) -> StatedEnvironment:
        """The statement for a simulated plant ``p`` (sim.plant_params.PlantParams): its
        convection widened down by four times the simulator's manufacturing spread (the
        ``sma-sim fleet`` sets each carry their own convection and resistance, which the
        agent's wire model does not know) and its ambient up by 3 C."""
        from sim.plant_params import SPREAD

        h = float(p.h_w_m2k)
        return cls(
            (h * (1.0 - 4.0 * SPREAD), h * (1.0 + 4.0 * SPREAD)),
            (float(p.ambient_c), float(p.ambient_c) + 3.0),
            f"of the simulated set ({source})",
        )

    def conservative(self, base: ObserverParams | None = None) -> ObserverParams:
        """The observer for a set without an identified thermal model in this environment:
        the lowest stated convection, ``CONSERVATIVE_EMISSIVITY`` and the highest stated
        ambient, no latent heat (it only slows the heating)."""
        return replace(
            base or ObserverParams(),
            convection_w_m2_k=max(self.convection_w_m2_k[0], 1e-6),
            emissivity=CONSERVATIVE_EMISSIVITY,
            ambient_c=self.ambient_c[1],
            latent_heat_j_kg=0.0,
        )

    def to_dict(self) -> dict[str, list[float]]:
        """The config table form (``from_dict`` reads it back)."""
        return {
            "convection_w_m2_k": list(self.convection_w_m2_k),
            "ambient_c": list(self.ambient_c),
        }

    def describe(self) -> str:
        return (
            f"stated environment {self.stated} (convection {self.convection_w_m2_k[0]:g}-"
            f"{self.convection_w_m2_k[1]:g} W/m2K, ambient {self.ambient_c[0]:g}-"
            f"{self.ambient_c[1]:g} C): conservative model h {self.convection_w_m2_k[0]:g} "
            f"W/m2K, emissivity {CONSERVATIVE_EMISSIVITY:g}, ambient {self.ambient_c[1]:g} C"
        )
