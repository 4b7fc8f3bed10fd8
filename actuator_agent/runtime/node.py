"""The zenoh side of one agent: inputs validated, commands acknowledged, watchdog, telemetry.

Inputs (zenoh callback threads) only validate and queue; everything that changes the loop
happens in the loop thread at the start of a tick (:meth:`AgentNode.service`), so there is
one writer of the lifecycle and the DAQ.

- Setpoints: decoded with :func:`contract.wire.decode_for_key`; malformed, wrong set,
  out of the per-set limits -> ``Event(kind="rejected")`` and a counter. Latest wins; a seq
  not above the last accepted one (duplicate, stale, out of order) is dropped and counted.
  The seq filter restarts when the supervisor's liveliness token reappears (a new
  supervisor counts from 0 again).
- Commands: arm, disarm, estop, reset, identify, configure; each answered with
  ``Event(kind="ack"|"nack")`` whose detail carries ``cmd`` and ``seq``.
- Watchdog: the supervisor's token lost, or no fresh setpoint for
  ``watchdog.setpoint_timeout_s`` while active -> safe (0 V at the next tick). Entering
  safe forgets the setpoint, so after the supervisor returns the agent stays at 0 V until it
  is armed again and a new setpoint arrives (an armed agent with no setpoint yet holds 0 V;
  none within the timeout -> safe).
- Telemetry: ``State`` every ``state_every`` ticks. The loop only encodes it and appends it
  to a bounded queue (:data:`STATE_QUEUE_LEN`) and wakes a publishing thread, which sends
  reliably with ``CongestionControl.DROP`` (in order), so the loop never blocks. DROP, not
  BLOCK: State is the bulk of the traffic and every State goes to the supervisor and the
  recorder; with BLOCK a hung subscriber (a SIGSTOPped supervisor, a cut link) can fill the
  router's queue towards it and hold the router's forwarding of the agents' traffic, DAQ
  writes included, until the link is closed (``wait_before_close``, 500 ms on routers).
  The shared zenoh config makes DROP lossless when the host keeps up: a 16-batch data queue
  and a 50 ms wait for room before a message is dropped (zsession.py has the figures: 0
  State lost in a loaded 2-minute soak, 309 with zenoh's 1 ms). A full local queue drops the new
  State and counts it (``state_dropped``, in the exit summary). Events go through their own publishing
  thread; the liveliness token ``agent_alive_key`` is
  declared once the agent is ready; ``model_key`` is a queryable answering with the current
  model JSON under its own concrete key.
"""

from __future__ import annotations

import collections
import json
import math
import queue
import threading
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import zenoh

from actuator_agent.clock import Clock, WallClock
from actuator_agent.control.controller import DEFAULT_GAINS
from actuator_agent.control.output_stage import OutputStage
from actuator_agent.daq.base import DaqBackend, DaqError
from actuator_agent.runtime.config import AgentConfig
from actuator_agent.runtime.lifecycle import Mode
from actuator_agent.runtime.loop import ControlLoop, LoopConfig, TickRecord
from contract import wire

REJECT_EVENTS_PER_S = 20.0  # rejected-input events beyond this are counted, not published
STATE_QUEUE_LEN = 512  # State messages buffered for the publisher (5 s at 100 Hz)


def _carry_thermal(new: Any, old: Any) -> None:
    """A rebuilt controller keeps the old one's wire temperature estimate and trip latch (the
    wire may be hot; a fresh observer would start at ambient and let the next command overheat
    it), through the output stage's public :class:`ThermalState` carry-over. An injected
    controller without an output stage has nothing to carry."""
    src, dst = getattr(old, "stage", None), getattr(new, "stage", None)
    if isinstance(src, OutputStage) and isinstance(dst, OutputStage):
        dst.carry_thermal(src.thermal_state())


def build_controller(cfg: AgentConfig, model: Any, period_s: float) -> tuple[Any, str]:
    """The real controller for the configured kind; without a model, FF kinds fall back to
    their feedback part. Returns (controller, note)."""
    from actuator_agent.control.controller import Controller, ControllerConfig, kind_feedback

    kind = cfg.controller
    note = ""
    if model is None and (kind == "ff" or kind.startswith("ff+")):
        fb = kind_feedback(kind)
        if fb is None:
            raise ValueError(f"controller {kind!r} needs an identified model (--model FILE)")
        note = f"no model loaded: running {fb} (feedback only) until one is identified"
        kind = fb
    d: dict[str, Any] = {"kind": kind, **default_gains(), **cfg.gains}
    if cfg.limits:
        d["limits"] = dict(cfg.limits)
    return Controller(ControllerConfig.from_dict(d), model, period_s), note


def default_gains() -> dict[str, float]:
    """The feedback gains used where the config gives none (``controller.DEFAULT_GAINS``)."""
    return dict(DEFAULT_GAINS)


@dataclass
class _SetpointInbox:
    tension_n: float | None = None
    seq: int = -1
    rx_ns: int = 0
    fresh: bool = False


class AgentNode:
    """One agent on a zenoh session: owns the loop; start() declares, run() ticks."""

    def __init__(
        self,
        cfg: AgentConfig,
        session: zenoh.Session,
        daq: DaqBackend,
        clock: Clock | None = None,
        *,
        model: Any = None,
        model_path: str | None = None,
        controller: Any = None,
    ) -> None:
        self.cfg = cfg
        self.session = session
        self.daq = daq
        self.clock = clock or WallClock()
        self.stamp_ns = time.time_ns if isinstance(self.clock, WallClock) else self.clock.now_ns
        self.fleet, self.set_id = cfg.fleet, cfg.set_id
        self.model = model
        self.model_path = model_path
        self.period_s = 1.0 / cfg.rate_hz
        notes = []
        if controller is None:
            controller, note = build_controller(cfg, model, self.period_s)
            if note:
                notes.append(note)
        self.loop = ControlLoop(
            daq,
            controller,
            self.clock,
            LoopConfig(rate_hz=cfg.rate_hz),
            on_event=self.emit,
            telemetry=self._telemetry,
            before_tick=self.service,
        )
        self._lock = threading.Lock()
        self._sp = _SetpointInbox()
        self._cmds: collections.deque = collections.deque()
        self._max_cmds = 64
        self._sup_alive = False
        self._sup_events: collections.deque = collections.deque()
        self.counters = collections.Counter()
        self.rejected_inputs = 0
        self._reject_tokens = REJECT_EVENTS_PER_S
        self._reject_t = time.monotonic()
        self._suppressed = 0
        self._armed_at_ns = 0
        self._state_seq = 0
        self._event_seq = 0
        self._emit_lock = threading.Lock()
        self._events: queue.Queue = queue.Queue(maxsize=4096)
        self._event_thread: threading.Thread | None = None
        self._states: collections.deque = collections.deque()
        self._state_wake = threading.Event()
        self._state_stop = False
        self._state_thread: threading.Thread | None = None
        self.state_dropped = 0  # State not queued because the publisher fell behind
        self.state_published = 0
        self._decl: list[Any] = []
        self._token = None
        self._pub_state = None
        self._pub_event = None
        self._fit_thread: threading.Thread | None = None
        self._fit_result: tuple[Any, str | None, str] | None = None
        self._experiment = None
        self._pending_notes = notes

    # ------------------------------------------------------------------ setup / teardown

    def start(self) -> None:
        """Open the channel (0 V), declare every zenoh entity, then the liveliness token."""
        s = self.session
        f, i = self.fleet, self.set_id
        # events are never dropped: reliable, BLOCK, and ahead of State in zenoh's queues
        self._pub_event = s.declare_publisher(
            wire.event_key(f, i),
            congestion_control=zenoh.CongestionControl.BLOCK,
            reliability=zenoh.Reliability.RELIABLE,
            priority=zenoh.Priority.DATA_HIGH,
        )
        self._event_thread = threading.Thread(target=self._event_worker, daemon=True)
        self._event_thread.start()
        self._pub_state = s.declare_publisher(
            wire.state_key(f, i),
            congestion_control=zenoh.CongestionControl.DROP,  # see the module doc
            reliability=zenoh.Reliability.RELIABLE,
        )
        self._state_thread = threading.Thread(target=self._state_worker, daemon=True)
        self._state_thread.start()
        self.daq.open()
        self.loop.daq.safe()
        self.loop.request("configure", "channel open")
        for n in self._pending_notes:
            self.emit("info", n, "warning", {})
        self._decl.append(s.declare_subscriber(wire.setpoint_key(f, i), self._on_setpoint))
        self._decl.append(s.declare_subscriber(wire.cmd_key(f, i), self._on_cmd))
        self._decl.append(s.declare_queryable(wire.model_key(f, i), self._on_model_query))
        self._decl.append(
            s.liveliness().declare_subscriber(
                wire.supervisor_alive_key(f), self._on_supervisor, history=True
            )
        )
        self._token = s.liveliness().declare_token(wire.agent_alive_key(f, i))
        self.emit(
            "info",
            f"agent ready: daq={self.cfg.daq.backend} rate={self.cfg.rate_hz:g} Hz",
            "info",
            {"controller": self.cfg.controller, "model": self.model_path or ""},
        )

    def prime(self, n: int = 20) -> None:
        """Run a throwaway copy of the controller through armed ticks so any lazy numba
        compile or first-call cost happens now, never on the control path."""
        try:
            ctrl, _ = build_controller(self.cfg, self.model, self.period_s)
        except Exception:
            return
        for k in range(n):
            ctrl.update(3.0 + 0.1 * k, 2.0, True)
        ctrl.update(3.0, 2.0, False)

    def run(self, stop: threading.Event, max_ticks: int | None = None) -> None:
        self.loop.run(stop, max_ticks=max_ticks)

    def close(self) -> None:
        """0 V, close the channel, undeclare everything (the caller closes the session)."""
        try:
            self.daq.safe()
        finally:
            try:
                self.daq.close()
            except Exception as e:
                self.emit("fault", f"closing the DAQ failed: {e}", "error", {})
        if self.loop.mode is not Mode.UNCONFIGURED:
            self.emit("lifecycle", "agent shutting down at 0 V", "info", {"to": "shutdown"})
        if self._token is not None:
            self._token.undeclare()
            self._token = None
        for d in self._decl:
            try:
                d.undeclare()
            except Exception:
                pass
        self._decl.clear()
        if self._state_thread is not None:
            self._state_stop = True
            self._state_wake.set()
            self._state_thread.join(timeout=2.0)
            self._state_thread = None
        if self._event_thread is not None:
            self._events.put(None)
            self._event_thread.join(timeout=2.0)
            self._event_thread = None

    # ------------------------------------------------------------------ events / telemetry

    def emit(
        self, kind: str, message: str, level: str = "info", detail: dict | None = None
    ) -> None:
        """Queue an Event for publishing (never blocks the loop); any thread may call it."""
        with self._emit_lock:
            self._event_seq += 1
            seq = self._event_seq
        try:
            ev = wire.Event(
                fleet=self.fleet,
                set_id=self.set_id,
                seq=seq,
                t_ns=self.stamp_ns(),
                kind=kind,
                message=message[:2000],
                level=level,
                detail=_json_safe(detail or {}),
            )
            self._events.put_nowait(ev)
        except queue.Full:
            self.counters["events_dropped"] += 1

    def _event_worker(self) -> None:
        while True:
            ev = self._events.get()
            if ev is None:
                return
            try:
                self._pub_event.put(wire.encode(ev))
            except Exception:
                self.counters["event_publish_failures"] += 1

    def _state_worker(self) -> None:
        """Publish queued State messages in order (may block on the wire, never the loop)."""
        q = self._states
        while True:
            self._state_wake.wait()
            self._state_wake.clear()
            stopping = self._state_stop
            while q:
                payload = q.popleft()
                try:
                    self._pub_state.put(payload)
                    self.state_published += 1
                except Exception:
                    self.counters["state_publish_failures"] += 1
            if stopping:
                return

    def _telemetry(self, rec: TickRecord) -> None:
        st = self.loop.stats
        if st.ticks % self.cfg.state_every:
            return
        self._state_seq += 1
        # the record holds measurements: State.clamped forces them into the contract's bounds
        payload = wire.encode(
            wire.State.clamped(
                fleet=self.fleet,
                set_id=self.set_id,
                seq=self._state_seq,
                t_ns=self.stamp_ns(),
                mode=rec.mode,
                setpoint_n=rec.setpoint_n,
                tension_n=rec.tension_n,
                voltage_v=rec.voltage_v,
                u_ff_v=rec.u_ff_v,
                u_fb_v=rec.u_fb_v,
                temperature_c=rec.temperature_c,
                faults=dict.fromkeys(rec.faults),
                missed_deadlines=st.missed_deadlines,
                rejected_inputs=self.rejected_inputs,
                setpoint_seq=max(self._sp.seq, 0),
            )
        )
        if len(self._states) >= STATE_QUEUE_LEN:
            self.state_dropped += 1  # the publisher fell behind: count, never wait
            return
        self._states.append(payload)
        self._state_wake.set()

    def _reject(self, what: str, reason: str, detail: dict | None = None) -> None:
        """Count a rejected input; publish an event unless rejections are flooding."""
        with self._lock:
            self.rejected_inputs += 1
            self.counters[f"rejected_{what}"] += 1
            now = time.monotonic()
            self._reject_tokens = min(
                REJECT_EVENTS_PER_S,
                self._reject_tokens + (now - self._reject_t) * REJECT_EVENTS_PER_S,
            )
            self._reject_t = now
            if self._reject_tokens < 1.0:
                self._suppressed += 1
                return
            self._reject_tokens -= 1.0
            suppressed, self._suppressed = self._suppressed, 0
            d = {"input": what, "reason": reason, "rejected_total": self.rejected_inputs}
            if suppressed:
                d["suppressed"] = suppressed
            d.update(detail or {})
            self.emit("rejected", f"rejected {what}: {reason}", "warning", d)

    # ------------------------------------------------------------------ zenoh callbacks

    def _on_setpoint(self, sample: zenoh.Sample) -> None:
        try:
            msg = wire.decode_for_key(str(sample.key_expr), sample.payload.to_bytes())
        except wire.WireError as e:
            self._reject("setpoint", e.reason)
            return
        except Exception as e:  # anything else a hostile payload might trigger
            self._reject("setpoint", f"undecodable: {e!r}"[:300])
            return
        lo, hi = self.cfg.tension_min_n, self.cfg.tension_max_n
        if not lo <= msg.tension_n <= hi:
            self._reject(
                "setpoint",
                f"tension_n {msg.tension_n} outside this set's limits [{lo}, {hi}] N",
                {"seq": msg.seq, "tension_n": msg.tension_n},
            )
            return
        with self._lock:
            if msg.seq <= self._sp.seq:
                stale = True
            else:
                stale = False
                self._sp.tension_n = msg.tension_n
                self._sp.seq = msg.seq
                self._sp.rx_ns = self.clock.now_ns()
                self._sp.fresh = True
        if stale:
            self.counters["stale_setpoints"] += 1
            self._reject(
                "setpoint",
                f"seq {msg.seq} not newer than {self._sp.seq} (dropped)",
                {"seq": msg.seq, "stale": True},
            )

    def _on_cmd(self, sample: zenoh.Sample) -> None:
        try:
            msg = wire.decode_for_key(str(sample.key_expr), sample.payload.to_bytes())
        except wire.WireError as e:
            self._reject("command", e.reason)
            return
        except Exception as e:
            self._reject("command", f"undecodable: {e!r}"[:300])
            return
        with self._lock:
            if len(self._cmds) >= self._max_cmds:
                full = True
            else:
                full = False
                self._cmds.append(msg)
        if full:
            self._reject("command", "command queue full", {"cmd": msg.cmd, "seq": msg.seq})

    def _on_supervisor(self, sample: zenoh.Sample) -> None:
        alive = sample.kind == zenoh.SampleKind.PUT
        with self._lock:
            # a (new) supervisor starts a new setpoint stream: forget the old one and its seq
            # here, in arrival order, so a setpoint sent right after the token is kept
            self._sp = _SetpointInbox()
            self._sup_alive = alive
            self._sup_events.append(alive)

    def _on_model_query(self, query: zenoh.Query) -> None:
        key = wire.model_key(self.fleet, self.set_id)
        model = self.model
        try:
            if model is None:
                query.reply_err(json.dumps({"error": "no model identified or loaded"}))
                return
            d = model.to_dict() if hasattr(model, "to_dict") else dict(model)
            query.reply(key, json.dumps(d, allow_nan=False))
        except Exception as e:
            self.counters["model_query_failures"] += 1
            try:
                query.reply_err(json.dumps({"error": f"cannot serialise model: {e}"}))
            except Exception:
                pass

    # ------------------------------------------------------------------ loop-thread service

    @property
    def supervisor_alive(self) -> bool:
        return self._sup_alive

    def service(self, t_ns: int) -> None:
        """Apply queued inputs and the watchdog; called by the loop before each tick."""
        loop = self.loop
        with self._lock:
            sup_events = list(self._sup_events)
            self._sup_events.clear()
            cmds = list(self._cmds)
            self._cmds.clear()
            sp = self._sp
            new_sp = sp.tension_n if sp.fresh else None
            sp.fresh = False
            sp_rx = sp.rx_ns
        for alive in sup_events:
            if alive:
                self.emit("found", "supervisor present", "info", {})
            else:
                loop.setpoint_n = None
                self.emit("lost", "supervisor liveliness lost", "warning", {})
                if loop.lifecycle.energised:
                    loop.go_safe("supervisor_lost", "supervisor liveliness lost")
        if (
            self.cfg.watchdog.require_supervisor
            and not self._sup_alive
            and loop.lifecycle.energised
        ):
            loop.go_safe("supervisor_lost", "no supervisor present")
        if new_sp is not None:
            loop.setpoint_n = new_sp
        if loop.mode is Mode.ACTIVE:
            ref = max(sp_rx, self._armed_at_ns)
            if t_ns - ref > self._timeout_ns():
                self._forget_setpoint()
                loop.go_safe(
                    "setpoint_stale",
                    f"no setpoint for more than {self.cfg.watchdog.setpoint_timeout_s:g} s",
                )
        if loop.mode is Mode.SAFE or loop.mode is Mode.FAULT:
            loop.setpoint_n = None
        for c in cmds:
            self._handle_command(c)
        self._service_identify()

    def _timeout_ns(self) -> int:
        return int(self.cfg.watchdog.setpoint_timeout_s * 1e9)

    def _forget_setpoint(self) -> None:
        with self._lock:
            self._sp = _SetpointInbox()
        self.loop.setpoint_n = None

    # ------------------------------------------------------------------ commands

    def _handle_command(self, c: wire.Command) -> None:
        try:
            ok, message, detail = getattr(self, f"_cmd_{c.cmd}")(c)
        except Exception as e:  # a command must never take the loop down
            ok, message, detail = False, f"{c.cmd} failed: {e!r}"[:500], {}
        d = {"cmd": c.cmd, "seq": c.seq, "mode": self.loop.mode.value, **detail}
        self.emit("ack" if ok else "nack", message, "info" if ok else "warning", d)

    def _cmd_arm(self, c: wire.Command) -> tuple[bool, str, dict]:
        loop = self.loop
        if loop.mode is Mode.ACTIVE:
            return True, "already armed", {}
        if self.cfg.watchdog.require_supervisor and not self._sup_alive:
            return False, "cannot arm: no supervisor liveliness token", {}
        if self._fit_thread is not None:
            return False, "cannot arm: model fit in progress", {}
        last = loop.last
        if last is not None and not last.reading_ok:
            return False, f"cannot arm: DAQ reading faulty ({', '.join(last.faults)})", {}
        now = self.clock.now_ns()
        with self._lock:
            if now - self._sp.rx_ns > self._timeout_ns():
                self._sp = _SetpointInbox(seq=self._sp.seq)
                loop.setpoint_n = None
            elif self._sp.tension_n is not None:
                loop.setpoint_n = self._sp.tension_n
        tr = loop.request("arm", f"armed by command seq {c.seq}")
        if not tr.accepted:
            return False, f"cannot arm: {tr.reason}", {}
        self._armed_at_ns = now
        return True, "armed", {}

    def _cmd_disarm(self, c: wire.Command) -> tuple[bool, str, dict]:
        if self._experiment is not None:
            self._experiment = None
        tr = self.loop.request("disarm", f"disarmed by command seq {c.seq}")
        return tr.accepted, "disarmed" if tr.accepted else tr.reason, {}

    def _cmd_estop(self, c: wire.Command) -> tuple[bool, str, dict]:
        self.daq.safe()
        self._experiment = None
        tr = self.loop.request("estop", f"emergency stop, command seq {c.seq}")
        return tr.accepted, "emergency stop: 0 V, latched until reset", {}

    def _cmd_reset(self, c: wire.Command) -> tuple[bool, str, dict]:
        loop = self.loop
        if loop.mode is Mode.FAULT:
            loop.request("reset", "reset from fault: reopening the channel")
            try:
                self.daq.close()
                self.daq.open()
            except (DaqError, OSError) as e:
                loop.go_safe("daq_open_failed", f"reopening the DAQ failed: {e}", retryable=False)
                return False, f"reset failed: {e}", {}
            loop.request("configure", "channel reopened")
            return True, "reset: channel reopened, inactive", {}
        tr = loop.request("reset", f"reset by command seq {c.seq}")
        return tr.accepted, "reset" if tr.accepted else tr.reason, {}

    def _cmd_configure(self, c: wire.Command) -> tuple[bool, str, dict]:
        if self.loop.lifecycle.energised:
            return False, "configure refused while energised: disarm first", {}
        args = dict(c.args)
        unknown = set(args) - {"controller", "gains", "limits"}
        if unknown:
            return False, f"unknown configure args {sorted(unknown)}", {}
        from dataclasses import replace

        new_cfg = replace(self.cfg)
        if "controller" in args:
            new_cfg.controller = args["controller"]
        if "gains" in args:
            if not isinstance(args["gains"], dict):
                return False, "gains must be an object", {}
            new_cfg.gains = {**self.cfg.gains, **args["gains"]}
        if "limits" in args:
            if not isinstance(args["limits"], dict):
                return False, "limits must be an object", {}
            new_cfg.limits = {**self.cfg.limits, **args["limits"]}
        try:
            new_cfg.validate("configure")
            ctrl, note = build_controller(new_cfg, self.model, self.period_s)
        except (ValueError, TypeError) as e:
            return False, f"configure rejected: {e}", {}
        self.cfg = new_cfg
        _carry_thermal(ctrl, self.loop.controller)
        self.loop.controller = ctrl
        self.loop.request("configure", "reconfigured")
        return (
            True,
            "configured" + (f" ({note})" if note else ""),
            {
                "controller": new_cfg.controller,
            },
        )

    def _cmd_identify(self, c: wire.Command) -> tuple[bool, str, dict]:
        from actuator_agent.runtime.channel_identify import DecayingSineExperiment, experiment_args

        loop = self.loop
        if loop.mode is not Mode.INACTIVE:
            return False, f"identify needs mode inactive, not {loop.mode.value}", {}
        if self._fit_thread is not None:
            return False, "a model fit is already running", {}
        if self.cfg.watchdog.require_supervisor and not self._sup_alive:
            return False, "cannot identify: no supervisor liveliness token", {}
        try:
            icfg = experiment_args(self.cfg.identify, c.args)
        except ValueError as e:
            return False, f"identify rejected: {e}", {}
        exp = DecayingSineExperiment(icfg, start_ns=self.clock.now_ns(), period_s=self.period_s)
        tr = loop.request("identify", f"identification started by command seq {c.seq}")
        if not tr.accepted:
            return False, tr.reason, {}
        self._experiment = exp
        self._identify_cfg = icfg
        loop.open_loop = exp
        return (
            True,
            f"identification started ({icfg.duration_s:g} s open loop)",
            {
                "duration_s": icfg.duration_s,
                "freq_hz": icfg.freq_hz,
                "model": icfg.model,
            },
        )

    def _service_identify(self) -> None:
        exp = self._experiment
        loop = self.loop
        if exp is not None and loop.mode is not Mode.IDENTIFYING:
            self._experiment = None
            if exp.finished:
                self._start_fit(exp)
            else:
                self.emit("info", "identification aborted", "warning", {"samples": exp.n})
        if self._fit_thread is not None and not self._fit_thread.is_alive():
            self._fit_thread = None
            model, path, message = self._fit_result or (None, None, "fit produced nothing")
            self._fit_result = None
            if model is None:
                self.emit("fault", f"identification failed: {message}", "error", {})
                return
            self.model = model
            self.model_path = path
            try:
                ctrl, note = build_controller(self.cfg, model, self.period_s)
                if not loop.lifecycle.energised:
                    _carry_thermal(ctrl, loop.controller)
                    loop.controller = ctrl
            except ValueError as e:
                note = f"controller not rebuilt: {e}"
            self.emit(
                "info",
                f"model identified and stored: {message}",
                "info",
                {"model_file": path or "", "note": note},
            )

    def _start_fit(self, exp: Any) -> None:
        from actuator_agent.runtime.channel_identify import fit_and_store

        icfg = self._identify_cfg
        out_dir = Path(self.cfg.model_dir)
        prov = {
            "fleet": self.fleet,
            "set_id": self.set_id,
            "daq": self.cfg.daq.backend,
            "ao": self.cfg.daq.ao_channel,
            "ai": self.cfg.daq.ai_channel,
            "started_t_ns": exp.start_ns,
        }

        def work() -> None:
            try:
                self._fit_result = fit_and_store(exp, icfg, out_dir, prov)
            except Exception as e:
                self._fit_result = (None, None, f"{e!r}"[:500])

        self.emit("info", f"identification run complete ({exp.n} samples): fitting", "info", {})
        self._fit_thread = threading.Thread(target=work, daemon=True)
        self._fit_thread.start()


def _json_safe(d: dict) -> dict:
    out = {}
    for k, v in list(d.items())[:64]:
        if isinstance(v, float) and not math.isfinite(v):
            v = None
        elif isinstance(v, (list, tuple)):
            v = [x if not (isinstance(x, float) and not math.isfinite(x)) else None for x in v][:64]
        elif not isinstance(v, (str, int, float, bool, type(None), dict)):
            v = str(v)
        out[str(k)] = v
    return out
