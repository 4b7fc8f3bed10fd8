"""Zenoh key expressions of the sma wire contract, concrete and wildcard, and their parser.

Nothing outside this module spells a key: publishers, subscribers, queryables, ACL rules and
the recorder all build their key expressions here, so a topic is renamed in one place.
Layout: ``sma/<fleet>/set/<id>/<topic>`` per set, ``sma/<fleet>/<topic>`` per fleet and
``sma/<fleet>/alive/...`` for liveliness tokens.
"""

from __future__ import annotations

import functools
import re
from dataclasses import dataclass

MAX_SET_ID = 999
FLEET_RE = re.compile(r"^[A-Za-z0-9_-]{1,64}$")

# per-set topic -> message type name (None: not a wire message, e.g. the model queryable)
SET_TOPICS = {
    "setpoint": "setpoint",
    "cmd": "command",
    "state": "state",
    "event": "event",
    "model": "model",
    "daq/ao": "daq_ao",
    "daq/ai": "daq_ai",
}
FLEET_TOPICS = {
    "membrane/state": "membrane_state",
    "membrane/sense": "membrane_sense",
    "supervisor/event": "supervisor_event",
    "sim/event": "event",  # the simulated plant's events (refused output commands), per set id
}
# host batches: sma/<fleet>/device/<device>/daq/{ao,ai}, sma/<fleet>/host/<host>/setpoints
NAME_RE = re.compile(r"^[A-Za-z0-9_-]{1,64}$")
GROUP_TOPICS = {
    ("device", "daq/ao"): "daq_ao_batch",
    ("device", "daq/ai"): "daq_ai_batch",
    ("host", "setpoints"): "setpoint_batch",
}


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


# --------------------------------------------------------------------------- concrete keys


def _set_key(fleet: str, set_id: int, topic: str) -> str:
    return f"{fleet_prefix(fleet)}/set/{_sid(set_id)}/{topic}"


def setpoint_key(fleet: str, set_id: int) -> str:
    return _set_key(fleet, set_id, "setpoint")


def cmd_key(fleet: str, set_id: int) -> str:
    return _set_key(fleet, set_id, "cmd")


def state_key(fleet: str, set_id: int) -> str:
    return _set_key(fleet, set_id, "state")


def event_key(fleet: str, set_id: int) -> str:
    return _set_key(fleet, set_id, "event")


def model_key(fleet: str, set_id: int) -> str:
    return _set_key(fleet, set_id, "model")


def daq_ao_key(fleet: str, set_id: int) -> str:
    return _set_key(fleet, set_id, "daq/ao")


def daq_ai_key(fleet: str, set_id: int) -> str:
    return _set_key(fleet, set_id, "daq/ai")


def membrane_state_key(fleet: str) -> str:
    return f"{fleet_prefix(fleet)}/membrane/state"


def membrane_sense_key(fleet: str) -> str:
    """The membrane sensor's frames (MembraneSense); ``membrane/state`` is the simulator's
    truth, for scoring and viewing only."""
    return f"{fleet_prefix(fleet)}/membrane/sense"


def supervisor_event_key(fleet: str) -> str:
    return f"{fleet_prefix(fleet)}/supervisor/event"


def sim_event_key(fleet: str) -> str:
    """The simulated plant's Events (an output command it refused names its set in
    ``set_id``); a channel of its own, so the agents' event sequences stay theirs."""
    return f"{fleet_prefix(fleet)}/sim/event"


def agent_alive_key(fleet: str, set_id: int) -> str:
    return f"{fleet_prefix(fleet)}/alive/agent/{_sid(set_id)}"


# a supervisor instance id (random hex, one per supervisor session); "" = an unnamed
# supervisor (the plain token key, kept for tools and tests that predate instance ids)
SUPERVISOR_ID_RE = re.compile(r"^[0-9a-f]{0,32}$")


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
    """Every supervisor token of the fleet (the plain key and those with instance ids)."""
    return f"{fleet_prefix(fleet)}/alive/supervisor/**"


def supervisor_id_of(key: str) -> str | None:
    """The instance id of a supervisor token key ("" for the plain key), None otherwise."""
    m = _ALIVE_RE.match(key)
    if m is None or m.group(3) is not None:
        return None
    return m.group(4) or ""


# --------------------------------------------------------------------------- wildcard keys


def all_keys(fleet: str) -> str:
    """Every key of one fleet (the recorder's default selection, the ACL's catch-all)."""
    return f"{fleet_prefix(fleet)}/**"


def any_set_key(fleet: str, topic: str) -> str:
    """``topic`` of every set of a fleet, e.g. ``sma/f1/set/*/state``."""
    if topic not in SET_TOPICS:
        raise ValueError(f"unknown per-set topic {topic!r}: one of {', '.join(SET_TOPICS)}")
    return f"{fleet_prefix(fleet)}/set/*/{topic}"


def all_setpoint_keys(fleet: str) -> str:
    return any_set_key(fleet, "setpoint")


def all_cmd_keys(fleet: str) -> str:
    return any_set_key(fleet, "cmd")


def all_state_keys(fleet: str) -> str:
    return any_set_key(fleet, "state")


def all_event_keys(fleet: str) -> str:
    return any_set_key(fleet, "event")


def all_model_keys(fleet: str) -> str:
    return any_set_key(fleet, "model")


def all_daq_ao_keys(fleet: str) -> str:
    return any_set_key(fleet, "daq/ao")


def all_daq_ai_keys(fleet: str) -> str:
    return any_set_key(fleet, "daq/ai")


def all_agent_alive_keys(fleet: str) -> str:
    """The liveliness tokens of every agent of a fleet."""
    return f"{fleet_prefix(fleet)}/alive/agent/*"


def all_alive_keys(fleet: str) -> str:
    """Every liveliness token of a fleet (agents and supervisor)."""
    return f"{fleet_prefix(fleet)}/alive/**"


def check_name(name: str, what: str = "name") -> str:
    """A device or host name: 1-64 of [A-Za-z0-9_-] (one level of a key expression)."""
    if not isinstance(name, str) or not NAME_RE.match(name):
        raise ValueError(f"invalid {what} {name!r}: use 1-64 of [A-Za-z0-9_-]")
    return name


def device_ao_key(fleet: str, device: str) -> str:
    return f"{fleet_prefix(fleet)}/device/{check_name(device, 'device')}/daq/ao"


def device_ai_key(fleet: str, device: str) -> str:
    return f"{fleet_prefix(fleet)}/device/{check_name(device, 'device')}/daq/ai"


def host_setpoints_key(fleet: str, host: str) -> str:
    return f"{fleet_prefix(fleet)}/host/{check_name(host, 'host')}/setpoints"


def all_device_ao_keys(fleet: str) -> str:
    return f"{fleet_prefix(fleet)}/device/*/daq/ao"


def all_host_setpoint_keys(fleet: str) -> str:
    return f"{fleet_prefix(fleet)}/host/*/setpoints"


# --------------------------------------------------------------------------- parsing

_GROUP_KEY_RE = re.compile(
    r"^sma/([A-Za-z0-9_-]+)/(device|host)/([A-Za-z0-9_-]{1,64})/(daq/ao|daq/ai|setpoints)$"
)

_SET_KEY_RE = re.compile(
    r"^sma/([A-Za-z0-9_-]+)/set/(\d+)/(" + "|".join(map(re.escape, SET_TOPICS)) + r")$"
)
_FLEET_KEY_RE = re.compile(
    r"^sma/([A-Za-z0-9_-]+)/(" + "|".join(map(re.escape, FLEET_TOPICS)) + r")$"
)
_ALIVE_RE = re.compile(
    r"^sma/([A-Za-z0-9_-]+)/alive/(agent/(\d+)|supervisor(?:/([0-9a-f]{1,32}))?)$"
)


@dataclass(frozen=True, slots=True)
class KeyInfo:
    """What a concrete key expression addresses."""

    fleet: str
    topic: str  # e.g. "setpoint", "daq/ao", "membrane/state", "alive/agent"
    msg_type: str | None  # message type name, None for liveliness keys
    set_id: int | None = None
    name: str | None = None  # the device or host of a batch key


@functools.lru_cache(maxsize=4096)
def parse_key(key: str) -> KeyInfo:
    """Classify a concrete key; raises ValueError for keys outside the contract.

    Cached: a process sees the same few keys over and over (one per set and topic)."""
    if m := _SET_KEY_RE.match(key):
        return KeyInfo(m.group(1), m.group(3), SET_TOPICS[m.group(3)], int(m.group(2)))
    if m := _FLEET_KEY_RE.match(key):
        return KeyInfo(m.group(1), m.group(2), FLEET_TOPICS[m.group(2)])
    if (m := _GROUP_KEY_RE.match(key)) and (m.group(2), m.group(4)) in GROUP_TOPICS:
        t = GROUP_TOPICS[(m.group(2), m.group(4))]
        return KeyInfo(m.group(1), f"{m.group(2)}/{m.group(4)}", t, None, m.group(3))
    if m := _ALIVE_RE.match(key):
        if m.group(3) is not None:
            return KeyInfo(m.group(1), "alive/agent", None, int(m.group(3)))
        return KeyInfo(m.group(1), "alive/supervisor", None)
    raise ValueError(f"key {key!r} is not part of the sma wire contract")
