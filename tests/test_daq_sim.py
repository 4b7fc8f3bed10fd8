"""In-process simulated DAQ: plant advanced on the injected clock, fault injection."""

from __future__ import annotations

import math

import pytest

from actuator_agent.clock import SimClock
from actuator_agent.daq.base import FAULT_RANGE, FAULT_READ_ERROR, FAULT_STUCK, DaqConfig
from actuator_agent.daq.sim import SimDaq


def _daq(**kw):
    clk = SimClock()
    d = SimDaq(DaqConfig(**kw), clock=clk)
    d.open()
    return d, clk


def test_plant_follows_the_clock_and_voltage():
    d, clk = _daq()
    r0 = d.read()
    assert r0.ok
    t0 = d.plant.t_s
    d.write(7.0)
    for _ in range(300):  # 3 s at 7 V heats the wire and raises the tension
        clk.advance_ns(10_000_000)
        r = d.read()
    assert d.plant.t_s - t0 == pytest.approx(3.0, abs=2e-3)
    assert r.ok and r.tension_n > r0.tension_n + 2.0
    # the reading is the plant's gauge through the calibration
    assert r.tension_n == pytest.approx(d.true_tension_n, abs=0.2)


def test_write_clamps_and_close_writes_zero():
    d, _ = _daq()
    assert d.write(50.0) == 7.0
    assert d.write(float("nan")) == 0.0
    d.write(3.0)
    d.close()
    assert d.last_voltage_v == 0.0 and not d.is_open
    d.close()  # idempotent


@pytest.mark.parametrize(
    ("fault", "expect"),
    [("read_error", FAULT_READ_ERROR), ("out_of_range", FAULT_RANGE), ("stuck", FAULT_STUCK)],
)
def test_fault_injection(fault, expect):
    d, clk = _daq(stuck_samples=5)
    d.inject(fault)
    seen = []
    for _ in range(10):
        clk.advance_ns(10_000_000)
        seen.append(d.read())
    assert not seen[-1].ok and expect in seen[-1].faults and math.isnan(seen[-1].tension_n)
    d.inject(None)
    clk.advance_ns(10_000_000)
    assert d.read().ok


def test_unknown_injection_rejected():
    d, _ = _daq()
    with pytest.raises(ValueError):
        d.inject("gremlins")


def test_read_before_open_is_not_ok():
    d = SimDaq(DaqConfig(), clock=SimClock())
    assert not d.read().ok


class _TickingClock(SimClock):
    """Every reading of the time moves it on by 1 us (a real clock between channels)."""

    def now_ns(self) -> int:
        self._t += 1_000
        return self._t


def test_a_multi_channel_read_and_write_take_one_time_for_every_channel():
    """SimMultiDaq reads (and writes) its channels as one scan: one sample time for all of
    them, and each channel's reading is that set's own SimDaq reading at that time."""
    from actuator_agent.daq.multi import SimMultiDaq

    cfgs = [DaqConfig(set_id=i, seed=10 + i) for i in range(4)]
    clk, ref_clk = _TickingClock(), SimClock()
    dev = SimMultiDaq(cfgs, clock=clk)
    dev.open()
    refs = [SimDaq(c, clock=ref_clk) for c in cfgs]
    for r in refs:
        r.open()
        r._t_ns = dev.channel(0)._t_ns  # same start as the device's plants
    for k in range(200):
        clk.advance_ns(1_000_000)
        got = dev.read_all()
        t = got[0].t_ns
        assert all(g.t_ns == t for g in got)  # one sample time per scan
        want = [r.read_at(t) for r in refs]
        assert got == want
        volts = [1.0 + 0.5 * i + 0.01 * k for i in range(4)]
        for i, v in enumerate(volts):
            dev.set_output(i, v)
        dev.write_all()
        tw = dev.channel(0)._t_ns
        assert all(dev.channel(i)._t_ns == tw for i in range(4))  # one update time
        for r, v in zip(refs, volts, strict=True):
            r.write_at(tw, v)
    for i, r in enumerate(refs):
        assert (dev.channel(i).plant.state == r.plant.state).all()
