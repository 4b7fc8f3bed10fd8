"""The sma wire message types: msgspec Structs whose annotations are the contract.

Each type carries its bounds in ``Meta`` annotations, forbids unknown fields and is tagged by a
``schema`` field (``sma.<type>/<major>``) that msgspec writes first on encode and checks on
decode. The same definitions give the validation (:mod:`contract.codec`), the JSON Schemas in
the MCAP channels and :func:`field_specs`, the plain description that column readers and
clamping senders use, so a bound is written once. Names carry units (``tension_n``,
``voltage_v``); timestamps are integer nanoseconds.

Structs validate when decoded, not when constructed; :func:`contract.codec.encode` therefore
validates what it encodes. Sequences are stored as tuples (a list given to the constructor is
converted), so a message compares equal to its decoded copy.
"""

from __future__ import annotations

import math
import sys
import typing
from dataclasses import dataclass
from typing import Annotated, Any, ClassVar, Literal

import msgspec
from msgspec import Meta

from contract.keys import FLEET_RE, MAX_SET_ID, SUPERVISOR_ID_RE

SCHEMA_MAJOR = 1

# Hard wire-level bounds (physical plausibility). Per-set limits are stricter and are checked
# by the agent, which rejects an out-of-limit setpoint with an event.
MAX_TENSION_N = 100.0
MAX_VOLTAGE_V = 7.0

I64_MAX = 2**63 - 1
_FMAX = sys.float_info.max

# --------------------------------------------------------------------------- field types

Fleet = Annotated[str, Meta(pattern=FLEET_RE.pattern)]
SetId = Annotated[int, Meta(ge=0, le=MAX_SET_ID)]
Count = Annotated[int, Meta(ge=0, le=I64_MAX)]  # sequence numbers, counters
TimeNs = Annotated[int, Meta(ge=0, le=I64_MAX)]  # integer nanoseconds since the epoch
Mode = Literal["unconfigured", "inactive", "active", "identifying", "safe", "fault"]
CommandName = Literal["arm", "disarm", "estop", "reset", "identify", "configure", "apply_model"]
EventKind = Literal["lifecycle", "rejected", "fault", "ack", "nack", "info", "lost", "found"]
Level = Literal["debug", "info", "warning", "error"]
Text = Annotated[str, Meta(max_length=2000)]
_MAX_ITEM_LEN = 200  # the longest string in a list (fault names)
Faults = Annotated[tuple[Annotated[str, Meta(max_length=_MAX_ITEM_LEN)], ...], Meta(max_length=32)]
Args = Annotated[dict[str, Any], Meta(max_length=64)]
# the supervisor session that sent a setpoint or command (its token carries the same id)
SupervisorId = Annotated[str, Meta(pattern=SUPERVISOR_ID_RE.pattern, max_length=32)]
# an output command's HMAC-SHA256 tag, hex (contract.ao_auth); empty: untagged (refused by
# the simulated plant)
AoMac = Annotated[str, Meta(pattern=r"^([0-9a-f]{64})?$", max_length=64)]


def _num(lo: float, hi: float) -> Any:
    """A finite float within [lo, hi] (msgspec rejects NaN, inf and out-of-range values)."""
    return Annotated[float, Meta(ge=lo, le=hi)]


def _floats(max_items: int) -> Any:
    """A tuple of at most ``max_items`` finite floats."""
    finite = Annotated[float, Meta(ge=-_FMAX, le=_FMAX)]
    return Annotated[tuple[finite, ...], Meta(max_length=max_items)]


Tension = _num(0.0, MAX_TENSION_N)
Voltage = _num(0.0, MAX_VOLTAGE_V)
MeasuredTension = _num(-1e6, 1e6)
ControlVoltage = _num(-1e3, 1e3)  # feedforward / feedback parts before the output stage
Temperature = _num(-300.0, 5000.0)
Fraction = _num(0.0, 1.0)

MODES: tuple[str, ...] = typing.get_args(Mode)
COMMANDS: tuple[str, ...] = typing.get_args(CommandName)
EVENT_KINDS: tuple[str, ...] = typing.get_args(EventKind)
LEVELS: tuple[str, ...] = typing.get_args(Level)


# --------------------------------------------------------------------------- messages


class Message(
    msgspec.Struct, frozen=True, forbid_unknown_fields=True, tag_field="schema", kw_only=True
):
    """Base of all wire messages. ``TYPE`` names the schema, ``t_ns`` is the sender's clock."""

    TYPE: ClassVar[str] = ""

    @classmethod
    def schema_id(cls) -> str:
        return f"sma.{cls.TYPE}/{SCHEMA_MAJOR}"

    @classmethod
    def clamped(cls, **values: Any) -> Any:
        """Build a message from measured values: every bounded float is forced into its
        field's bounds (non-finite becomes 0, then bounded), lists of strings are cut to the
        field's item and length limits. For senders that must publish whatever the loop
        measured; a value of the wrong kind still fails in :func:`contract.codec.encode`."""
        plan = _CLAMP_PLANS.get(cls)
        if plan is None:
            plan = _CLAMP_PLANS[cls] = _clamp_plan(cls)
        floats, str_lists = plan
        for name, lo, hi in floats:  # FieldSpec.clamp, inlined (State is built every tick)
            if name not in values:
                continue
            v = values[name]
            if type(v) is not float:
                if isinstance(v, bool) or not isinstance(v, (int, float)):
                    v = 0.0
                v = float(v)
            if v - v != 0.0:  # NaN or infinite
                v = 0.0
            values[name] = lo if v < lo else (hi if v > hi else v)
        for name, max_len in str_lists:
            if name not in values:
                continue
            n = max_len if max_len is not None else len(values[name])
            values[name] = tuple(str(x)[:_MAX_ITEM_LEN] for x in values[name])[:n]
        return cls(**values)

    def to_dict(self) -> dict[str, Any]:
        """The message as a JSON-ready dict (``schema`` first, sequences as lists)."""
        d: dict[str, Any] = {"schema": self.schema_id()}
        for name in self.__struct_fields__:
            v = getattr(self, name)
            d[name] = list(v) if isinstance(v, tuple) else v
        return d


_CLAMP_PLANS: dict[type, tuple[tuple, tuple]] = {}


def _clamp_plan(cls: type[Message]) -> tuple[tuple, tuple]:
    """What :meth:`Message.clamped` forces: (name, lo, hi) per bounded float field (bounds as
    in :meth:`FieldSpec.clamp`), (name, max_len) per list of strings."""
    floats = []
    str_lists = []
    for spec in field_specs(cls):
        if spec.kind == "float":
            lo = -_FMAX if spec.lo is None else float(spec.lo)
            hi = _FMAX if spec.hi is None else float(spec.hi)
            floats.append((spec.name, lo, hi))
        elif spec.kind == "list" and spec.item == "str":
            str_lists.append((spec.name, spec.max_len))
    return tuple(floats), tuple(str_lists)


def _tuples(msg: Message, names: tuple[str, ...]) -> None:
    """Store list arguments as tuples (hashable, equal to the decoded message)."""
    for name in names:
        v = getattr(msg, name)
        if type(v) is list:
            msgspec.structs.force_setattr(msg, name, tuple(v))


def _tag(type_name: str) -> str:
    return f"sma.{type_name}/{SCHEMA_MAJOR}"


class Setpoint(Message, tag=_tag("setpoint")):
    """Supervisor -> agent: desired boundary tension of one set."""

    TYPE: ClassVar[str] = "setpoint"
    fleet: Fleet
    set_id: SetId
    seq: Count
    t_ns: TimeNs
    tension_n: Tension
    plan_t_ns: TimeNs = 0
    supervisor_id: SupervisorId = ""


class Command(Message, tag=_tag("command")):
    """Supervisor -> agent: a lifecycle or configuration command, acknowledged by an event."""

    TYPE: ClassVar[str] = "command"
    fleet: Fleet
    set_id: SetId
    seq: Count
    t_ns: TimeNs
    cmd: CommandName
    args: Args = {}
    supervisor_id: SupervisorId = ""


class State(Message, tag=_tag("state")):
    """Agent -> all: one control tick (or a decimated one)."""

    TYPE: ClassVar[str] = "state"
    fleet: Fleet
    set_id: SetId
    seq: Count
    t_ns: TimeNs
    mode: Mode
    setpoint_n: Tension
    tension_n: MeasuredTension
    voltage_v: Voltage
    u_ff_v: ControlVoltage = 0.0
    u_fb_v: ControlVoltage = 0.0
    temperature_c: Temperature = 0.0
    faults: Faults = ()
    missed_deadlines: Count = 0
    rejected_inputs: Count = 0
    setpoint_seq: Count = 0

    def __post_init__(self) -> None:
        _tuples(self, ("faults",))


class Event(Message, tag=_tag("event")):
    """Agent -> all: lifecycle change, rejected input, fault, command ack."""

    TYPE: ClassVar[str] = "event"
    fleet: Fleet
    set_id: SetId
    seq: Count
    t_ns: TimeNs
    kind: EventKind
    message: Text
    level: Level = "info"
    detail: Args = {}


class SupervisorEvent(Message, tag=_tag("supervisor_event")):
    """Supervisor -> all: plan progress, lost/found sets, policy decisions."""

    TYPE: ClassVar[str] = "supervisor_event"
    fleet: Fleet
    seq: Count
    t_ns: TimeNs
    kind: Annotated[str, Meta(max_length=64)]
    message: Text
    level: Level = "info"
    detail: Args = {}


class DaqAo(Message, tag=_tag("daq_ao")):
    """Agent -> simulated fleet: the analog output (converter command) of one set."""

    TYPE: ClassVar[str] = "daq_ao"
    set_id: SetId
    seq: Count
    t_ns: TimeNs
    voltage_v: Voltage
    mac: AoMac = ""  # the set's owner's tag (contract.ao_auth)


class DaqAi(Message, tag=_tag("daq_ai")):
    """Simulated fleet -> agent: the strain-gauge amplifier voltage of one set (and sim truth)."""

    TYPE: ClassVar[str] = "daq_ai"
    set_id: SetId
    seq: Count
    t_ns: TimeNs
    gauge_v: _num(-100.0, 100.0)
    true_tension_n: MeasuredTension = 0.0
    true_temperature_c: Temperature = 0.0
    faults: Faults = ()

    def __post_init__(self) -> None:
        _tuples(self, ("faults",))


class MembraneState(Message, tag=_tag("membrane_state")):
    """Simulated fleet -> all: the film's wrinkle state and a coarse stress summary."""

    TYPE: ClassVar[str] = "membrane_state"
    fleet: Fleet
    seq: Count
    t_ns: TimeNs
    tensions_n: _floats(MAX_SET_ID + 1)
    wrinkled_fraction: Fraction
    interior_wrinkled_fraction: Fraction
    edge_wrinkled_fraction: Fraction
    interior_tension_cv: _num(0.0, 1e6)
    converged: bool
    passes: Annotated[int, Meta(ge=0, le=10_000)]
    # coarse grid of the major principal stress (Pa), row-major, grid_n x grid_n; may be empty
    grid_n: Annotated[int, Meta(ge=0, le=256)] = 0
    stress_grid_pa: _floats(256 * 256) = ()
    wrinkle_grid: _floats(256 * 256) = ()

    def __post_init__(self) -> None:
        _tuples(self, ("tensions_n", "stress_grid_pa", "wrinkle_grid"))


# --------------------------------------------------------------------------- host batches
# A host process (``sma-agent host``) runs every set of one DAQ device: one DaqAoBatch /
# DaqAiBatch per device and tick instead of one DaqAo / DaqAi per set, and one SetpointBatch per
# host and plan tick beside the per-set Setpoint key (which stays for one-off commands).

MAX_CHANNELS = 256  # channels of one device group
DeviceName = Annotated[str, Meta(pattern=r"^[A-Za-z0-9_-]{1,64}$")]
SetIds = Annotated[tuple[SetId, ...], Meta(max_length=MAX_CHANNELS)]


def _per_channel(item: Any) -> Any:
    return Annotated[tuple[item, ...], Meta(max_length=MAX_CHANNELS)]


def _same_length(msg: Message, *names: str) -> None:
    n = len(msg.set_ids)  # type: ignore[attr-defined]
    for k in names:
        if len(getattr(msg, k)) != n:
            raise ValueError(f"{k} has {len(getattr(msg, k))} items, set_ids has {n}")
    if len(set(msg.set_ids)) != n:  # type: ignore[attr-defined]
        raise ValueError("set_ids repeat")


class DaqAoBatch(Message, tag=_tag("daq_ao_batch")):
    """Host -> simulated fleet: the analog outputs of every set on one device, one tick."""

    TYPE: ClassVar[str] = "daq_ao_batch"
    fleet: Fleet
    device: DeviceName
    seq: Count
    t_ns: TimeNs
    set_ids: SetIds
    voltage_v: _per_channel(Voltage)
    mac: AoMac = ""  # the device's owner's tag (contract.ao_auth)

    def __post_init__(self) -> None:
        _tuples(self, ("set_ids", "voltage_v"))
        _same_length(self, "voltage_v")


class DaqAiBatch(Message, tag=_tag("daq_ai_batch")):
    """Simulated fleet -> host: the gauge voltages of every set on one device (and sim truth)."""

    TYPE: ClassVar[str] = "daq_ai_batch"
    fleet: Fleet
    device: DeviceName
    seq: Count
    t_ns: TimeNs
    set_ids: SetIds
    gauge_v: _per_channel(_num(-100.0, 100.0))
    true_tension_n: _per_channel(MeasuredTension)
    true_temperature_c: _per_channel(Temperature)
    faults: _per_channel(Faults)

    def __post_init__(self) -> None:
        _tuples(self, ("set_ids", "gauge_v", "true_tension_n", "true_temperature_c"))
        if type(self.faults) is list:
            msgspec.structs.force_setattr(self, "faults", tuple(tuple(f) for f in self.faults))
        _same_length(self, "gauge_v", "true_tension_n", "true_temperature_c", "faults")


class SetpointBatch(Message, tag=_tag("setpoint_batch")):
    """Supervisor -> host: one plan tick's setpoints for the host's sets, each with its own
    per-set sequence number (the agent's stale/duplicate filter is the per-set key's)."""

    TYPE: ClassVar[str] = "setpoint_batch"
    fleet: Fleet
    host: DeviceName
    seq: Count
    t_ns: TimeNs
    set_ids: SetIds
    seqs: _per_channel(Count)
    tension_n: _per_channel(Tension)
    plan_t_ns: TimeNs = 0
    supervisor_id: SupervisorId = ""  # the session that sent it (as on Setpoint)

    def __post_init__(self) -> None:
        _tuples(self, ("set_ids", "seqs", "tension_n"))
        _same_length(self, "seqs", "tension_n")


class MembraneSense(Message, tag=_tag("membrane_sense")):
    """Simulated (or real) membrane sensor -> supervisor: only what the sensor measures.

    ``points_m``: per rosette ``[x, y]`` (m from the film centre), flattened;
    ``strains_microstrain``: per rosette the elastic strain ``[exx, eyy, gxy]`` (engineering
    shear), flattened; ``wrinkle_grid``: wrinkled area fraction per cell, row = y,
    ``grid_n`` x ``grid_n``; ``t_ns``: the sample time. No stress field, no disturbance.
    """

    TYPE: ClassVar[str] = "membrane_sense"
    fleet: Fleet
    seq: Count
    t_ns: TimeNs
    points_m: _floats(2 * 256)
    strains_microstrain: _floats(3 * 256)
    grid_n: Annotated[int, Meta(ge=0, le=64)] = 0
    wrinkle_grid: _floats(64 * 64) = ()
    side_m: _num(1e-3, 100.0) = 0.5

    def __post_init__(self) -> None:
        _tuples(self, ("points_m", "strains_microstrain", "wrinkle_grid"))
        n = len(self.points_m) // 2
        if n == 0 or len(self.points_m) != 2 * n or len(self.strains_microstrain) != 3 * n:
            raise ValueError("points_m / strains_microstrain lengths disagree")
        if len(self.wrinkle_grid) != self.grid_n * self.grid_n:
            raise ValueError("wrinkle_grid is not grid_n x grid_n")
        if any(not 0.0 <= w <= 1.0 for w in self.wrinkle_grid):
            raise ValueError("wrinkle_grid fractions must lie in [0, 1]")


MESSAGE_TYPES: dict[str, type[Message]] = {
    cls.TYPE: cls
    for cls in (
        Setpoint,
        Command,
        State,
        Event,
        SupervisorEvent,
        DaqAo,
        DaqAi,
        MembraneState,
        DaqAoBatch,
        DaqAiBatch,
        SetpointBatch,
        MembraneSense,
    )
}


# --------------------------------------------------------------------------- field specs


@dataclass(frozen=True, slots=True)
class FieldSpec:
    """One field of a message type, read from its Struct annotations.

    ``kind`` is ``int``, ``float``, ``str``, ``enum``, ``bool``, ``list`` or ``dict``;
    ``lo``/``hi`` are the inclusive bounds of numbers (None if unbounded); ``enum`` the allowed
    strings; ``max_len`` the longest string / list / object; ``item`` the kind of list items.
    """

    name: str
    kind: str
    required: bool
    default: Any = None
    lo: float | None = None
    hi: float | None = None
    enum: tuple[str, ...] = ()
    max_len: int | None = None
    item: str | None = None

    def clamp(self, v: Any, default: float = 0.0) -> float:
        """``v`` as a finite float inside this field's bounds; a non-finite or non-numeric
        ``v`` becomes ``default`` (itself forced into the bounds)."""
        lo = -_FMAX if self.lo is None else self.lo
        hi = _FMAX if self.hi is None else self.hi
        if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
            v = default
        return float(min(max(float(v), lo), hi))


def _kind(t: msgspec.inspect.Type) -> str:
    mi = msgspec.inspect
    if isinstance(t, mi.BoolType):
        return "bool"
    if isinstance(t, mi.IntType):
        return "int"
    if isinstance(t, mi.FloatType):
        return "float"
    if isinstance(t, mi.StrType):
        return "str"
    if isinstance(t, mi.LiteralType):
        return "enum"
    if isinstance(t, (mi.VarTupleType, mi.ListType)):
        return "list"
    if isinstance(t, mi.DictType):
        return "dict"
    raise TypeError(f"no field kind for {t!r}")


def _spec(f: msgspec.inspect.Field, annotation: Any) -> FieldSpec:
    t = f.type
    kind = _kind(t)
    enum = typing.get_args(annotation) if kind == "enum" else ()  # declared order
    lo = getattr(t, "ge", None) if kind in ("int", "float") else None
    hi = getattr(t, "le", None) if kind in ("int", "float") else None
    default = f.default if f.default is not msgspec.NODEFAULT else None
    if f.default_factory is not msgspec.NODEFAULT:
        default = f.default_factory()
    return FieldSpec(
        name=f.name,
        kind=kind,
        required=f.required,
        default=default,
        lo=lo,
        hi=hi,
        enum=enum,
        max_len=getattr(t, "max_length", None),
        item=_kind(t.item_type) if kind == "list" else None,
    )


_SPECS: dict[type[Message], tuple[FieldSpec, ...]] = {}


def field_specs(cls: type[Message] | str) -> tuple[FieldSpec, ...]:
    """The fields of a message type (class or type name) in wire order, without ``schema``."""
    if isinstance(cls, str):
        cls = MESSAGE_TYPES[cls]
    specs = _SPECS.get(cls)
    if specs is None:
        info = msgspec.inspect.type_info(cls)
        hints = typing.get_type_hints(cls)
        specs = tuple(_spec(f, hints[f.name]) for f in info.fields)  # type: ignore[attr-defined]
        _SPECS[cls] = specs
    return specs
