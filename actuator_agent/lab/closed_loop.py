"""One controller closing the loop on one simulated set, in simulated time; references; metrics.

The loop is the agent's own order of operations at a fixed period: read the gauge (noisy,
quantised, converted with the calibration), ``Controller.update``, hold the voltage for one
period (``SmaPlant.advance``). It runs the production :class:`Controller`, so what the thesis
experiment and the tuning measure is exactly what an agent would do.

References are tension trajectories between ``lo_n`` and ``hi_n``:
``sine_reference`` has the shape of thesis eq. 3.4 with TRUE Hz (``sim.signals.sine``,
starting at its minimum), ``step_reference`` steps up (heating) then down (cooling).
Metrics: RMS (thesis eq. 3.5), NRMSE (RMS / reference span), step overshoot and settling.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from actuator_agent.control.controller import Controller
from sim import signals
from sim.plant import SmaPlant


@dataclass(frozen=True)
class StepSpec:
    """Step test: ``lo`` until ``up_at_s``, ``hi`` until ``down_at_s``, ``lo`` until the end."""

    up_at_s: float = 5.0
    down_at_s: float = 40.0
    duration_s: float = 75.0


def sine_reference(freq_hz: float, t_s: np.ndarray, lo_n: float, hi_n: float) -> np.ndarray:
    """``lo + (hi - lo) (sin(2 pi f t - pi/2) + 1) / 2``: eq. 3.4's shape scaled to tension."""
    return lo_n + (hi_n - lo_n) * signals.sine(freq_hz, t_s, amplitude_v=0.5, offset_v=0.5)


def step_reference(t_s: np.ndarray, lo_n: float, hi_n: float, spec: StepSpec) -> np.ndarray:
    t = np.asarray(t_s, dtype=np.float64)
    return np.where((t >= spec.up_at_s) & (t < spec.down_at_s), hi_n, lo_n).astype(np.float64)


def run_closed_loop(
    controller: Controller,
    plant: SmaPlant,
    setpoint_n: np.ndarray,
    record: bool = True,
    changes: tuple[tuple[float, dict], ...] = (),
) -> dict[str, np.ndarray]:
    """Run ``controller`` on ``plant`` (both reset first) over the setpoint array.

    Sample k: read at t_k = k * period, command held over [t_k, t_k + period). Returns arrays
    ``t_s, setpoint_n, tension_n`` (measured), ``true_tension_n, voltage_v`` and, with
    ``record``, ``u_ff_v, u_fb_v, temperature_c`` (true wire), ``temperature_est_c``
    (observer), ``fault_ticks`` (count of ticks with any controller fault) and, apart,
    ``derate_ticks`` (thermal derate), ``singular_ticks`` (ff_singular) and ``cut_ticks``
    (the stage's over-temperature cut to 0 V).

    ``changes``: ``(t_s, fields)`` pairs, each applied with ``SmaPlant.change(**fields)`` at
    the first sample at or after ``t_s`` (an environment change in the middle of a run).
    """
    dt = controller.period_s
    sp = np.ascontiguousarray(setpoint_n, dtype=np.float64)
    n = sp.shape[0]
    controller.reset()
    controller.stage.reset()
    plant.reset()
    meas = np.empty(n)
    true_t = np.empty(n)
    volt = np.empty(n)
    if record:
        uff = np.empty(n)
        ufb = np.empty(n)
        temp = np.empty(n)
        test = np.empty(n)
    n_fault = 0
    n_derate = 0
    n_singular = 0
    n_over = 0
    upd = controller.update
    adv = plant.advance
    read = plant.measured_tension_n
    due = sorted(((round(t / dt), f) for t, f in changes), key=lambda c: c[0])
    for k in range(n):
        while due and due[0][0] <= k:
            plant.change(**due.pop(0)[1])
        y = read()
        if record:
            true_t[k] = plant.tension_n
            temp[k] = plant.temperature_c
        out = upd(float(sp[k]), y, True)
        v = out.voltage_v
        adv(v, dt)
        meas[k] = y
        volt[k] = v
        if record:
            uff[k] = out.u_ff_v
            ufb[k] = out.u_fb_v
            test[k] = out.temperature_c
            if out.faults:
                n_fault += 1
                if "thermal_derate" in out.faults:
                    n_derate += 1
                if "ff_singular" in out.faults:
                    n_singular += 1
                if "over_temperature" in out.faults:
                    n_over += 1
    res = {
        "t_s": np.arange(n) * dt,
        "setpoint_n": sp,
        "tension_n": meas,
        "voltage_v": volt,
    }
    if record:
        res.update(
            true_tension_n=true_t,
            u_ff_v=uff,
            u_fb_v=ufb,
            temperature_c=temp,
            temperature_est_c=test,
            fault_ticks=np.array(n_fault),
            derate_ticks=np.array(n_derate),
            singular_ticks=np.array(n_singular),
            cut_ticks=np.array(n_over),
        )
    return res


def rms(err: np.ndarray) -> float:
    """Thesis eq. 3.5: sqrt(mean(e^2))."""
    e = np.asarray(err, dtype=np.float64)
    return float(math.sqrt(np.mean(e * e))) if e.size else math.nan


@dataclass(frozen=True)
class StepMetrics:
    """Overshoot (% of the step size) and 2 % settling time (s) for the up and down steps."""

    overshoot_up_pct: float
    overshoot_down_pct: float
    settling_up_s: float
    settling_down_s: float
    rise_up_s: float

    def to_dict(self) -> dict[str, float]:
        return {k: getattr(self, k) for k in self.__dataclass_fields__}


def _settling(t: np.ndarray, y: np.ndarray, target: float, band: float, t0: float) -> float:
    """Time after t0 from which |y - target| stays within band (inf if never)."""
    outside = np.nonzero(np.abs(y - target) > band)[0]
    if outside.size == 0:
        return 0.0
    last = outside[-1]
    if last == y.size - 1:
        return math.inf
    return float(t[last + 1] - t0)


def step_metrics(
    t_s: np.ndarray,
    tension_n: np.ndarray,
    lo_n: float,
    hi_n: float,
    spec: StepSpec,
    band_frac: float = 0.02,
    smooth_s: float = 0.1,
) -> StepMetrics:
    """Overshoot and settling of a step run (tension smoothed over ``smooth_s`` so the gauge
    noise does not count as overshoot)."""
    dt = float(t_s[1] - t_s[0])
    w = max(1, round(smooth_s / dt))
    y = np.convolve(tension_n, np.ones(w) / w, mode="same") if w > 1 else tension_n
    span = hi_n - lo_n
    band = band_frac * span
    up = (t_s >= spec.up_at_s) & (t_s < spec.down_at_s)
    down = t_s >= spec.down_at_s
    # ignore the smoothing window's edge effects at the ends of each segment
    up[np.nonzero(up)[0][-w:]] = False
    tu, yu = t_s[up], y[up]
    td, yd = t_s[down][:-w], y[down][:-w]
    over_up = max(0.0, float(yu.max()) - hi_n) / span * 100.0
    over_down = max(0.0, lo_n - float(yd.min())) / span * 100.0
    reach = np.nonzero(yu >= lo_n + 0.9 * span)[0]
    rise = float(tu[reach[0]] - spec.up_at_s) if reach.size else math.inf
    return StepMetrics(
        overshoot_up_pct=over_up,
        overshoot_down_pct=over_down,
        settling_up_s=_settling(tu, yu, hi_n, band, spec.up_at_s),
        settling_down_s=_settling(td, yd, lo_n, band, spec.down_at_s),
        rise_up_s=rise,
    )
