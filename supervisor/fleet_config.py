"""The fleet file: fleet name, zenoh settings and one ``[[set]]`` per SMA set (its agent's flags).

Format (TOML; relative paths are relative to the fleet file)::

    fleet = "sim20"
    [zenoh]                      # how supervisor, agents and recorder join the network
    connect = ["tcp/127.0.0.1:7447"]
    mode = "client"              # client (through a router) | peer
    lease_ms = 1000
    # user = "supervisor"; password_file = "secrets/supervisor.pwd"   (optional auth)
    # root_ca = "tls/ca.pem"; cert = "tls/sup.pem"; key = "tls/sup.key" (optional mTLS)
    security = "sec"             # a bundle from `sma-supervisor security init` or generated
    #                            # on first use (one identity per process: supervisor,
    #                            # agent-<id>, ...; forces client mode; router:
    #                            # `sma-supervisor security router`). Required, unless:
    # insecure = true            # no authentication on purpose (every process warns)
    [supervisor]                 # optional: policy for a lost/faulted set, restart limits
    policy = "hold"              # hold | abort | continue
    [defaults]                   # optional: any [[set]] key, applied to every set
    daq = "zenoh-sim"
    controller = "ff+pi-p3"
    state_rate_hz = 20           # State telemetry rate (the loop runs at rate_hz)
    realtime = true              # SCHED_FIFO agent loops where permitted (else a warning)
    [[set]]
    id = 0
    ao = "Dev1/ao0"
    ai = "Dev1/ai0"
    calib_offset_v = 0.0
    calib_n_per_v = 1.0
    model = "models/set0.json"
    gains = { kp_v_per_n = 0.8, ki_v_per_ns = 0.4 }
    limits = { u_min_v = 1.0, u_max_v = 7.0, tension_max_n = 12.0 }

Every error names the file, the line and the key (``fleet.toml:12: set[3].daq: ...``).
"""

from __future__ import annotations

import re
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from actuator_agent.control.controller import KINDS as CONTROLLER_KINDS
from contract import wire
from contract.session import ZenohSettings
from supervisor.tomlfile import ConfigFileError, find_line, is_finite_number, load_toml

DAQ_BACKENDS = ("zenoh-sim", "sim", "nidaqmx")
CONTROLLERS = CONTROLLER_KINDS  # owned by actuator_agent.control.controller
POLICIES = ("hold", "abort", "continue")
GAIN_KEYS = ("kp_v_per_n", "ki_v_per_ns", "kd_v_s_per_n", "kt_v_per_n3")
LIMIT_KEYS = (
    "u_min_v",
    "u_max_v",
    "slew_v_per_s",
    "max_temperature_c",
    "thermal_trip_s",
    "tension_min_n",
    "tension_max_n",
    "setpoint_timeout_s",
)
SET_KEYS = (
    "id",
    "daq",
    "ao",
    "ai",
    "calib_offset_v",
    "calib_n_per_v",
    "model",
    "controller",
    "gains",
    "limits",
    "rate_hz",
    "state_rate_hz",
    "realtime",
    "environment",
    "config",
    "args",
    "host",
)
_CHANNEL_RE = re.compile(r"^[A-Za-z0-9_]+/(ao|ai)\d+$")


@dataclass
class ZenohFleetSettings:
    """The ``[zenoh]`` table: endpoints, mode, lease and optional authentication/TLS files."""

    connect: list[str] = field(default_factory=lambda: ["tcp/127.0.0.1:7447"])
    listen: list[str] = field(default_factory=list)
    mode: str = "client"
    lease_ms: int = 1000
    user: str | None = None
    password_file: Path | None = None
    root_ca: Path | None = None
    cert: Path | None = None
    key: Path | None = None
    acl_file: Path | None = None
    security: Path | None = None  # a `security init` bundle: per-identity credentials
    insecure: bool = False  # no bundle on purpose: every process warns that it is insecure

    def insecure_warning(self, fleet: str) -> str | None:
        """The warning a process on this fleet prints (None when it is secured)."""
        if self.security is not None:
            return None
        from supervisor.security import insecure_warning

        return insecure_warning(fleet, on_purpose=self.insecure)

    def bundle(self):
        """The security bundle (:class:`supervisor.security.SecurityBundle`) or None."""
        if self.security is None:
            return None
        from supervisor.security import load_bundle

        return load_bundle(self.security)

    def settings(
        self, *, user: str | None = None, connect: list[str] | None = None
    ) -> ZenohSettings:
        """A ZenohSettings for one process of the fleet (password read from its file). With a
        security bundle: identity ``user`` (default ``supervisor``), its own password, client."""
        if self.security is not None:
            from supervisor.security import client_settings

            return client_settings(
                self.bundle(),
                user or self.user or "supervisor",
                list(connect if connect is not None else self.connect),
                lease_ms=self.lease_ms,
            )
        password = None
        if self.password_file is not None:
            password = self.password_file.read_text(encoding="utf-8").strip()
        return ZenohSettings(
            mode=self.mode,
            connect=list(connect if connect is not None else self.connect),
            listen=list(self.listen) if self.mode == "peer" else [],
            lease_ms=self.lease_ms,
            user=user or self.user,
            password=password,
            root_ca=str(self.root_ca) if self.root_ca else None,
            cert=str(self.cert) if self.cert else None,
            key=str(self.key) if self.key else None,
        )


@dataclass
class SupervisorSettings:
    """The ``[supervisor]`` table: what to do when a set is lost or faulted, restart limits."""

    policy: str = "hold"
    hold_timeout_s: float = 30.0
    lost_after_s: float = 1.0  # state older than this (with the token present) = lost
    max_restarts: int = 5
    restart_backoff_s: float = 0.5
    restart_backoff_max_s: float = 8.0


@dataclass
class SetConfig:
    """One SMA set and the flags of its agent process."""

    id: int
    daq: str = "zenoh-sim"
    ao: str | None = None
    ai: str | None = None
    calib_offset_v: float | None = None
    calib_n_per_v: float | None = None
    model: Path | None = None
    controller: str = "ff+pi-p3"
    gains: dict[str, float] = field(default_factory=dict)
    limits: dict[str, float] = field(default_factory=dict)
    rate_hz: float = 100.0
    # State telemetry rate: 20 agents x 100 Hz State (2000 msg/s through one router, into
    # every subscriber) cost about a third of 2 cores and starved the loops; 20 Hz is ample
    # for the fleet view (lost after 1 s) and the recorder. Capped at rate_hz.
    state_rate_hz: float = 20.0
    # SCHED_FIFO for the agent's loop thread (sma-agent run --realtime); where the host does
    # not permit it the agent warns (event + stderr) and runs with normal scheduling
    realtime: bool = False
    # where the lab says the set runs (the agent's [environment]): its observer's conservative
    # model while it has no identified thermal model
    environment: dict | None = None
    config: Path | None = None
    args: list[str] = field(default_factory=list)
    # the host process that runs this set (``sma-agent host``); None: the device of its
    # channels (a cDAQ module's chassis), or a host of its own when it has no channels
    host: str | None = None

    @property
    def host_name(self) -> str:
        """The host this set runs in (explicit ``host``, else its AI device, else AO's)."""
        if self.host is not None:
            return self.host
        ch = self.ai or self.ao
        if ch is None:
            return f"set{self.id}"
        from actuator_agent.daq.multi import chassis_of, device_of

        return chassis_of(device_of(ch))

    @property
    def devices(self) -> list[str]:
        """The device groups (cDAQ chassis or devices) of this set's channels."""
        from actuator_agent.daq.multi import chassis_of, device_of

        return sorted({chassis_of(device_of(ch)) for ch in (self.ao, self.ai) if ch})

    @property
    def state_every(self) -> int:
        """Publish State every this many ticks (``rate_hz / state_rate_hz``, at least 1)."""
        return max(1, round(self.rate_hz / min(self.state_rate_hz, self.rate_hz)))

    @property
    def tension_range_n(self) -> tuple[float, float]:
        return (
            float(self.limits.get("tension_min_n", 0.0)),
            float(self.limits.get("tension_max_n", wire.MAX_TENSION_N)),
        )


@dataclass
class FleetConfig:
    """A whole fleet file, validated."""

    fleet: str
    sets: list[SetConfig]
    zenoh: ZenohFleetSettings = field(default_factory=ZenohFleetSettings)
    supervisor: SupervisorSettings = field(default_factory=SupervisorSettings)
    path: Path | None = None

    @property
    def set_ids(self) -> list[int]:
        return [s.id for s in self.sets]

    def set_by_id(self, set_id: int) -> SetConfig:
        for s in self.sets:
            if s.id == set_id:
                return s
        raise KeyError(f"set {set_id} is not in fleet {self.fleet!r}")

    def hosts(self) -> dict[str, list[SetConfig]]:
        """Sets grouped into host processes (``SetConfig.host_name``), in file order."""
        out: dict[str, list[SetConfig]] = {}
        for s in self.sets:
            out.setdefault(s.host_name, []).append(s)
        return out

    def host_of(self, set_id: int) -> str:
        return self.set_by_id(set_id).host_name

    def host_argv(
        self, name: str, config_files: list[Path], *, exe: str = "sma-agent"
    ) -> list[str]:
        """The ``sma-agent host ...`` command line of one host (one agent file per set)."""
        argv = [exe, "host", "--name", name]
        for f in config_files:
            argv += ["--config", str(f)]
        return argv

    def agent_argv(
        self, s: SetConfig, *, connect: list[str] | None = None, exe: str = "sma-agent"
    ) -> list[str]:
        """The ``sma-agent run ...`` command line of one set's agent."""
        argv = [exe, "run", "--fleet", self.fleet, "--set-id", str(s.id), "--daq", s.daq]
        if s.ao:
            argv += ["--ao", s.ao]
        if s.ai:
            argv += ["--ai", s.ai]
        if s.model is not None:
            argv += ["--model", str(s.model)]
        argv += ["--controller", s.controller, "--rate-hz", f"{s.rate_hz:g}"]
        if s.realtime:
            argv.append("--realtime")
        for ep in connect if connect is not None else self.zenoh.connect:
            argv += ["--connect", ep]
        if s.config is not None:
            argv += ["--config", str(s.config)]
        argv += list(s.args)
        return argv


def minimal_fleet(fleet: str, n_sets: int, connect: list[str], **set_kw: Any) -> FleetConfig:
    """An in-memory fleet of ``n_sets`` identical simulated sets (tests, one-off commands)."""
    wire.check_fleet(fleet)
    return FleetConfig(
        fleet=fleet,
        sets=[SetConfig(id=i, **set_kw) for i in range(n_sets)],
        zenoh=ZenohFleetSettings(connect=list(connect)),
    )


class _Checker:
    """Validates one parsed fleet file; errors carry file, line and dotted key."""

    def __init__(self, path: Path, text: str) -> None:
        self.path = path
        self.text = text
        self.base = path.parent

    def fail(
        self, key: str, why: str, table: str | None = None, index: int | None = None, leaf=None
    ):
        line = find_line(self.text, table, index, leaf if leaf is not None else key.split(".")[-1])
        raise ConfigFileError(self.path, why, key=key, line=line)

    def path_of(self, v: Any, key: str, table: str | None, index: int | None, leaf: str) -> Path:
        if not isinstance(v, str) or not v:
            self.fail(key, f"must be a file path (string), got {v!r}", table, index, leaf)
        p = Path(v).expanduser()
        return p if p.is_absolute() else (self.base / p).resolve()


def load_fleet(path: str | Path, *, undecided_ok: bool = False) -> FleetConfig:
    """Parse and validate a fleet file; raises ConfigFileError naming file, line and key.

    A fleet file must say ``security = DIR`` or ``insecure = true`` in ``[zenoh]``;
    ``undecided_ok`` accepts neither, for ``security init``, which reads the file only to make
    its bundle and starts no process on it."""
    p = Path(path)
    data, text = load_toml(p)
    c = _Checker(p, text)

    unknown = set(data) - {"fleet", "zenoh", "supervisor", "defaults", "set"}
    for k in sorted(unknown):
        c.fail(k, "unknown top-level key (expected fleet, zenoh, supervisor, defaults, set)")
    fleet = data.get("fleet")
    if fleet is None:
        raise ConfigFileError(p, 'missing the fleet name (fleet = "...")', key="fleet", line=1)
    try:
        wire.check_fleet(fleet)
    except ValueError as e:
        c.fail("fleet", str(e))

    zen = _parse_zenoh(c, data.get("zenoh", {}), undecided_ok=undecided_ok)
    sup = _parse_supervisor(c, data.get("supervisor", {}))

    defaults = data.get("defaults", {})
    if not isinstance(defaults, dict):
        c.fail("defaults", "must be a table")
    for k in defaults:
        if k not in SET_KEYS or k == "id":
            c.fail(
                f"defaults.{k}",
                f"unknown key (expected one of {', '.join(SET_KEYS[1:])})",
                "defaults",
                None,
                k,
            )

    raw_sets = data.get("set")
    if raw_sets is None:
        raise ConfigFileError(p, "no [[set]] entries: a fleet needs at least one set", key="set")
    if not isinstance(raw_sets, list) or not all(isinstance(s, dict) for s in raw_sets):
        c.fail("set", "must be an array of tables ([[set]])")
    sets: list[SetConfig] = []
    seen: dict[int, int] = {}
    for i, raw in enumerate(raw_sets):
        s = _parse_set(c, i, {**defaults, **raw}, raw, defaults)
        if s.id in seen:
            c.fail(
                f"set[{i}].id", f"duplicate set id {s.id} (also set[{seen[s.id]}])", "set", i, "id"
            )
        seen[s.id] = i
        sets.append(s)
    _check_hosts(c, sets)
    if zen.security is not None:
        # per-identity credentials generated on first use (idempotent afterwards)
        from supervisor.security import SecurityError, ensure_bundle

        try:
            hosts: dict[str, list[int]] = {}
            for s in sets:
                hosts.setdefault(s.host_name, []).append(s.id)
            ensure_bundle(fleet, [s.id for s in sets], zen.security, host_sets=hosts)
        except (SecurityError, OSError) as e:
            c.fail("zenoh.security", str(e), "zenoh", None, "security")
    return FleetConfig(fleet=fleet, sets=sets, zenoh=zen, supervisor=sup, path=p.resolve())


def _check_hosts(c: _Checker, sets: list[SetConfig]) -> None:
    """A host owns every device its sets use, and no device belongs to two hosts (NI: one
    AI task and one watchdog per device); a host's sets share backend and rate."""
    owners: dict[str, dict[str, int]] = {}  # device -> host -> first set index
    for i, s in enumerate(sets):
        for dev in s.devices:
            owners.setdefault(dev, {}).setdefault(s.host_name, i)
    for dev, hosts in owners.items():
        if len(hosts) > 1:
            names = sorted(hosts)
            i = max(hosts.values())
            c.fail(
                f"set[{i}].host",
                f"device {dev} belongs to hosts {', '.join(names)}: a device belongs to one "
                "host (give these sets the same `host`, or move their channels)",
                "set",
                i,
                "ai",
            )
    groups: dict[str, list[tuple[int, SetConfig]]] = {}
    for i, s in enumerate(sets):
        groups.setdefault(s.host_name, []).append((i, s))
    for name, members in groups.items():
        if not re.match(r"^[A-Za-z0-9_-]{1,64}$", name):
            i = members[0][0]
            c.fail(f"set[{i}].host", f"host name {name!r}: use 1-64 of [A-Za-z0-9_-]", "set", i)
        for key in ("daq", "rate_hz"):
            vals = {getattr(s, key) for _, s in members}
            if len(vals) > 1:
                i = members[-1][0]
                c.fail(
                    f"set[{i}].{key}",
                    f"host {name} runs sets with different {key} ({sorted(map(str, vals))}): "
                    "one host cycles one backend at one rate",
                    "set",
                    i,
                    key,
                )


def _parse_zenoh(c: _Checker, z: Any, *, undecided_ok: bool = False) -> ZenohFleetSettings:
    if not isinstance(z, dict):
        c.fail("zenoh", "must be a table")
    out = ZenohFleetSettings()
    allowed = {
        "connect",
        "listen",
        "mode",
        "lease_ms",
        "user",
        "password_file",
        "root_ca",
        "cert",
        "key",
        "acl_file",
        "security",
        "insecure",
    }
    for k, v in z.items():
        key = f"zenoh.{k}"
        if k not in allowed:
            c.fail(
                key, f"unknown key (expected one of {', '.join(sorted(allowed))})", "zenoh", None, k
            )
        if k in ("connect", "listen"):
            if isinstance(v, str):
                v = [v]
            if not isinstance(v, list) or not all(isinstance(e, str) for e in v):
                c.fail(
                    key, 'must be a list of endpoints like "tcp/127.0.0.1:7447"', "zenoh", None, k
                )
            for e in v:
                if not re.match(r"^(tcp|udp|tls|quic|unixsock-stream|ws)/.+", e):
                    c.fail(
                        key, f"endpoint {e!r} must look like tcp/127.0.0.1:7447", "zenoh", None, k
                    )
            setattr(out, k, list(v))
        elif k == "mode":
            if v not in ("client", "peer"):
                c.fail(key, f"must be client or peer, got {v!r}", "zenoh", None, k)
            out.mode = v
        elif k == "lease_ms":
            if isinstance(v, bool) or not isinstance(v, int) or not 100 <= v <= 60_000:
                c.fail(key, f"must be an integer 100..60000 ms, got {v!r}", "zenoh", None, k)
            out.lease_ms = v
        elif k == "user":
            if not isinstance(v, str) or not v:
                c.fail(key, f"must be a non-empty string, got {v!r}", "zenoh", None, k)
            out.user = v
        elif k == "insecure":
            if not isinstance(v, bool):
                c.fail(key, f"must be true or false, got {v!r}", "zenoh", None, k)
            out.insecure = v
        else:
            setattr(out, k, c.path_of(v, key, "zenoh", None, k))
    if (out.cert is None) != (out.key is None):
        c.fail(
            "zenoh.cert",
            "cert and key must be given together",
            "zenoh",
            None,
            "cert" if out.cert else "key",
        )
    if not out.connect and not out.listen:
        c.fail("zenoh.connect", "give at least one connect or listen endpoint", "zenoh")
    if out.security is None and not out.insecure and not undecided_ok:
        # secure by default: an unsecured fleet is a decision written in the file
        c.fail(
            "zenoh.security",
            "the fleet is neither secured nor insecure on purpose: set security = "
            '"<bundle dir>" (per-identity credentials and ACL, generated on first use) '
            "or insecure = true (no authentication: any process on the router can command "
            "the sets; every process warns)",
            "zenoh",
        )
    if out.security is not None:
        if z.get("mode", "client") != "client":
            c.fail(
                "zenoh.mode",
                "security needs mode = client (peers link directly, past the router's ACL)",
                "zenoh",
                None,
                "mode",
            )
        out.mode = "client"
        if out.insecure:
            c.fail(
                "zenoh.insecure", "insecure = true contradicts security", "zenoh", None, "insecure"
            )
    return out


def _parse_supervisor(c: _Checker, s: Any) -> SupervisorSettings:
    if not isinstance(s, dict):
        c.fail("supervisor", "must be a table")
    out = SupervisorSettings()
    for k, v in s.items():
        key = f"supervisor.{k}"
        if k == "policy":
            if v not in POLICIES:
                c.fail(
                    key, f"must be one of {', '.join(POLICIES)}, got {v!r}", "supervisor", None, k
                )
            out.policy = v
        elif k == "max_restarts":
            if isinstance(v, bool) or not isinstance(v, int) or not 0 <= v <= 1000:
                c.fail(key, f"must be an integer 0..1000, got {v!r}", "supervisor", None, k)
            out.max_restarts = v
        elif k in ("hold_timeout_s", "lost_after_s", "restart_backoff_s", "restart_backoff_max_s"):
            if not is_finite_number(v) or v <= 0:
                c.fail(
                    key, f"must be a positive number of seconds, got {v!r}", "supervisor", None, k
                )
            setattr(out, k, float(v))
        else:
            c.fail(
                key,
                "unknown key (expected policy, hold_timeout_s, lost_after_s, "
                "max_restarts, restart_backoff_s, restart_backoff_max_s)",
                "supervisor",
                None,
                k,
            )
    return out


def _parse_set(
    c: _Checker, i: int, d: dict[str, Any], own: dict[str, Any], defaults: dict[str, Any]
) -> SetConfig:
    def fail(k: str, why: str) -> None:
        # keys that came from [defaults] are reported there
        if k not in own and k in defaults:
            c.fail(f"defaults.{k}", why, "defaults", None, k)
        c.fail(f"set[{i}].{k}", why, "set", i, k)

    for k in own:
        if k not in SET_KEYS:
            fail(k, f"unknown key (expected one of {', '.join(SET_KEYS)})")
    sid = d.get("id")
    if sid is None:
        c.fail(f"set[{i}].id", "missing the set id", "set", i, None)
    if isinstance(sid, bool) or not isinstance(sid, int) or not 0 <= sid <= wire.MAX_SET_ID:
        fail("id", f"must be an integer 0..{wire.MAX_SET_ID}, got {sid!r}")
    s = SetConfig(id=sid)
    daq = d.get("daq", s.daq)
    if daq not in DAQ_BACKENDS:
        fail("daq", f"must be one of {', '.join(DAQ_BACKENDS)}, got {daq!r}")
    s.daq = daq
    for ch in ("ao", "ai"):
        v = d.get(ch)
        if v is None:
            if daq == "nidaqmx":
                fail(ch, f"the nidaqmx backend needs a channel like Dev1/{ch}{sid}")
            continue
        if not isinstance(v, str) or not _CHANNEL_RE.match(v) or f"/{ch}" not in v:
            fail(ch, f"must be a physical channel like Dev1/{ch}3, got {v!r}")
        setattr(s, ch, v)
    for k in ("calib_offset_v", "calib_n_per_v"):
        v = d.get(k)
        if v is None:
            continue
        if not is_finite_number(v):
            fail(k, f"must be a finite number, got {v!r}")
        if k == "calib_n_per_v" and v == 0:
            fail(k, "must not be zero")
        setattr(s, k, float(v))
    if "model" in d:
        s.model = c.path_of(d["model"], f"set[{i}].model", "set", i, "model")
    if "config" in d:
        s.config = c.path_of(d["config"], f"set[{i}].config", "set", i, "config")
    ctl = d.get("controller", s.controller)
    if ctl not in CONTROLLERS:
        fail("controller", f"must be one of {', '.join(CONTROLLERS)}, got {ctl!r}")
    s.controller = ctl
    for tab, keys in (("gains", GAIN_KEYS), ("limits", LIMIT_KEYS)):
        v = d.get(tab, {})
        if not isinstance(v, dict):
            fail(tab, "must be a table like { key = number }")
        for k, x in v.items():
            if k not in keys:
                fail(tab, f"unknown {tab} key {k!r} (expected {', '.join(keys)})")
            if not is_finite_number(x):
                fail(tab, f"{k} must be a finite number, got {x!r}")
        setattr(s, tab, {k: float(x) for k, x in v.items()})
    lim = s.limits
    if not 0.0 <= lim.get("u_min_v", 0.0) <= lim.get("u_max_v", wire.MAX_VOLTAGE_V):
        fail("limits", "need 0 <= u_min_v <= u_max_v")
    if lim.get("u_max_v", 0.0) > wire.MAX_VOLTAGE_V:
        fail("limits", f"u_max_v {lim['u_max_v']} V exceeds the hard limit {wire.MAX_VOLTAGE_V} V")
    lo, hi = s.tension_range_n
    if not 0.0 <= lo < hi <= wire.MAX_TENSION_N:
        fail("limits", f"need 0 <= tension_min_n < tension_max_n <= {wire.MAX_TENSION_N}")
    if "rate_hz" in d:
        r = d["rate_hz"]
        if not is_finite_number(r) or not 0 < r <= 5000:
            fail("rate_hz", f"must be a number in (0, 5000] Hz, got {r!r}")
        s.rate_hz = float(r)
    if "state_rate_hz" in d:
        r = d["state_rate_hz"]
        if not is_finite_number(r) or not 0 < r <= 5000:
            fail("state_rate_hz", f"must be a number in (0, 5000] Hz, got {r!r}")
        s.state_rate_hz = float(r)
    if "realtime" in d:
        if not isinstance(d["realtime"], bool):
            fail("realtime", f"must be true or false, got {d['realtime']!r}")
        s.realtime = d["realtime"]
    if "environment" in d:
        from actuator_agent.model.wire_thermal import StatedEnvironment

        try:
            StatedEnvironment.from_dict(d["environment"], "environment")
        except ValueError as e:
            fail("environment", str(e))
        s.environment = dict(d["environment"])
    if "host" in d:
        h = d["host"]
        if not isinstance(h, str) or not re.match(r"^[A-Za-z0-9_-]{1,64}$", h):
            fail("host", f"must be a host name of 1-64 [A-Za-z0-9_-], got {h!r}")
        s.host = h
    if "args" in d:
        a = d["args"]
        if not isinstance(a, list) or not all(isinstance(x, str) for x in a):
            fail("args", "must be a list of strings (extra sma-agent run flags)")
        s.args = list(a)
    return s
