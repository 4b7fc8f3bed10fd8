"""The hot-path encoders are byte-identical to wire.encode and decode back validated."""

from __future__ import annotations

import math

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from contract import fastenc, wire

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


I64 = 2**63 - 1
fleets = st.from_regex(r"[A-Za-z0-9_-]{1,64}", fullmatch=True)


@given(
    fleet=fleets,
    set_id=st.integers(0, wire.MAX_SET_ID),
    seq=st.integers(0, I64),
    t_ns=st.integers(0, I64),
    tension_n=st.floats(0.0, wire.MAX_TENSION_N),
    plan_t_ns=st.integers(0, I64),
)
def test_setpoint_json_is_byte_identical_to_wire_encode(
    fleet, set_id, seq, t_ns, tension_n, plan_t_ns
):
    msg = wire.Setpoint(
        fleet=fleet, set_id=set_id, seq=seq, t_ns=t_ns, tension_n=tension_n, plan_t_ns=plan_t_ns
    )
    got = fastenc.setpoint_json(fleet, set_id, seq, t_ns, tension_n, plan_t_ns)
    assert got == wire.encode(msg)
    assert wire.decode("setpoint", got) == msg


@pytest.mark.parametrize(
    ("field", "kw"),
    [
        ("tension_n", {"tension_n": math.nan}),
        ("tension_n", {"tension_n": math.inf}),
        ("tension_n", {"tension_n": -0.1}),
        ("tension_n", {"tension_n": wire.MAX_TENSION_N + 1.0}),
        ("set_id", {"set_id": wire.MAX_SET_ID + 1}),
        ("set_id", {"set_id": True}),
        ("seq", {"seq": -1}),
        ("seq", {"seq": I64 + 1}),
        ("t_ns", {"t_ns": 1.5}),
        ("plan_t_ns", {"plan_t_ns": -5}),
        ("fleet", {"fleet": "bad fleet!"}),
    ],
)
def test_setpoint_json_rejects_what_wire_rejects(field, kw):
    args = {"fleet": "f", "set_id": 1, "seq": 1, "t_ns": 1, "tension_n": 5.0, "plan_t_ns": 0}
    args.update(kw)
    with pytest.raises(wire.WireError, match=field):
        fastenc.setpoint_json(**args)
