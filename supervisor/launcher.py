"""Start one ``sma-agent run`` process per set, restart crashed ones with backoff, stop them all.

Each agent gets its flags from the fleet file plus a generated agent file (gains, limits,
calibration, watchdog, zenoh) in the run directory, and logs to ``<run_dir>/logs/``.
Children are in their own session (a terminal Ctrl-C reaches only the launcher, which then
brings the agents to 0 V in order) and, on Linux, get SIGTERM if the launcher dies
(``PR_SET_PDEATHSIG``), so no agent outlives it. Stopping is by PID: SIGTERM, a timeout,
then SIGKILL.
"""

from __future__ import annotations

import ctypes
import json
import os
import shutil
import signal
import subprocess
import sys
import threading
import time
from collections.abc import Callable, Iterable
from dataclasses import dataclass, field
from pathlib import Path

from supervisor.fleet_config import FleetConfig, SetConfig

EventFn = Callable[[str, str, str, dict], None]  # (kind, message, level, detail)
_OUTPUT_LIMIT_KEYS = (
    "u_min_v",
    "u_max_v",
    "slew_v_per_s",
    "max_temperature_c",
    "thermal_trip_s",
)


def _pdeathsig() -> None:  # runs in the child between fork and exec
    try:
        libc = ctypes.CDLL("libc.so.6", use_errno=True)
        libc.prctl(1, signal.SIGTERM)  # PR_SET_PDEATHSIG
    except Exception:
        pass


def spawn_process(
    argv: list[str], log_path: Path, env: dict[str, str] | None = None, cwd: Path | None = None
) -> subprocess.Popen:
    """Start a child in its own session, output to ``log_path``, SIGTERM when we die."""
    log_path.parent.mkdir(parents=True, exist_ok=True)
    log = open(log_path, "ab")  # noqa: SIM115 - owned by the child
    try:
        return subprocess.Popen(
            argv,
            stdout=log,
            stderr=subprocess.STDOUT,
            stdin=subprocess.DEVNULL,
            env=env if env is not None else {**os.environ, "PYTHONUNBUFFERED": "1"},
            cwd=cwd,
            start_new_session=True,
            preexec_fn=_pdeathsig if sys.platform.startswith("linux") else None,
        )
    finally:
        log.close()


def stop_process(p: subprocess.Popen, timeout_s: float = 5.0, sig: int = signal.SIGTERM) -> int:
    """Signal one child by PID, wait ``timeout_s``, then SIGKILL; returns its exit code."""
    if p.poll() is None:
        try:
            os.kill(p.pid, signal.SIGCONT)
            os.kill(p.pid, sig)
        except ProcessLookupError:
            pass
        try:
            p.wait(timeout=timeout_s)
        except subprocess.TimeoutExpired:
            try:
                os.kill(p.pid, signal.SIGKILL)
            except ProcessLookupError:
                pass
            p.wait(timeout=5.0)
    return p.returncode


def agent_exe() -> str:
    """The ``sma-agent`` console script next to this interpreter (or on PATH)."""
    cand = Path(sys.executable).parent / "sma-agent"
    if cand.exists():
        return str(cand)
    found = shutil.which("sma-agent")
    if found is None:
        raise FileNotFoundError("sma-agent not found next to python or on PATH")
    return found


def _toml_value(v: object) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, (int, float)):
        return repr(v)
    if isinstance(v, str):
        return json.dumps(v)
    if isinstance(v, (list, tuple)):
        return "[" + ", ".join(_toml_value(x) for x in v) + "]"
    if isinstance(v, dict):
        return "{ " + ", ".join(f"{k} = {_toml_value(x)}" for k, x in v.items()) + " }"
    raise TypeError(f"cannot write {v!r} to TOML")


ZENOH_SIM_STALE_S = 0.5


def agent_file_text(
    fleet: FleetConfig, s: SetConfig, connect: list[str], host: str | None = None
) -> str:
    """The agent file (actuator_agent.runtime.config layout) for one set; ``host``: the set
    runs in that host, whose zenoh identity (``host-<name>`` when secured) the file carries."""
    lo, hi = s.tension_range_n
    top: dict[str, object] = {
        "fleet": fleet.fleet,
        "set_id": s.id,
        "rate_hz": s.rate_hz,
        "state_every": s.state_every,
        "tension_min_n": lo,
        "tension_max_n": hi,
        "controller": s.controller,
        "realtime": s.realtime,
        "host": host or s.host_name,  # where its batched setpoints arrive
    }
    if s.model is not None:
        top["model"] = str(s.model)
    if s.environment is not None:
        top["environment"] = dict(s.environment)
    if s.gains:
        top["gains"] = dict(s.gains)
    out_lim = {k: v for k, v in s.limits.items() if k in _OUTPUT_LIMIT_KEYS}
    if out_lim:
        top["limits"] = out_lim
    daq: dict[str, object] = {"backend": s.daq, "rate_hz": s.rate_hz}
    if s.daq == "zenoh-sim":
        # the simulated channels cross two zenoh hops and a shared 2-core host: 0.25 s (the
        # DAQ default) tripped sets to safe on scheduling gaps; 0.5 s matches the simulated
        # hardware watchdog (sma-sim fleet --ao-timeout-s) and stays far inside the 1.5 s bound
        daq["stale_after_s"] = ZENOH_SIM_STALE_S
    if s.ao:
        daq["ao_channel"] = s.ao
    if s.ai:
        daq["ai_channel"] = s.ai
    if s.calib_offset_v is not None:
        daq["calib_offset_v"] = s.calib_offset_v
    if s.calib_n_per_v is not None:
        daq["calib_n_per_v"] = s.calib_n_per_v
    secured = fleet.zenoh.security is not None
    name = f"agent-{s.id}" if (fleet.zenoh.user or secured) else None
    if host is not None and secured:
        from supervisor.security import host_identity

        name = host_identity(host)
    z = fleet.zenoh.settings(user=name, connect=connect)
    zen: dict[str, object] = {"mode": z.mode, "connect": z.connect, "lease_ms": z.lease_ms}
    if secured:  # its own identity and password file (the secret stays out of this file)
        zen["mode"] = "client"
        zen["user"] = z.user
        zen["password_file"] = str(fleet.zenoh.bundle().password_file(name))
    elif z.user:
        zen["user"] = z.user
        zen["password"] = z.password or ""
    for k in ("root_ca", "cert", "key"):
        if getattr(z, k):
            zen[k] = getattr(z, k)
    lines = [f"# generated by sma-supervisor launch from {fleet.path or 'an in-memory fleet'}"]
    lines += [f"{k} = {_toml_value(v)}" for k, v in top.items()]
    lines.append("[daq]")
    lines += [f"{k} = {_toml_value(v)}" for k, v in daq.items()]
    if "setpoint_timeout_s" in s.limits:
        lines += ["[watchdog]", f"setpoint_timeout_s = {s.limits['setpoint_timeout_s']!r}"]
    lines.append("[zenoh]")
    lines += [f"{k} = {_toml_value(v)}" for k, v in zen.items()]
    return "\n".join(lines) + "\n"


def hard_limits_text(s: SetConfig) -> str:
    """The set's local hard-limits file (actuator_agent.runtime.config.HardLimits), written
    beside its agent file: the agent reads it at start and no command can loosen it."""
    lo, hi = s.tension_range_n
    lim = s.limits
    vals = {
        "u_max_v": float(lim.get("u_max_v", 7.0)),
        "u_min_armed_v": float(lim.get("u_min_v", 1.0)),
        "max_temperature_c": min(float(lim.get("max_temperature_c", 150.0)), 150.0),
        "tension_min_n": float(lo),
        "tension_max_n": float(hi),
    }
    lines = ["# hard limits of this set (local; `configure` may only tighten them)"]
    lines += [f"{k} = {v!r}" for k, v in vals.items()]
    return "\n".join(lines) + "\n"


@dataclass
class AgentProc:
    """One process slot (an agent, or a host of several sets): the current process, its
    restarts and backoff state."""

    set_id: int
    argv: list[str]
    log_path: Path
    set_ids: tuple[int, ...] = ()  # every set the process runs (a host: several)
    host: str | None = None
    popen: subprocess.Popen | None = None
    started_mono: float = 0.0
    restarts: int = 0
    consecutive: int = 0
    next_start_mono: float | None = None
    gave_up: bool = False
    exits: list[int] = field(default_factory=list)

    @property
    def label(self) -> str:
        if self.host is None:
            return f"agent {self.set_id}"
        return f"host {self.host} (sets {', '.join(map(str, self.set_ids))})"

    @property
    def pid(self) -> int | None:
        return self.popen.pid if self.popen is not None else None

    def running(self) -> bool:
        return self.popen is not None and self.popen.poll() is None


class Launcher:
    """Agent processes of a fleet: start, watch, restart with exponential backoff, stop."""

    def __init__(
        self,
        fleet: FleetConfig,
        run_dir: str | Path,
        *,
        connect: list[str] | None = None,
        set_ids: Iterable[int] | None = None,
        exe: str | None = None,
        env: dict[str, str] | None = None,
        on_event: EventFn | None = None,
        max_restarts: int | None = None,
        backoff_s: float | None = None,
        backoff_max_s: float | None = None,
        stable_after_s: float = 30.0,
        extra_args: list[str] | None = None,
        hosts: bool = False,
    ) -> None:
        self.fleet = fleet
        self.run_dir = Path(run_dir)
        self.connect = list(connect if connect is not None else fleet.zenoh.connect)
        sup = fleet.supervisor
        self.max_restarts = sup.max_restarts if max_restarts is None else max_restarts
        self.backoff_s = sup.restart_backoff_s if backoff_s is None else backoff_s
        self.backoff_max_s = sup.restart_backoff_max_s if backoff_max_s is None else backoff_max_s
        self.stable_after_s = stable_after_s
        self.exe = exe or agent_exe()
        self.env = {**os.environ, "PYTHONUNBUFFERED": "1", **(env or {})}
        self.on_event = on_event
        self._lock = threading.RLock()
        self._stopping = False
        self._monitor: threading.Thread | None = None
        self._stop_evt = threading.Event()
        self._prewarmed = False
        ids = list(set_ids) if set_ids is not None else fleet.set_ids
        (self.run_dir / "logs").mkdir(parents=True, exist_ok=True)
        (self.run_dir / "agents").mkdir(parents=True, exist_ok=True)
        os.chmod(self.run_dir / "agents", 0o700)
        # slots: keyed by set id (one agent per set) or, with ``hosts``, by host name (one
        # ``sma-agent host`` per device group, every set of the group in it)
        self.hosts = hosts
        self.procs: dict[int | str, AgentProc] = {}
        self._slot_of: dict[int, int | str] = {}
        if hosts:
            want = set(ids)
            for name, members in fleet.hosts().items():
                sids = [m.id for m in members if m.id in want]
                if not sids:
                    continue
                files = []
                for sid in sids:
                    cfg_path = self.run_dir / "agents" / f"set_{sid}.toml"
                    cfg_path.write_text(
                        agent_file_text(fleet, fleet.set_by_id(sid), self.connect, host=name)
                    )
                    cfg_path.with_suffix(".limits.toml").write_text(
                        hard_limits_text(fleet.set_by_id(sid))
                    )
                    files.append(cfg_path)
                argv = fleet.host_argv(name, files, exe=self.exe) + list(extra_args or [])
                self.procs[name] = AgentProc(
                    sids[0],
                    argv,
                    self.run_dir / "logs" / f"host_{name}.log",
                    set_ids=tuple(sids),
                    host=name,
                )
                for sid in sids:
                    self._slot_of[sid] = name
        else:
            for sid in ids:
                s = fleet.set_by_id(sid)
                cfg_path = self.run_dir / "agents" / f"set_{sid}.toml"
                cfg_path.write_text(agent_file_text(fleet, s, self.connect))
                cfg_path.with_suffix(".limits.toml").write_text(hard_limits_text(s))
                argv = fleet.agent_argv(s, connect=self.connect, exe=self.exe)
                argv += ["--config", str(cfg_path), *(extra_args or [])]
                self.procs[sid] = AgentProc(
                    sid, argv, self.run_dir / "logs" / f"agent_{sid}.log", set_ids=(sid,)
                )
                self._slot_of[sid] = sid

    def proc_of(self, set_id: int) -> AgentProc:
        """The process slot that runs ``set_id`` (its agent, or its host)."""
        return self.procs[self._slot_of[set_id]]

    # ------------------------------------------------------------------ events

    def _emit(self, kind: str, message: str, level: str = "info", **detail: object) -> None:
        if self.on_event is not None:
            try:
                self.on_event(kind, message, level, dict(detail))
            except Exception:
                pass

    # ------------------------------------------------------------------ processes

    def prewarm(self, timeout_s: float = 600.0) -> None:
        """Compile/load every numba kernel once (``sma-agent warmup``) before the agents start,
        so they only load from the cache."""
        exe = self.exe
        r = subprocess.run(
            [exe, "warmup"], capture_output=True, text=True, timeout=timeout_s, env=self.env
        )
        if r.returncode != 0:
            raise RuntimeError(f"sma-agent warmup failed: {(r.stdout + r.stderr)[-800:]}")
        self._prewarmed = True

    def _env_for(self, ap: AgentProc) -> dict[str, str]:
        if not self._prewarmed:
            return self.env
        # After a prewarm the cache is warm: give each agent its own TMPDIR so the agents'
        # cross-process warm-up lock (actuator_agent.runtime.warmup, in the temp dir) does not
        # serialise 20 starts that only load from the cache.
        tmp = self.run_dir / "tmp" / f"set_{ap.set_id}"
        tmp.mkdir(parents=True, exist_ok=True)
        return {**self.env, "TMPDIR": str(tmp)}

    def _spawn(self, ap: AgentProc) -> None:
        ap.popen = spawn_process(ap.argv, ap.log_path, self._env_for(ap))
        ap.started_mono = time.monotonic()
        ap.next_start_mono = None

    def start(self, stagger_s: float = 0.0) -> None:
        """Start every agent (``stagger_s`` apart, to spread their start-up CPU) and the
        monitor thread (restarts happen there)."""
        for k, ap in enumerate(self.procs.values()):
            if k and stagger_s > 0:
                time.sleep(stagger_s)
            with self._lock:
                if not ap.running():
                    self._spawn(ap)
        self._emit(
            "launch",
            f"started {len(self.procs)} "
            + (f"hosts ({len(self._slot_of)} sets)" if self.hosts else "agents"),
            pids={str(k): v for k, v in self.pids().items()},
        )
        if self._monitor is None:
            self._monitor = threading.Thread(target=self._watch, name="launcher", daemon=True)
            self._monitor.start()

    def pids(self) -> dict[int, int | None]:
        """The PID serving each set (sets of one host share it)."""
        with self._lock:
            return {sid: self.procs[slot].pid for sid, slot in self._slot_of.items()}

    def poll(self) -> None:
        """Detect exited agents and (re)start them when their backoff has passed."""
        now = time.monotonic()
        with self._lock:
            if self._stopping:
                return
            for ap in self.procs.values():
                if (
                    ap.popen is not None
                    and ap.popen.poll() is not None
                    and ap.next_start_mono is None
                ):
                    rc = ap.popen.returncode
                    ap.exits.append(rc)
                    ran_s = now - ap.started_mono
                    if ran_s >= self.stable_after_s:
                        ap.consecutive = 0
                    if ap.restarts >= self.max_restarts:
                        if not ap.gave_up:
                            ap.gave_up = True
                            self._emit(
                                "gave_up",
                                f"{ap.label} exited (rc {rc}); "
                                f"{ap.restarts} restarts used, giving up",
                                "error",
                                set_id=ap.set_id,
                                set_ids=list(ap.set_ids),
                                rc=rc,
                                log=str(ap.log_path),
                            )
                        continue
                    delay = min(self.backoff_s * 2**ap.consecutive, self.backoff_max_s)
                    ap.next_start_mono = now + delay
                    self._emit(
                        "agent_exit",
                        f"{ap.label} exited with rc {rc} after "
                        f"{ran_s:.1f} s; restart in {delay:.2f} s",
                        "warning",
                        set_id=ap.set_id,
                        set_ids=list(ap.set_ids),
                        rc=rc,
                        restart_in_s=delay,
                    )
                if ap.next_start_mono is not None and now >= ap.next_start_mono and not ap.gave_up:
                    ap.restarts += 1
                    ap.consecutive += 1
                    self._spawn(ap)
                    self._emit(
                        "restart",
                        f"{ap.label} restarted (restart "
                        f"{ap.restarts}/{self.max_restarts}, pid {ap.pid})",
                        "info",
                        set_id=ap.set_id,
                        set_ids=list(ap.set_ids),
                        pid=ap.pid,
                        restarts=ap.restarts,
                    )

    def _watch(self) -> None:
        while not self._stop_evt.wait(0.1):
            try:
                self.poll()
            except Exception:
                import traceback

                traceback.print_exc()

    def kill(self, set_id: int, sig: int = signal.SIGKILL) -> int | None:
        """Send ``sig`` to the process of one set (its agent, or its whole host: the demo's
        and tests' fault injection); returns its PID."""
        with self._lock:
            ap = self.proc_of(set_id)
            if ap.running():
                os.kill(ap.popen.pid, sig)  # type: ignore[union-attr]
                return ap.pid
        return None

    def stop(self, timeout_s: float = 5.0) -> dict[int, int | None]:
        """SIGTERM every agent, wait up to ``timeout_s``, SIGKILL the rest; returns exit codes."""
        with self._lock:
            self._stopping = True
        self._stop_evt.set()
        if self._monitor is not None:
            self._monitor.join(timeout=2.0)
            self._monitor = None
        with self._lock:
            live = [ap for ap in self.procs.values() if ap.running()]
            for ap in live:
                try:
                    os.kill(ap.popen.pid, signal.SIGCONT)  # type: ignore[union-attr]
                    os.kill(ap.popen.pid, signal.SIGTERM)  # type: ignore[union-attr]
                except ProcessLookupError:
                    pass
            deadline = time.monotonic() + timeout_s
            for ap in live:
                left = max(0.0, deadline - time.monotonic())
                try:
                    ap.popen.wait(timeout=left)  # type: ignore[union-attr]
                except subprocess.TimeoutExpired:
                    try:
                        os.kill(ap.popen.pid, signal.SIGKILL)  # type: ignore[union-attr]
                    except ProcessLookupError:
                        pass
                    ap.popen.wait(timeout=5.0)  # type: ignore[union-attr]
                    self._emit(
                        "killed",
                        f"{ap.label} ignored SIGTERM for {timeout_s:g} s: killed",
                        "warning",
                        set_id=ap.set_id,
                        set_ids=list(ap.set_ids),
                    )
            return {
                sid: (ap.popen.returncode if ap.popen else None) for sid, ap in self.procs.items()
            }

    def __enter__(self) -> Launcher:
        return self

    def __exit__(self, *exc: object) -> None:
        self.stop()
