"""Fuzzing the wire contract with hypothesis: every decoder rejects bad input with WireError.

Each message type starts from a valid instance that is then mutated: fields dropped, replaced
by any JSON value (NaN/inf, huge numbers, wrong types, nested junk), unknown fields added,
schema versions changed, the payload cut or replaced by random bytes. A decode either returns
a message that satisfies the contract (re-encodes, numbers finite and in bounds) or raises
:class:`~contract.wire.WireError`; nothing else escapes.
"""

from __future__ import annotations

import json
import math

import jsonschema
import msgspec
from hypothesis import HealthCheck, example, given, settings
from hypothesis import strategies as st

from contract import wire

FLEET = "fz"

VALID: dict[str, wire.Message] = {
    "setpoint": wire.Setpoint(fleet=FLEET, set_id=3, seq=7, t_ns=1, tension_n=6.0),
    "command": wire.Command(fleet=FLEET, set_id=3, seq=7, t_ns=1, cmd="arm", args={"a": 1}),
    "state": wire.State(
        fleet=FLEET,
        set_id=3,
        seq=1,
        t_ns=1,
        mode="active",
        setpoint_n=6.0,
        tension_n=5.9,
        voltage_v=3.0,
        faults=["x"],
    ),
    "event": wire.Event(fleet=FLEET, set_id=3, seq=1, t_ns=1, kind="ack", message="ok"),
    "supervisor_event": wire.SupervisorEvent(fleet=FLEET, seq=1, t_ns=1, kind="k", message="m"),
    "daq_ao": wire.DaqAo(set_id=3, seq=1, t_ns=1, voltage_v=2.0),
    "daq_ai": wire.DaqAi(set_id=3, seq=1, t_ns=1, gauge_v=1.0),
    "membrane_state": wire.MembraneState(
        fleet=FLEET,
        seq=1,
        t_ns=1,
        tensions_n=[6.0] * 4,
        wrinkled_fraction=0.1,
        interior_wrinkled_fraction=0.1,
        edge_wrinkled_fraction=0.1,
        interior_tension_cv=0.1,
        converged=True,
        passes=3,
    ),
    "daq_ao_batch": wire.DaqAoBatch(
        fleet=FLEET, device="Dev1", seq=1, t_ns=1, set_ids=[3, 4], voltage_v=[1.0, 2.0]
    ),
    "daq_ai_batch": wire.DaqAiBatch(
        fleet=FLEET,
        device="Dev1",
        seq=1,
        t_ns=1,
        set_ids=[3],
        gauge_v=[1.0],
        true_tension_n=[2.0],
        true_temperature_c=[25.0],
        faults=[[]],
    ),
    "setpoint_batch": wire.SetpointBatch(
        fleet=FLEET, host="Dev1", seq=1, t_ns=1, set_ids=[3], seqs=[7], tension_n=[5.0]
    ),
    "membrane_sense": wire.MembraneSense(
        fleet=FLEET,
        seq=1,
        t_ns=1,
        points_m=[0.0, 0.1],
        strains_microstrain=[600.0, 610.0, 1.0],
        grid_n=1,
        wrinkle_grid=[0.0],
    ),
}
assert set(VALID) == set(wire.MESSAGE_TYPES)

KEY_OF = {
    "setpoint": wire.setpoint_key(FLEET, 3),
    "command": wire.cmd_key(FLEET, 3),
    "state": wire.state_key(FLEET, 3),
    "event": wire.event_key(FLEET, 3),
    "daq_ao": wire.daq_ao_key(FLEET, 3),
    "daq_ai": wire.daq_ai_key(FLEET, 3),
    "supervisor_event": wire.supervisor_event_key(FLEET),
    "membrane_state": wire.membrane_state_key(FLEET),
    "daq_ao_batch": wire.device_ao_key(FLEET, "Dev1"),
    "daq_ai_batch": wire.device_ai_key(FLEET, "Dev1"),
    "setpoint_batch": wire.host_setpoints_key(FLEET, "Dev1"),
}

# any JSON value, biased to the nasty ones
scalars = st.one_of(
    st.none(),
    st.booleans(),
    st.integers(),
    st.sampled_from([2**63, -(2**63) - 1, 10**400, -1, 0, 2**53 + 1]),
    st.floats(allow_nan=True, allow_infinity=True),
    st.sampled_from([1e308, -1e308, 5e-324, float("nan"), float("inf"), float("-inf")]),
    st.text(max_size=50),
    st.sampled_from(["arm", "active", FLEET, "sma.setpoint/2", "", "x" * 3000]),
)
json_values = st.recursive(
    scalars,
    lambda ch: st.one_of(
        st.lists(ch, max_size=5), st.dictionaries(st.text(max_size=10), ch, max_size=5)
    ),
    max_leaves=20,
)


def _dump(obj) -> bytes:
    try:
        return json.dumps(obj, allow_nan=True).encode()
    except (ValueError, OverflowError):  # e.g. an int too large for the C encoder's repr
        return repr(obj).encode()


def check_valid(msg: wire.Message) -> None:
    """A message that decoded must satisfy the contract completely."""
    data = wire.encode(msg)  # re-validates
    assert len(data) <= wire.MAX_PAYLOAD_BYTES or msg.TYPE == "membrane_state"
    for f in wire.field_specs(type(msg)):
        v = getattr(msg, f.name)
        if isinstance(v, float):
            assert math.isfinite(v)
            lo = -math.inf if f.lo is None else f.lo
            hi = math.inf if f.hi is None else f.hi
            assert lo <= v <= hi, (f.name, v)
        if isinstance(v, int) and not isinstance(v, bool) and f.hi is not None:
            assert (-math.inf if f.lo is None else f.lo) <= v <= f.hi, (f.name, v)


def decode_or_reject(msg_type: str, payload: bytes) -> wire.Message | None:
    try:
        msg = wire.decode(msg_type, payload)
    except wire.WireError as e:
        assert e.msg_type == msg_type and e.reason
        return None
    check_valid(msg)
    return msg


mutation = st.one_of(
    st.tuples(st.just("drop"), st.integers(0, 30), st.none()),
    st.tuples(st.just("replace"), st.integers(0, 30), json_values),
    st.tuples(st.just("add"), st.text(min_size=1, max_size=10), json_values),
    st.tuples(st.just("schema"), st.integers(0, 30), st.sampled_from([
        None, 1, "sma.setpoint/2", "sma.setpoint/0", "sma.state/1", "sma.x/1", "", "sma.setpoint/1"
    ])),
)  # fmt: skip


def _mutated(msg_type: str, muts: list) -> dict:
    """The valid ``msg_type`` message as a dict with the ``mutation`` draws applied."""
    d = VALID[msg_type].to_dict()
    names = sorted(d)
    for op, a, b in muts:
        if op == "drop":
            d.pop(names[a % len(names)], None)
        elif op == "replace":
            d[names[a % len(names)]] = b
        elif op == "add":
            d[a] = b
        else:
            d["schema"] = b
    return d


@settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(msg_type=st.sampled_from(sorted(VALID)), muts=st.lists(mutation, min_size=1, max_size=4))
def test_mutated_messages_rejected_or_valid(msg_type, muts):
    d = _mutated(msg_type, muts)
    decode_or_reject(msg_type, _dump(d))


@settings(max_examples=200, deadline=None)
@given(msg_type=st.sampled_from(sorted(VALID)), payload=st.binary(max_size=300))
@example(msg_type="setpoint", payload=b"[" * 100_000)
@example(msg_type="setpoint", payload=b'{"a":' * 50_000)
@example(msg_type="setpoint", payload=b"\xff\xfe")
@example(msg_type="setpoint", payload=b"NaN")
@example(msg_type="state", payload=b"")
def test_random_bytes_rejected(msg_type, payload):
    decode_or_reject(msg_type, payload)


@settings(max_examples=60, deadline=None)
@given(msg_type=st.sampled_from(sorted(VALID)), cut=st.integers(0, 10_000))
def test_truncated_payloads_rejected(msg_type, cut):
    data = wire.encode(VALID[msg_type])
    if cut < len(data):
        assert decode_or_reject(msg_type, data[:cut]) is None


def test_huge_payload_rejected_before_parsing():
    big = b'{"schema":"sma.setpoint/1","pad":"' + b"x" * (wire.MAX_PAYLOAD_BYTES + 1) + b'"}'
    assert decode_or_reject("setpoint", big) is None
    try:
        wire.decode("setpoint", big)
    except wire.WireError as e:
        assert "exceeds" in e.reason


def test_nan_inf_and_huge_numbers_rejected_in_every_float_field():
    for msg_type, msg in VALID.items():
        for f in wire.field_specs(type(msg)):
            if not isinstance(getattr(msg, f.name), float):
                continue
            for bad in ("NaN", "Infinity", "-Infinity", "1e999", "1e308"):
                d = msg.to_dict()
                text = json.dumps(d).replace(
                    f'"{f.name}": {json.dumps(getattr(msg, f.name))}', f'"{f.name}": {bad}'
                )
                assert bad in text, (msg_type, f.name)
                got = decode_or_reject(msg_type, text.encode())
                assert got is None, (msg_type, f.name, bad)


def test_unknown_schema_versions_rejected_with_a_clear_reason():
    for msg_type, msg in VALID.items():
        d = msg.to_dict()
        d["schema"] = f"sma.{msg_type}/{wire.SCHEMA_MAJOR + 1}"
        try:
            wire.decode(msg_type, json.dumps(d))
        except wire.WireError as e:
            assert "unsupported schema version" in e.reason
        else:
            raise AssertionError(f"{msg_type}: a future schema version was accepted")


# --------------------------------------------------------------------------- decode_for_key

keys = st.one_of(
    st.sampled_from(sorted(KEY_OF.values())),
    st.builds(
        lambda fl, sid, topic: f"sma/{fl}/set/{sid}/{topic}",
        st.sampled_from([FLEET, "other", "bad fleet", "", "a" * 70]),
        st.sampled_from(["3", "4", "-1", "1000", "x", "03"]),
        st.sampled_from(["setpoint", "cmd", "state", "event", "model", "daq/ao", "daq/ai", "zz"]),
    ),
    st.sampled_from([wire.agent_alive_key(FLEET, 3), wire.supervisor_alive_key(FLEET), "", "/"]),
    st.text(max_size=40),
)


@settings(max_examples=300, deadline=None)
@given(key=keys, msg_type=st.sampled_from(sorted(VALID)), set_id=st.integers(0, 5))
def test_decode_for_key_wrong_keys_sets_and_fleets(key, msg_type, set_id):
    """Unknown set ids and wrong fleet names never decode under another set's key."""
    msg = VALID[msg_type]
    if hasattr(msg, "set_id"):
        msg = msgspec.structs.replace(msg, set_id=set_id)
    payload = wire.encode(msg)
    try:
        got = wire.decode_for_key(key, payload)
    except ValueError as e:  # WireError, or ValueError for a key outside the contract
        assert str(e)
        return
    info = wire.parse_key(key)
    assert info.msg_type == got.TYPE
    if info.set_id is not None and hasattr(got, "set_id"):
        assert got.set_id == info.set_id
    if hasattr(got, "fleet"):
        assert got.fleet == info.fleet
    check_valid(got)


# --------------------------------------------------------------------------- JSON Schema agreement

# __post_init__ checks that relate two fields (equal lengths, a grid of grid_n x grid_n): the
# decoder enforces them, a JSON Schema has no way to say them
CROSS_FIELD_REASONS = (
    "items, set_ids has",
    "set_ids repeat",
    "not grid_n x grid_n",
    "lengths disagree",
)

_VALIDATORS = {
    t: jsonschema.Draft202012Validator(wire.json_schema(t)) for t in sorted(wire.MESSAGE_TYPES)
}


@settings(max_examples=300, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(msg_type=st.sampled_from(sorted(VALID)), muts=st.lists(mutation, min_size=0, max_size=4))
@example(msg_type="setpoint", muts=[("replace", 3, 1.0)])  # an integral float in an int field
@example(msg_type="state", muts=[("replace", 4, "armed")])
def test_msgspec_and_the_json_schema_agree(msg_type, muts):
    """The MCAP channel schema accepts exactly what the decoder accepts (strict JSON inputs)."""
    d = _mutated(msg_type, muts)
    try:
        raw = json.dumps(d, allow_nan=False).encode()
    except (ValueError, OverflowError):
        return  # not JSON: nothing for a JSON Schema to say
    try:
        wire.decode(msg_type, raw)
        reason = ""
    except wire.WireError as e:
        reason = e.reason
    valid = _VALIDATORS[msg_type].is_valid(json.loads(raw))
    if valid and any(c in reason for c in CROSS_FIELD_REASONS):
        return  # an invariant across fields (__post_init__), which JSON Schema cannot state
    if valid and reason:
        # Two permitted differences: JSON Schema's "integer" admits 1.0 (JSON has one number
        # type), the contract does not; and a type's cross-field rule (its __post_init__,
        # e.g. a grid's length against grid_n) is beyond what a JSON Schema says.
        if "must be an integer, got float" in reason:
            return
        fields = {k: v for k, v in json.loads(raw).items() if k != "schema"}
        try:
            wire.MESSAGE_TYPES[msg_type](**fields)
        except ValueError:
            return
        raise AssertionError((msg_type, reason, raw[:300]))
    assert valid == (not reason), (msg_type, reason, raw[:300])
