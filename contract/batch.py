"""Batched wire messages of host processes: one message per device (DAQ) or per host (setpoints).

A host (``sma-agent host``) runs every set of one DAQ device; instead of one message per set
and tick it exchanges:

- :class:`DaqAoBatch` on ``sma/<fleet>/device/<device>/daq/ao``: every AO of the device
  (host -> ``sma-sim fleet``), one per tick;
- :class:`DaqAiBatch` on ``sma/<fleet>/device/<device>/daq/ai``: every AI of the device
  (``sma-sim fleet`` -> host);
- :class:`SetpointBatch` on ``sma/<fleet>/host/<host>/setpoints``: the setpoints of a host's
  sets for one plan tick (supervisor -> host), each with its per-set sequence number, so the
  agent's stale/duplicate filter is the same as on the per-set key (which stays).

msgspec structs (typed decode and validation in one C pass); the JSON Schema of each type
(:func:`json_schema`) goes into the recordings like the other types'.
"""

from __future__ import annotations

import re
from typing import Annotated, Any, Literal

import msgspec
from msgspec import Meta

MAX_SET_ID = 999
MAX_CHANNELS = 256  # channels of one device group (an X Series board has 32 AI, 4 AO)
NAME_RE = re.compile(r"^[A-Za-z0-9_]{1,64}$")
_FLEET = r"^[A-Za-z0-9_-]{1,64}$"

Fleet = Annotated[str, Meta(pattern=_FLEET)]
Name = Annotated[str, Meta(pattern=NAME_RE.pattern)]
U64 = Annotated[int, Meta(ge=0, le=2**63 - 1)]
SetId = Annotated[int, Meta(ge=0, le=MAX_SET_ID)]
SetIds = Annotated[list[SetId], Meta(max_length=MAX_CHANNELS)]
Volts = Annotated[list[Annotated[float, Meta(ge=0.0, le=7.0)]], Meta(max_length=MAX_CHANNELS)]
Newtons = Annotated[list[Annotated[float, Meta(ge=0.0, le=100.0)]], Meta(max_length=MAX_CHANNELS)]


def _bounded(lo: float, hi: float) -> Any:
    return Annotated[list[Annotated[float, Meta(ge=lo, le=hi)]], Meta(max_length=MAX_CHANNELS)]


class BatchError(ValueError):
    """A batched message that does not satisfy the contract (reason is human readable)."""


class _Batch(msgspec.Struct, frozen=True, forbid_unknown_fields=True):
    def _same_length(self, *names: str) -> None:
        n = len(self.set_ids)  # type: ignore[attr-defined]
        for k in names:
            if len(getattr(self, k)) != n:
                raise ValueError(f"{k} has {len(getattr(self, k))} items, set_ids has {n}")
        if len(set(self.set_ids)) != n:  # type: ignore[attr-defined]
            raise ValueError("set_ids repeat")


class DaqAoBatch(_Batch, frozen=True):
    """Host -> simulated fleet: the analog outputs of every set on one device."""

    schema: Literal["sma.daq_ao_batch/1"]
    fleet: Fleet
    device: Name
    seq: U64
    t_ns: U64
    set_ids: SetIds
    voltage_v: Volts

    def __post_init__(self) -> None:
        self._same_length("voltage_v")


class DaqAiBatch(_Batch, frozen=True):
    """Simulated fleet -> host: the gauge voltages of every set on one device (and sim truth)."""

    schema: Literal["sma.daq_ai_batch/1"]
    fleet: Fleet
    device: Name
    seq: U64
    t_ns: U64
    set_ids: SetIds
    gauge_v: _bounded(-100.0, 100.0)
    true_tension_n: _bounded(-1e6, 1e6)
    true_temperature_c: _bounded(-300.0, 5000.0)
    faults: Annotated[
        list[Annotated[list[Annotated[str, Meta(max_length=200)]], Meta(max_length=32)]],
        Meta(max_length=MAX_CHANNELS),
    ]

    def __post_init__(self) -> None:
        self._same_length("gauge_v", "true_tension_n", "true_temperature_c", "faults")


class SetpointBatch(_Batch, frozen=True):
    """Supervisor -> host: one plan tick's setpoints for the host's sets (per-set seq)."""

    schema: Literal["sma.setpoint_batch/1"]
    fleet: Fleet
    host: Name
    seq: U64
    t_ns: U64
    set_ids: SetIds
    seqs: Annotated[list[U64], Meta(max_length=MAX_CHANNELS)]
    tension_n: Newtons
    plan_t_ns: U64 = 0

    def __post_init__(self) -> None:
        self._same_length("seqs", "tension_n")


AO_SCHEMA = "sma.daq_ao_batch/1"
AI_SCHEMA = "sma.daq_ai_batch/1"
SETPOINT_SCHEMA = "sma.setpoint_batch/1"
BATCH_TYPES: dict[str, type[_Batch]] = {
    "daq_ao_batch": DaqAoBatch,
    "daq_ai_batch": DaqAiBatch,
    "setpoint_batch": SetpointBatch,
}
_DECODERS = {k: msgspec.json.Decoder(t) for k, t in BATCH_TYPES.items()}
_ENC = msgspec.json.Encoder()
MAX_PAYLOAD_BYTES = 64 * 1024


def check_name(name: str, what: str = "name") -> str:
    """A device or host name: 1-64 of [A-Za-z0-9_] (it is one level of a key expression)."""
    if not isinstance(name, str) or not NAME_RE.match(name):
        raise ValueError(f"invalid {what} {name!r}: use 1-64 of [A-Za-z0-9_]")
    return name


def device_ao_key(fleet: str, device: str) -> str:
    return f"sma/{fleet}/device/{check_name(device, 'device')}/daq/ao"


def device_ai_key(fleet: str, device: str) -> str:
    return f"sma/{fleet}/device/{check_name(device, 'device')}/daq/ai"


def host_setpoints_key(fleet: str, host: str) -> str:
    return f"sma/{fleet}/host/{check_name(host, 'host')}/setpoints"


_KEY_RE = re.compile(
    r"^sma/([A-Za-z0-9_-]+)/(device|host)/([A-Za-z0-9_]+)/(daq/ao|daq/ai|setpoints)$"
)
_KEY_TYPE = {
    ("device", "daq/ao"): "daq_ao_batch",
    ("device", "daq/ai"): "daq_ai_batch",
    ("host", "setpoints"): "setpoint_batch",
}


def type_of_key(key: str) -> str | None:
    """The batch message type carried on a concrete key, or None (not a batch key)."""
    m = _KEY_RE.match(key)
    if m is None:
        return None
    return _KEY_TYPE.get((m.group(2), m.group(4)))


def encode(msg: _Batch) -> bytes:
    """Compact JSON; the struct was validated when it was built from the wire or by
    :func:`make`."""
    return _ENC.encode(msg)


def decode(msg_type: str, payload: bytes | bytearray | memoryview) -> Any:
    """Parse and validate; raises BatchError with the reason."""
    dec = _DECODERS.get(msg_type)
    if dec is None:
        raise BatchError(f"unknown batch message type {msg_type!r}")
    if len(payload) > MAX_PAYLOAD_BYTES:
        raise BatchError(f"{msg_type}: payload of {len(payload)} bytes exceeds {MAX_PAYLOAD_BYTES}")
    try:
        return dec.decode(payload)
    except (msgspec.ValidationError, msgspec.DecodeError, ValueError) as e:
        raise BatchError(f"invalid {msg_type} message: {e}") from None


def decode_for_key(key: str, payload: bytes) -> Any:
    """Decode by key; the fleet and the device/host name must match the key's."""
    t = type_of_key(key)
    if t is None:
        raise BatchError(f"key {key!r} carries no batch message")
    msg = decode(t, payload)
    m = _KEY_RE.match(key)
    assert m is not None
    name = msg.device if t != "setpoint_batch" else msg.host
    if msg.fleet != m.group(1) or name != m.group(3):
        raise BatchError(f"{t}: fleet/name {msg.fleet}/{name} does not match key {key!r}")
    return msg


def make(cls: type[_Batch], **fields: Any) -> Any:
    """Build and validate a batch message from Python values (a round trip through the
    decoder, so an out-of-contract value raises BatchError here, never on the receiver)."""
    schema = {DaqAoBatch: AO_SCHEMA, DaqAiBatch: AI_SCHEMA, SetpointBatch: SETPOINT_SCHEMA}[cls]
    name = next(k for k, v in BATCH_TYPES.items() if v is cls)
    try:
        return _DECODERS[name].decode(_ENC.encode({"schema": schema, **fields}))
    except (msgspec.ValidationError, msgspec.DecodeError, ValueError, TypeError) as e:
        raise BatchError(f"invalid {name} message: {e}") from None


def json_schema(msg_type: str) -> dict[str, Any]:
    """The JSON Schema of a batch type, as stored in the MCAP channel."""
    cls = BATCH_TYPES[msg_type]
    s = msgspec.json.schema(cls)
    s["$schema"] = "https://json-schema.org/draft/2020-12/schema"
    return s
