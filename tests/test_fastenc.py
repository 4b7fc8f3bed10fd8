"""The hot-path encoders are byte-identical to wire.encode and decode back validated."""

from __future__ import annotations

import math

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from actuator_agent import fastenc, wire

fin = lambda lo, hi: st.floats(lo, hi, allow_nan=False, allow_infinity=False)  # noqa: E731
i64 = st.integers(0, 2**63 - 1)


@settings(max_examples=200, deadline=None)
@given(
    seq=i64, t_ns=i64, mode=st.sampled_from(wire.MODES), sp=fin(0, 100), y=fin(-1e6, 1e6),
    v=fin(0, 7), uff=fin(-1e3, 1e3), ufb=fin(-1e3, 1e3), temp=fin(-300, 5000),
    faults=st.lists(st.text(max_size=20), max_size=5), md=i64, rj=i64, ss=i64,
    sid=st.integers(0, wire.MAX_SET_ID),
)  # fmt: skip
def test_state_identical(seq, t_ns, mode, sp, y, v, uff, ufb, temp, faults, md, rj, ss, sid):
    msg = wire.State(fleet="f-1", set_id=sid, seq=seq, t_ns=t_ns, mode=mode, setpoint_n=sp,
                     tension_n=y, voltage_v=v, u_ff_v=uff, u_fb_v=ufb, temperature_c=temp,
                     faults=faults, missed_deadlines=md, rejected_inputs=rj, setpoint_seq=ss)  # fmt: skip
    fast = fastenc.state_json(
        "f-1", sid, seq, t_ns, mode, sp, y, v, uff, ufb, temp, faults, md, rj, ss
    )
    assert fast == wire.encode(msg)
    assert wire.decode("state", fast) == msg


@settings(max_examples=200, deadline=None)
@given(sid=st.integers(0, wire.MAX_SET_ID), seq=i64, t_ns=i64, v=fin(0, 7), g=fin(-100, 100),
       y=fin(-1e6, 1e6), temp=fin(-300, 5000), faults=st.lists(st.text(max_size=20), max_size=5))  # fmt: skip
def test_daq_identical(sid, seq, t_ns, v, g, y, temp, faults):
    assert fastenc.daq_ao_json(sid, seq, t_ns, v) == wire.encode(
        wire.DaqAo(set_id=sid, seq=seq, t_ns=t_ns, voltage_v=v)
    )
    ai = wire.DaqAi(set_id=sid, seq=seq, t_ns=t_ns, gauge_v=g, true_tension_n=y,
                    true_temperature_c=temp, faults=faults)  # fmt: skip
    assert fastenc.daq_ai_json(sid, seq, t_ns, g, y, temp, faults) == wire.encode(ai)


def test_refuses_what_the_contract_refuses():
    with pytest.raises(wire.WireError):
        fastenc.daq_ao_json(1, 1, 1, 7.5)
    with pytest.raises(wire.WireError):
        fastenc.state_json("f", 1, 1, 1, "armed", 0, 0, 0, 0, 0, 0, [], 0, 0, 0)
    with pytest.raises(ValueError):
        fastenc.daq_ai_json(1, 1, 1, math.nan, 0, 0, [])
