"""Encode, decode and validate sma wire messages with msgspec; their JSON Schemas.

Every received payload goes through :func:`decode` (or :func:`decode_for_key`, which also checks
the key against the body), and every sent message through :func:`encode`. Both validate with
the msgspec decoders built from :mod:`contract.messages`, so the sender and the receiver apply
one definition. Any failure is a :class:`WireError` with a short reason; nothing else escapes.

Encoding validates by decoding what it wrote with the same typed decoder: Structs are not
checked at construction, and this round trip is cheap next to the hand-rolled checks it
replaces, so no invalid message (NaN, out of range, wrong type) can leave a process.
"""

from __future__ import annotations

import math
import re
from typing import Any, Union

import msgspec

from contract.errors import SmaError
from contract.keys import FLEET_RE, parse_key
from contract.messages import MESSAGE_TYPES, Message, field_specs

MAX_PAYLOAD_BYTES = 64 * 1024


class WireError(SmaError, ValueError):
    """A message that does not satisfy the contract; ``reason`` is short and human readable."""

    def __init__(self, msg_type: str, reason: str) -> None:
        super().__init__(f"invalid {msg_type} message: {reason}")
        self.msg_type = msg_type
        self.reason = reason


class _NoMessage(Message, tag="sma.no-message/0"):
    """Never sent: a second tagged member makes msgspec require the ``schema`` tag."""


# A union of tagged Structs requires the tag; a lone tagged Struct would accept its absence.
_DECODERS: dict[str, msgspec.json.Decoder] = {
    name: msgspec.json.Decoder(Union[cls, _NoMessage])  # noqa: UP007 (a runtime type)
    for name, cls in MESSAGE_TYPES.items()
}
_ENCODER = msgspec.json.Encoder()
# what encode() re-reads: the tag is certainly there, so the plain Struct decoder suffices
_CHECKERS: dict[type[Message], msgspec.json.Decoder] = {
    cls: msgspec.json.Decoder(cls) for cls in MESSAGE_TYPES.values()
}


# --------------------------------------------------------------------------- error reasons

_JSON_NAMES = {
    "null": "NoneType",
    "array": "list",
    "object": "dict",
    "str": "str",
    "int": "int",
    "float": "float",
    "bool": "bool",
}
_EXPECTED = {
    "int": "must be an integer",
    "float": "must be a number",
    "str": "must be a string",
    "bool": "must be true or false",
    "array": "must be a list",
    "object": "must be an object",
}
_AT = re.compile(r"^(?P<what>.*?)(?: - at `\$(?P<path>[^`]*)`)?$", re.S)
_TYPE = re.compile(r"^Expected `(\w+)`, got `(\w+)`$")
_BOUND = re.compile(r"^Expected `(\w+)` (>=|<=|>|<) (\S+)$")
_LENGTH = re.compile(r"^Expected `(\w+)` of length <= (\d+)$")
_PATH = re.compile(r"^\.(\w+)(.*)$")


def _schema_reason(cls: type[Message], got: Any) -> str:
    want = cls.schema_id()
    if isinstance(got, str) and got.startswith(f"sma.{cls.TYPE}/"):
        return f"unsupported schema version {got!r}, expected {want!r}"
    return f"schema must be {want!r}, got {got!r}"


def _field_reason(cls: type[Message], name: str, rest: str, what: str) -> str:
    """Today's wording for a msgspec validation message about field ``name``."""
    spec = {s.name: s for s in field_specs(cls)}.get(name)
    item = "" if not rest else "items "
    if m := _TYPE.match(what):
        if rest and spec is not None and spec.item == "float":
            return f"field {name!r} must hold finite numbers only"
        if rest and spec is not None and spec.item == "str":
            return f"field {name!r} must hold short strings only"
        got = _JSON_NAMES.get(m.group(2), m.group(2))
        return f"field {name!r} {item}{_EXPECTED.get(m.group(1), 'has the wrong type')}, got {got}"
    if m := _BOUND.match(what):
        if rest:
            return f"field {name!r} must hold finite numbers only"
        side = "below the minimum" if m.group(2).startswith(">") else "above the maximum"
        return f"field {name!r} is {side} {m.group(3)}"
    if m := _LENGTH.match(what):
        n = m.group(2)
        if rest and m.group(1) == "str":
            return f"field {name!r} must hold short strings only"
        if m.group(1) == "str":
            return f"field {name!r} is longer than {n} characters"
        if m.group(1) == "array":
            return f"field {name!r} has more than {n} items"
        return f"field {name!r} has more than {n} entries"
    if what.startswith("Expected `str` matching regex"):
        if spec is not None and what.endswith(repr(FLEET_RE.pattern)):
            return f"field {name!r} is not a valid fleet name"
        return f"field {name!r} does not match its pattern"
    if what.startswith("Invalid enum value"):
        if spec is not None and spec.enum:
            return f"field {name!r} must be one of {', '.join(spec.enum)}, got {what[19:]}"
        return f"field {name!r}: {what}"
    if what.startswith("Number out of range"):
        return f"field {name!r} must be finite (a number out of range)"
    return f"field {name!r}{rest}: {what}"


def _reason(cls: type[Message], err: msgspec.ValidationError, payload: Any) -> str:
    """Turn a msgspec validation message into the contract's reason for ``cls``."""
    m = _AT.match(str(err))
    what, path = m.group("what"), m.group("path") or ""
    if path == ".schema" or what == "Object missing required field `schema`":
        return _schema_reason(cls, _schema_of(payload))
    if path:
        if pm := _PATH.match(path):
            return _field_reason(cls, pm.group(1), pm.group(2), what)
        return what
    if what.startswith("Object contains unknown field"):
        return f"unknown field(s) {what.split('`')[1]}"
    if what.startswith("Object missing required field"):
        return f"missing field {what.split('`')[1]!r}"
    if tm := _TYPE.match(what):
        return f"must be a JSON object, got {_JSON_NAMES.get(tm.group(2), tm.group(2))}"
    return what


def _schema_of(payload: Any) -> Any:
    """The ``schema`` member of a payload, for an error message only (None if unreadable)."""
    if isinstance(payload, dict):
        return payload.get("schema")
    try:
        obj = msgspec.json.decode(payload)
    except (msgspec.DecodeError, RecursionError):
        return None
    return obj.get("schema") if isinstance(obj, dict) else None


def _decode_error_reason(err: Exception, payload: Any) -> str:
    text = str(err)
    if "UTF-8" in text:
        return f"not UTF-8: {text}"
    raw = payload.encode() if isinstance(payload, str) else bytes(payload)
    for const in (b"NaN", b"Infinity"):
        if const in raw:
            return f"not JSON: non-standard JSON constant {const.decode()} ({text})"
    return f"not JSON: {text}"


# --------------------------------------------------------------------------- codec


def _check_type(msg_type: str) -> type[Message]:
    cls = MESSAGE_TYPES.get(msg_type)
    if cls is None:
        raise WireError(msg_type, "unknown message type")
    return cls


def _wrong_tag(cls: type[Message], msg: Message) -> WireError:
    return WireError(cls.TYPE, _schema_reason(cls, type(msg).__struct_config__.tag))


def validate(msg_type: str, obj: Any) -> Message:
    """Check a decoded JSON object (a dict) against the contract and build the message."""
    cls = _check_type(msg_type)
    if not isinstance(obj, dict):
        raise WireError(msg_type, f"must be a JSON object, got {type(obj).__name__}")
    try:
        msg = msgspec.convert(obj, Union[cls, _NoMessage])  # noqa: UP007
    except msgspec.ValidationError as e:
        bad = [k for k, v in obj.items() if isinstance(v, float) and not math.isfinite(v)]
        if bad:  # NaN compares false with every bound: name the real problem
            raise WireError(msg_type, f"field {bad[0]!r} must be finite") from None
        raise WireError(msg_type, _reason(cls, e, obj)) from None
    if type(msg) is not cls:
        raise _wrong_tag(cls, msg)
    return msg


def decode(msg_type: str, payload: bytes | bytearray | memoryview | str) -> Message:
    """Parse and validate bytes received for ``msg_type``; raises WireError with the reason."""
    dec = _DECODERS.get(msg_type)
    if dec is None:
        raise WireError(msg_type, "unknown message type")
    n = len(payload) if not isinstance(payload, memoryview) else payload.nbytes
    if n > MAX_PAYLOAD_BYTES:
        raise WireError(msg_type, f"payload of {n} bytes exceeds {MAX_PAYLOAD_BYTES}")
    try:
        msg = dec.decode(payload)
    except msgspec.ValidationError as e:
        raise WireError(msg_type, _reason(MESSAGE_TYPES[msg_type], e, payload)) from None
    except (msgspec.DecodeError, RecursionError) as e:
        raise WireError(msg_type, _decode_error_reason(e, payload)) from None
    except TypeError as e:  # not bytes or str at all
        raise WireError(msg_type, f"payload must be bytes or str: {e}") from None
    if msg_type != msg.TYPE:
        raise _wrong_tag(MESSAGE_TYPES[msg_type], msg)
    return msg


def decode_for_key(key: str, payload: bytes | bytearray | memoryview | str) -> Message:
    """Decode a sample by its key; also checks that the key's set id and fleet match the body."""
    try:
        info = parse_key(key)
    except (ValueError, TypeError) as e:
        raise WireError("unknown", str(e)) from None
    if info.msg_type is None or info.msg_type == "model":
        raise WireError(str(info.msg_type), f"key {key!r} carries no wire message")
    msg = decode(info.msg_type, payload)
    sid = getattr(msg, "set_id", None)
    if info.set_id is not None and sid is not None and sid != info.set_id:
        raise WireError(info.msg_type, f"set_id {sid} does not match key {key!r}")
    fl = getattr(msg, "fleet", None)
    if fl is not None and fl != info.fleet:
        raise WireError(info.msg_type, f"fleet {fl!r} does not match key {key!r}")
    if info.name is not None:
        nm = getattr(msg, "device", None) or getattr(msg, "host", None)
        if nm != info.name:
            raise WireError(info.msg_type, f"device/host {nm!r} does not match key {key!r}")
    return msg


def _nonfinite(msg: Message) -> str | None:
    for name in msg.__struct_fields__:
        v = getattr(msg, name)
        if isinstance(v, float) and not math.isfinite(v):
            return name
        if isinstance(v, (tuple, list)) and any(
            isinstance(x, float) and not math.isfinite(x) for x in v
        ):
            return name
    return None


def encode(msg: Message) -> bytes:
    """Serialise a message to compact JSON bytes, validated: no invalid message leaves."""
    cls = type(msg)
    dec = _CHECKERS.get(cls)
    if dec is None:
        raise WireError(str(getattr(cls, "TYPE", cls.__name__)), "not a wire message type")
    try:
        data = _ENCODER.encode(msg)
    except (TypeError, ValueError, OverflowError, msgspec.EncodeError) as e:
        raise WireError(cls.TYPE, f"cannot encode: {e}") from None
    try:
        dec.decode(data)
    except msgspec.ValidationError as e:
        if (name := _nonfinite(msg)) is not None:  # msgspec writes NaN/inf as null
            raise WireError(cls.TYPE, f"field {name!r} must be finite") from None
        raise WireError(cls.TYPE, _reason(cls, e, data)) from None
    except (msgspec.DecodeError, RecursionError) as e:
        raise WireError(cls.TYPE, _decode_error_reason(e, data)) from None
    return data


# --------------------------------------------------------------------------- JSON Schema


def _jsonable(v: Any) -> Any:
    if isinstance(v, (tuple, list)):
        return [_jsonable(x) for x in v]
    if isinstance(v, dict):
        return {k: _jsonable(x) for k, x in v.items()}
    return v


def json_schema(msg_type: str) -> dict[str, Any]:
    """The JSON Schema (draft 2020-12) of a message type, as stored in MCAP channels.

    Generated by msgspec from the Struct, then given the ``$id``/title/description of the
    type, ``const`` for the schema id and (explicitly) no additional properties."""
    cls = MESSAGE_TYPES[msg_type]
    gen = msgspec.json.schema(cls)
    body = gen["$defs"][gen["$ref"].rsplit("/", 1)[1]]
    props = {"schema": {"const": cls.schema_id()}}
    props.update({k: v for k, v in body["properties"].items() if k != "schema"})
    required = ["schema", *(r for r in body.get("required", ()) if r != "schema")]
    return _jsonable(
        {
            "$schema": "https://json-schema.org/draft/2020-12/schema",
            "$id": cls.schema_id(),
            "title": cls.__name__,
            "description": (cls.__doc__ or "").strip(),
            "type": "object",
            "properties": props,
            "required": required,
            "additionalProperties": False,
        }
    )
