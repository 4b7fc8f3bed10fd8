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


def test_wildcard_keys_select_exactly_their_topic() -> None:
    """Each wildcard includes its concrete keys of every set and no other topic or fleet."""
    import zenoh

    concrete = {
        wire.all_setpoint_keys: wire.setpoint_key,
        wire.all_cmd_keys: wire.cmd_key,
        wire.all_state_keys: wire.state_key,
        wire.all_event_keys: wire.event_key,
        wire.all_model_keys: wire.model_key,
        wire.all_daq_ao_keys: wire.daq_ao_key,
        wire.all_daq_ai_keys: wire.daq_ai_key,
        wire.all_agent_alive_keys: wire.agent_alive_key,
    }
    every = [k(fl, s) for k in concrete.values() for fl in ("f1", "f2") for s in (0, 7, 999)]
    every += [wire.membrane_state_key("f1"), wire.supervisor_alive_key("f1")]
    for wild, make in concrete.items():
        w = zenoh.KeyExpr(wild("f1"))
        mine = {make("f1", s) for s in (0, 7, 999)}
        assert {k for k in every if w.includes(zenoh.KeyExpr(k))} == mine, wild.__name__
    fleet_all = zenoh.KeyExpr(wire.all_keys("f1"))
    assert all(fleet_all.includes(zenoh.KeyExpr(k)) == k.startswith("sma/f1/") for k in every)
    alive = zenoh.KeyExpr(wire.all_alive_keys("f1"))
    assert alive.includes(zenoh.KeyExpr(wire.supervisor_alive_key("f1")))
    assert alive.includes(zenoh.KeyExpr(wire.agent_alive_key("f1", 3)))
    assert not alive.includes(zenoh.KeyExpr(wire.state_key("f1", 3)))
    with pytest.raises(ValueError):
        wire.any_set_key("f1", "nope")
    with pytest.raises(ValueError):
        wire.all_state_keys("bad fleet")


def test_state_field_lists_come_from_the_struct() -> None:
    """The views' State columns are State fields (one definition, no second spelling)."""
    from logs import live
    from logs import rerun_convert as rc

    fields = set(wire.State.__struct_fields__)
    assert set(rc.STATE_FIELDS) <= fields and "mode" in rc.STATE_FIELDS
    assert set(live.STATE_COLS) == set(rc.STATE_FIELDS) - {"mode"}


def test_wire_error_has_the_project_root() -> None:
    from contract.errors import SmaError

    assert issubclass(wire.WireError, SmaError) and issubclass(wire.WireError, ValueError)
    with pytest.raises(SmaError):
        wire.decode("setpoint", b"{")
