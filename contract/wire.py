"""The wire contract: zenoh key expressions, message types, schema version, encode/validate/decode.

Every process imports this module and nothing else defines a key or a message layout. Messages
are JSON objects with a ``schema`` field (``sma.<type>/<major>``) and integer-nanosecond
timestamps; each type also has a JSON Schema (:func:`json_schema`) that goes into the MCAP
channel. Validation is hand-rolled from the same field specs (jsonschema is too slow for the
control path) and a test checks both agree.
"""

from __future__ import annotations

import dataclasses
import json
import math
import re
from dataclasses import dataclass, field
from typing import Any, ClassVar

SCHEMA_MAJOR = 1
MAX_PAYLOAD_BYTES = 64 * 1024
MAX_SET_ID = 999
FLEET_RE = re.compile(r"^[A-Za-z0-9_-]{1,64}$")
# a supervisor instance id (random hex, one per supervisor session); "" = an unnamed
# supervisor (the plain token key, kept for tools and tests that predate instance ids)
SUPERVISOR_ID_RE = re.compile(r"^[0-9a-f]{0,32}$")

# Hard wire-level bounds (physical plausibility). Per-set limits are stricter and are checked
# by the agent, which rejects an out-of-limit setpoint with an event.
MAX_TENSION_N = 100.0
MAX_VOLTAGE_V = 7.0

COMMANDS = ("arm", "disarm", "estop", "reset", "identify", "configure", "apply_model")
MODES = ("unconfigured", "inactive", "active", "identifying", "safe", "fault")
EVENT_KINDS = ("lifecycle", "rejected", "fault", "ack", "nack", "info", "lost", "found")
LEVELS = ("debug", "info", "warning", "error")


class WireError(ValueError):
    """A message that does not satisfy the contract; ``reason`` is short and human readable."""

    def __init__(self, msg_type: str, reason: str) -> None:
        super().__init__(f"invalid {msg_type} message: {reason}")
        self.msg_type = msg_type
        self.reason = reason


# --------------------------------------------------------------------------- key expressions


def check_fleet(fleet: str) -> str:
    """Return ``fleet`` if it is a valid fleet name (letters, digits, ``_``, ``-``)."""
    if not isinstance(fleet, str) or not FLEET_RE.match(fleet):
        raise ValueError(f"invalid fleet name {fleet!r}: use 1-64 of [A-Za-z0-9_-]")
    return fleet


def _sid(set_id: int) -> int:
    if isinstance(set_id, bool) or not isinstance(set_id, int) or not 0 <= set_id <= MAX_SET_ID:
        raise ValueError(f"invalid set id {set_id!r}: an integer 0..{MAX_SET_ID}")
    return set_id


def fleet_prefix(fleet: str) -> str:
    return f"sma/{check_fleet(fleet)}"


def setpoint_key(fleet: str, set_id: int) -> str:
    return f"{fleet_prefix(fleet)}/set/{_sid(set_id)}/setpoint"


def cmd_key(fleet: str, set_id: int) -> str:
    return f"{fleet_prefix(fleet)}/set/{_sid(set_id)}/cmd"


def state_key(fleet: str, set_id: int) -> str:
    return f"{fleet_prefix(fleet)}/set/{_sid(set_id)}/state"


def event_key(fleet: str, set_id: int) -> str:
    return f"{fleet_prefix(fleet)}/set/{_sid(set_id)}/event"


def model_key(fleet: str, set_id: int) -> str:
    return f"{fleet_prefix(fleet)}/set/{_sid(set_id)}/model"


def daq_ao_key(fleet: str, set_id: int) -> str:
    return f"{fleet_prefix(fleet)}/set/{_sid(set_id)}/daq/ao"


def daq_ai_key(fleet: str, set_id: int) -> str:
    return f"{fleet_prefix(fleet)}/set/{_sid(set_id)}/daq/ai"


def membrane_state_key(fleet: str) -> str:
    return f"{fleet_prefix(fleet)}/membrane/state"


def supervisor_event_key(fleet: str) -> str:
    return f"{fleet_prefix(fleet)}/supervisor/event"


def agent_alive_key(fleet: str, set_id: int) -> str:
    return f"{fleet_prefix(fleet)}/alive/agent/{_sid(set_id)}"


def supervisor_alive_key(fleet: str, supervisor_id: str = "") -> str:
    """The liveliness token of one supervisor session: ``.../alive/supervisor/<id>`` (the
    instance id every setpoint and command of that session carries), or the plain key."""
    base = f"{fleet_prefix(fleet)}/alive/supervisor"
    if not supervisor_id:
        return base
    if not isinstance(supervisor_id, str) or not SUPERVISOR_ID_RE.match(supervisor_id):
        raise ValueError(f"invalid supervisor id {supervisor_id!r}: up to 32 lowercase hex")
    return f"{base}/{supervisor_id}"


def supervisor_alive_any(fleet: str) -> str:
    """Every supervisor token of the fleet (plain and with instance ids)."""
    return f"{fleet_prefix(fleet)}/alive/supervisor/**"


def supervisor_id_of(key: str) -> str | None:
    """The instance id of a supervisor token key ("" for the plain key), None otherwise."""
    m = _ALIVE_RE.match(key)
    if m is None or m.group(3) is not None:
        return None
    return m.group(4) or ""


def all_keys(fleet: str) -> str:
    return f"{fleet_prefix(fleet)}/**"


_SET_KEY_RE = re.compile(
    r"^sma/([A-Za-z0-9_-]+)/set/(\d+)/(setpoint|cmd|state|event|model|daq/ao|daq/ai)$"
)
_FLEET_KEY_RE = re.compile(r"^sma/([A-Za-z0-9_-]+)/(membrane/state|supervisor/event)$")
_ALIVE_RE = re.compile(
    r"^sma/([A-Za-z0-9_-]+)/alive/(agent/(\d+)|supervisor(?:/([0-9a-f]{1,32}))?)$"
)

_TOPIC_TYPE = {
    "setpoint": "setpoint",
    "cmd": "command",
    "state": "state",
    "event": "event",
    "model": "model",
    "daq/ao": "daq_ao",
    "daq/ai": "daq_ai",
    "membrane/state": "membrane_state",
    "supervisor/event": "supervisor_event",
}


@dataclass(frozen=True, slots=True)
class KeyInfo:
    """What a concrete key expression addresses."""

    fleet: str
    topic: str  # e.g. "setpoint", "daq/ao", "membrane/state", "alive/agent"
    msg_type: str | None  # message type name, None for liveliness keys
    set_id: int | None = None


def parse_key(key: str) -> KeyInfo:
    """Classify a concrete key; raises ValueError for keys outside the contract."""
    if m := _SET_KEY_RE.match(key):
        return KeyInfo(m.group(1), m.group(3), _TOPIC_TYPE[m.group(3)], int(m.group(2)))
    if m := _FLEET_KEY_RE.match(key):
        return KeyInfo(m.group(1), m.group(2), _TOPIC_TYPE[m.group(2)])
    if m := _ALIVE_RE.match(key):
        if m.group(3) is not None:
            return KeyInfo(m.group(1), "alive/agent", None, int(m.group(3)))
        return KeyInfo(m.group(1), "alive/supervisor", None)
    raise ValueError(f"key {key!r} is not part of the sma wire contract")


# --------------------------------------------------------------------------- field specs


def _f(default: Any = dataclasses.MISSING, **meta: Any) -> Any:
    """A dataclass field with validation metadata (min, max, enum, max_len, items, max_items)."""
    if default is dataclasses.MISSING:
        return field(metadata=meta)
    if isinstance(default, (list, dict)):
        return field(default_factory=lambda d=default: type(d)(d), metadata=meta)
    return field(default=default, metadata=meta)


@dataclass(frozen=True, slots=True)
class Message:
    """Base of all wire messages. ``TYPE`` names the schema, ``t_ns`` is the sender's clock."""

    TYPE: ClassVar[str] = ""

    def __post_init__(self) -> None:
        # lists are stored as tuples so messages are hashable and compare equal after decode
        for f in dataclasses.fields(self):
            v = getattr(self, f.name)
            if isinstance(v, list):
                object.__setattr__(self, f.name, tuple(v))

    @classmethod
    def schema_id(cls) -> str:
        return f"sma.{cls.TYPE}/{SCHEMA_MAJOR}"

    def to_dict(self) -> dict[str, Any]:
        d = {"schema": self.schema_id()}
        for f in dataclasses.fields(self):
            v = getattr(self, f.name)
            d[f.name] = list(v) if isinstance(v, tuple) else v
        return d


_I64 = 2**63 - 1


@dataclass(frozen=True, slots=True)
class Setpoint(Message):
    """Supervisor -> agent: desired boundary tension of one set."""

    TYPE: ClassVar[str] = "setpoint"
    fleet: str = _f(pattern="fleet")
    set_id: int = _f(min=0, max=MAX_SET_ID)
    seq: int = _f(min=0, max=_I64)
    t_ns: int = _f(min=0, max=_I64)
    tension_n: float = _f(min=0.0, max=MAX_TENSION_N)
    plan_t_ns: int = _f(0, min=0, max=_I64)
    supervisor_id: str = _f("", max_len=32, pattern="supervisor_id")  # the sending session


@dataclass(frozen=True, slots=True)
class Command(Message):
    """Supervisor -> agent: a lifecycle or configuration command, acknowledged by an event."""

    TYPE: ClassVar[str] = "command"
    fleet: str = _f(pattern="fleet")
    set_id: int = _f(min=0, max=MAX_SET_ID)
    seq: int = _f(min=0, max=_I64)
    t_ns: int = _f(min=0, max=_I64)
    cmd: str = _f(enum=COMMANDS)
    args: dict = _f({}, max_items=64)
    supervisor_id: str = _f("", max_len=32, pattern="supervisor_id")  # the sending session


@dataclass(frozen=True, slots=True)
class State(Message):
    """Agent -> all: one control tick (or a decimated one)."""

    TYPE: ClassVar[str] = "state"
    fleet: str = _f(pattern="fleet")
    set_id: int = _f(min=0, max=MAX_SET_ID)
    seq: int = _f(min=0, max=_I64)
    t_ns: int = _f(min=0, max=_I64)
    mode: str = _f(enum=MODES)
    setpoint_n: float = _f(min=0.0, max=MAX_TENSION_N)
    tension_n: float = _f(min=-1e6, max=1e6)
    voltage_v: float = _f(min=0.0, max=MAX_VOLTAGE_V)
    u_ff_v: float = _f(0.0, min=-1e3, max=1e3)
    u_fb_v: float = _f(0.0, min=-1e3, max=1e3)
    temperature_c: float = _f(0.0, min=-300.0, max=5000.0)
    faults: list = _f([], items="str", max_items=32)
    missed_deadlines: int = _f(0, min=0, max=_I64)
    rejected_inputs: int = _f(0, min=0, max=_I64)
    setpoint_seq: int = _f(0, min=0, max=_I64)


@dataclass(frozen=True, slots=True)
class Event(Message):
    """Agent -> all: lifecycle change, rejected input, fault, command ack."""

    TYPE: ClassVar[str] = "event"
    fleet: str = _f(pattern="fleet")
    set_id: int = _f(min=0, max=MAX_SET_ID)
    seq: int = _f(min=0, max=_I64)
    t_ns: int = _f(min=0, max=_I64)
    kind: str = _f(enum=EVENT_KINDS)
    message: str = _f(max_len=2000)
    level: str = _f("info", enum=LEVELS)
    detail: dict = _f({}, max_items=64)


@dataclass(frozen=True, slots=True)
class SupervisorEvent(Message):
    """Supervisor -> all: plan progress, lost/found sets, policy decisions."""

    TYPE: ClassVar[str] = "supervisor_event"
    fleet: str = _f(pattern="fleet")
    seq: int = _f(min=0, max=_I64)
    t_ns: int = _f(min=0, max=_I64)
    kind: str = _f(max_len=64)
    message: str = _f(max_len=2000)
    level: str = _f("info", enum=LEVELS)
    detail: dict = _f({}, max_items=64)


@dataclass(frozen=True, slots=True)
class DaqAo(Message):
    """Agent -> simulated fleet: the analog output (converter command) of one set."""

    TYPE: ClassVar[str] = "daq_ao"
    set_id: int = _f(min=0, max=MAX_SET_ID)
    seq: int = _f(min=0, max=_I64)
    t_ns: int = _f(min=0, max=_I64)
    voltage_v: float = _f(min=0.0, max=MAX_VOLTAGE_V)


@dataclass(frozen=True, slots=True)
class DaqAi(Message):
    """Simulated fleet -> agent: the strain-gauge amplifier voltage of one set (and sim truth)."""

    TYPE: ClassVar[str] = "daq_ai"
    set_id: int = _f(min=0, max=MAX_SET_ID)
    seq: int = _f(min=0, max=_I64)
    t_ns: int = _f(min=0, max=_I64)
    gauge_v: float = _f(min=-100.0, max=100.0)
    true_tension_n: float = _f(0.0, min=-1e6, max=1e6)
    true_temperature_c: float = _f(0.0, min=-300.0, max=5000.0)
    faults: list = _f([], items="str", max_items=32)


@dataclass(frozen=True, slots=True)
class MembraneState(Message):
    """Simulated fleet -> all: the film's wrinkle state and a coarse stress summary."""

    TYPE: ClassVar[str] = "membrane_state"
    fleet: str = _f(pattern="fleet")
    seq: int = _f(min=0, max=_I64)
    t_ns: int = _f(min=0, max=_I64)
    tensions_n: list = _f(items="float", max_items=MAX_SET_ID + 1)
    wrinkled_fraction: float = _f(min=0.0, max=1.0)
    interior_wrinkled_fraction: float = _f(min=0.0, max=1.0)
    edge_wrinkled_fraction: float = _f(min=0.0, max=1.0)
    interior_tension_cv: float = _f(min=0.0, max=1e6)
    converged: bool = _f()
    passes: int = _f(min=0, max=10_000)
    # coarse grid of the major principal stress (Pa), row-major, grid_n x grid_n; may be empty
    grid_n: int = _f(0, min=0, max=256)
    stress_grid_pa: list = _f([], items="float", max_items=256 * 256)
    wrinkle_grid: list = _f([], items="float", max_items=256 * 256)


MESSAGE_TYPES: dict[str, type[Message]] = {
    cls.TYPE: cls
    for cls in (Setpoint, Command, State, Event, SupervisorEvent, DaqAo, DaqAi, MembraneState)
}


# --------------------------------------------------------------------------- validation


def _check_value(msg_type: str, name: str, ftype: Any, meta: dict, v: Any) -> Any:
    def bad(why: str) -> WireError:
        return WireError(msg_type, f"field {name!r} {why}")

    tname = ftype if isinstance(ftype, str) else getattr(ftype, "__name__", str(ftype))
    if tname == "int":
        if isinstance(v, bool) or not isinstance(v, int):
            raise bad(f"must be an integer, got {type(v).__name__}")
    elif tname == "float":
        if isinstance(v, bool) or not isinstance(v, (int, float)):
            raise bad(f"must be a number, got {type(v).__name__}")
        v = float(v)
        if not math.isfinite(v):
            raise bad("must be finite")
    elif tname == "str":
        if not isinstance(v, str):
            raise bad(f"must be a string, got {type(v).__name__}")
        if "max_len" in meta and len(v) > meta["max_len"]:
            raise bad(f"is longer than {meta['max_len']} characters")
        if meta.get("pattern") == "fleet" and not FLEET_RE.match(v):
            raise bad("is not a valid fleet name")
        if meta.get("pattern") == "supervisor_id" and not SUPERVISOR_ID_RE.match(v):
            raise bad("is not a supervisor instance id (up to 32 lowercase hex)")
        if "enum" in meta and v not in meta["enum"]:
            raise bad(f"must be one of {', '.join(meta['enum'])}, got {v!r}")
    elif tname == "bool":
        if not isinstance(v, bool):
            raise bad(f"must be true or false, got {type(v).__name__}")
    elif tname == "list":
        if not isinstance(v, list):
            raise bad(f"must be a list, got {type(v).__name__}")
        if len(v) > meta.get("max_items", 1 << 30):
            raise bad(f"has more than {meta['max_items']} items")
        item = meta.get("items")
        if item == "float":
            for x in v:
                if isinstance(x, bool) or not isinstance(x, (int, float)) or not math.isfinite(x):
                    raise bad("must hold finite numbers only")
            v = [float(x) for x in v]
        elif item == "str":
            for x in v:
                if not isinstance(x, str) or len(x) > 200:
                    raise bad("must hold short strings only")
        v = tuple(v)
    elif tname == "dict":
        if not isinstance(v, dict):
            raise bad(f"must be an object, got {type(v).__name__}")
        if len(v) > meta.get("max_items", 1 << 30):
            raise bad(f"has more than {meta['max_items']} entries")
    if "min" in meta and tname in ("int", "float") and v < meta["min"]:
        raise bad(f"is {v}, below the minimum {meta['min']}")
    if "max" in meta and tname in ("int", "float") and v > meta["max"]:
        raise bad(f"is {v}, above the maximum {meta['max']}")
    return v


def validate(msg_type: str, obj: Any) -> Message:
    """Check a decoded JSON object against the contract and build the message."""
    cls = MESSAGE_TYPES.get(msg_type)
    if cls is None:
        raise WireError(msg_type, "unknown message type")
    if not isinstance(obj, dict):
        raise WireError(msg_type, f"must be a JSON object, got {type(obj).__name__}")
    schema = obj.get("schema")
    if schema != cls.schema_id():
        if isinstance(schema, str) and schema.startswith(f"sma.{msg_type}/"):
            raise WireError(
                msg_type, f"unsupported schema version {schema!r}, expected {cls.schema_id()!r}"
            )
        raise WireError(msg_type, f"schema must be {cls.schema_id()!r}, got {schema!r}")
    kwargs = {}
    names = set()
    for f in dataclasses.fields(cls):
        names.add(f.name)
        if f.name not in obj:
            if f.default is dataclasses.MISSING and f.default_factory is dataclasses.MISSING:
                raise WireError(msg_type, f"missing field {f.name!r}")
            continue
        kwargs[f.name] = _check_value(msg_type, f.name, f.type, f.metadata, obj[f.name])
    extra = set(obj) - names - {"schema"}
    if extra:
        raise WireError(msg_type, f"unknown field(s) {', '.join(sorted(map(str, extra)))}")
    return cls(**kwargs)


def encode(msg: Message) -> bytes:
    """Serialise a message to compact JSON bytes (validated, so no invalid message leaves)."""
    d = msg.to_dict()
    validate(msg.TYPE, d)
    return json.dumps(d, separators=(",", ":"), allow_nan=False).encode()


def decode(msg_type: str, payload: bytes | bytearray | memoryview | str) -> Message:
    """Parse and validate bytes received for ``msg_type``; raises WireError with the reason."""
    if isinstance(payload, (bytes, bytearray, memoryview)):
        if len(payload) > MAX_PAYLOAD_BYTES:
            raise WireError(
                msg_type, f"payload of {len(payload)} bytes exceeds {MAX_PAYLOAD_BYTES}"
            )
        try:
            text = bytes(payload).decode("utf-8")
        except UnicodeDecodeError as e:
            raise WireError(msg_type, f"not UTF-8: {e}") from None
    else:
        text = payload
        if len(text) > MAX_PAYLOAD_BYTES:
            raise WireError(msg_type, f"payload exceeds {MAX_PAYLOAD_BYTES} bytes")

    def _no_const(c: str) -> Any:
        raise WireError(msg_type, f"non-standard JSON constant {c}")

    try:
        obj = json.loads(text, parse_constant=_no_const)
    except WireError:
        raise
    except (ValueError, RecursionError) as e:
        raise WireError(msg_type, f"not JSON: {e}") from None
    return validate(msg_type, obj)


def decode_for_key(key: str, payload: bytes) -> Message:
    """Decode a sample by its key; also checks that the key's set id matches the message's."""
    try:
        info = parse_key(key)
    except ValueError as e:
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
    return msg


# --------------------------------------------------------------------------- JSON Schema


def json_schema(msg_type: str) -> dict[str, Any]:
    """The JSON Schema (draft 2020-12) of a message type, as stored in MCAP channels."""
    cls = MESSAGE_TYPES[msg_type]
    props: dict[str, Any] = {"schema": {"const": cls.schema_id()}}
    required = ["schema"]
    for f in dataclasses.fields(cls):
        meta = f.metadata
        tname = f.type if isinstance(f.type, str) else f.type.__name__
        p: dict[str, Any] = {
            "int": {"type": "integer"},
            "float": {"type": "number"},
            "str": {"type": "string"},
            "bool": {"type": "boolean"},
            "list": {"type": "array"},
            "dict": {"type": "object"},
        }[tname]
        if "min" in meta:
            p["minimum"] = meta["min"]
        if "max" in meta:
            p["maximum"] = meta["max"]
        if "enum" in meta:
            p["enum"] = list(meta["enum"])
        if "max_len" in meta:
            p["maxLength"] = meta["max_len"]
        if meta.get("pattern") == "fleet":
            p["pattern"] = FLEET_RE.pattern
        elif meta.get("pattern") == "supervisor_id":
            p["pattern"] = SUPERVISOR_ID_RE.pattern
        if tname == "list":
            p["maxItems"] = meta.get("max_items", 1 << 30)
            if meta.get("items") == "float":
                p["items"] = {"type": "number"}
            elif meta.get("items") == "str":
                p["items"] = {"type": "string", "maxLength": 200}
        if tname == "dict" and "max_items" in meta:
            p["maxProperties"] = meta["max_items"]
        props[f.name] = p
        if f.default is dataclasses.MISSING and f.default_factory is dataclasses.MISSING:
            required.append(f.name)
    return {
        "$schema": "https://json-schema.org/draft/2020-12/schema",
        "$id": cls.schema_id(),
        "title": cls.__name__,
        "description": (cls.__doc__ or "").strip(),
        "type": "object",
        "properties": props,
        "required": required,
        "additionalProperties": False,
    }
