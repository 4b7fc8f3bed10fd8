"""The wire contract: every message type round-trips, bad input is rejected with a reason."""

from __future__ import annotations

import json

import jsonschema
import pytest

from contract import wire

EXAMPLES = [
    wire.Setpoint(fleet="f1", set_id=3, seq=7, t_ns=123, tension_n=4.5, plan_t_ns=10),
    wire.Command(fleet="f1", set_id=3, seq=1, t_ns=5, cmd="configure", args={"kp": 1.0}),
    wire.State(
        fleet="f1",
        set_id=0,
        seq=9,
        t_ns=1,
        mode="active",
        setpoint_n=4.0,
        tension_n=3.9,
        voltage_v=3.2,
        u_ff_v=2.0,
        u_fb_v=1.2,
        temperature_c=55.0,
        faults=("slew",),
    ),
    wire.Event(
        fleet="f1", set_id=19, seq=2, t_ns=3, kind="rejected", message="NaN", level="warning"
    ),
    wire.SupervisorEvent(fleet="f1", seq=1, t_ns=2, kind="plan", message="phase 1"),
    wire.DaqAo(set_id=2, seq=1, t_ns=4, voltage_v=6.9),
    wire.DaqAi(set_id=2, seq=1, t_ns=4, gauge_v=1.25, true_tension_n=4.0, faults=()),
    wire.MembraneState(
        fleet="f1",
        seq=1,
        t_ns=9,
        tensions_n=tuple([6.0] * 20),
        wrinkled_fraction=0.03,
        interior_wrinkled_fraction=0.0,
        edge_wrinkled_fraction=0.2,
        interior_tension_cv=0.0056,
        converged=True,
        passes=4,
    ),
]


@pytest.mark.parametrize("msg", EXAMPLES, ids=lambda m: m.TYPE)
def test_round_trip_and_schema(msg: wire.Message) -> None:
    raw = wire.encode(msg)
    assert wire.decode(msg.TYPE, raw) == msg
    jsonschema.Draft202012Validator.check_schema(wire.json_schema(msg.TYPE))
    jsonschema.validate(json.loads(raw), wire.json_schema(msg.TYPE))


@pytest.mark.parametrize(
    ("patch", "reason"),
    [
        ({"tension_n": float("nan")}, "NaN"),
        ({"tension_n": 1e9}, "above the maximum"),
        ({"tension_n": -1.0}, "below the minimum"),
        ({"tension_n": "4"}, "must be a number"),
        ({"set_id": True}, "must be an integer"),
        ({"schema": "sma.setpoint/2"}, "unsupported schema version"),
        ({"schema": "nope"}, "schema must be"),
        ({"bogus": 1}, "unknown field"),
        ({"fleet": "a b"}, "fleet"),
    ],
)
def test_bad_setpoints_rejected_with_reason(patch: dict, reason: str) -> None:
    d = EXAMPLES[0].to_dict() | patch
    raw = json.dumps(d).encode()  # json.dumps writes NaN, which the decoder must refuse
    with pytest.raises(wire.WireError, match=reason):
        wire.decode("setpoint", raw)
    if reason != "NaN":  # NaN is not JSON at all; otherwise the JSON Schema agrees
        with pytest.raises(jsonschema.ValidationError):
            jsonschema.validate(json.loads(raw), wire.json_schema("setpoint"))


@pytest.mark.parametrize("raw", [b"", b"{", b"\xff\xfe", b"[]", b"null", b"1" * 70000])
def test_garbage_rejected(raw: bytes) -> None:
    with pytest.raises(wire.WireError):
        wire.decode("setpoint", raw)


def test_missing_field() -> None:
    d = EXAMPLES[0].to_dict()
    del d["tension_n"]
    with pytest.raises(wire.WireError, match="missing field 'tension_n'"):
        wire.validate("setpoint", d)


def test_keys_parse_back() -> None:
    assert wire.parse_key(wire.setpoint_key("f1", 3)) == wire.KeyInfo(
        "f1", "setpoint", "setpoint", 3
    )
    assert wire.parse_key(wire.daq_ai_key("f1", 3)).msg_type == "daq_ai"
    assert wire.parse_key(wire.membrane_state_key("f1")).msg_type == "membrane_state"
    assert wire.parse_key(wire.agent_alive_key("f1", 12)).set_id == 12
    assert wire.parse_key(wire.supervisor_alive_key("f1")).topic == "alive/supervisor"
    with pytest.raises(ValueError):
        wire.parse_key("sma/f1/set/x/setpoint")
    with pytest.raises(ValueError):
        wire.setpoint_key("bad fleet", 1)
    with pytest.raises(ValueError):
        wire.setpoint_key("f1", -1)


def test_key_and_body_must_agree() -> None:
    raw = wire.encode(EXAMPLES[0])  # set 3
    with pytest.raises(wire.WireError, match="does not match key"):
        wire.decode_for_key(wire.setpoint_key("f1", 4), raw)
    with pytest.raises(wire.WireError, match="does not match key"):
        wire.decode_for_key(wire.setpoint_key("f2", 3), raw)
    assert wire.decode_for_key(wire.setpoint_key("f1", 3), raw) == EXAMPLES[0]
