"""DAQ interface: the backend's own clamp, sensor plausibility checks, backend selection."""

from __future__ import annotations

import math

import pytest
from hypothesis import given
from hypothesis import strategies as st

from actuator_agent.daq.base import (
    FAULT_RANGE,
    FAULT_STUCK,
    DaqConfig,
    SensorCheck,
    clamp_voltage,
)
from actuator_agent.daq.registry import make_backend


@given(
    st.one_of(st.floats(allow_nan=True, allow_infinity=True), st.integers(), st.none(), st.text())
)
def test_clamp_is_always_within_0_and_umax(v):
    out = clamp_voltage(v, 7.0)
    assert math.isfinite(out) and 0.0 <= out <= 7.0


def test_clamp_values():
    assert clamp_voltage(float("nan"), 7.0) == 0.0
    assert clamp_voltage(-3.0, 7.0) == 0.0
    assert clamp_voltage(12.0, 7.0) == 7.0
    assert clamp_voltage(3.5, 7.0) == 3.5


def test_sensor_check_converts_and_flags():
    cfg = DaqConfig(stuck_samples=3)
    chk = SensorCheck(cfg, calib_offset_v=0.25, calib_n_per_v=2.0)
    r = chk.reading(1, 3.25)
    assert r.ok and r.tension_n == pytest.approx(6.0) and r.faults == ()
    r = chk.reading(2, 9.95)  # the ADC rail
    assert not r.ok and FAULT_RANGE in r.faults and math.isnan(r.tension_n)
    r = chk.reading(3, float("nan"))
    assert not r.ok and FAULT_RANGE in r.faults
    r = chk.reading(3, -4.0)  # inside the ADC range, but an absurd (negative) tension
    assert not r.ok and FAULT_RANGE in r.faults
    chk.reset()
    oks = [chk.reading(i, 1.0).ok for i in range(5)]
    assert oks == [True, True, True, False, False]
    assert FAULT_STUCK in chk.reading(9, 1.0).faults
    assert chk.reading(10, 1.0001).ok  # a changing value clears it


@pytest.mark.parametrize(
    "kw",
    [
        {"backend": "labjack"},
        {"u_max_v": 12.0},
        {"u_max_v": float("nan")},
        {"calib_n_per_v": 0.0},
        {"calib_offset_v": float("inf")},
        {"raw_min_v": 5.0, "raw_max_v": 1.0},
        {"rate_hz": 0.0},
        {"stuck_samples": -1},
    ],
)
def test_bad_config_rejected(kw):
    with pytest.raises(ValueError):
        DaqConfig(**kw).validate()


def test_make_backend_by_name():
    from actuator_agent.daq.nidaqmx_backend import NidaqmxDaq
    from actuator_agent.daq.sim import SimDaq

    assert isinstance(make_backend(DaqConfig(backend="sim")), SimDaq)
    nd = make_backend(DaqConfig(backend="nidaqmx", calib_offset_v=0.0, calib_n_per_v=2.0))
    assert isinstance(nd, NidaqmxDaq)
    with pytest.raises(ValueError, match="session"):
        make_backend(DaqConfig(backend="zenoh-sim"))
