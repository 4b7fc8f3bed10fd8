"""In-process simulated set: the physics plant (:class:`sim.plant.SmaPlant`) behind the DAQ API.

On each ``read`` the plant is advanced, holding the last written voltage, to the injected
clock's time (whole plant steps; the remainder carries over), then the noisy, quantised gauge
voltage is converted with the plant's own calibration (or the config's). The plant's own
faults (``over_temperature``: wire damage) come through as ``sim_over_temperature``.

Fault injection for tests (:meth:`SimDaq.inject`): ``read_error`` (the read fails),
``stuck`` (the gauge repeats its last value), ``out_of_range`` (the amplifier rails), ``None``
to clear.
"""

from __future__ import annotations

import math
from typing import Any

from actuator_agent.clock import Clock, WallClock
from actuator_agent.daq.base import (
    FAULT_NOT_OPEN,
    FAULT_READ_ERROR,
    DaqBackend,
    DaqConfig,
    DaqReading,
    SensorCheck,
)

INJECTABLE = ("read_error", "stuck", "out_of_range")


def plant_faults_to_reading(faults: Any) -> tuple[str, ...]:
    """Plant fault names as reading faults (prefixed, so the loop knows they are physical)."""
    if not faults:
        return ()
    return tuple(sorted(f"sim_{f}" for f in faults))


class SimDaq(DaqBackend):
    """One simulated SMA set in this process (see module doc)."""

    name = "sim"

    def __init__(self, config: DaqConfig, clock: Clock | None = None, plant: Any = None) -> None:
        super().__init__(config)
        self.clock = clock or WallClock()
        self.plant = plant
        self.injected: str | None = None
        self.check: SensorCheck | None = None
        self._t_ns: int | None = None
        self._carry_ns = 0
        self._stuck_raw: float | None = None
        self._voltage_v = 0.0

    def open(self) -> None:
        if self.plant is None:
            from sim.plant import SmaPlant
            from sim.plant_params import PlantParams

            cfg = self.config
            params = PlantParams.from_toml(cfg.plant_file) if cfg.plant_file else PlantParams()
            self.plant = SmaPlant(params, seed=cfg.seed)
        p = self.plant.params
        off = (
            self.config.calib_offset_v
            if self.config.calib_offset_v is not None
            else p.calib_offset_v
        )
        k = self.config.calib_n_per_v if self.config.calib_n_per_v is not None else p.calib_n_per_v
        self.check = SensorCheck(self.config, off, k)
        self._step_ns = round(p.dt_s * 1e9)
        self._t_ns = self.clock.now_ns()
        self._voltage_v = 0.0
        self.is_open = True

    def inject(self, fault: str | None) -> None:
        """Make the next reads fail in a given way (tests); None clears it."""
        if fault is not None and fault not in INJECTABLE:
            raise ValueError(f"unknown injected fault {fault!r}: one of {', '.join(INJECTABLE)}")
        self.injected = fault
        self._stuck_raw = None

    def _advance(self, now_ns: int) -> None:
        if self._t_ns is None:
            self._t_ns = now_ns
        dt = now_ns - self._t_ns + self._carry_ns
        self._t_ns = now_ns
        if dt <= 0:
            self._carry_ns = max(dt, 0)
            return
        steps, self._carry_ns = divmod(dt, self._step_ns)
        if steps:
            self.plant.advance(self._voltage_v, steps * self._step_ns / 1e9)

    def read(self) -> DaqReading:
        return self.read_at(self.clock.now_ns())

    def read_at(self, now: int) -> DaqReading:
        """The reading at ``now`` (a multi-channel device reads all its channels at one
        time: :class:`~actuator_agent.daq.multi.SimMultiDaq`)."""
        if not self.is_open or self.check is None:
            return DaqReading(now, math.nan, math.nan, False, (FAULT_NOT_OPEN,))
        self._advance(now)
        extra = plant_faults_to_reading(self.plant.faults)
        if self.injected == "read_error":
            return DaqReading(now, math.nan, math.nan, False, (*extra, FAULT_READ_ERROR))
        raw = float(self.plant.gauge_v())
        if self.injected == "stuck":
            if self._stuck_raw is None:
                self._stuck_raw = raw
            raw = self._stuck_raw
        elif self.injected == "out_of_range":
            raw = self.config.raw_max_v + 0.1
        return self.check.reading(now, raw, extra)

    def _write_raw(self, voltage_v: float) -> None:
        self.write_at(self.clock.now_ns(), voltage_v)

    def write_at(self, now: int, voltage_v: float) -> None:
        """``voltage_v`` from ``now`` on (the plant is brought up to now with the old one)."""
        if self.is_open:
            self._advance(now)
        self._voltage_v = voltage_v

    def _close_raw(self) -> None:
        pass

    @property
    def true_tension_n(self) -> float:
        return float(self.plant.tension_n)

    @property
    def temperature_c(self) -> float:
        return float(self.plant.temperature_c)
