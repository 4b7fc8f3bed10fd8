"""wire.encode (msgspec) for the messages sent every tick: valid values round-trip, invalid
ones cannot be encoded, and Message.clamped forces measured values into the contract.

These replace the byte-identity tests of the removed ``contract.fastenc``: the hot senders
(agent State, simulated DAQ, supervisor setpoints) now call ``wire.encode`` directly.
"""

from __future__ import annotations

import json
import math

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from contract import wire

fin = lambda lo, hi: st.floats(lo, hi, allow_nan=False, allow_infinity=False)  # noqa: E731
i64 = st.integers(0, 2**63 - 1)
I64 = 2**63 - 1
fleets = st.from_regex(r"[A-Za-z0-9_-]{1,64}", fullmatch=True)


def _state(**kw):
    base = dict(fleet="f-1", set_id=1, seq=1, t_ns=1, mode="active", setpoint_n=5.0,
                tension_n=5.0, voltage_v=3.0)  # fmt: skip
    return wire.State(**(base | kw))


@settings(max_examples=200, deadline=None)
@given(
    seq=i64, t_ns=i64, mode=st.sampled_from(wire.MODES), sp=fin(0, 100), y=fin(-1e6, 1e6),
    v=fin(0, 7), uff=fin(-1e3, 1e3), ufb=fin(-1e3, 1e3), temp=fin(-300, 5000),
    faults=st.lists(st.text(max_size=20), max_size=5), md=i64, rj=i64, ss=i64,
    sid=st.integers(0, wire.MAX_SET_ID),
)  # fmt: skip
def test_state_round_trips(seq, t_ns, mode, sp, y, v, uff, ufb, temp, faults, md, rj, ss, sid):
    msg = wire.State(fleet="f-1", set_id=sid, seq=seq, t_ns=t_ns, mode=mode, setpoint_n=sp,
                     tension_n=y, voltage_v=v, u_ff_v=uff, u_fb_v=ufb, temperature_c=temp,
                     faults=faults, missed_deadlines=md, rejected_inputs=rj, setpoint_seq=ss)  # fmt: skip
    raw = wire.encode(msg)
    assert wire.decode("state", raw) == msg
    assert json.loads(raw) == msg.to_dict()  # plain JSON, schema first, lists as arrays
    assert raw.startswith(b'{"schema":"sma.state/1",')


@settings(max_examples=200, deadline=None)
@given(sid=st.integers(0, wire.MAX_SET_ID), seq=i64, t_ns=i64, v=fin(0, 7), g=fin(-100, 100),
       y=fin(-1e6, 1e6), temp=fin(-300, 5000), faults=st.lists(st.text(max_size=20), max_size=5))  # fmt: skip
def test_daq_round_trips(sid, seq, t_ns, v, g, y, temp, faults):
    ao = wire.DaqAo(set_id=sid, seq=seq, t_ns=t_ns, voltage_v=v)
    assert wire.decode("daq_ao", wire.encode(ao)) == ao
    ai = wire.DaqAi(set_id=sid, seq=seq, t_ns=t_ns, gauge_v=g, true_tension_n=y,
                    true_temperature_c=temp, faults=faults)  # fmt: skip
    assert wire.decode("daq_ai", wire.encode(ai)) == ai


@given(
    fleet=fleets,
    set_id=st.integers(0, wire.MAX_SET_ID),
    seq=st.integers(0, I64),
    t_ns=st.integers(0, I64),
    tension_n=st.floats(0.0, wire.MAX_TENSION_N),
    plan_t_ns=st.integers(0, I64),
)
def test_setpoint_round_trips(fleet, set_id, seq, t_ns, tension_n, plan_t_ns):
    msg = wire.Setpoint(
        fleet=fleet, set_id=set_id, seq=seq, t_ns=t_ns, tension_n=tension_n, plan_t_ns=plan_t_ns
    )
    assert wire.decode_for_key(wire.setpoint_key(fleet, set_id), wire.encode(msg)) == msg


@pytest.mark.parametrize(
    ("field", "kw"),
    [
        ("tension_n", {"tension_n": math.nan}),
        ("tension_n", {"tension_n": math.inf}),
        ("tension_n", {"tension_n": -0.1}),
        ("tension_n", {"tension_n": wire.MAX_TENSION_N + 1.0}),
        ("tension_n", {"tension_n": "5"}),
        ("set_id", {"set_id": wire.MAX_SET_ID + 1}),
        ("set_id", {"set_id": True}),
        ("seq", {"seq": -1}),
        ("seq", {"seq": I64 + 1}),
        ("t_ns", {"t_ns": 1.5}),
        ("t_ns", {"t_ns": 1.0}),
        ("plan_t_ns", {"plan_t_ns": -5}),
        ("fleet", {"fleet": "bad fleet!"}),
    ],
)
def test_setpoint_encode_rejects_what_decode_rejects(field, kw):
    args = {"fleet": "f", "set_id": 1, "seq": 1, "t_ns": 1, "tension_n": 5.0, "plan_t_ns": 0}
    args.update(kw)
    with pytest.raises(wire.WireError, match=field):
        wire.encode(wire.Setpoint(**args))


@pytest.mark.parametrize(
    ("field", "kw"),
    [
        ("tension_n", {"tension_n": math.nan}),
        ("setpoint_n", {"setpoint_n": 150.0}),
        ("voltage_v", {"voltage_v": 7.5}),
        ("voltage_v", {"voltage_v": -math.inf}),
        ("temperature_c", {"temperature_c": 1e9}),
        ("mode", {"mode": "armed"}),
        ("faults", {"faults": ["x" * 201]}),
        ("faults", {"faults": [str(i) for i in range(33)]}),
        ("faults", {"faults": [1]}),
        ("missed_deadlines", {"missed_deadlines": -1}),
    ],
)
def test_an_invalid_state_cannot_be_encoded(field, kw):
    with pytest.raises(wire.WireError, match=field) as e:
        wire.encode(_state(**kw))
    assert e.value.msg_type == "state"


def test_daq_ao_refuses_voltages_outside_the_hard_limits():
    for v in (7.0001, -0.1, math.nan, math.inf):
        with pytest.raises(wire.WireError, match="voltage_v"):
            wire.encode(wire.DaqAo(set_id=1, seq=1, t_ns=1, voltage_v=v))


def test_encode_refuses_what_is_not_a_wire_message():
    with pytest.raises(wire.WireError):
        wire.encode({"schema": "sma.setpoint/1"})  # type: ignore[arg-type]


def test_clamped_forces_measurements_into_the_contract():
    msg = wire.State.clamped(
        fleet="f", set_id=1, seq=1, t_ns=1, mode="fault", setpoint_n=math.nan,
        tension_n=-1e9, voltage_v=9.0, u_ff_v=math.inf, u_fb_v=-math.inf, temperature_c=6000.0,
        faults=["y" * 300] + [f"f{i}" for i in range(40)],
    )  # fmt: skip
    assert (msg.setpoint_n, msg.tension_n, msg.voltage_v) == (0.0, -1e6, wire.MAX_VOLTAGE_V)
    assert (msg.u_ff_v, msg.u_fb_v, msg.temperature_c) == (0.0, 0.0, 5000.0)
    assert len(msg.faults) == 32 and msg.faults[0] == "y" * 200
    assert wire.decode("state", wire.encode(msg)) == msg
    ai = wire.DaqAi.clamped(set_id=1, seq=1, t_ns=1, gauge_v=-500.0, true_tension_n=math.nan)
    assert (ai.gauge_v, ai.true_tension_n) == (-100.0, 0.0)
    assert wire.decode("daq_ai", wire.encode(ai)) == ai
    with pytest.raises(wire.WireError, match="mode"):  # clamping never invents a mode
        d = _state().to_dict() | {"mode": "x"}
        del d["schema"]
        wire.encode(wire.State.clamped(**d))
