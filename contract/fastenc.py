"""Hot-path encoders for the messages sent every tick (State, DaqAo, DaqAi, Setpoint).

:func:`contract.wire.encode` builds the dataclass and validates every field, which costs
far more than the control step itself (hundreds of microseconds per State on a loaded host,
times 100 Hz times 20 agents). The senders here already hold values that satisfy the
contract (clamped, finite, known mode), so these functions build the same JSON directly.
They produce byte-identical output to ``wire.encode`` (tests/test_fastenc.py checks this
over random valid values), and they still refuse non-finite numbers (``allow_nan=False``).
Receivers always validate with ``wire.decode``.
"""

from __future__ import annotations

import json
from collections.abc import Sequence

from contract import wire

_dumps = json.JSONEncoder(separators=(",", ":"), allow_nan=False).encode
_STATE = wire.State.schema_id()
_AO = wire.DaqAo.schema_id()
_AI = wire.DaqAi.schema_id()
_SETPOINT = wire.Setpoint.schema_id()
_I64 = 2**63 - 1
_MODES = frozenset(wire.MODES)


def state_json(
    fleet: str,
    set_id: int,
    seq: int,
    t_ns: int,
    mode: str,
    setpoint_n: float,
    tension_n: float,
    voltage_v: float,
    u_ff_v: float,
    u_fb_v: float,
    temperature_c: float,
    faults: Sequence[str],
    missed_deadlines: int,
    rejected_inputs: int,
    setpoint_seq: int,
) -> bytes:
    """``wire.encode(wire.State(...))`` for values already inside the contract's bounds."""
    if mode not in _MODES:
        raise wire.WireError("state", f"field 'mode' must be one of {', '.join(wire.MODES)}")
    return _dumps(
        {
            "schema": _STATE,
            "fleet": fleet,
            "set_id": set_id,
            "seq": seq,
            "t_ns": t_ns,
            "mode": mode,
            "setpoint_n": float(setpoint_n),
            "tension_n": float(tension_n),
            "voltage_v": float(voltage_v),
            "u_ff_v": float(u_ff_v),
            "u_fb_v": float(u_fb_v),
            "temperature_c": float(temperature_c),
            "faults": list(faults),
            "missed_deadlines": missed_deadlines,
            "rejected_inputs": rejected_inputs,
            "setpoint_seq": setpoint_seq,
        }
    ).encode()


def daq_ao_json(set_id: int, seq: int, t_ns: int, voltage_v: float) -> bytes:
    """``wire.encode(wire.DaqAo(...))`` for a voltage already clamped to [0, 7] V."""
    v = float(voltage_v)
    if not 0.0 <= v <= wire.MAX_VOLTAGE_V:
        raise wire.WireError("daq_ao", f"field 'voltage_v' is {v}, outside [0, 7]")
    return _dumps(
        {"schema": _AO, "set_id": set_id, "seq": seq, "t_ns": t_ns, "voltage_v": v}
    ).encode()


def daq_ai_json(
    set_id: int,
    seq: int,
    t_ns: int,
    gauge_v: float,
    true_tension_n: float,
    true_temperature_c: float,
    faults: Sequence[str],
) -> bytes:
    """``wire.encode(wire.DaqAi(...))`` for values already inside the contract's bounds."""
    return _dumps(
        {
            "schema": _AI,
            "set_id": set_id,
            "seq": seq,
            "t_ns": t_ns,
            "gauge_v": float(gauge_v),
            "true_tension_n": float(true_tension_n),
            "true_temperature_c": float(true_temperature_c),
            "faults": list(faults),
        }
    ).encode()


def setpoint_json(
    fleet: str,
    set_id: int,
    seq: int,
    t_ns: int,
    tension_n: float,
    plan_t_ns: int,
    supervisor_id: str = "",
) -> bytes:
    """``wire.encode(wire.Setpoint(...))`` without building and re-validating the dataclass.

    Values inside the contract take the fast path (same bytes as ``wire.encode``); anything
    else (NaN, out of range, a non-int id) goes through ``wire.encode``, which raises the
    contract's ``WireError`` naming the field."""
    t = tension_n
    if (
        type(t) in (float, int)
        and 0.0 <= t <= wire.MAX_TENSION_N
        and type(fleet) is str
        and wire.FLEET_RE.match(fleet)
        and type(set_id) is int
        and type(seq) is int
        and type(t_ns) is int
        and type(plan_t_ns) is int
        and 0 <= set_id <= wire.MAX_SET_ID
        and 0 <= seq <= _I64
        and 0 <= t_ns <= _I64
        and 0 <= plan_t_ns <= _I64
        and type(supervisor_id) is str
        and wire.SUPERVISOR_ID_RE.match(supervisor_id)
    ):
        return _dumps(
            {
                "schema": _SETPOINT,
                "fleet": fleet,
                "set_id": set_id,
                "seq": seq,
                "t_ns": t_ns,
                "tension_n": float(t),
                "plan_t_ns": plan_t_ns,
                "supervisor_id": supervisor_id,
            }
        ).encode()
    msg = wire.Setpoint(
        fleet=fleet,
        set_id=set_id,
        seq=seq,
        t_ns=t_ns,
        tension_n=t,
        plan_t_ns=plan_t_ns,
        supervisor_id=supervisor_id,
    )
    return wire.encode(msg)
