"""NI-DAQmx backend up to the driver boundary (no NI driver here).

Without a driver the real package raises DaqNotFoundError on the first Task(); the backend
must turn that into a clear message. With a fake Task injected, the channel, timing and
watchdog calls must be the right ones, checked against the installed nidaqmx's signatures.
"""

from __future__ import annotations

import inspect
from types import SimpleNamespace

import nidaqmx
import nidaqmx.constants as C
import nidaqmx.errors
import nidaqmx.system.watchdog as W
import pytest
from nidaqmx.task._timing import Timing
from nidaqmx.task.collections import AIChannelCollection, AOChannelCollection

from actuator_agent.daq import nidaqmx_backend as nb
from actuator_agent.daq.base import FAULT_READ_ERROR, DaqConfig, DaqError


def _cfg(**kw) -> DaqConfig:
    base = dict(
        backend="nidaqmx",
        set_id=4,
        ao_channel="Dev2/ao1",
        ai_channel="Dev2/ai3",
        calib_offset_v=0.25,
        calib_n_per_v=2.0,
    )
    base.update(kw)
    return DaqConfig(**base)


def test_no_driver_gives_a_clear_error():
    d = nb.NidaqmxDaq(_cfg())
    with pytest.raises(DaqError) as ei:
        d.open()
    msg = str(ei.value)
    assert "NI-DAQmx driver not found" in msg and "Dev2/ao1" in msg and "--daq sim" in msg
    assert ei.value.fatal and not d.is_open


def test_calibration_is_required():
    with pytest.raises(DaqError, match="calib"):
        nb.NidaqmxDaq(DaqConfig(backend="nidaqmx"))


class _Recorder:
    """Records calls and checks them against the real nidaqmx method signature."""

    def __init__(self, log, name, real):
        self.log, self.name, self.real = log, name, real

    def __call__(self, *args, **kwargs):
        inspect.signature(self.real).bind(None, *args, **kwargs)  # raises on a wrong call
        self.log.append((self.name, args, kwargs))


class FakeTask:
    instances: list = []

    def __init__(self, new_task_name="", **kw):
        inspect.signature(nidaqmx.Task.__init__).bind(None, new_task_name, **kw)
        self.name = new_task_name
        self.log: list = []
        self.ao_channels = SimpleNamespace(
            add_ao_voltage_chan=_Recorder(
                self.log, "add_ao", AOChannelCollection.add_ao_voltage_chan
            )
        )
        self.ai_channels = SimpleNamespace(
            add_ai_voltage_chan=_Recorder(
                self.log, "add_ai", AIChannelCollection.add_ai_voltage_chan
            )
        )
        self.timing = SimpleNamespace(
            cfg_samp_clk_timing=_Recorder(self.log, "timing", Timing.cfg_samp_clk_timing)
        )
        self.read_value = 3.25
        self.fail_read = False
        FakeTask.instances.append(self)

    def start(self):
        self.log.append(("start", (), {}))

    def write(self, data, **kw):
        inspect.signature(nidaqmx.Task.write).bind(None, data, **kw)
        self.log.append(("write", (data,), kw))

    def read(self, **kw):
        if self.fail_read:
            raise nidaqmx.errors.DaqReadError("read failed", -200279)
        return self.read_value

    def close(self):
        self.log.append(("close", (), {}))


class FakeWatchdog:
    instances: list = []

    def __init__(self, device_name, task_name="", timeout=10, **kw):
        inspect.signature(W.WatchdogTask.__init__).bind(None, device_name, task_name, timeout)
        self.device, self.timeout = device_name, timeout
        self.log: list = []
        FakeWatchdog.instances.append(self)

    def cfg_watchdog_ao_expir_states(self, states):
        self.log.append(("expir", states))

    def start(self):
        self.log.append(("start",))

    def reset_timer(self):
        self.log.append(("reset",))

    def stop(self):
        self.log.append(("stop",))

    def close(self):
        self.log.append(("close",))


@pytest.fixture
def fake(monkeypatch):
    FakeTask.instances = []
    FakeWatchdog.instances = []
    ns = SimpleNamespace(
        Task=FakeTask,
        constants=C,
        errors=nidaqmx.errors,
        WatchdogTask=FakeWatchdog,
        AOExpirationState=W.AOExpirationState,
    )
    monkeypatch.setattr(nb, "_load_nidaqmx", lambda: ns)
    return ns


def test_channels_watchdog_and_io(fake):
    d = nb.NidaqmxDaq(_cfg(ai_terminal="DIFF", watchdog_timeout_s=0.25))
    d.open()
    ao, ai = FakeTask.instances
    assert ("add_ao", ("Dev2/ao1",), {"min_val": 0.0, "max_val": 7.0}) in ao.log
    add_ai = next(e for e in ai.log if e[0] == "add_ai")
    assert add_ai[1] == ("Dev2/ai3",)
    assert add_ai[2]["terminal_config"] is C.TerminalConfiguration.DIFF
    assert not any(e[0] == "timing" for e in ao.log + ai.log)  # software timed by default
    assert ao.log[-1] == ("write", (0.0,), {})  # 0 V right after open
    (wd,) = FakeWatchdog.instances
    assert wd.device == "Dev2" and wd.timeout == 0.25
    (states,) = [e[1] for e in wd.log if e[0] == "expir"]
    (st,) = states
    assert st.physical_channel == "Dev2/ao1" and st.expiration_state == 0.0
    assert st.output_type is C.WatchdogAOExpirState.VOLTAGE
    assert ("start",) in wd.log
    # I/O: read converts with the calibration, write clamps and feeds the watchdog
    r = d.read()
    assert r.ok and r.tension_n == pytest.approx(6.0)
    assert d.write(9.0) == 7.0 and ao.log[-1] == ("write", (7.0,), {})
    assert wd.log[-1] == ("reset",)
    ai.fail_read = True
    r = d.read()
    assert not r.ok and FAULT_READ_ERROR in r.faults
    d.close()
    assert ao.log[-2] == ("write", (0.0,), {}) and ao.log[-1][0] == "close"
    assert ("stop",) in wd.log and ai.log[-1][0] == "close"


def test_hardware_timed_single_point(fake):
    d = nb.NidaqmxDaq(_cfg(hardware_timed=True, rate_hz=500.0, watchdog_timeout_s=0.0))
    d.open()
    for task in FakeTask.instances:
        (t,) = [e for e in task.log if e[0] == "timing"]
        assert t[1] == (500.0,)
        assert t[2]["sample_mode"] is C.AcquisitionType.HW_TIMED_SINGLE_POINT
    assert FakeWatchdog.instances == []


def test_device_without_watchdog_still_runs(fake, monkeypatch):
    class NoWd(FakeWatchdog):
        def cfg_watchdog_ao_expir_states(self, states):
            raise nidaqmx.errors.DaqError("Watchdog timer not supported", -200621)

    monkeypatch.setattr(nb._load_nidaqmx(), "WatchdogTask", NoWd)
    d = nb.NidaqmxDaq(_cfg())
    d.open()
    assert d.is_open and d.watchdog is None and "no hardware watchdog" in d.watchdog_note


def test_driver_error_on_open_is_explained_and_released(fake, monkeypatch):
    def bad_add(*a, **k):
        raise nidaqmx.errors.DaqError("Device identifier is invalid.", -200220)

    orig = FakeTask.__init__

    def init(self, *a, **k):
        orig(self, *a, **k)
        self.ao_channels.add_ao_voltage_chan = bad_add

    monkeypatch.setattr(FakeTask, "__init__", init)
    d = nb.NidaqmxDaq(_cfg())
    with pytest.raises(DaqError) as ei:
        d.open()
    assert "-200220" in str(ei.value) and "Device identifier" in str(ei.value)
    assert FakeTask.instances[0].log[-1][0] == "close"
