"""The DAQ interface of one SMA set: one analog output (converter command) and one analog input.

Every backend (in-process simulation, simulation served over zenoh, NI-DAQmx hardware) has the
same five calls. ``write`` clamps to ``[0, u_max_v]`` itself (defence in depth behind the
output stage), ``safe`` and ``close`` put 0 V on the output first. ``read`` never raises: a
failed or implausible read returns ``ok=False`` with fault names, and the loop goes safe.
"""

from __future__ import annotations

import math
from abc import ABC, abstractmethod
from dataclasses import dataclass, field
from typing import Any

from contract.errors import SmaError

#: The backend names a config may give; :mod:`actuator_agent.daq.registry` maps each to its class.
BACKENDS = ("sim", "zenoh-sim", "nidaqmx")

# fault names a reading can carry (the loop treats any of them as "do not trust the tension")
FAULT_READ_ERROR = "daq_read_error"
FAULT_STALE = "daq_stale"
FAULT_STUCK = "sensor_stuck"
FAULT_RANGE = "sensor_out_of_range"
FAULT_NOT_OPEN = "daq_not_open"


class DaqError(SmaError, RuntimeError):
    """A DAQ failure with context (backend, channel). ``fatal`` means retrying cannot help."""

    def __init__(self, message: str, *, fatal: bool = False) -> None:
        super().__init__(message)
        self.fatal = fatal


@dataclass
class DaqConfig:
    """How one set's channels are reached and how the gauge voltage becomes newtons."""

    backend: str = "sim"  # sim | zenoh-sim | nidaqmx
    fleet: str = "demo"
    set_id: int = 0
    u_max_v: float = 7.0  # hard output ceiling of the converter command
    # strain-gauge amplifier calibration: tension_n = (raw_v - calib_offset_v) * calib_n_per_v;
    # None = take it from the simulated plant's parameters (sim backends only)
    calib_offset_v: float | None = None
    calib_n_per_v: float | None = None
    # plausibility of the sensor: outside these the reading is a fault, not a tension
    # (the ADC clips at +-10 V, so the default band stops short of the rails)
    raw_min_v: float = -9.9
    raw_max_v: float = 9.9
    tension_min_n: float = -5.0
    tension_max_n: float = 30.0
    # identical raw values this many reads in a row = stuck sensor (0 disables)
    stuck_samples: int = 200
    # nidaqmx
    ao_channel: str = "Dev1/ao0"
    ai_channel: str = "Dev1/ai0"
    ai_terminal: str = "DEFAULT"  # DEFAULT | RSE | NRSE | DIFF | PSEUDO_DIFF
    hardware_timed: bool = False  # hardware-timed single point at rate_hz
    rate_hz: float = 100.0
    watchdog_timeout_s: float = 0.5  # hardware watchdog expiry (0 V); <= 0 disables
    # sim / zenoh-sim
    plant_file: str | None = None
    seed: int = 0
    # zenoh-sim: AI older than this is not a reading (the plant lags seconds, so 0.25 s of
    # age is harmless, while a fleet process stalled by a loaded host is caught)
    stale_after_s: float = 0.25
    extra: dict[str, Any] = field(default_factory=dict)

    def validate(self) -> None:
        if self.backend not in BACKENDS:
            raise ValueError(f"daq backend {self.backend!r} unknown: one of {', '.join(BACKENDS)}")
        if not (math.isfinite(self.u_max_v) and 0.0 < self.u_max_v <= 10.0):
            raise ValueError(f"u_max_v = {self.u_max_v!r} must be in (0, 10] V")
        for name in ("calib_offset_v", "calib_n_per_v"):
            v = getattr(self, name)
            if v is not None and not math.isfinite(v):
                raise ValueError(f"{name} = {v!r} must be finite")
        if self.calib_n_per_v == 0.0:
            raise ValueError("calib_n_per_v must not be 0")
        if not self.raw_min_v < self.raw_max_v or not self.tension_min_n < self.tension_max_n:
            raise ValueError("sensor plausibility range is empty (min must be < max)")
        if self.stuck_samples < 0:
            raise ValueError(f"stuck_samples = {self.stuck_samples} must be >= 0")
        if not (math.isfinite(self.rate_hz) and 0.0 < self.rate_hz <= 10_000.0):
            raise ValueError(f"rate_hz = {self.rate_hz!r} must be in (0, 10000]")
        if not self.stale_after_s > 0.0:
            raise ValueError(f"stale_after_s = {self.stale_after_s!r} must be > 0")


@dataclass(frozen=True, slots=True)
class DaqReading:
    """One input sample: ``tension_n`` is NaN whenever ``ok`` is False."""

    t_ns: int
    tension_n: float
    raw_v: float
    ok: bool
    faults: tuple[str, ...] = ()


def clamp_voltage(voltage_v: float, u_max_v: float) -> float:
    """The backend's own clamp: NaN/inf/negative -> 0 V, above the ceiling -> the ceiling."""
    try:
        v = float(voltage_v)
    except (TypeError, ValueError):
        return 0.0
    if not math.isfinite(v) or v <= 0.0:
        return 0.0
    return min(v, u_max_v)


class SensorCheck:
    """Turns a raw gauge voltage into a checked reading: range, finiteness, stuck detection."""

    def __init__(self, config: DaqConfig, calib_offset_v: float, calib_n_per_v: float) -> None:
        self.cfg = config
        self.offset_v = float(calib_offset_v)
        self.n_per_v = float(calib_n_per_v)
        self._last_raw: float | None = None
        self._same = 0

    def reading(self, t_ns: int, raw_v: float, extra_faults: tuple[str, ...] = ()) -> DaqReading:
        if type(raw_v) is not float:
            try:
                raw_v = float(raw_v)
            except (TypeError, ValueError):
                raw_v = math.nan
        if raw_v - raw_v != 0.0:  # NaN or infinite
            return DaqReading(t_ns, math.nan, math.nan, False, (*extra_faults, FAULT_RANGE))
        cfg = self.cfg
        tension = math.nan
        out_of_range = False
        if raw_v < cfg.raw_min_v or raw_v > cfg.raw_max_v:
            out_of_range = True
        else:
            tension = (raw_v - self.offset_v) * self.n_per_v
            if not (cfg.tension_min_n <= tension <= cfg.tension_max_n):
                out_of_range = True
        stuck = False
        if cfg.stuck_samples:
            if raw_v == self._last_raw:
                self._same += 1
            else:
                self._same = 0
            self._last_raw = raw_v
            stuck = self._same >= cfg.stuck_samples
        if not (extra_faults or out_of_range or stuck):  # the every-tick case: no list
            return DaqReading(t_ns, tension, raw_v, True, ())
        faults = list(extra_faults)
        if out_of_range:
            faults.append(FAULT_RANGE)
        if stuck:
            faults.append(FAULT_STUCK)
        return DaqReading(t_ns, math.nan, raw_v, False, tuple(faults))

    def reset(self) -> None:
        self._last_raw = None
        self._same = 0


class DaqBackend(ABC):
    """One set's AO/AI channel pair. Not thread safe: the control loop owns it."""

    name: str = ""

    def __init__(self, config: DaqConfig) -> None:
        config.validate()
        self.config = config
        self.last_voltage_v = 0.0
        self.is_open = False

    @abstractmethod
    def open(self) -> None:
        """Acquire the channels and put 0 V on the output; raises DaqError with context."""

    @abstractmethod
    def read(self) -> DaqReading:
        """The latest input sample; never raises (faults go into the reading)."""

    @abstractmethod
    def _write_raw(self, voltage_v: float) -> None:
        """Put an already clamped voltage on the output; may raise DaqError."""

    @abstractmethod
    def _close_raw(self) -> None:
        """Release the channels (after 0 V was written)."""

    def write(self, voltage_v: float) -> float:
        """Command the converter; returns the voltage actually written (clamped)."""
        v = clamp_voltage(voltage_v, self.config.u_max_v)
        self._write_raw(v)
        self.last_voltage_v = v
        return v

    def safe(self) -> None:
        """0 V now. Never raises: a failure here is logged by the caller through the reading."""
        try:
            self._write_raw(0.0)
            self.last_voltage_v = 0.0
        except Exception:  # the safe path must not throw
            pass

    def close(self) -> None:
        """0 V first, then release; idempotent."""
        if not self.is_open:
            return
        self.safe()
        try:
            self._close_raw()
        finally:
            self.is_open = False

    def __enter__(self) -> DaqBackend:
        self.open()
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
