"""Open-loop input signals for one SMA set (volts), with validation.

Frequency convention: ``freq_hz`` is the TRUE frequency f in Hz,
``u(t) = 3 sin(2 pi f t - pi/2) + 3`` (0..6 V, starting at its minimum). The thesis writes
eq. 2.15 / 3.4 as ``3 sin(t w pi - pi/2) + 3`` with w = 1/15 Hz, which taken literally is a
sine of frequency w/2; we use the true-Hz form everywhere and say so.
"""

from __future__ import annotations

import csv
import math
from pathlib import Path

import numpy as np

from contract.errors import SmaError

U_LIMIT_V = 7.0  # thesis: 7 V / 11 ohm = 636 mA < 660 mA wire limit


class SignalError(SmaError, ValueError):
    """An invalid signal specification (message says which argument and why)."""


def _check_freq(freq_hz: float) -> None:
    if not (isinstance(freq_hz, int | float) and math.isfinite(freq_hz)):
        raise SignalError(f"frequency must be a finite number of Hz, got {freq_hz!r}")
    if freq_hz <= 0.0:
        raise SignalError(f"frequency must be > 0 Hz, got {freq_hz!r}")
    if freq_hz > 10.0:
        raise SignalError(f"frequency {freq_hz!r} Hz is far above what an SMA set follows (<= 10)")


def _check_amplitude(offset_v: float, amplitude_v: float) -> None:
    for name, v in (("offset_v", offset_v), ("amplitude_v", amplitude_v)):
        if not math.isfinite(v):
            raise SignalError(f"{name} must be finite, got {v!r}")
    if amplitude_v < 0.0:
        raise SignalError(f"amplitude_v must be >= 0, got {amplitude_v!r}")
    if offset_v + amplitude_v > U_LIMIT_V + 1e-12:
        raise SignalError(
            f"signal peak {offset_v + amplitude_v:g} V exceeds the {U_LIMIT_V:g} V limit"
        )
    if offset_v - amplitude_v < -1e-12:
        raise SignalError(f"signal minimum {offset_v - amplitude_v:g} V is below 0 V")


def time_axis(duration_s: float, period_s: float) -> np.ndarray:
    """Sample times 0, period, ... < duration."""
    if not (math.isfinite(period_s) and period_s > 0.0):
        raise SignalError(f"period_s must be > 0, got {period_s!r}")
    if not (math.isfinite(duration_s) and duration_s > 0.0):
        raise SignalError(f"duration must be > 0 s, got {duration_s!r}")
    return np.arange(round(duration_s / period_s)) * period_s


def sine(freq_hz: float, t_s: np.ndarray, amplitude_v: float = 3.0, offset_v: float = 3.0):
    """``offset + amplitude sin(2 pi f t - pi/2)`` (defaults: the thesis' 0-6 V sine), true Hz."""
    _check_freq(freq_hz)
    _check_amplitude(offset_v, amplitude_v)
    t = np.asarray(t_s, dtype=np.float64)
    return offset_v + amplitude_v * np.sin(2.0 * math.pi * freq_hz * t - 0.5 * math.pi)


def decaying_sine(
    freq_hz: float,
    t_s: np.ndarray,
    decay_s: float = 120.0,
    amplitude_v: float = 3.0,
    offset_v: float = 3.0,
    floor: float = 0.0,
):
    """Sine about ``offset`` whose amplitude decays as ``exp(-t/decay_s)`` (down to ``floor``
    times the start amplitude). Starts at ``offset - amplitude``; its nested, shrinking loops
    excite the memory of the hysteresis, which identification needs."""
    _check_freq(freq_hz)
    _check_amplitude(offset_v, amplitude_v)
    if not (math.isfinite(decay_s) and decay_s > 0.0):
        raise SignalError(f"decay_s must be > 0, got {decay_s!r}")
    if not (0.0 <= floor <= 1.0):
        raise SignalError(f"floor must be in [0, 1], got {floor!r}")
    t = np.asarray(t_s, dtype=np.float64)
    env = np.maximum(np.exp(-t / decay_s), floor)
    return offset_v + amplitude_v * env * np.sin(2.0 * math.pi * freq_hz * t - 0.5 * math.pi)


def step(t_s: np.ndarray, at_s: float = 1.0, from_v: float = 0.0, to_v: float = 7.0):
    """``from_v`` before ``at_s``, ``to_v`` from then on."""
    for name, v in (("from_v", from_v), ("to_v", to_v), ("at_s", at_s)):
        if not math.isfinite(v):
            raise SignalError(f"{name} must be finite, got {v!r}")
    for name, v in (("from_v", from_v), ("to_v", to_v)):
        if v < 0.0 or v > U_LIMIT_V:
            raise SignalError(f"{name} = {v:g} V outside [0, {U_LIMIT_V:g}] V")
    t = np.asarray(t_s, dtype=np.float64)
    return np.where(t < at_s, from_v, to_v).astype(np.float64)


def custom_from_csv(path: str | Path, period_s: float) -> tuple[np.ndarray, np.ndarray]:
    """Read a CSV with columns ``t_s,voltage_v`` (header required) and resample it by
    zero-order hold onto a ``period_s`` grid. Returns (t_s, voltage_v)."""
    path = Path(path)
    try:
        with path.open(newline="") as fh:
            reader = csv.DictReader(fh)
            if reader.fieldnames is None or not {"t_s", "voltage_v"} <= set(reader.fieldnames):
                raise SignalError(
                    f"{path}: needs a header with columns t_s,voltage_v, got {reader.fieldnames}"
                )
            ts, us = [], []
            for lineno, row in enumerate(reader, start=2):
                try:
                    t, u = float(row["t_s"]), float(row["voltage_v"])
                except (TypeError, ValueError):
                    raise SignalError(
                        f"{path}:{lineno}: not a number: t_s={row['t_s']!r} "
                        f"voltage_v={row['voltage_v']!r}"
                    ) from None
                if not (math.isfinite(t) and math.isfinite(u)):
                    raise SignalError(f"{path}:{lineno}: NaN or inf")
                if u < 0.0 or u > U_LIMIT_V:
                    raise SignalError(
                        f"{path}:{lineno}: voltage_v = {u:g} outside [0, {U_LIMIT_V:g}] V"
                    )
                if ts and t <= ts[-1]:
                    raise SignalError(f"{path}:{lineno}: t_s must increase ({t} after {ts[-1]})")
                ts.append(t)
                us.append(u)
    except OSError as e:
        raise SignalError(f"{path}: cannot read: {e.strerror}") from None
    if len(ts) < 1:
        raise SignalError(f"{path}: no samples")
    t_src, u_src = np.array(ts), np.array(us)
    duration = t_src[-1] - t_src[0] + period_s
    t = t_src[0] + time_axis(duration, period_s)
    idx = np.searchsorted(t_src, t + 1e-12, side="right") - 1
    return t - t_src[0], u_src[np.clip(idx, 0, len(u_src) - 1)]
