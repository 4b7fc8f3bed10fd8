"""Excitation that fits the set: probe first, then place the decaying sine (issue 13).

The probe is a staircase of held voltages through the output stage: each step is held until
the tension is steady (or a time limit), up from 0 V until the tension has risen out of its
dead band and saturated, then 0 V until the wire has cooled back (the tension at its bottom).
The tension is the thermometer that protects the probe: it stops raising the voltage as soon
as the tension no longer rises (the wire has passed Af), so the hottest the wire gets is the
steady state of one step above saturation, whatever the environment.

The probe record spans the transformation in both directions, so it is what the thermal
model is identified on (``thermal_identify``); with that model, ``place_sine`` chooses the
decaying sine's offset and amplitude (in u^2, Joule power) so the model's temperature at the
excitation frequency swings from below Mf to above Af. The set cannot be identified (an
``ExcitationError``, no model written) when 7 V does not lift the tension out of the dead
band, or when the armed minimum alone already does, or when no sine within [0, 7] V swings
the wire across the transformation at that frequency (a set too slow to cool).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from actuator_agent.model.thermal_identify import run_observer
from actuator_agent.model.wire_thermal import ObserverParams

#: hold(u_v, seconds) -> measured tension samples (one per control period) while ``u_v`` is held
Hold = Callable[[float, float], np.ndarray]


class ExcitationError(ValueError):
    """The set cannot be identified with any excitation in [0, u_max] (reason in the text)."""


@dataclass(frozen=True)
class ProbeConfig:
    """Staircase probe settings."""

    step_v: float = 0.25
    u_max_v: float = 7.0
    armed_min_v: float = 1.0
    min_hold_s: float = 4.0
    max_hold_s: float = 120.0
    settle_window_s: float = 2.0
    cool_max_s: float = 900.0
    rise_n: float = 0.15  # tension above the dead-band level that counts as "out of it"
    armed_hold_s: float = 300.0  # the armed minimum held this long (a slow set heats late)
    settle_n: float = 0.02  # steady: the window means differ by less than this


@dataclass
class ProbeResult:
    """What the probe found and its record (voltage and tension per period)."""

    deadband_v: float
    saturation_v: float
    tension_bottom_n: float
    tension_top_n: float
    voltage_v: np.ndarray = field(repr=False)
    tension_n: np.ndarray = field(repr=False)

    def to_dict(self) -> dict[str, float]:
        return {
            "deadband_v": self.deadband_v,
            "saturation_v": self.saturation_v,
            "tension_bottom_n": self.tension_bottom_n,
            "tension_top_n": self.tension_top_n,
            "duration_s": float(self.voltage_v.size),
        }


def probe(hold: Hold, period_s: float, cfg: ProbeConfig | None = None) -> ProbeResult:
    """Run the staircase probe on ``hold``; ExcitationError when the set is unusable."""
    cfg = cfg or ProbeConfig()
    us: list[np.ndarray] = []
    ys: list[np.ndarray] = []
    w = max(2, round(cfg.settle_window_s / period_s))

    def held(u: float, cooling: bool = False) -> float:
        """Hold u until the tension no longer rises (cooling: no longer falls); returns the
        mean tension of the last window. Heating stops at once when the tension falls
        (thermal-expansion sag: the wire is past Af and still heating)."""
        chunk = []
        t = 0.0
        while True:
            y = hold(u, cfg.settle_window_s)
            chunk.append(y)
            t += cfg.settle_window_s
            if t >= cfg.min_hold_s and len(chunk) >= 2:
                d = float(np.mean(chunk[-1])) - float(np.mean(chunk[-2]))
                if (abs(d) if cooling else d) < cfg.settle_n:
                    break
            if t >= cfg.max_hold_s:
                break
        y = np.concatenate(chunk)
        us.append(np.full(y.size, u))
        ys.append(y)
        return float(np.mean(y[-w:]))

    bottom = held(0.0, cooling=True)
    # the armed minimum alone, long enough for a slow (vacuum) set to heat up: stop the
    # moment the tension leaves the dead band (the wire is at As, the probe's protection)
    lowest = bottom
    t_arm = 0.0
    while t_arm < cfg.armed_hold_s:
        y = hold(cfg.armed_min_v, cfg.settle_window_s)
        us.append(np.full(y.size, cfg.armed_min_v))
        ys.append(y)
        t_arm += cfg.settle_window_s
        ym = float(np.mean(y))
        lowest = min(lowest, ym)
        if ym > lowest + cfg.rise_n:
            _cool(held, cfg)
            raise ExcitationError(
                f"the armed minimum {cfg.armed_min_v:g} V held alone lifts the tension out of "
                f"its dead band ({lowest:.2f} -> {ym:.2f} N after {t_arm:.0f} s): the wire "
                "cannot cool below its transformation while armed, so the set can be neither "
                "identified nor tracked (lower the armed minimum or add convection)"
            )
    _cool(held, cfg)
    lowest = bottom
    deadband = math.nan
    saturation = math.nan
    prev = bottom
    best_rise = 0.0
    u = cfg.step_v
    while u <= cfg.u_max_v + 1e-9:
        y = held(u)
        lowest = min(lowest, y)
        if math.isnan(deadband):
            if y > lowest + cfg.rise_n:
                deadband = u
                if u <= cfg.armed_min_v + 1e-9:
                    _cool(held, cfg)
                    raise ExcitationError(
                        f"the armed minimum {cfg.armed_min_v:g} V already heats the wire past "
                        f"its dead band (tension {lowest:.2f} -> {y:.2f} N at {u:g} V): the "
                        "set cannot be identified or held below the transformation"
                    )
        else:
            rise = y - prev
            best_rise = max(best_rise, rise)
            if rise < max(cfg.settle_n * 2.0, 0.1 * best_rise):
                saturation = u
                prev = y
                break
        prev = y
        u += cfg.step_v
    top = prev
    _cool(held, cfg)
    if math.isnan(deadband):
        raise ExcitationError(
            f"{cfg.u_max_v:g} V held does not lift the tension out of its dead band "
            f"({bottom:.2f} N at 0 V, {prev:.2f} N at {cfg.u_max_v:g} V): the set's losses are "
            "too high for this converter to reach the transformation"
        )
    if math.isnan(saturation):
        saturation = cfg.u_max_v
    return ProbeResult(deadband, saturation, bottom, top, np.concatenate(us), np.concatenate(ys))


def _cool(held: Callable[..., float], cfg: ProbeConfig) -> None:
    """0 V until the tension is back at its bottom and steady."""
    t = 0.0
    last = math.inf
    while t < cfg.cool_max_s:
        y = held(0.0, cooling=True)
        t += cfg.min_hold_s
        if abs(y - last) < cfg.settle_n:
            break
        last = y


def sine_spans(
    thermal: ObserverParams, offset_v: float, amplitude_v: float, freq_hz: float, period_s: float
) -> tuple[bool, float]:
    """Whether the thermal model's martensite fraction swings over (nearly) all of [0, 1]
    within one period of ``offset + amplitude sin`` at ``freq_hz`` once periodic (the
    temperature one period apart within 1 C: a slow set still heating up from ambient passes
    through the transformation once, which is no swing), and the model's peak temperature."""
    n = round(1.0 / freq_hz / period_s)
    t = np.arange(6 * n) * period_s
    u = np.clip(offset_v - amplitude_v * np.cos(2.0 * math.pi * freq_hz * t), 0.0, None)
    temp, xi = run_observer(u, period_s, thermal)
    periodic = abs(float(temp[-1]) - float(temp[-1 - n])) < 1.0
    tail = xi[-n:]
    ok = periodic and tail.min() <= 0.05 and tail.max() >= 0.95
    return bool(ok), float(temp.max())


#: the placed sine's model peak stays below this (under the observer's 150 C limit)
WIDE_PEAK_C = 130.0


def place_sine(
    thermal: ObserverParams,
    freq_hz: float,
    period_s: float,
    u_max_v: float = 7.0,
    preferred: tuple[float, float] = (3.0, 3.0),
    peak_limit_c: float = 130.0,
) -> tuple[float, float, str]:
    """(offset_v, amplitude_v, why) of the identification sine. The thesis' 0-6 V
    (``preferred``) is kept when the thermal model says it swings the wire across the whole
    transformation at ``freq_hz`` without passing ``peak_limit_c``; otherwise the widest sine
    within [0, u_max_v] that does so below ``WIDE_PEAK_C`` (ties: the lower peak), like the
    thesis' sine, which runs well past Af (the lowest-peak sine tracked worse at 1/50 Hz:
    README, "Plant family"). ExcitationError when none spans (the set heats too weakly or
    cools too slowly for this frequency)."""
    ok, peak = sine_spans(thermal, *preferred, freq_hz, period_s)
    if ok and peak <= peak_limit_c:
        return preferred[0], preferred[1], "thesis 0-6 V spans the transformation"
    best = None
    for off in np.arange(0.25, u_max_v + 1e-9, 0.25):
        for amp in np.arange(0.25, min(off, u_max_v - off) + 1e-9, 0.25):
            ok, peak = sine_spans(thermal, float(off), float(amp), freq_hz, period_s)
            if ok and peak <= min(peak_limit_c, WIDE_PEAK_C):
                key = (-float(amp), peak)
                if best is None or key < best[0]:
                    best = (key, float(off), float(amp), peak)
    if best is None:
        raise ExcitationError(
            f"no sine within 0-{u_max_v:g} V at {freq_hz:.4g} Hz swings the wire across its "
            f"transformation below {peak_limit_c:.0f} C (steady state at {u_max_v:g} V: "
            f"{thermal.steady_temperature_c(u_max_v):.0f} C against Af "
            f"{thermal.austenite_finish_c + thermal.stress_shift_c:.0f} C under load; thermal "
            f"time constant {thermal.time_constant_s:.1f} s): the set heats too weakly or "
            "cools too slowly to be identified at this frequency (no feedforward; whether "
            "feedback alone tracks it is for the feedback rows to show)"
        )
    return best[1], best[2], f"placed: widest spanning sine, model peak {best[3]:.0f} C"
