"""The set's thermal model from an identification record, anchored on the alloy's datasheet.

Tension alone does not fix the absolute temperature scale (a wrong thermal gain is absorbed
by the hysteresis model), so the scale comes from what a lab knows about the wire
(:class:`ThermalDatasheet`): geometry, density, specific and latent heat, resistance,
converter, emissivity, the nominal transformation temperatures Mf/Ms/As/Af and their stress
coefficient, and the ambient its thermometer reads (in orbit: the radiative sink temperature
of the thermal design). What is identified is what a lab does not know: the convection
coefficient (vacuum 0 ... forced air), and the ambient too when none is given (it is then
only weakly determined: the tension is a thermometer only across the transformation, so the
two trade against each other and the estimate drifts away from the truth far from the
transformation; README, "Plant family").

How: the observer model (``actuator_agent.model.wire_thermal``: heat equation with radiation and
latent heat, linear transformation kinetics between the stress-shifted datasheet
temperatures) is run over the record's voltage; its austenite fraction ``1 - xi`` must follow
the record's tension normalised to [0, 1] (0.5 / 99.5 % percentiles). The tension starts to
rise where the wire passes As (end of the dead band) and saturates at Af, and falls between
Ms and Mf, so matching the whole normalised curve pins h and the ambient to the datasheet's
temperatures. Bounded least squares (scipy) from a small grid of starts.

Remaining uncertainty, covered by the observer's margin (``PROTECTION_MARGIN``): the datasheet
temperatures (+-5 C typical tolerance, moves the identified scale by about as much), the
stress shift (one mean tension for the whole record, +-6 C over a 1-9 N range), the linear
kinetics (the simulator and real wires follow a cosine law) and the emissivity (held at the
datasheet value; convection absorbs part of an error in it).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace
from typing import Any

import numpy as np

from actuator_agent._jit import njit
from actuator_agent.model.wire_thermal import KELVIN, ObserverParams, WireTemperatureObserver

#: the protection's conservative margin on an identified model: loss conductances x 0.95 and
#: the ambient + 2 C (about +6 C at 100 C, above the fit's spread on the plant family with the
#: ambient from the thermometer, README "Plant family"; the 50 C between
#: the observer limit and the damage limit covers the datasheet tolerance beyond it)
PROTECTION_MARGIN = {"loss_factor": 0.95, "ambient_add_c": 2.0}
H_BOUNDS_W_M2K = (0.0, 3000.0)
AMBIENT_BOUNDS_C = (-60.0, 100.0)
#: starts of the convection fit (vacuum ... forced air)
H_GRID_W_M2K = (0.05, 0.5, 2.0, 5.0, 10.0, 20.0, 35.0, 50.0, 65.0, 80.0, 100.0, 130.0, 170.0)
H_GRID_W_M2K = (*H_GRID_W_M2K, 220.0, 280.0, 350.0, 500.0, 700.0, 1000.0, 1500.0)


class ThermalIdentifyError(ValueError):
    """The record cannot fix the set's thermal model (it never crosses the transformation)."""


@dataclass(frozen=True)
class ThermalDatasheet:
    """What a lab knows about one set's wire: the observer's physical constants (geometry,
    material, resistance, converter, emissivity, latent heat, nominal transformation
    temperatures at zero stress), the stress coefficient and the wires per set."""

    base: ObserverParams = field(default_factory=ObserverParams)
    stress_coeff_pa_per_k: float = 10.3e6
    n_wires: int = 2
    # the ambient a lab thermometer reads (orbit: the radiative sink from the thermal design);
    # None: identified with the convection (weakly determined: the tension is a thermometer
    # only across the transformation, so convection and ambient trade against each other)
    ambient_c: float | None = None

    @property
    def wire_area_m2(self) -> float:
        return math.pi * self.base.wire_diameter_m**2 / 4.0

    def stress_shift_c(self, tension_n: float) -> float:
        """Shift of the transformation temperatures at this set tension (Clausius-Clapeyron)."""
        return tension_n / (self.n_wires * self.wire_area_m2) / self.stress_coeff_pa_per_k

    @classmethod
    def from_plant(cls, plant: Any) -> ThermalDatasheet:
        """The datasheet of a simulated set (``sim.plant_params.PlantParams``): its nominal
        constants, the resistance as the mean of martensite and austenite, the ambient its
        thermometer reads; not its convection, which is what gets identified."""
        area = math.pi * plant.wire_diameter_m**2 / 4.0
        r_per_m = 0.5 * (plant.resistivity_martensite_ohm_m + plant.resistivity_austenite_ohm_m)
        base = ObserverParams(
            wire_diameter_m=plant.wire_diameter_m,
            wire_length_m=plant.wire_length_m,
            density_kg_m3=plant.density_kg_m3,
            specific_heat_j_kg_k=plant.specific_heat_j_kgk,
            resistance_ohm_per_m=r_per_m / area,
            converter_a_per_v=1.0 / plant.converter_ohm,
            emissivity=plant.emissivity,
            latent_heat_j_kg=plant.latent_heat_j_kg,
            austenite_start_c=plant.austenite_start_c,
            austenite_finish_c=plant.austenite_finish_c,
            martensite_start_c=plant.martensite_start_c,
            martensite_finish_c=plant.martensite_finish_c,
        )
        return cls(base, plant.stress_coeff_pa_per_k, int(plant.n_wires), plant.ambient_c)


@dataclass
class ThermalFit:
    """An identified thermal model and how well it explains the record."""

    params: ObserverParams
    fraction_nrmse: float  # RMS of (1 - xi) - normalised tension
    info: dict[str, Any]

    def to_dict(self) -> dict[str, Any]:
        return {
            "params": self.params.to_dict(),
            "fraction_nrmse": self.fraction_nrmse,
            "margin": dict(PROTECTION_MARGIN),
            **self.info,
        }


def _pack(p: ObserverParams) -> np.ndarray:
    """Constants of the observer kernel."""
    return np.array(
        [
            p.capacitance_j_per_k,
            p.conductance_w_per_k,
            p.radiation_w_per_k4,
            p.resistance_ohm * p.converter_a_per_v**2,
            p.ambient_c,
            p.latent_heat_j_kg / p.specific_heat_j_kg_k,
            p.austenite_finish_c + p.stress_shift_c,
            p.austenite_finish_c - p.austenite_start_c,
            p.martensite_start_c + p.stress_shift_c,
            p.martensite_start_c - p.martensite_finish_c,
        ]
    )


@njit(cache=True)
def observer_run(u, dt, k, temp, xi_out):
    """Batch of ``WireTemperatureObserver.update`` from ambient at rest (numba)."""
    c, gc, rad, kr, ta, lam, xa, da, xm, dm = (
        k[0],
        k[1],
        k[2],
        k[3],
        k[4],
        k[5],
        k[6],
        k[7],
        k[8],
        k[9],
    )
    t = ta
    xi = min(1.0, max(0.0, (xm - t) / dm))
    tak = ta + KELVIN
    for i in range(u.shape[0]):
        g = gc
        if rad > 0.0:
            tk = t + KELVIN if t > -KELVIN else 0.0
            g += rad * (tk * tk + tak * tak) * (tk + tak)
        decay = math.exp(-dt * g / c)
        t_inf = ta + kr * u[i] * u[i] / g
        ts = t_inf + (t - t_inf) * decay
        if lam > 0.0:
            if ts > t:
                x = (xa - ts + lam * xi) / (da + lam)
                x = 0.0 if x < 0.0 else (xi if x > xi else x)
                ts = ts + lam * (x - xi)
                xi = x
            elif ts < t:
                x = (xm - ts + lam * xi) / (dm + lam)
                x = 1.0 if x > 1.0 else (xi if x < xi else x)
                ts = ts + lam * (x - xi)
                xi = x
        t = ts
        temp[i] = t
        xi_out[i] = xi


def observer_run_ref(u, dt, p: ObserverParams) -> tuple[np.ndarray, np.ndarray]:
    """Plain-Python reference of ``observer_run``: the streaming observer itself."""
    obs = WireTemperatureObserver(p, limit_c=1e9)
    temp = np.empty(len(u))
    xi = np.empty(len(u))
    for i, v in enumerate(u):
        temp[i] = obs.update(float(v), dt)
        xi[i] = obs.xi
    return temp, xi


def run_observer(u: np.ndarray, dt: float, p: ObserverParams) -> tuple[np.ndarray, np.ndarray]:
    """(temperature, martensite fraction) of the observer model over ``u`` from rest."""
    ua = np.ascontiguousarray(u, dtype=np.float64)
    temp = np.empty_like(ua)
    xi = np.empty_like(ua)
    observer_run(ua, float(dt), _pack(p), temp, xi)
    return temp, xi


def normalised_tension(y: np.ndarray) -> tuple[np.ndarray, float, float]:
    """Tension mapped to [0, 1] between its 0.5 and 99.5 % percentiles (and those two)."""
    y0, y1 = float(np.percentile(y, 0.5)), float(np.percentile(y, 99.5))
    if not y1 > y0:
        raise ThermalIdentifyError("thermal identification: the tension never changes")
    return np.clip((y - y0) / (y1 - y0), 0.0, 1.0), y0, y1


def identify_thermal(
    records: list[tuple[np.ndarray, np.ndarray]],
    period_s: float,
    sheet: ThermalDatasheet,
    decimate_to: int = 6000,
) -> ThermalFit:
    """Fit convection and ambient so the observer's transformation follows the tension of
    every ``(voltage_v, tension_n)`` record (each starts from rest at ambient)."""
    # scipy only for the fit: a running controller uses this module's protection helpers
    from scipy.optimize import least_squares, minimize_scalar

    us = [np.ascontiguousarray(u, dtype=np.float64) for u, _ in records]
    y_all = np.concatenate([np.asarray(y, dtype=np.float64) for _, y in records])
    _, y0, y1 = normalised_tension(y_all)
    zs = [np.clip((np.asarray(y, dtype=np.float64) - y0) / (y1 - y0), 0.0, 1.0) for _, y in records]
    z_all = np.concatenate(zs)
    if float(np.mean(z_all > 0.9)) < 0.01 or float(np.mean(z_all < 0.1)) < 0.01:
        raise ThermalIdentifyError(
            "thermal identification: the records do not span the transformation (tension "
            "never both at its bottom and at its top)"
        )
    shift = sheet.stress_shift_c(0.5 * (y0 + y1))
    base = replace(sheet.base, stress_shift_c=shift)
    step = max(1, y_all.size // decimate_to)
    targets = [1.0 - z[::step] for z in zs]

    known_ta = sheet.ambient_c

    def params_of(x: np.ndarray) -> ObserverParams:
        ta = float(x[1]) if known_ta is None else float(known_ta)
        return replace(base, convection_w_m2_k=max(float(x[0]), 1e-9), ambient_c=ta)

    def residual(x: np.ndarray) -> np.ndarray:
        p = params_of(x)
        out = []
        for u, tg in zip(us, targets, strict=True):
            _, xi = run_observer(u, period_s, p)
            out.append(xi[::step] - tg)
        return np.concatenate(out)

    starts = []
    for h0 in H_GRID_W_M2K:
        for ta0 in (0.0, 25.0, 45.0) if known_ta is None else (known_ta,):
            x0 = np.array([h0, ta0])
            starts.append((float(np.mean(residual(x0) ** 2)), h0, ta0))
    starts.sort()
    best = None
    for _, h0, ta0 in starts[:3]:  # not convex: refine the three best starts
        if known_ta is None:
            sol = least_squares(
                residual,
                [h0, ta0],
                bounds=(
                    [H_BOUNDS_W_M2K[0], AMBIENT_BOUNDS_C[0]],
                    [H_BOUNDS_W_M2K[1], AMBIENT_BOUNDS_C[1]],
                ),
                x_scale=[50.0, 10.0],
                max_nfev=200,
            )
            x, fun, cost = sol.x, sol.fun, sol.cost
        else:
            # one parameter: bounded scalar search in log(h) around the start (the fraction
            # responds in steps to small changes of h, which stalls a finite-difference
            # trust region at its start)
            def cost_of(lh: float) -> float:
                return float(np.mean(residual(np.array([math.exp(lh), known_ta])) ** 2))

            lh0 = math.log(max(h0, 0.05))
            sol = minimize_scalar(
                cost_of,
                bounds=(
                    max(math.log(0.05), lh0 - 1.2),
                    min(math.log(H_BOUNDS_W_M2K[1]), lh0 + 1.2),
                ),
                method="bounded",
                options={"xatol": 1e-3},
            )
            x = np.array([math.exp(sol.x), known_ta])
            fun = residual(x)
            cost = 0.5 * float(np.sum(fun**2))
        if best is None or cost < best[2]:
            best = (x, fun, cost)
    p = params_of(best[0])
    rms = float(math.sqrt(np.mean(best[1] ** 2)))
    return ThermalFit(
        p,
        rms,
        {
            "convection_w_m2_k": p.convection_w_m2_k,
            "ambient_c": p.ambient_c,
            "ambient_from": "identified" if known_ta is None else "datasheet/thermometer",
            "stress_shift_c": shift,
            "time_constant_s": p.time_constant_s,
            "anchor": "datasheet transformation temperatures (tension rise = As, top = Af)",
        },
    )


def protection_params(p: ObserverParams) -> ObserverParams:
    """The identified model with the stated conservative margin (what the output stage runs)."""
    return p.with_margin(**PROTECTION_MARGIN)


#: the armed minimum lets the wire cool this far below Mf (stress-shifted) in steady state
ARMED_COOL_MARGIN_C = 10.0
#: the thesis' armed minimum (below it nothing happens in a still-air wire): the cap
ARMED_MIN_CAP_V = 1.0


def armed_minimum_v(p: ObserverParams, cap_v: float = ARMED_MIN_CAP_V) -> float:
    """The lower clamp while armed for this set: the highest held voltage whose steady state
    is ``ARMED_COOL_MARGIN_C`` below Mf (under the mean load), capped at ``cap_v``; 0 when
    even 0 V cannot cool the wire that far (ambient too hot)."""
    target = p.martensite_finish_c + p.stress_shift_c - ARMED_COOL_MARGIN_C
    return min(cap_v, p.steady_voltage_v(target))


def cooling_time_s(p: ObserverParams, u_v: float, period_s: float = 0.01, max_s: float = 600.0):
    """Seconds the model wire takes, holding ``u_v``, from 5 C above Af to below Mf (both
    stress-shifted, latent heat included): the fastest a reference can fall across the whole
    transformation. ``inf`` when it never gets there within ``max_s``."""
    obs = WireTemperatureObserver(p, limit_c=1e9)
    obs.reset(p.austenite_finish_c + p.stress_shift_c + 5.0)
    target = p.martensite_finish_c + p.stress_shift_c
    n = round(max_s / period_s)
    for k in range(n):
        if obs.update(u_v, period_s) < target:
            return (k + 1) * period_s
    return math.inf


def warmup() -> None:
    """Compile (or load from cache) the kernel on a tiny input."""
    run_observer(np.ones(4), 0.01, ObserverParams(latent_heat_j_kg=1.0, emissivity=0.1))


_ = KELVIN  # the kernel reads the module constant
