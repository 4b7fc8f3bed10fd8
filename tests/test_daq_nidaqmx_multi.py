"""The host's NI-DAQmx backend against a fake driver that enforces NI's reservation rules.

The one-process-per-set design must fail here as it fails on a bench (-50103 for the second
AI task on a device, a second watchdog on a device refused); the host design (one AI task,
one AO task and one watchdog per device) must pass.
"""

from __future__ import annotations

import math

import nidaqmx.constants as C
import nidaqmx.errors
import numpy as np
import pytest
from fake_nidaqmx import RESERVED, FakeDriver

from actuator_agent.clock import SimClock
from actuator_agent.daq import nidaqmx_backend as nb
from actuator_agent.daq import nidaqmx_multi as nm
from actuator_agent.daq.base import FAULT_READ_ERROR, DaqConfig, DaqError
from actuator_agent.daq.claim import claim_devices
from actuator_agent.runtime.config import AgentConfig


def _cfg(sid: int, ao: str, ai: str, **kw) -> DaqConfig:
    return DaqConfig(
        backend="nidaqmx",
        set_id=sid,
        ao_channel=ao,
        ai_channel=ai,
        calib_offset_v=0.5,
        calib_n_per_v=2.0,
        **kw,
    )


@pytest.fixture
def drv(monkeypatch):
    d = FakeDriver()
    ns = d.namespace()
    monkeypatch.setattr(nb, "_load_nidaqmx", lambda: ns)
    monkeypatch.setattr(nm, "_load_nidaqmx", lambda: ns)
    return d


def test_one_task_per_set_fails_on_a_shared_device(drv):
    """The old design: each set opens its own AI task -> the second is refused (-50103)."""
    a = nb.NidaqmxDaq(_cfg(0, "Dev1/ao0", "Dev1/ai0"))
    b = nb.NidaqmxDaq(_cfg(1, "Dev1/ao1", "Dev1/ai1"))
    a.open()
    with pytest.raises(DaqError) as ei:
        b.open()
    assert str(RESERVED) in str(ei.value) and "reserved" in str(ei.value)
    assert not b.is_open and a.is_open
    # and its tasks were released, so nothing of set 1 lingers on the device
    assert all(t.closed for t in drv.tasks[2:])


def test_second_watchdog_on_a_device_is_refused(drv):
    ns = drv.namespace()
    w1 = ns.WatchdogTask("Dev1", task_name="a", timeout=0.5)
    w1.start()
    w2 = ns.WatchdogTask("Dev1", task_name="b", timeout=0.5)
    with pytest.raises(nidaqmx.errors.DaqError) as ei:
        w2.start()
    assert ei.value.error_code == RESERVED
    w1.close()
    w2.start()  # released by close


def test_single_set_backend_second_watchdog_is_reported_not_armed(drv):
    a = nb.NidaqmxDaq(_cfg(0, "Dev1/ao0", "Dev1/ai0"))
    b = nb.NidaqmxDaq(_cfg(1, "Dev1/ao1", "Dev2/ai0"))  # AI elsewhere: opens, watchdog cannot
    a.open()
    b.open()
    assert a.watchdog is not None and b.watchdog is None
    assert "no hardware watchdog" in b.watchdog_note and "reserved" in b.watchdog_note


def _host_cfgs(**kw):
    cfgs = [_cfg(i, f"Dev1/ao{i}", f"Dev1/ai{i}", **kw) for i in range(4)]
    # a fifth set: AO on an AO board, AI on an AI board (the host owns both devices)
    cfgs.append(_cfg(9, "Dev2/ao0", "Dev3/ai5", **kw))
    return cfgs


def test_host_backend_one_task_per_device_and_watchdog_per_device(drv):
    d = nm.NidaqmxMultiDaq(_host_cfgs(watchdog_timeout_s=0.2, ai_terminal="DIFF"))
    d.open()
    ai_tasks = [t for t in drv.tasks if t.phys("ai")]
    ao_tasks = [t for t in drv.tasks if t.phys("ao")]
    assert sorted(tuple(t.phys("ai")) for t in ai_tasks) == [
        ("Dev1/ai0", "Dev1/ai1", "Dev1/ai2", "Dev1/ai3"),
        ("Dev3/ai5",),
    ]
    assert sorted(tuple(t.phys("ao")) for t in ao_tasks) == [
        ("Dev1/ao0", "Dev1/ao1", "Dev1/ao2", "Dev1/ao3"),
        ("Dev2/ao0",),
    ]
    for t in ai_tasks:
        assert all(kw["terminal_config"] is C.TerminalConfiguration.DIFF for _, _, kw in t.channels)
    for t in ao_tasks:
        assert all(kw == {"min_val": 0.0, "max_val": 7.0} for _, _, kw in t.channels)
    wds = {w.device: w for w in drv.watchdogs}
    assert set(wds) == {"Dev1", "Dev2"} and all(
        w.started and w.timeout == 0.2 for w in wds.values()
    )
    states = {s.physical_channel: s for s in wds["Dev1"].states}
    assert set(states) == {"Dev1/ao0", "Dev1/ao1", "Dev1/ao2", "Dev1/ao3"}
    assert all(
        s.expiration_state == 0.0 and s.output_type is C.WatchdogAOExpirState.VOLTAGE
        for s in states.values()
    )
    assert all(v == 0.0 for v in drv.ao_values.values())  # 0 V right after open
    # one read: every channel, calibrated
    for i in range(4):
        drv.ai_values[f"Dev1/ai{i}"] = 1.0 + i
    drv.ai_values["Dev3/ai5"] = 3.0
    reads0 = drv.reads
    rs = d.read_all()
    assert drv.reads - reads0 == 2  # one per AI task, not one per set
    assert [r.tension_n for r in rs] == pytest.approx([1.0, 3.0, 5.0, 7.0, 5.0])
    # one write: every channel, clamped; each watchdog kicked
    for i, v in enumerate([1.5, 9.0, float("nan"), -1.0, 6.5]):
        d.set_output(i, v)
    w0 = drv.writes
    d.write_all()
    assert drv.writes - w0 == 2
    assert [drv.ao_values[f"Dev1/ao{i}"] for i in range(4)] == [1.5, 7.0, 0.0, 0.0]
    assert drv.ao_values["Dev2/ao0"] == 6.5
    assert wds["Dev1"].resets >= 1 and wds["Dev2"].resets >= 1
    # the host dies: the watchdogs expire and every AO goes to 0 V
    drv.expire("Dev1")
    drv.expire("Dev2")
    assert all(v == 0.0 for v in drv.ao_values.values())
    d.close()
    assert all(t.closed for t in drv.tasks) and drv.ai_owner == {} and drv.watchdog_owner == {}


def test_second_host_on_a_device_is_refused_and_releases(drv):
    a = nm.NidaqmxMultiDaq(_host_cfgs())
    a.open()
    b = nm.NidaqmxMultiDaq([_cfg(20, "Dev4/ao0", "Dev1/ai7")])
    with pytest.raises(DaqError) as ei:
        b.open()
    assert str(RESERVED) in str(ei.value) and "Dev1" in str(ei.value)
    assert not b.is_open
    assert all(t.closed for t in drv.tasks if t.name.startswith("sma-Dev4"))


def test_hardware_timed_single_point_and_lateness(drv):
    clk = SimClock(start_ns=10**9)
    d = nm.NidaqmxMultiDaq(_host_cfgs(hardware_timed=True, rate_hz=500.0), clock=clk)
    d.open()
    for t in drv.tasks:
        (tm,) = [e for e in t.log if e[0] == "timing"]
        assert tm[1] == (500.0,) and tm[2]["sample_mode"] is C.AcquisitionType.HW_TIMED_SINGLE_POINT
    d.read_all()
    clk.advance_ns(2_000_000)
    d.read_all()
    assert d.late_reads == 0
    clk.advance_ns(5_000_000)  # 2.5 periods: a missed sample clock
    d.read_all()
    assert d.late_reads == 1


def test_failed_read_marks_only_that_devices_channels(drv):
    d = nm.NidaqmxMultiDaq(_host_cfgs())
    d.open()
    drv.ai_values["Dev3/ai5"] = 2.0
    drv.fail_read.add("Dev1")
    rs = d.read_all()
    assert all(not r.ok and FAULT_READ_ERROR in r.faults for r in rs[:4])
    assert rs[4].ok and rs[4].tension_n == pytest.approx(3.0)
    assert math.isnan(rs[0].tension_n)


def test_channel_used_twice_is_an_error(drv):
    with pytest.raises(DaqError, match="Dev1/ai0"):
        nm.NidaqmxMultiDaq([_cfg(0, "Dev1/ao0", "Dev1/ai0"), _cfg(1, "Dev1/ao1", "Dev1/ai0")])


def test_no_driver_gives_a_clear_error():
    d = nm.NidaqmxMultiDaq(_host_cfgs())
    with pytest.raises(DaqError) as ei:
        d.open()
    assert "NI-DAQmx driver not found" in str(ei.value) and not d.is_open


def test_two_processes_on_one_device_are_refused_naming_device_and_sets(tmp_path, monkeypatch):
    monkeypatch.setenv("SMA_DAQ_LOCK_DIR", str(tmp_path))

    def agent(sid, ao, ai):
        c = AgentConfig(fleet="lab", set_id=sid)
        c.daq = _cfg(sid, ao, ai)
        c.validate()
        return c

    held = claim_devices([agent(0, "Dev1/ao0", "Dev1/ai0")], who="agent 0")
    with pytest.raises(DaqError) as ei:
        claim_devices([agent(1, "Dev1/ao1", "Dev1/ai1")], who="agent 1")
    msg = str(ei.value)
    assert "device Dev1" in msg and "agent 0" in msg and "[0]" in msg and "[1]" in msg
    assert "sma-agent host" in msg
    held.close()
    claim_devices([agent(1, "Dev1/ao1", "Dev1/ai1")], who="agent 1").close()
    # simulated backends claim nothing
    sim = AgentConfig(fleet="lab", set_id=2)
    assert claim_devices([sim], who="x").files == []


def test_views_keep_the_single_set_api(drv):
    d = nm.NidaqmxMultiDaq(_host_cfgs())
    d.open()
    views = d.views()
    for v in views:
        v.open()
    views[1].write(3.0)  # outside a cycle: written at once
    assert drv.ao_values["Dev1/ao1"] == 3.0
    d.in_cycle = True
    views[2].write(4.0)
    assert drv.ao_values["Dev1/ao2"] == 0.0  # buffered until the cycle's write
    d.in_cycle = False
    d.write_all()
    assert drv.ao_values["Dev1/ao2"] == 4.0 and np.all(d.last_v[[1, 2]] == [3.0, 4.0])
    views[1].safe()
    assert drv.ao_values["Dev1/ao1"] == 0.0


def test_a_second_process_on_a_device_is_refused_at_start(tmp_path):
    """Real processes: a host holds Dev1; `sma-agent run` for another set on Dev1 exits at
    start with a message naming the device and both sides' sets (before touching the driver)."""
    import os
    import subprocess
    import sys
    import textwrap

    from conftest import BIN

    env = {**os.environ, "SMA_DAQ_LOCK_DIR": str(tmp_path)}
    holder = subprocess.Popen(
        [sys.executable, "-c", textwrap.dedent(
            """
            import sys, time
            from actuator_agent.daq.base import DaqConfig
            from actuator_agent.daq.claim import claim_devices
            from actuator_agent.runtime.config import AgentConfig
            cfgs = []
            for i in (0, 1):
                c = AgentConfig(fleet="lab", set_id=i)
                c.daq = DaqConfig(backend="nidaqmx", set_id=i, ao_channel=f"Dev1/ao{i}",
                                  ai_channel=f"Dev1/ai{i}", calib_offset_v=0.0, calib_n_per_v=1.0)
                c.validate()
                cfgs.append(c)
            claim = claim_devices(cfgs, who="host Dev1")
            print("held", flush=True)
            time.sleep(60)
            """
        )],
        stdout=subprocess.PIPE, env=env, text=True,
    )  # fmt: skip
    try:
        assert holder.stdout.readline().strip() == "held"
        cfg = tmp_path / "agent.toml"
        cfg.write_text(
            'fleet = "lab"\nset_id = 2\n[daq]\nbackend = "nidaqmx"\nao_channel = "Dev1/ao2"\n'
            'ai_channel = "Dev1/ai2"\ncalib_offset_v = 0.0\ncalib_n_per_v = 1.0\n'
            '[zenoh]\nconnect = ["tcp/127.0.0.1:9"]\n'
        )
        r = subprocess.run(
            [str(BIN / "sma-agent"), "run", "--config", str(cfg)],
            capture_output=True, text=True, timeout=120, env=env,
        )  # fmt: skip
        assert r.returncode != 0
        assert "device Dev1" in r.stderr and "host Dev1" in r.stderr, r.stderr
        assert "[0, 1]" in r.stderr and "[2]" in r.stderr, r.stderr
    finally:
        holder.kill()
        holder.wait(5)
