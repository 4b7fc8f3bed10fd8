"""Multi-channel DAQ: every channel of one device (or device group) read and written at once.

A host process (:mod:`actuator_agent.runtime.host`) runs several sets on one device. NI's rules
(DESIGN.md section 5) allow one AI task per multiplexed device and one watchdog per device, so
the device is driven as a whole: one :meth:`MultiDaq.read_all` per cycle, every set's control
step, one :meth:`MultiDaq.write_all`. Each set keeps the single-set :class:`DaqBackend` API
through a :class:`ChannelView`, so the per-set loop (:class:`ControlLoop`) runs unchanged:

- ``view.read()`` returns the reading this cycle's ``read_all`` produced for that channel;
- ``view.write(v)`` clamps and stores ``v`` in the device's output buffer; inside a cycle the
  buffer goes out with the cycle's single ``write_all``; outside a cycle (a command handled
  between cycles, close) it is written at once, so ``safe()`` is still "0 V now".

Backends: :class:`SimMultiDaq` (in-process plants), ``ZenohSimMultiDaq``
(:mod:`actuator_agent.daq.zenoh_sim_multi`: one message per device per tick to ``sma-sim
fleet``) and ``NidaqmxMultiDaq`` (:mod:`actuator_agent.daq.nidaqmx_multi`).
"""

from __future__ import annotations

import math
from abc import ABC, abstractmethod
from typing import Any

import numpy as np

from actuator_agent.daq.base import (
    FAULT_NOT_OPEN,
    FAULT_READ_ERROR,
    DaqBackend,
    DaqConfig,
    DaqError,
    DaqReading,
    clamp_voltage,
)


def device_of(physical_channel: str | None) -> str:
    """``Dev1/ao0`` -> ``Dev1``; ``cDAQ1Mod2/ai0`` -> ``cDAQ1Mod2`` (the NI device name)."""
    if not physical_channel or "/" not in physical_channel:
        raise DaqError(f"cannot tell the device from channel {physical_channel!r}", fatal=True)
    dev = physical_channel.split("/", 1)[0].strip()
    if not dev:
        raise DaqError(f"cannot tell the device from channel {physical_channel!r}", fatal=True)
    return dev


def chassis_of(device: str) -> str:
    """A CompactDAQ module ``cDAQ1Mod3`` belongs to chassis ``cDAQ1``; other devices are their
    own group (a host owns a whole chassis: its AI timing engines are shared)."""
    low = device.lower()
    if low.startswith("cdaq") and "mod" in low:
        return device[: low.index("mod")]
    return device


class MultiDaq(ABC):
    """The channels of several sets on one device group. Not thread safe: the host cycle
    owns it."""

    name: str = ""

    def __init__(self, configs: list[DaqConfig], clock: Any = None) -> None:
        if not configs:
            raise DaqError("a multi-channel DAQ needs at least one channel", fatal=True)
        for c in configs:
            c.validate()
        ids = [c.set_id for c in configs]
        if len(set(ids)) != len(ids):
            raise DaqError(f"set ids repeat in one device group: {ids}", fatal=True)
        self.configs = list(configs)
        self.set_ids = ids
        self.n = len(configs)
        self.clock = clock
        self.u_max_v = np.array([c.u_max_v for c in configs], dtype=np.float64)
        self._u_max_f = [float(c.u_max_v) for c in configs]  # per-set clamp, no numpy scalar
        self.out_v = np.zeros(self.n)  # the buffer the next write_all sends
        self.last_v = np.zeros(self.n)  # what the last successful write sent
        self._finite = np.zeros(self.n, dtype=bool)  # write_all's scratch mask
        self.is_open = False
        self.in_cycle = False
        self.write_count = 0
        self.read_count = 0

    @abstractmethod
    def open(self) -> None:
        """Acquire every channel and put 0 V on every output; raises DaqError with context."""

    @abstractmethod
    def _read_all_raw(self) -> list[DaqReading]:
        """One reading per channel (in ``configs`` order); may raise."""

    @abstractmethod
    def _write_all_raw(self, volts: np.ndarray) -> None:
        """Send already clamped voltages, one per channel; may raise DaqError."""

    @abstractmethod
    def _close_raw(self) -> None:
        """Release the channels (after 0 V was written)."""

    def _now_ns(self) -> int:
        import time

        return self.clock.now_ns() if self.clock is not None else time.monotonic_ns()

    def read_all(self) -> list[DaqReading]:
        """One reading per channel; never raises (a failed device read marks every channel)."""
        if not self.is_open:
            t = self._now_ns()
            return [DaqReading(t, math.nan, math.nan, False, (FAULT_NOT_OPEN,))] * self.n
        try:
            out = self._read_all_raw()
        except Exception:
            t = self._now_ns()
            return [DaqReading(t, math.nan, math.nan, False, (FAULT_READ_ERROR,))] * self.n
        self.read_count += 1
        return out

    def set_output(self, index: int, voltage_v: float) -> float:
        """Clamp one channel's command into the output buffer; returns the clamped value."""
        v = clamp_voltage(voltage_v, self._u_max_f[index])
        self.out_v[index] = v
        return v

    def write_all(self) -> None:
        """Send the output buffer (every channel at once); raises DaqError on failure, after
        which the buffer is 0 V everywhere."""
        volts = self.out_v
        # defence in depth: the buffer holds clamped values, clamp again as one vector
        # (in place: non-finite -> 0 V, then into [0, u_max])
        fin = self._finite
        np.isfinite(volts, out=fin)
        if not fin.all():
            np.copyto(volts, 0.0, where=~fin)
        np.minimum(volts, self.u_max_v, out=volts)
        np.maximum(volts, 0.0, out=volts)
        try:
            self._write_all_raw(volts)
        except Exception as e:
            self.out_v[:] = 0.0
            if isinstance(e, DaqError):
                raise
            raise DaqError(f"{self.name}: writing {self.n} channels failed: {e}") from e
        self.last_v[:] = volts
        self.write_count += 1

    def safe_all(self) -> None:
        """0 V on every channel now; never raises."""
        self.out_v[:] = 0.0
        try:
            self._write_all_raw(self.out_v)
            self.last_v[:] = 0.0
        except Exception:
            pass

    def close(self) -> None:
        """0 V first, then release; idempotent."""
        if not self.is_open:
            return
        self.safe_all()
        try:
            self._close_raw()
        finally:
            self.is_open = False

    def views(self) -> list[ChannelView]:
        """One single-set backend per channel, in ``configs`` order."""
        return [ChannelView(self, i) for i in range(self.n)]


class ChannelView(DaqBackend):
    """One set's channel of a :class:`MultiDaq` behind the single-set API (module doc)."""

    def __init__(self, device: MultiDaq, index: int) -> None:
        super().__init__(device.configs[index])
        self.device = device
        self.index = index
        self.name = f"{device.name}[{index}]"
        self._reading: DaqReading | None = None

    def open(self) -> None:
        if not self.device.is_open:
            raise DaqError(f"set {self.config.set_id}: the device group is not open", fatal=True)
        self._reading = None
        self.is_open = True
        self._write_raw(0.0)

    def offer(self, reading: DaqReading) -> None:
        """This cycle's reading (called by the host before the set's tick)."""
        self._reading = reading

    def read(self) -> DaqReading:
        r = self._reading
        if not self.is_open or r is None:
            t = self.device._now_ns()
            return DaqReading(t, math.nan, math.nan, False, (FAULT_NOT_OPEN,))
        return r

    def write(self, voltage_v: float) -> float:
        """As :meth:`DaqBackend.write` (clamp, write, remember), with the device's one clamp."""
        dev = self.device
        v = dev.set_output(self.index, voltage_v)
        if not dev.in_cycle and dev.is_open:
            dev.write_all()  # outside a cycle: now (0 V on safe/close is immediate)
        self.last_voltage_v = v
        return v

    def _write_raw(self, voltage_v: float) -> None:
        self.device.set_output(self.index, voltage_v)
        if not self.device.in_cycle and self.device.is_open:
            self.device.write_all()  # outside a cycle: now (0 V on safe/close is immediate)

    def _close_raw(self) -> None:
        self._reading = None

    def __getattr__(self, item: str) -> Any:
        # sim extras (true_tension_n, inject, ...) of the underlying channel, for tests
        if item.startswith("_") or item in ("device", "index"):
            raise AttributeError(item)
        sub = getattr(self.device, "channel", None)
        if sub is None:
            raise AttributeError(item)
        return getattr(sub(self.index), item)


class SimMultiDaq(MultiDaq):
    """In-process simulated plants, one per channel, read and written as one batch."""

    name = "sim"

    def __init__(self, configs: list[DaqConfig], clock: Any = None) -> None:
        super().__init__(configs, clock)
        from actuator_agent.clock import WallClock
        from actuator_agent.daq.sim import SimDaq

        self.clock = clock or WallClock()
        self._chans = [SimDaq(c, clock=self.clock) for c in configs]

    def channel(self, index: int) -> Any:
        """The simulated channel behind one set (plant, fault injection; tests)."""
        return self._chans[index]

    def inject(self, index: int, fault: str | None) -> None:
        self._chans[index].inject(fault)

    def open(self) -> None:
        for c in self._chans:
            c.open()
        self.is_open = True
        self.safe_all()

    def _read_all_raw(self) -> list[DaqReading]:
        # one sample time for every channel, as one multi-channel scan of a device
        now = self.clock.now_ns()
        return [c.read_at(now) for c in self._chans]

    def _write_all_raw(self, volts: np.ndarray) -> None:
        now = self.clock.now_ns()  # one update time for every channel (one AO write)
        for c, v in zip(self._chans, volts.tolist(), strict=True):
            c.write_at(now, v)
            c.last_voltage_v = v

    def _close_raw(self) -> None:
        for c in self._chans:
            c.is_open = False


def make_multi_backend(
    configs: list[DaqConfig], *, clock: Any = None, session: Any = None, device: str = ""
) -> MultiDaq:
    """The multi-channel backend for a device group (all channels share one backend kind)."""
    kinds = {c.backend for c in configs}
    if len(kinds) != 1:
        raise DaqError(f"one host drives one DAQ backend, got {sorted(kinds)}", fatal=True)
    kind = kinds.pop()
    if kind == "sim":
        return SimMultiDaq(configs, clock=clock)
    if kind == "zenoh-sim":
        if session is None:
            raise ValueError("the zenoh-sim DAQ backend needs a zenoh session")
        from actuator_agent.daq.zenoh_sim_multi import ZenohSimMultiDaq

        return ZenohSimMultiDaq(configs, session=session, clock=clock, device=device)
    from actuator_agent.daq.nidaqmx_multi import NidaqmxMultiDaq

    return NidaqmxMultiDaq(configs, clock=clock)
