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
