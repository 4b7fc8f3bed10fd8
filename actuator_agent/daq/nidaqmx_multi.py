"""NI-DAQmx for a host: one AI task and one AO task per device, one watchdog per device.

NI's rules (DESIGN.md section 5): a multiplexed board runs one AI task (a second started AI
task fails with -50103 "The specified resource is reserved"), a device has one watchdog
timer, and the guidance is one multi-channel task per subsystem, started once outside the
loop. So for the device group of a host:

- per device with AI channels: one task holding every set's AI channel (``add_ai_voltage_chan``
  per channel, in set order), read with ``AnalogMultiChannelReader.read_one_sample`` into a
  preallocated float64 buffer;
- per device with AO channels: one task holding every set's AO channel (``min_val=0``,
  ``max_val=u_max_v`` so the driver refuses more than the ceiling), written with
  ``AnalogMultiChannelWriter.write_one_sample`` from a preallocated buffer;
- per AO device: one ``WatchdogTask`` with a 0 V expiration state for every AO channel of
  the device, reset after every write; a killed or hung host leaves every wire unpowered
  after ``watchdog_timeout_s``. A device without a watchdog timer is reported, not fatal;
- ``hardware_timed``: both tasks hardware-timed single point at ``rate_hz`` where the device
  supports it. nidaqmx-python does not expose WaitForNextSampleClock, so lateness is detected
  from timestamps: a read more than 1.5 periods after the previous one counts in
  ``late_reads``.

``nidaqmx`` is imported only in :meth:`NidaqmxMultiDaq.open` (via :func:`_load_nidaqmx`,
which the tests replace with a fake driver that enforces the same reservation rules).
"""

from __future__ import annotations

import time
from types import SimpleNamespace
from typing import Any

import numpy as np

from actuator_agent.daq import nidaqmx_backend
from actuator_agent.daq.base import DaqConfig, DaqError, DaqReading, SensorCheck
from actuator_agent.daq.multi import MultiDaq, device_of
from actuator_agent.daq.nidaqmx_backend import explain_nidaqmx_error


def _load_nidaqmx() -> SimpleNamespace:
    """The one-set backend's nidaqmx pieces plus the multi-channel stream reader and writer
    (tests replace this function)."""
    from nidaqmx.stream_readers import AnalogMultiChannelReader
    from nidaqmx.stream_writers import AnalogMultiChannelWriter

    nd = nidaqmx_backend._load_nidaqmx()
    nd.AnalogMultiChannelReader = AnalogMultiChannelReader
    nd.AnalogMultiChannelWriter = AnalogMultiChannelWriter
    return nd


class _AiGroup:
    """One AI task of one device: its channels' indices into the host's set list."""

    def __init__(self, device: str, idx: list[int]) -> None:
        self.device = device
        self.idx = np.asarray(idx, dtype=np.intp)
        self.buf = np.zeros(len(idx), dtype=np.float64)
        self.task: Any = None
        self.reader: Any = None


class _AoGroup:
    """One AO task (and its watchdog) of one device."""

    def __init__(self, device: str, idx: list[int]) -> None:
        self.device = device
        self.idx = np.asarray(idx, dtype=np.intp)
        self.buf = np.zeros(len(idx), dtype=np.float64)
        self.task: Any = None
        self.writer: Any = None
        self.watchdog: Any = None


class NidaqmxMultiDaq(MultiDaq):
    """Every channel of a host's device group through NI-DAQmx (module doc)."""

    name = "nidaqmx"

    def __init__(self, configs: list[DaqConfig], clock: Any = None) -> None:
        super().__init__(configs, clock)
        for c in configs:
            if c.calib_offset_v is None or c.calib_n_per_v is None:
                raise DaqError(
                    f"nidaqmx set {c.set_id}: calib_offset_v and calib_n_per_v must be given "
                    "(strain-gauge amplifier calibration, from the fleet file)",
                    fatal=True,
                )
        self.checks = [SensorCheck(c, c.calib_offset_v, c.calib_n_per_v) for c in configs]
        ai: dict[str, list[int]] = {}
        ao: dict[str, list[int]] = {}
        seen: dict[str, int] = {}
        for i, c in enumerate(configs):
            for ch in (c.ai_channel, c.ao_channel):
                if ch in seen:
                    raise DaqError(
                        f"channel {ch} is used by sets {configs[seen[ch]].set_id} and {c.set_id}",
                        fatal=True,
                    )
                seen[ch] = i
            ai.setdefault(device_of(c.ai_channel), []).append(i)
            ao.setdefault(device_of(c.ao_channel), []).append(i)
        self.ai_groups = [_AiGroup(d, idx) for d, idx in sorted(ai.items())]
        self.ao_groups = [_AoGroup(d, idx) for d, idx in sorted(ao.items())]
        self.nd: SimpleNamespace | None = None
        self.watchdog_notes: list[str] = []
        self.late_reads = 0
        self._last_read_ns: int | None = None
        cfg0 = configs[0]
        self.hardware_timed = cfg0.hardware_timed
        self.period_ns = round(1e9 / cfg0.rate_hz)
        self._raw = np.zeros(self.n, dtype=np.float64)

    def _now_ns(self) -> int:
        return self.clock.now_ns() if self.clock is not None else time.time_ns()

    def _where(self) -> str:
        return ", ".join(
            f"set {c.set_id} (ao {c.ao_channel}, ai {c.ai_channel})" for c in self.configs
        )

    def _explain(self, e: Exception, what: str) -> DaqError:
        return explain_nidaqmx_error(
            self.nd, e, what, self._where(), "use daq = sim / zenoh-sim", ""
        )

    # ------------------------------------------------------------------ open / close

    def open(self) -> None:
        try:
            self.nd = _load_nidaqmx()
        except ImportError as e:
            raise DaqError(f"the nidaqmx Python package is not importable: {e}", fatal=True) from e
        nd = self.nd
        c = nd.constants
        cfgs = self.configs
        what = "creating the tasks"
        try:
            for g in self.ao_groups:
                what = f"opening the AO task of {g.device}"
                g.task = nd.Task(f"sma-{g.device}-ao")
                for i in g.idx.tolist():
                    g.task.ao_channels.add_ao_voltage_chan(
                        cfgs[i].ao_channel, min_val=0.0, max_val=float(cfgs[i].u_max_v)
                    )
            for g in self.ai_groups:
                what = f"opening the AI task of {g.device}"
                g.task = nd.Task(f"sma-{g.device}-ai")
                for i in g.idx.tolist():
                    g.task.ai_channels.add_ai_voltage_chan(
                        cfgs[i].ai_channel,
                        terminal_config=getattr(c.TerminalConfiguration, cfgs[i].ai_terminal),
                        min_val=float(cfgs[i].raw_min_v),
                        max_val=float(cfgs[i].raw_max_v),
                    )
            if self.hardware_timed:
                for g in [*self.ai_groups, *self.ao_groups]:
                    what = f"configuring hardware-timed single point on {g.device}"
                    g.task.timing.cfg_samp_clk_timing(
                        float(cfgs[0].rate_hz),
                        sample_mode=c.AcquisitionType.HW_TIMED_SINGLE_POINT,
                    )
            for g in self.ao_groups:
                what = f"starting the AO task of {g.device}"
                g.task.start()
                g.writer = nd.AnalogMultiChannelWriter(g.task.out_stream, auto_start=False)
                g.buf[:] = 0.0
                g.writer.write_one_sample(g.buf, timeout=1.0)
            for g in self.ai_groups:
                what = f"starting the AI task of {g.device}"
                g.task.start()
                g.reader = nd.AnalogMultiChannelReader(g.task.in_stream)
        except Exception as e:
            err = self._explain(e, what)
            self._release()
            raise err from e
        self.is_open = True
        for g in self.ao_groups:
            if cfgs[0].watchdog_timeout_s > 0:
                self._start_watchdog(g)

    def _start_watchdog(self, g: _AoGroup) -> None:
        nd = self.nd
        cfgs = self.configs
        timeout = float(min(cfgs[i].watchdog_timeout_s for i in g.idx.tolist()))
        try:
            wd = nd.WatchdogTask(g.device, task_name=f"sma-{g.device}-wdt", timeout=timeout)
            wd.cfg_watchdog_ao_expir_states(
                [
                    nd.AOExpirationState(
                        physical_channel=cfgs[i].ao_channel,
                        expiration_state=0.0,
                        output_type=nd.constants.WatchdogAOExpirState.VOLTAGE,
                    )
                    for i in g.idx.tolist()
                ]
            )
            wd.start()
            g.watchdog = wd
            self.watchdog_notes.append(
                f"{g.device}: hardware watchdog armed, 0 V after {timeout} s"
            )
        except Exception as e:
            # not every device has a watchdog timer: run without it, but say so
            if "wd" in locals():
                try:
                    wd.close()
                except Exception:
                    pass
            g.watchdog = None
            self.watchdog_notes.append(f"{g.device}: no hardware watchdog: {e}".splitlines()[0])

    def _close_raw(self) -> None:
        self._release()

    def _release(self) -> None:
        for g in self.ao_groups:
            if g.watchdog is not None:
                try:
                    g.watchdog.stop()
                    g.watchdog.close()
                except Exception:
                    pass
                g.watchdog = None
        for g in [*self.ai_groups, *self.ao_groups]:
            if g.task is not None:
                try:
                    g.task.close()
                except Exception:
                    pass
                g.task = None

    # ------------------------------------------------------------------ I/O

    def _read_all_raw(self) -> list[DaqReading]:
        t = self._now_ns()
        if self._last_read_ns is not None and t - self._last_read_ns > 1.5 * self.period_ns:
            self.late_reads += 1
        self._last_read_ns = t
        out: list[DaqReading | None] = [None] * self.n
        raw = self._raw
        for g in self.ai_groups:
            try:
                g.reader.read_one_sample(g.buf, timeout=1.0)
            except Exception:
                from actuator_agent.daq.base import FAULT_READ_ERROR

                for i in g.idx.tolist():
                    out[i] = DaqReading(t, float("nan"), float("nan"), False, (FAULT_READ_ERROR,))
                continue
            raw[g.idx] = g.buf
            for i in g.idx.tolist():
                out[i] = self.checks[i].reading(t, float(raw[i]))
        return out  # type: ignore[return-value]

    def _write_all_raw(self, volts: np.ndarray) -> None:
        for g in self.ao_groups:
            if g.writer is None:
                continue
            np.take(volts, g.idx, out=g.buf)
            try:
                g.writer.write_one_sample(g.buf, timeout=1.0)
            except Exception as e:
                raise self._explain(e, f"writing {g.buf.tolist()} V to {g.device}") from e
            if g.watchdog is not None:
                try:
                    g.watchdog.reset_timer()
                except Exception:
                    pass
