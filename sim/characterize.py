"""Measure a simulated SMA set the way the thesis measured its bench (sec. 2.2.1, 3.3).

Everything comes from open-loop runs of the plant, through the noisy strain gauge and its
calibration (``run_openloop``'s ``tension_n``), never from the parameters:

* ``heat_t90_s``: 7 V step from rest; time to 90 % of the final (held) tension rise.
* ``cool_t10_s``: 0 V after the hold; time until the tension is back within 10 % of the rise.
* ``tension_min_n`` / ``tension_max_n``: rest tension and the highest tension in the step
  test; ``max_temperature_c``: highest wire temperature while holding 7 V.
* ``lag_s``: 0-6 V sine at 1/15 Hz; input-to-output delay at the peak of the
  cross-correlation of the last two periods (parabolic refinement).
* ``deadband_v``: largest constant voltage such that no voltage up to it moves the steady
  tension by 2 % of the span (tension_max - tension_min) or more (steps of 0.1 V, then
  bisection to 0.01 V). Below the transformation the wire only expands thermally and the
  tension sags; ``deadband_rise_v`` (extra) counts only a rise, for comparison.
* ``loop_area_ratio``: per frequency (1/10 ... 1/50 Hz), area of the last-period loop in the
  (voltage, tension) plane divided by (6 V x the step-test span): a loop that fills the whole
  range with vertical sides would be 1, a single-valued curve 0.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from sim.plant import run_openloop
from sim.plant_params import PlantParams
from sim.signals import sine

LOOP_FREQS_HZ = (1 / 10, 1 / 15, 1 / 20, 1 / 25, 1 / 50)
PERIOD_S = 0.01


@dataclass
class Characterization:
    """The measured figures of one plant."""

    heat_t90_s: float
    cool_t10_s: float
    lag_s: float
    deadband_v: float
    loop_area_ratio: dict[str, float]
    tension_min_n: float
    tension_max_n: float
    max_temperature_c: float
    extra: dict[str, float] = field(default_factory=dict)

    def to_dict(self) -> dict:
        """JSON-ready dict."""
        return {
            "heat_t90_s": self.heat_t90_s,
            "cool_t10_s": self.cool_t10_s,
            "lag_s": self.lag_s,
            "deadband_v": self.deadband_v,
            "loop_area_ratio": dict(self.loop_area_ratio),
            "tension_min_n": self.tension_min_n,
            "tension_max_n": self.tension_max_n,
            "max_temperature_c": self.max_temperature_c,
            **self.extra,
        }


def freq_label(freq_hz: float) -> str:
    """'1/15' for 1/15 Hz."""
    return f"1/{round(1.0 / freq_hz):d}"


def _first_time(t: np.ndarray, cond: np.ndarray) -> float:
    idx = np.flatnonzero(cond)
    return float(t[idx[0]]) if idx.size else math.nan


def _smooth(y: np.ndarray, n: int = 5) -> np.ndarray:
    """Centred moving average (gauge noise must not trigger thresholds)."""
    k = np.ones(n) / n
    return np.convolve(np.pad(y, (n // 2, n - 1 - n // 2), mode="edge"), k, mode="valid")


def step_test(params: PlantParams, seed: int = 0, hold_s: float = 40.0, cool_s: float = 40.0):
    """7 V step from rest, hold, then 0 V: t90, t10, min/max tension, max temperature."""
    pre_s = 1.0
    n_pre, n_hold, n_cool = (round(x / PERIOD_S) for x in (pre_s, hold_s, cool_s))
    u = np.concatenate([np.zeros(n_pre), np.full(n_hold, 7.0), np.zeros(n_cool)])
    r = run_openloop(u, PERIOD_S, params, seed=seed)
    y = _smooth(r["tension_n"])
    t = r["t_s"]
    rest = float(np.mean(y[: n_pre - 1]))
    heat = slice(n_pre, n_pre + n_hold)
    final = float(np.mean(y[n_pre + n_hold - round(2.0 / PERIOD_S) : n_pre + n_hold]))
    rise = final - rest
    th = t[heat] - t[n_pre]
    t90 = _first_time(th, y[heat] >= rest + 0.9 * rise)
    cool = slice(n_pre + n_hold, None)
    tc = t[cool] - t[n_pre + n_hold]
    t10 = _first_time(tc, y[cool] <= rest + 0.1 * rise)
    return {
        "heat_t90_s": t90,
        "cool_t10_s": t10,
        "tension_min_n": rest,
        "tension_max_n": float(np.max(y)),
        "tension_hold_n": final,
        "max_temperature_c": float(np.max(r["temperature_c"][heat])),
    }


def steady_tension_n(params: PlantParams, voltage_v: float, hold_s: float = 30.0) -> float:
    """Steady tension (mean of the last 2 s, through the gauge) holding a constant voltage."""
    n = round(hold_s / PERIOD_S)
    r = run_openloop(np.full(n, voltage_v), PERIOD_S, params, seed=1)
    return float(np.mean(r["tension_n"][-round(2.0 / PERIOD_S) :]))


def deadband(params: PlantParams, rest_n: float, span_n: float, rise_only: bool = False) -> float:
    """Largest constant voltage whose steady tension (and that of every lower voltage) stays
    within 2 % of the span of the rest tension. ``rise_only`` ignores decreases (the thermal
    expansion sag below the transformation) and counts only a rise."""
    tol = 0.02 * span_n

    def moves(u: float) -> bool:
        change = steady_tension_n(params, u) - rest_n
        return (change if rise_only else abs(change)) >= tol

    lo = 0.0
    hi = math.nan
    for u in np.arange(0.1, 7.0 + 1e-9, 0.1):
        if moves(float(u)):
            hi = float(u)
            break
        lo = float(u)
    if math.isnan(hi):
        return 7.0
    while hi - lo > 0.01:
        mid = 0.5 * (lo + hi)
        if moves(mid):
            hi = mid
        else:
            lo = mid
    return lo


def sine_run(params: PlantParams, freq_hz: float, cycles: int, seed: int = 0):
    """Open-loop 0-6 V sine (true Hz) from rest for ``cycles`` periods."""
    t = np.arange(round(cycles / freq_hz / PERIOD_S)) * PERIOD_S
    return run_openloop(sine(freq_hz, t), PERIOD_S, params, seed=seed)


def lag_s(params: PlantParams, freq_hz: float = 1 / 15, seed: int = 0) -> float:
    """Input-to-output delay from the cross-correlation peak over the last two periods."""
    r = sine_run(params, freq_hz, cycles=5, seed=seed)
    n_per = round(1.0 / freq_hz / PERIOD_S)
    u = r["voltage_v"][-2 * n_per :]
    y = r["tension_n"][-2 * n_per :]
    u = u - u.mean()
    y = y - y.mean()
    # circular cross-correlation is exact for a periodic steady state over whole periods
    max_lag = n_per // 2
    corr = np.array([np.dot(u, np.roll(y, -k)) for k in range(max_lag)])
    k = int(np.argmax(corr))
    frac = 0.0
    if 0 < k < max_lag - 1:
        a, b, c = corr[k - 1], corr[k], corr[k + 1]
        den = a - 2 * b + c
        frac = 0.5 * (a - c) / den if den != 0 else 0.0
    return (k + frac) * PERIOD_S


def loop_area_ratio(params: PlantParams, freq_hz: float, span_n: float, seed: int = 0) -> float:
    """Area of the last-period (voltage, tension) loop over (voltage swing x ``span_n``)."""
    r = sine_run(params, freq_hz, cycles=3, seed=seed)
    n_per = round(1.0 / freq_hz / PERIOD_S)
    u = r["voltage_v"][-n_per:]
    y = _smooth(r["tension_n"])[-n_per:]
    area = 0.5 * abs(np.dot(u, np.roll(y, -1)) - np.dot(y, np.roll(u, -1)))
    box = (u.max() - u.min()) * span_n
    return float(area / box) if box > 0 else 0.0


def characterize(params: PlantParams | None = None, seed: int = 0) -> Characterization:
    """All figures of one plant (about 2000 s of simulated time)."""
    params = params if params is not None else PlantParams()
    st = step_test(params, seed=seed)
    span = st["tension_max_n"] - st["tension_min_n"]
    db = deadband(params, st["tension_min_n"], span)
    loops = {freq_label(f): loop_area_ratio(params, f, span, seed=seed) for f in LOOP_FREQS_HZ}
    lag = lag_s(params, seed=seed)
    # the search covers half a period: a peak at its end is the limit, not a measured lag
    lag_limit = (round(15.0 / PERIOD_S) // 2 - 1) * PERIOD_S
    return Characterization(
        heat_t90_s=st["heat_t90_s"],
        cool_t10_s=st["cool_t10_s"],
        lag_s=lag,
        deadband_v=db,
        loop_area_ratio=loops,
        tension_min_n=st["tension_min_n"],
        tension_max_n=st["tension_max_n"],
        max_temperature_c=st["max_temperature_c"],
        extra={
            "tension_hold_n": st["tension_hold_n"],
            "lag_at_search_limit": bool(lag >= lag_limit - 1e-9),
            "deadband_rise_v": deadband(params, st["tension_min_n"], span, rise_only=True),
        },
    )
