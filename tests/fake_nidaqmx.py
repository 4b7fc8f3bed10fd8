"""A fake NI-DAQmx driver that enforces the driver's reservation rules (no NI hardware here).

Rules enforced (NI-DAQmx task state model, DESIGN.md section 5):
- a multiplexed multifunction device runs one AI task at a time: starting a second task with
  AI channels on a device whose AI another started task holds raises the driver's
  ``DaqError`` -50103 "The specified resource is reserved";
- a hardware-timed AO task reserves the device's AO timing engine likewise;
- a device has one watchdog timer: a second started ``WatchdogTask`` on it raises -50103;
- the stream reader / writer check the preallocated array (1-D float64, one value per channel
  of the task), as the real ``_verify_array`` does;
- every call is checked against the installed nidaqmx's real signature.

Closing a task releases what it reserved. :meth:`FakeDriver.expire` applies a watchdog's
configured expiration states, as the hardware does when the timer runs out.
"""

from __future__ import annotations

import inspect
from types import SimpleNamespace

import nidaqmx
import nidaqmx.constants as C
import nidaqmx.errors
import nidaqmx.system.watchdog as W
import numpy as np
from nidaqmx.stream_readers import AnalogMultiChannelReader
from nidaqmx.stream_writers import AnalogMultiChannelWriter
from nidaqmx.task._timing import Timing
from nidaqmx.task.collections import AIChannelCollection, AOChannelCollection

RESERVED = -50103
RESERVED_MSG = (
    "The specified resource is reserved. The operation could not be completed as specified."
)


def _dev(ch: str) -> str:
    return ch.split("/", 1)[0]


class FakeDriver:
    """Process-wide driver state: reservations, AI inputs and AO outputs per physical channel."""

    def __init__(self) -> None:
        self.ai_owner: dict[str, FakeTask] = {}
        self.ao_timing_owner: dict[str, FakeTask] = {}
        self.watchdog_owner: dict[str, FakeWatchdog] = {}
        self.ai_values: dict[str, float] = {}
        self.ao_values: dict[str, float] = {}
        self.tasks: list[FakeTask] = []
        self.watchdogs: list[FakeWatchdog] = []
        self.fail_read: set[str] = set()  # devices whose AI read fails
        self.writes = 0
        self.reads = 0

    def namespace(self) -> SimpleNamespace:
        drv = self

        class Task(FakeTask):
            def __init__(self, new_task_name="", **kw):
                super().__init__(drv, new_task_name, **kw)

        class Watchdog(FakeWatchdog):
            def __init__(self, device_name, task_name="", timeout=10, **kw):
                super().__init__(drv, device_name, task_name, timeout, **kw)

        return SimpleNamespace(
            Task=Task,
            constants=C,
            errors=nidaqmx.errors,
            WatchdogTask=Watchdog,
            AOExpirationState=W.AOExpirationState,
            AnalogMultiChannelReader=FakeReader,
            AnalogMultiChannelWriter=FakeWriter,
        )

    def expire(self, device: str) -> None:
        """The watchdog timer of ``device`` ran out: apply its expiration states."""
        wd = self.watchdog_owner.get(device)
        if wd is None:
            return
        for st in wd.states:
            self.ao_values[st.physical_channel] = float(st.expiration_state)


def _reserved(task_name: str) -> nidaqmx.errors.DaqError:
    return nidaqmx.errors.DaqError(RESERVED_MSG, RESERVED, task_name=task_name)


class _Chans:
    def __init__(self, task: FakeTask, kind: str, real) -> None:
        self.task, self.kind, self.real = task, kind, real

    def __call__(self, physical_channel, *args, **kwargs):
        inspect.signature(self.real).bind(None, physical_channel, *args, **kwargs)
        if self.task.started:
            raise nidaqmx.errors.DaqError("cannot add channels to a running task", -200479)
        self.task.channels.append((self.kind, physical_channel, kwargs))


class FakeTask:
    def __init__(self, drv: FakeDriver, new_task_name: str = "", **kw) -> None:
        inspect.signature(nidaqmx.Task.__init__).bind(None, new_task_name, **kw)
        self.drv = drv
        self.name = new_task_name
        self.channels: list[tuple[str, str, dict]] = []
        self.started = False
        self.closed = False
        self.hw_timed = False
        self.log: list = []
        self.ao_channels = SimpleNamespace(
            add_ao_voltage_chan=_Chans(self, "ao", AOChannelCollection.add_ao_voltage_chan)
        )
        self.ai_channels = SimpleNamespace(
            add_ai_voltage_chan=_Chans(self, "ai", AIChannelCollection.add_ai_voltage_chan)
        )
        self.timing = SimpleNamespace(cfg_samp_clk_timing=self._timing)
        self.in_stream = SimpleNamespace(_task=self)
        self.out_stream = SimpleNamespace(_task=self)
        drv.tasks.append(self)

    def _timing(self, *args, **kwargs):
        inspect.signature(Timing.cfg_samp_clk_timing).bind(None, *args, **kwargs)
        self.log.append(("timing", args, kwargs))
        self.hw_timed = kwargs.get("sample_mode") is C.AcquisitionType.HW_TIMED_SINGLE_POINT

    def phys(self, kind: str) -> list[str]:
        return [ch for k, ch, _ in self.channels if k == kind]

    def start(self) -> None:
        d = self.drv
        for dev in dict.fromkeys(_dev(c) for c in self.phys("ai")):
            owner = d.ai_owner.get(dev)
            if owner is not None and owner is not self:
                raise _reserved(self.name)
        if self.hw_timed:
            for dev in dict.fromkeys(_dev(c) for c in self.phys("ao")):
                owner = d.ao_timing_owner.get(dev)
                if owner is not None and owner is not self:
                    raise _reserved(self.name)
        for dev in {_dev(c) for c in self.phys("ai")}:
            d.ai_owner[dev] = self
        if self.hw_timed:
            for dev in {_dev(c) for c in self.phys("ao")}:
                d.ao_timing_owner[dev] = self
        self.started = True
        self.log.append(("start",))

    def stop(self) -> None:
        self._release()
        self.started = False

    def close(self) -> None:
        self._release()
        self.closed = True
        self.log.append(("close",))

    def _release(self) -> None:
        d = self.drv
        for table in (d.ai_owner, d.ao_timing_owner):
            for dev in [k for k, v in table.items() if v is self]:
                del table[dev]

    # single-channel API (the one-set backend)
    def write(self, data, **kw):
        inspect.signature(nidaqmx.Task.write).bind(None, data, **kw)
        (ch,) = self.phys("ao")
        self.drv.ao_values[ch] = float(data)
        self.drv.writes += 1
        self.log.append(("write", (data,), kw))

    def read(self, **kw):
        (ch,) = self.phys("ai")
        if _dev(ch) in self.drv.fail_read:
            raise nidaqmx.errors.DaqReadError("read failed", -200279)
        return self.drv.ai_values.get(ch, 0.0)


def _check_array(task: FakeTask, data, kind: str) -> None:
    n = len(task.phys(kind))
    if not isinstance(data, np.ndarray) or data.dtype != np.float64 or data.shape != (n,):
        raise nidaqmx.errors.DaqError(
            f"The NumPy array is not shaped correctly: need ({n},) float64 for {n} channels",
            -200229,
        )


class FakeReader:
    def __init__(self, task_in_stream) -> None:
        inspect.signature(AnalogMultiChannelReader.__init__).bind(None, task_in_stream)
        self.task: FakeTask = task_in_stream._task

    def read_one_sample(self, data, timeout=10):
        inspect.signature(AnalogMultiChannelReader.read_one_sample).bind(None, data, timeout)
        t = self.task
        if not t.started or t.closed:
            raise nidaqmx.errors.DaqError("task not running", -200473)
        _check_array(t, data, "ai")
        chans = t.phys("ai")
        if any(_dev(c) in t.drv.fail_read for c in chans):
            raise nidaqmx.errors.DaqReadError("read failed", -200279)
        for k, ch in enumerate(chans):
            data[k] = t.drv.ai_values.get(ch, 0.0)
        t.drv.reads += 1


class FakeWriter:
    def __init__(self, task_out_stream, auto_start=False) -> None:
        inspect.signature(AnalogMultiChannelWriter.__init__).bind(None, task_out_stream, auto_start)
        self.task: FakeTask = task_out_stream._task

    def write_one_sample(self, data, timeout=10):
        inspect.signature(AnalogMultiChannelWriter.write_one_sample).bind(None, data, timeout)
        t = self.task
        if not t.started or t.closed:
            raise nidaqmx.errors.DaqError("task not running", -200473)
        _check_array(t, data, "ao")
        for k, ch in enumerate(t.phys("ao")):
            t.drv.ao_values[ch] = float(data[k])
        t.drv.writes += 1


class FakeWatchdog:
    def __init__(self, drv: FakeDriver, device_name, task_name="", timeout=10, **kw) -> None:
        inspect.signature(W.WatchdogTask.__init__).bind(None, device_name, task_name, timeout)
        self.drv = drv
        self.device, self.timeout = device_name, timeout
        self.states: list = []
        self.started = False
        self.resets = 0
        drv.watchdogs.append(self)

    def cfg_watchdog_ao_expir_states(self, expiration_states):
        inspect.signature(W.WatchdogTask.cfg_watchdog_ao_expir_states).bind(None, expiration_states)
        self.states = list(expiration_states)

    def start(self):
        owner = self.drv.watchdog_owner.get(self.device)
        if owner is not None and owner is not self:
            raise _reserved(f"watchdog {self.device}")
        self.drv.watchdog_owner[self.device] = self
        self.started = True

    def reset_timer(self):
        self.resets += 1

    def stop(self):
        self.started = False

    def close(self):
        if self.drv.watchdog_owner.get(self.device) is self:
            del self.drv.watchdog_owner[self.device]
