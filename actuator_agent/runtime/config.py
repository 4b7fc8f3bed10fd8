"""Configuration of one agent (one SMA set): dataclasses plus TOML loading with clear errors.

Two file layouts are accepted by :func:`load_agent_config`:

- an agent file: top-level ``fleet``, ``set_id``, ``rate_hz``, ... and tables ``[daq]``,
  ``[controller]``, ``[limits]``, ``[watchdog]``, ``[identify]``, ``[zenoh]``;
- the supervisor's fleet file: ``fleet``, ``[zenoh]`` and ``[[set]]`` entries (``id``, ``daq``,
  ``ao``, ``ai``, ``calib_offset_v``, ``calib_n_per_v``, ``model``, ``controller``, ``gains``,
  ``limits``); the entry whose ``id`` is the agent's set id is used.

Every error names the file and the key (``agent.toml: daq.rate_hz: must be a number``).
"""

from __future__ import annotations

import dataclasses
import math
import os
import tomllib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from actuator_agent.control.controller import KINDS as CONTROLLER_KINDS
from actuator_agent.daq.base import DaqConfig
from contract.errors import SmaError
from contract.session import ZenohSettings

# zenoh's tokio runtimes (rx, tx, acceptor, app, net; 6 worker threads by default) folded
# into one worker thread. Measured (bench_supervisor, 20 receivers on 2 cores): setpoint
# fan-out p50 ~0.9 ms instead of ~1.35 ms, because a message no longer hops between OS
# threads inside the router and each client. Override by setting ZENOH_RUNTIME yourself.
LEAN_ZENOH_RUNTIME = (
    "(rx: (worker_threads: 1), tx: (handover: rx), acc: (handover: rx), "
    "app: (handover: rx), net: (handover: rx))"
)


def use_lean_zenoh_runtime() -> None:
    """Default ``ZENOH_RUNTIME`` to :data:`LEAN_ZENOH_RUNTIME` (unless already set). Takes
    effect only before this process opens its first zenoh session; child processes inherit
    it through the environment."""
    os.environ.setdefault("ZENOH_RUNTIME", LEAN_ZENOH_RUNTIME)


class ConfigError(SmaError, ValueError):
    """A configuration problem, with the file and key it came from."""


@dataclass
class WatchdogConfig:
    """When the agent stops trusting its supervisor (DESIGN.md: 0 V within 1.5 s)."""

    setpoint_timeout_s: float = 1.0  # active and no fresh setpoint for this long -> safe
    require_supervisor: bool = True  # supervisor liveliness token lost -> safe


@dataclass
class IdentifyConfig:
    """The open-loop decaying-sine experiment (thesis 2.3) and the fit run after it."""

    freq_hz: float = 1.0 / 15.0
    duration_s: float = 180.0
    decay_s: float = 120.0
    amplitude_v: float = 3.0
    offset_v: float = 3.0
    model: str = "maxwell"
    input_kind: str = "voltage"


#: the hard-limit keys a local limits file may set (see :class:`HardLimits`)
HARD_LIMIT_KEYS = (
    "u_max_v",
    "u_min_armed_v",
    "max_temperature_c",
    "tension_min_n",
    "tension_max_n",
)


@dataclass
class HardLimits:
    """Limits that live with the hardware: read at start from a local file beside the
    channel configuration (``<agent file stem>.limits.toml``, or ``hard_limits_file``), never
    from the network. ``configure`` may only tighten them (:meth:`violations`), and every
    controller the agent builds is clamped to them (:meth:`clamp_output`), so no command can
    raise the output ceiling, the armed minimum or the temperature limit, or switch the
    thermal observer off."""

    u_max_v: float = 7.0  # output ceiling (the converter and wire limit)
    u_min_armed_v: float = 1.0  # the armed minimum may be lowered, never raised above this
    max_temperature_c: float = 150.0  # thermal observer limit; always on
    tension_min_n: float = 0.0
    tension_max_n: float = 15.0
    source: str = "built-in defaults"  # the file they came from (for events and errors)

    def validate(self, where: str = "hard limits") -> None:
        from actuator_agent.control.output_stage import HARD_MAX_V
        from contract import wire

        for k in HARD_LIMIT_KEYS:
            v = getattr(self, k)
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
                raise ConfigError(f"{where}: {k}: must be a finite number, got {v!r}")
        if not 0.0 < self.u_max_v <= HARD_MAX_V:
            raise ConfigError(f"{where}: u_max_v: must be in (0, {HARD_MAX_V:.2f}] V")
        if not 0.0 <= self.u_min_armed_v <= self.u_max_v:
            raise ConfigError(f"{where}: u_min_armed_v: must be in [0, u_max_v]")
        if not 20.0 < self.max_temperature_c <= 250.0:
            raise ConfigError(f"{where}: max_temperature_c: must be in (20, 250] C")
        if not 0.0 <= self.tension_min_n < self.tension_max_n <= wire.MAX_TENSION_N:
            raise ConfigError(
                f"{where}: tension_min_n/tension_max_n: need 0 <= min < max <= {wire.MAX_TENSION_N}"
            )

    def to_dict(self) -> dict[str, float]:
        return {k: getattr(self, k) for k in HARD_LIMIT_KEYS}

    def clamp_output(self, limits: dict[str, Any]) -> dict[str, Any]:
        """``limits`` (OutputLimits fields) with the hard limits applied: u_max and the
        temperature limit no higher, the armed minimum no higher, the observer always on."""
        out = dict(limits)
        out["u_max_v"] = min(_num_or(out.get("u_max_v"), self.u_max_v), self.u_max_v)
        t = out.get("max_temperature_c")
        out["max_temperature_c"] = min(_num_or(t, self.max_temperature_c), self.max_temperature_c)
        lo = min(_num_or(out.get("u_min_v"), self.u_min_armed_v), self.u_min_armed_v)
        out["u_min_v"] = min(max(lo, 0.0), out["u_max_v"])
        return out

    def violations(self, limits: dict[str, Any]) -> list[str]:
        """Why ``limits`` (OutputLimits fields, as asked by ``configure``) would loosen the
        hard limits; empty when they only tighten them."""
        bad = []
        if "u_max_v" in limits and not _le(limits["u_max_v"], self.u_max_v):
            bad.append(f"u_max_v {limits['u_max_v']!r} above the hard limit {self.u_max_v} V")
        if "u_min_v" in limits and not _le(limits["u_min_v"], self.u_min_armed_v):
            bad.append(
                f"u_min_v {limits['u_min_v']!r} above the hard armed minimum {self.u_min_armed_v} V"
            )
        if "max_temperature_c" in limits and not _le(
            limits["max_temperature_c"], self.max_temperature_c
        ):
            bad.append(
                f"max_temperature_c {limits['max_temperature_c']!r} above the hard limit "
                f"{self.max_temperature_c} C (None, the observer off, is never allowed)"
            )
        return bad


def _num_or(v: Any, default: float) -> float:
    if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
        return default
    return float(v)


def _le(v: Any, hi: float) -> bool:
    return not isinstance(v, bool) and isinstance(v, (int, float)) and math.isfinite(v) and v <= hi


@dataclass
class AgentConfig:
    """Everything one agent process needs; defaults run a simulated set at 100 Hz."""

    fleet: str = "demo"
    set_id: int = 0
    # the host process this set belongs to (``sma-agent host --name``): its batched setpoints
    # arrive on that host's key; a one-set agent with ``host`` set listens there too
    host: str | None = None
    rate_hz: float = 100.0
    state_every: int = 1  # publish State every N ticks
    # SCHED_FIFO for the loop thread (needs CAP_SYS_NICE or an rtprio limit; falls back to
    # normal scheduling with a warning event): on 2 cores with 20 agents it cut missed
    # deadlines from ~1-2 % to ~0.02 % under load (bench_agent.bench_fleet)
    realtime: bool = False
    tension_min_n: float = 0.0  # setpoints outside [min, max] are rejected with an event
    tension_max_n: float = 15.0
    model: str | None = None  # model file (SetModel JSON); None: feedback only until identified
    # where `identify` stores new model files; "" = beside the configured model file (else
    # beside the config file); a relative path is relative to the config file, never the cwd
    model_dir: str = ""
    # a new model replaces the running one only on request (identify apply=true, or
    # apply_model) and only if its NRMSE on the set's recent data is at most this
    model_apply_max_nrmse: float = 0.10
    controller: str = "ff+pi-p3"
    gains: dict[str, float] = field(default_factory=dict)  # ControllerConfig fields
    limits: dict[str, float] = field(default_factory=dict)  # OutputLimits fields
    daq: DaqConfig = field(default_factory=DaqConfig)
    watchdog: WatchdogConfig = field(default_factory=WatchdogConfig)
    identify: IdentifyConfig = field(default_factory=IdentifyConfig)
    # where the lab says this set runs ([environment]: convection = "vacuum" | "still-air" |
    # "forced-air" (or a list), or convection_w_m2_k = [low, high]; ambient_c = [low, high]):
    # the observer's conservative model while the set has no identified thermal model
    environment: dict[str, Any] | None = None
    # client through a router: zenoh 1.10 peers that only connect to a router (no listen
    # endpoint) exchange no data with each other, so peer mode would need a full mesh
    zenoh: ZenohSettings = field(default_factory=lambda: ZenohSettings(mode="client"))
    # the local hard-limits file (relative to the config file); None: look for
    # <config stem>.limits.toml beside it, else derive them from this file's own limits
    hard_limits_file: str | None = None
    hard: HardLimits | None = None  # filled by load_agent_config / resolve_hard_limits
    config_dir: str = ""  # the directory of the file this config came from
    # from a fleet file's [zenoh]: the security bundle (absolute), or insecure on purpose
    security_dir: str | None = None
    insecure: bool = False

    def validate(self, where: str = "config") -> None:
        def bad(key: str, why: str) -> ConfigError:
            return ConfigError(f"{where}: {key}: {why}")

        from contract import wire

        try:
            wire.check_fleet(self.fleet)
        except ValueError as e:
            raise bad("fleet", str(e)) from None
        if isinstance(self.set_id, bool) or not 0 <= self.set_id <= wire.MAX_SET_ID:
            raise bad("set_id", f"must be an integer 0..{wire.MAX_SET_ID}, got {self.set_id!r}")
        if not (math.isfinite(self.rate_hz) and 0.0 < self.rate_hz <= 1000.0):
            raise bad("rate_hz", f"must be in (0, 1000] Hz, got {self.rate_hz!r}")
        if self.host is not None:
            try:
                wire.check_name(self.host, "host")
            except ValueError as e:
                raise bad("host", str(e)) from None
        if not 0.0 < self.model_apply_max_nrmse <= 1.0:
            raise bad(
                "model_apply_max_nrmse", f"must be in (0, 1], got {self.model_apply_max_nrmse}"
            )
        if self.state_every < 1:
            raise bad("state_every", f"must be >= 1, got {self.state_every}")
        if not (
            0.0 <= self.tension_min_n < self.tension_max_n <= wire.MAX_TENSION_N
            and math.isfinite(self.tension_max_n)
        ):
            raise bad(
                "tension_min_n/tension_max_n",
                f"need 0 <= min < max <= {wire.MAX_TENSION_N}, got "
                f"{self.tension_min_n!r}..{self.tension_max_n!r}",
            )
        if self.controller not in CONTROLLER_KINDS:
            raise bad("controller", f"must be one of {', '.join(CONTROLLER_KINDS)}")
        for table, d in (("gains", self.gains), ("limits", self.limits)):
            for k, v in d.items():
                if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
                    raise bad(f"{table}.{k}", f"must be a finite number, got {v!r}")
        w = self.watchdog
        if not (math.isfinite(w.setpoint_timeout_s) and 0.05 <= w.setpoint_timeout_s <= 60.0):
            raise bad(
                "watchdog.setpoint_timeout_s",
                f"must be in [0.05, 60] s, got {w.setpoint_timeout_s}",
            )
        if self.environment is not None:
            from actuator_agent.model.wire_thermal import StatedEnvironment

            try:
                StatedEnvironment.from_dict(self.environment, "environment")
            except ValueError as e:
                raise ConfigError(f"{where}: {e}") from None
        ic = self.identify
        if not (0.0 < ic.freq_hz <= 10.0 and ic.duration_s > 0 and ic.decay_s > 0):
            raise bad("identify", "freq_hz, duration_s and decay_s must be positive")
        if not (ic.offset_v - ic.amplitude_v >= 0.0 and ic.offset_v + ic.amplitude_v <= 7.0):
            raise bad("identify", "offset_v +- amplitude_v must stay within 0..7 V")
        if ic.input_kind not in ("voltage", "temperature"):
            raise bad(
                "identify.input_kind", f"must be voltage or temperature, got {ic.input_kind!r}"
            )
        self.daq.fleet = self.fleet
        self.daq.set_id = self.set_id
        try:
            self.daq.validate()
        except ValueError as e:
            raise bad("daq", str(e)) from None
        try:
            self.zenoh.validate()
        except ValueError as e:
            raise bad("zenoh", str(e)) from None
        if self.hard is not None:
            h = self.hard
            if not h.tension_min_n <= self.tension_min_n < self.tension_max_n <= h.tension_max_n:
                raise bad(
                    "tension_min_n/tension_max_n",
                    f"{self.tension_min_n}..{self.tension_max_n} N outside the hard limits "
                    f"{h.tension_min_n}..{h.tension_max_n} N ({h.source})",
                )
            if self.daq.u_max_v > h.u_max_v:
                self.daq.u_max_v = h.u_max_v  # the backend's own clamp, too

    def resolved_model_dir(self) -> Path | None:
        """Where ``identify`` writes: ``model_dir`` (relative to the config file), else the
        configured model file's directory, else the config file's ``models/``; None for a
        config from no file with neither set (never a folder relative to the cwd)."""
        if self.model_dir:
            p = Path(self.model_dir)
            if p.is_absolute():
                return p
            return Path(self.config_dir) / p if self.config_dir else None
        if self.model:
            return Path(self.model).resolve().parent  # loaded as given (cli/run.py)
        return Path(self.config_dir) / "models" if self.config_dir else None


# ----------------------------------------------------------------------------- TOML loading


def _coerce(where: str, key: str, ftype: Any, value: Any) -> Any:
    t = ftype if isinstance(ftype, str) else getattr(ftype, "__name__", str(ftype))
    t = t.replace(" ", "")

    def bad(why: str) -> ConfigError:
        return ConfigError(f"{where}: {key}: {why}, got {value!r}")

    if t == "bool":
        if not isinstance(value, bool):
            raise bad("must be true or false")
        return value
    if t == "int":
        if isinstance(value, bool) or not isinstance(value, int):
            raise bad("must be an integer")
        return value
    if t == "float":
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise bad("must be a number")
        if not math.isfinite(value):
            raise bad("must be finite")
        return float(value)
    if t == "float|None":
        if value is None:
            return None
        return _coerce(where, key, "float", value)
    if t in ("str", "str|None"):
        if not isinstance(value, str):
            raise bad("must be a string")
        return value
    if t.startswith("list"):
        if not isinstance(value, list) or not all(isinstance(x, str) for x in value):
            raise bad("must be a list of strings")
        return list(value)
    if t.startswith("dict"):
        if not isinstance(value, dict):
            raise bad("must be a table")
        out = {}
        for k, v in value.items():
            out[k] = v
        return out
    return value


#: AgentConfig fields the loader fills itself (a file cannot set them)
_NOT_FROM_FILE = frozenset({"hard", "config_dir", "security_dir", "insecure"})


def _apply(obj: Any, table: dict, where: str, prefix: str = "") -> None:
    """Set dataclass fields from a TOML table; unknown keys are errors."""
    fields = {f.name: f for f in dataclasses.fields(obj) if f.name not in _NOT_FROM_FILE}
    for k, v in table.items():
        key = f"{prefix}{k}"
        if k not in fields:
            known = ", ".join(sorted(fields))
            raise ConfigError(f"{where}: {key}: unknown key (known: {known})")
        cur = getattr(obj, k)
        if dataclasses.is_dataclass(cur):
            if not isinstance(v, dict):
                raise ConfigError(f"{where}: {key}: must be a table, got {v!r}")
            _apply(cur, v, where, f"{key}.")
        else:
            setattr(obj, k, _coerce(where, key, fields[k].type, v))


def _from_fleet_entry(cfg: AgentConfig, entry: dict, where: str, idx: int) -> None:
    pre = f"set[{idx}]."
    mapping = {
        "daq": ("daq", "backend"),
        "ao": ("daq", "ao_channel"),
        "ai": ("daq", "ai_channel"),
        "calib_offset_v": ("daq", "calib_offset_v"),
        "calib_n_per_v": ("daq", "calib_n_per_v"),
    }
    state_rate_hz = None
    for k, v in entry.items():
        if k == "id":
            continue
        if k in mapping:
            _sub, attr = mapping[k]
            ftype = {f.name: f.type for f in dataclasses.fields(DaqConfig)}[attr]
            setattr(cfg.daq, attr, _coerce(where, pre + k, ftype, v))
        elif k == "limits" and isinstance(v, dict):
            # the fleet file's limits table also carries the set's tension range and its
            # setpoint watchdog (as the launcher splits them, supervisor/launcher.py)
            lim = dict(v)
            for name in ("tension_min_n", "tension_max_n"):
                if name in lim:
                    setattr(
                        cfg, name, _coerce(where, f"{pre}limits.{name}", "float", lim.pop(name))
                    )
            if "setpoint_timeout_s" in lim:
                cfg.watchdog.setpoint_timeout_s = _coerce(
                    where, f"{pre}limits.setpoint_timeout_s", "float", lim.pop("setpoint_timeout_s")
                )
            cfg.limits = _coerce(where, pre + k, "dict", lim)
        elif k in (
            "model",
            "controller",
            "gains",
            "limits",
            "rate_hz",
            "tension_min_n",
            "tension_max_n",
            "state_every",
            "realtime",
            "model_apply_max_nrmse",
            "environment",
        ):
            ftype = {f.name: f.type for f in dataclasses.fields(AgentConfig)}[k]
            setattr(cfg, k, _coerce(where, pre + k, ftype, v))
        elif k == "state_rate_hz":
            state_rate_hz = _coerce(where, pre + k, "float", v)
            if not state_rate_hz > 0:
                raise ConfigError(f"{where}: {pre}{k}: must be > 0, got {v!r}")
        elif k in ("watchdog", "identify"):
            _apply(getattr(cfg, k), v, where, pre + k + ".")
        else:
            # other fleet-file keys (host, restart policy, ...) belong to the launcher
            continue
    # the host it runs in, named as the fleet file groups it (supervisor.fleet_config)
    h = entry.get("host")
    if h is None:
        ch = entry.get("ai") or entry.get("ao")
        if isinstance(ch, str) and "/" in ch:
            from actuator_agent.daq.multi import chassis_of

            h = chassis_of(ch.split("/", 1)[0])
        else:
            h = f"set{entry.get('id')}"
    cfg.host = _coerce(where, pre + "host", "str", h)
    if state_rate_hz is not None and "state_every" not in entry:
        # the fleet file's telemetry rate, as the launcher computes it (SetConfig.state_every)
        cfg.state_every = max(1, round(cfg.rate_hz / min(state_rate_hz, cfg.rate_hz)))


def _read_password_file(data: dict, path: Path, where: str) -> None:
    """``[zenoh] password_file`` (relative to the file): its content becomes ``password``, so
    a per-identity secret never has to be copied into the config file."""
    z = data.get("zenoh")
    if not isinstance(z, dict) or "password_file" not in z:
        return
    f = z.pop("password_file")
    if not isinstance(f, str) or not f:
        raise ConfigError(f"{where}: zenoh.password_file: must be a path, got {f!r}")
    pf = Path(f) if Path(f).is_absolute() else path.parent / f
    try:
        z["password"] = pf.read_text(encoding="utf-8").strip()
    except OSError as e:
        raise ConfigError(f"{where}: zenoh.password_file: cannot read {pf}: {e}") from None


def load_agent_config(
    path: str | Path, set_id: int | None = None, fleet: str | None = None
) -> AgentConfig:
    """Load an agent file or pick ``set_id`` from a fleet file; errors name file and key."""
    p = Path(path)
    where = str(p)
    try:
        data = tomllib.loads(p.read_text())
    except FileNotFoundError:
        raise ConfigError(f"{where}: file not found") from None
    except tomllib.TOMLDecodeError as e:
        raise ConfigError(f"{where}: not valid TOML: {e}") from None
    except (OSError, UnicodeDecodeError) as e:
        raise ConfigError(f"{where}: cannot read: {e}") from None
    cfg = AgentConfig()
    _read_password_file(data, p, where)
    if isinstance(data.get("set"), list):
        if "fleet" in data:
            cfg.fleet = _coerce(where, "fleet", "str", data["fleet"])
        if isinstance(data.get("zenoh"), dict):
            z = {
                k: v
                for k, v in data["zenoh"].items()
                if k in {f.name for f in dataclasses.fields(ZenohSettings)}
            }
            _apply(cfg.zenoh, z, where, "zenoh.")
        _fleet_file_security(cfg, data.get("zenoh"), p, where)
        want = set_id if set_id is not None else 0
        for i, entry in enumerate(data["set"]):
            if not isinstance(entry, dict):
                raise ConfigError(f"{where}: set[{i}]: must be a table")
            if entry.get("id") == want:
                cfg.set_id = want
                defaults = data.get("defaults", {})
                if not isinstance(defaults, dict):
                    raise ConfigError(f"{where}: defaults: must be a table")
                # [defaults] applies to every set, as in the supervisor's fleet loader
                _from_fleet_entry(cfg, {**defaults, **entry}, where, i)
                break
        else:
            raise ConfigError(f"{where}: set: no [[set]] entry with id = {want}")
    else:
        _apply(cfg, data, where)
    if fleet is not None:
        cfg.fleet = fleet
    if set_id is not None:
        cfg.set_id = set_id
    cfg.config_dir = str(p.resolve().parent)
    resolve_hard_limits(cfg, p)
    cfg.validate(where)
    if cfg.security_dir is not None and not cfg.zenoh.user:
        use_bundle_identity(cfg, agent_identity(cfg.set_id), where)
    return cfg


def _fleet_file_security(cfg: AgentConfig, z: Any, path: Path, where: str) -> None:
    """A fleet file's ``[zenoh] security`` / ``insecure``, checked as the supervisor's loader
    does: secured (the bundle, relative to the file) or insecure on purpose, never neither."""
    z = z if isinstance(z, dict) else {}
    sec, insecure = z.get("security"), z.get("insecure", False)
    if not isinstance(insecure, bool):
        raise ConfigError(f"{where}: zenoh.insecure: must be true or false, got {insecure!r}")
    if sec is not None and (not isinstance(sec, str) or not sec):
        raise ConfigError(f"{where}: zenoh.security: must be a directory path, got {sec!r}")
    if sec is None and not insecure:
        raise ConfigError(
            f"{where}: zenoh.security: the fleet is neither secured nor insecure on purpose: "
            'set security = "<bundle dir>" (per-identity credentials and ACL) or '
            "insecure = true (no authentication: any process on the router can command the "
            "sets; every process warns)"
        )
    if sec is not None and insecure:
        raise ConfigError(f"{where}: zenoh.insecure: insecure = true contradicts security")
    if sec is not None:
        d = Path(sec)
        cfg.security_dir = str(d if d.is_absolute() else path.resolve().parent / d)
    cfg.insecure = insecure


def agent_identity(set_id: int) -> str:
    """The bundle identity of one set's agent process."""
    from contract.credentials import agent_identity as ident

    return ident(set_id)


def use_bundle_identity(cfg: AgentConfig, name: str, where: str = "config") -> None:
    """Join the secured router as ``name`` of ``cfg.security_dir`` (credentials from the
    bundle, client mode, the file's endpoints); errors name the bundle."""
    from contract.credentials import SecurityError, client_settings, load_bundle

    try:
        b = load_bundle(cfg.security_dir)
        if b.fleet != cfg.fleet:
            raise SecurityError(f"{b.root}: bundle is for fleet {b.fleet!r}, not {cfg.fleet!r}")
        s = client_settings(b, name, cfg.zenoh.connect, lease_ms=cfg.zenoh.lease_ms)
    except (SecurityError, OSError, ValueError, TypeError) as e:
        raise ConfigError(f"{where}: zenoh.security: {e}") from None
    z = cfg.zenoh
    z.mode, z.listen = "client", []  # through the router's ACL, never as a peer
    z.user, z.password, z.root_ca, z.cert, z.key = s.user, s.password, s.root_ca, s.cert, s.key


def hard_limits_path(cfg: AgentConfig, config_file: str | Path | None) -> Path | None:
    """The local hard-limits file of this config: ``hard_limits_file`` (relative to the
    config file), else ``<stem>.limits.toml`` beside the config file if it exists."""
    base = Path(config_file).resolve().parent if config_file else Path(cfg.config_dir or ".")
    if cfg.hard_limits_file:
        p = Path(cfg.hard_limits_file)
        return p if p.is_absolute() else base / p
    if config_file:
        cand = Path(config_file).resolve().with_suffix(".limits.toml")
        if cand.exists():
            return cand
    return None


def load_hard_limits(path: str | Path) -> HardLimits:
    """Read a hard-limits file (TOML, keys :data:`HARD_LIMIT_KEYS`); errors name the key."""
    p = Path(path)
    where = str(p)
    try:
        data = tomllib.loads(p.read_text())
    except FileNotFoundError:
        raise ConfigError(f"{where}: hard-limits file not found") from None
    except (tomllib.TOMLDecodeError, OSError, UnicodeDecodeError) as e:
        raise ConfigError(f"{where}: cannot read hard limits: {e}") from None
    unknown = sorted(set(data) - set(HARD_LIMIT_KEYS))
    if unknown:
        raise ConfigError(f"{where}: unknown key(s) {unknown} (known: {list(HARD_LIMIT_KEYS)})")
    h = HardLimits(source=where)
    for k, v in data.items():
        setattr(h, k, _coerce(where, k, "float", v))
    h.validate(where)
    return h


def derived_hard_limits(cfg: AgentConfig, source: str) -> HardLimits:
    """Hard limits from the config's own (local) values, when no limits file exists."""
    lim = cfg.limits
    h = HardLimits(
        u_max_v=min(_num_or(lim.get("u_max_v"), 7.0), 7.0),
        u_min_armed_v=_num_or(lim.get("u_min_v"), 1.0),
        max_temperature_c=min(_num_or(lim.get("max_temperature_c"), 150.0), 150.0),
        tension_min_n=cfg.tension_min_n,
        tension_max_n=cfg.tension_max_n,
        source=f"{source} (no limits file: its own limits)",
    )
    h.u_min_armed_v = min(h.u_min_armed_v, h.u_max_v)
    h.validate(source)
    return h


def resolve_hard_limits(cfg: AgentConfig, config_file: str | Path | None = None) -> HardLimits:
    """Fill ``cfg.hard`` from the local limits file (or the config's own limits)."""
    hp = hard_limits_path(cfg, config_file)
    if hp is not None:
        cfg.hard = load_hard_limits(hp)
    else:
        cfg.hard = derived_hard_limits(cfg, str(config_file or "command line"))
    return cfg.hard
