"""The zenoh side of one agent: inputs validated, commands acknowledged, watchdog, telemetry.

Inputs (zenoh callback threads) only validate and queue; everything that changes the loop
happens in the loop thread at the start of a tick (:meth:`AgentNode.service`), so there is
one writer of the lifecycle and the DAQ.

- Supervisor binding: each supervisor session has an instance id, in its liveliness token
  key (``alive/supervisor/<id>``) and in every Setpoint and Command (``supervisor_id``).
  Only a session whose token lives is obeyed; ``arm`` and ``identify`` pin that session,
  and while the set is energised only the pinned one is obeyed and only its token's loss
  counts (another session's token hides nothing). The pin is released when the set is no
  longer energised.
- Setpoints: decoded with :func:`contract.wire.decode_for_key`; malformed, wrong set,
  from a refused session, out of the per-set limits -> ``Event(kind="rejected")`` and a
  counter. Latest wins; a seq not above the last accepted one (duplicate, stale, out of
  order) is dropped and counted. The seq filter restarts when the followed supervisor's
  token reappears (a new supervisor counts from 0 again).
- Input budget: at most :data:`INPUTS_PER_TICK` setpoints and commands per tick are decoded
  in the callback; over it, only the newest setpoint is kept (decoded by the next tick) and
  commands are dropped, all counted and reported once a second.
- Commands: arm, disarm, estop, reset, identify, configure, apply_model; each answered with
  ``Event(kind="ack"|"nack")`` whose detail carries ``cmd`` and ``seq``. ``configure``
  may only tighten the local hard limits (:class:`~actuator_agent.runtime.config.
  HardLimits`) and is an event with the old and new values; ``reset`` of a latch is refused
  while its cause persists; an identified model runs only on request and after validation.
- Watchdog: the followed supervisor's token lost, or no fresh setpoint for
  ``watchdog.setpoint_timeout_s`` while active -> safe (0 V at the next tick). Entering
  safe forgets the setpoint, so after the supervisor returns the agent stays at 0 V until it
  is armed again and a new setpoint arrives (an armed agent with no setpoint yet holds 0 V;
  none within the timeout -> safe).
- Telemetry: ``State`` every ``state_every`` ticks. The loop only appends the tick's figures
  to a bounded queue (:data:`STATE_QUEUE_LEN`) and wakes a publishing thread (in a host: one
  polling publisher for all its sets, no wake per State), which encodes and sends
  reliably with ``CongestionControl.DROP`` (in order), so the loop never blocks. DROP, not
  BLOCK: State is the bulk of the traffic and every State goes to the supervisor and the
  recorder; with BLOCK a hung subscriber (a SIGSTOPped supervisor, a cut link) can fill the
  router's queue towards it and hold the router's forwarding of the agents' traffic, DAQ
  writes included, until the link is closed (``wait_before_close``, 500 ms on routers).
  The shared zenoh config makes DROP lossless when the host keeps up: a 16-batch data queue
  and a 50 ms wait for room before a message is dropped (:mod:`contract.session`; the soak
  figures are in bench/NOTES.md). A full local queue drops the new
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
from typing import Any

import zenoh

from actuator_agent.clock import Clock, WallClock
from actuator_agent.control.controller import DEFAULT_GAINS
from actuator_agent.control.output_stage import OutputStage
from actuator_agent.daq.base import DaqBackend, DaqError
from actuator_agent.runtime.config import AgentConfig, resolve_hard_limits
from actuator_agent.runtime.lifecycle import Mode
from actuator_agent.runtime.loop import ControlLoop, LoopConfig, TickRecord
from contract import wire

REJECT_EVENTS_PER_S = 20.0  # rejected-input events beyond this are counted, not published
# input budget: setpoints and commands beyond this many per control tick (token bucket,
# bursts up to INPUT_BURST_TICKS ticks' worth) are not decoded in the callback and are
# counted: of setpoints over budget only the newest is kept, raw, and the loop decodes it
# at its next tick (latest still wins); commands over budget are dropped
# reading faults that only say the channel is unavailable (a reset reopens it): they do
# not block a reset; every other fault in the current reading is a cause that persists
CHANNEL_FAULTS = frozenset({"daq_not_open", "daq_read_error", "daq_stale"})
INPUTS_PER_TICK = 4
INPUT_BURST_TICKS = 4
CMDS_PER_TICK = 4  # commands handled per tick; the rest wait (bounded queue)


class _Budget:
    """A token bucket refilled at ``rate_per_s``; ``take`` is O(1) (callback threads)."""

    __slots__ = ("_cap", "_lock", "_rate", "_t", "_tokens", "dropped")

    def __init__(self, rate_per_s: float, capacity: float) -> None:
        self._rate = rate_per_s
        self._cap = capacity
        self._tokens = capacity
        self._t = time.monotonic()
        self._lock = threading.Lock()
        self.dropped = 0

    def take(self) -> bool:
        with self._lock:
            now = time.monotonic()
            tok = self._tokens + (now - self._t) * self._rate
            self._t = now
            if tok > self._cap:
                tok = self._cap
            if tok < 1.0:
                self._tokens = tok
                self.dropped += 1
                return False
            self._tokens = tok - 1.0
            return True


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
    hard = cfg.hard if cfg.hard is not None else resolve_hard_limits(cfg)
    # whatever the config or a configure command says, the local hard limits bound it
    d["limits"] = hard.clamp_output(cfg.limits)
    env = cfg.environment if cfg.environment is not None else simulated_environment(cfg)
    if env is not None:
        d["environment"] = env
    ctl = Controller(ControllerConfig.from_dict(d), model, period_s)
    # a set without its own thermal model, or one too slow to follow: say so (an event)
    thermal = "; ".join(
        n for n in (getattr(ctl, "thermal_note", ""), getattr(ctl, "cooling_note", "")) if n
    )
    if thermal and ctl.stage.observer is not None:
        note = f"{note}; {thermal}" if note else thermal
    return ctl, note


def simulated_environment(cfg: AgentConfig) -> Any:
    """A simulated set's environment as its plant file (or the built-in plant) states it
    (``StatedEnvironment.of_simulated_plant``). None for real hardware: only the config's ``[environment]``
    states it. A ``sma-sim fleet`` started with another plant file than the agent's is not
    known here: state the environment in the fleet file then."""
    if cfg.daq.backend not in ("sim", "zenoh-sim"):
        return None
    from actuator_agent.model.wire_thermal import StatedEnvironment
    from sim.plant_params import PlantParams

    try:
        p = PlantParams.from_toml(cfg.daq.plant_file) if cfg.daq.plant_file else PlantParams()
    except Exception:  # the DAQ reports a bad plant file itself; here: nothing stated
        return None
    return StatedEnvironment.of_simulated_plant(p, cfg.daq.plant_file or "the built-in plant")


def default_gains() -> dict[str, float]:
    """The feedback gains used where the config gives none (``controller.DEFAULT_GAINS``)."""
    return dict(DEFAULT_GAINS)


_NONE: tuple = ()  # an empty queue's copy (no allocation per tick)


@dataclass
class _SetpointInbox:
    tension_n: float | None = None
    seq: int = -1
    rx_ns: int = 0
    fresh: bool = False
    supervisor_id: str = ""  # the session that sent it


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
        if cfg.hard is None:
            resolve_hard_limits(cfg)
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
        # the newest setpoint sample over the input budget, as received: its key and payload
        # are read at the next tick, not in the callback, so a flood message costs a budget
        # check and one reference
        self._sp_pending: zenoh.Sample | None = None
        self.on_setpoint: Any = None  # probe (set_id, seq) after a setpoint is accepted (bench)
        # a one-set agent whose config names a host listens to that host's batched setpoints
        # (a Host process subscribes once for all its sets and turns this off)
        self.listen_host_batches = True
        rate = INPUTS_PER_TICK * cfg.rate_hz
        self._sp_budget = _Budget(rate, rate / cfg.rate_hz * INPUT_BURST_TICKS)
        self._cmd_budget = _Budget(rate, rate / cfg.rate_hz * INPUT_BURST_TICKS)
        self._flood_reported = 0
        self._flood_report_t = 0.0
        self._sups: set[str] = set()  # live supervisor instance ids ("" = the plain token)
        self._pinned: str | None = None  # the supervisor this set follows while energised
        self._sup_events: collections.deque = collections.deque()
        self.counters = collections.Counter()
        self.rejected_inputs = 0
        self._reject_tokens = REJECT_EVENTS_PER_S
        self._reject_t = time.monotonic()
        self._suppressed = 0
        self._armed_at_ns = 0
        self._state_seq = 0
        # State goes out on the ticks where (tick - state_phase) % state_every == 0; a host
        # spreads its sets' phases so that their State encodes do not pile into one cycle
        self.state_phase = 0
        self._event_seq = 0
        self._emit_lock = threading.Lock()
        self._events: queue.Queue = queue.Queue(maxsize=4096)
        self._event_thread: threading.Thread | None = None
        self._states: collections.deque = collections.deque()
        self._state_wake = threading.Event()
        self._state_stop = False
        self._state_thread: threading.Thread | None = None
        self.state_dropped = 0  # State not queued because the publisher fell behind
        # False: no publishing thread of its own; whoever set it calls publish_states() (a
        # host's one publisher polls all its sets, so the loop never wakes a thread per State)
        self.wake_state_thread = True
        self.state_queued = False  # a State was queued since the host's last wake
        self.state_published = 0
        self._decl: list[Any] = []
        self._token = None
        self._pub_state = None
        self._pub_event = None
        self._fit_thread: threading.Thread | None = None
        self._fit_result: tuple[Any, str | None, str] | None = None
        self._experiment = None
        self._identify_apply = False
        self._candidate: tuple[Any, str, dict] | None = None  # identified, not yet applied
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
        if self.wake_state_thread:
            self._state_thread = threading.Thread(target=self._state_worker, daemon=True)
            self._state_thread.start()
        self.daq.open()
        self.loop.daq.safe()
        self.loop.request("configure", "channel open")
        for n in self._pending_notes:
            self.emit("info", n, "warning", {})
        if not self.cfg.zenoh.user:
            self.emit(
                "info",
                "INSECURE: this agent's zenoh session is not authenticated (no security "
                "bundle); any process on the router can reach it (docs/security.md)",
                "warning",
                {"insecure": True},
            )
        self._decl.append(s.declare_subscriber(wire.setpoint_key(f, i), self._on_setpoint))
        if self.cfg.host is not None and self.listen_host_batches:
            self._decl.append(
                s.declare_subscriber(wire.host_setpoints_key(f, self.cfg.host), self._on_batch)
            )
        self._decl.append(s.declare_subscriber(wire.cmd_key(f, i), self._on_cmd))
        self._decl.append(s.declare_queryable(wire.model_key(f, i), self._on_model_query))
        self._decl.append(
            s.liveliness().declare_subscriber(
                wire.supervisor_alive_any(f), self._on_supervisor, history=True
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
        while True:
            self._state_wake.wait()
            self._state_wake.clear()
            stopping = self._state_stop
            self.publish_states()
            if stopping:
                return

    def publish_states(self) -> int:
        """Encode and send every queued State, in order; returns how many were sent. Called by
        this agent's publishing thread, or by its host's one publisher for all its sets."""
        q = self._states
        sent = 0
        while q:
            item = q.popleft()
            try:
                payload = self._encode_state(item)
            except Exception:  # telemetry never breaks control: counted, the next one goes
                self.counters["state_encode_failures"] += 1
                continue
            try:
                self._pub_state.put(payload)
                self.state_published += 1
                sent += 1
            except Exception:
                self.counters["state_publish_failures"] += 1
        return sent

    def _encode_state(self, item: tuple) -> bytes:
        rec, seq, t_ns, missed, rejected, sp_seq = item
        # the record holds measurements: State.clamped forces them into the contract's bounds
        return wire.encode(
            wire.State.clamped(
                fleet=self.fleet,
                set_id=self.set_id,
                seq=seq,
                t_ns=t_ns,
                mode=rec.mode,
                setpoint_n=rec.setpoint_n,
                tension_n=rec.tension_n,
                voltage_v=rec.voltage_v,
                u_ff_v=rec.u_ff_v,
                u_fb_v=rec.u_fb_v,
                temperature_c=rec.temperature_c,
                faults=dict.fromkeys(rec.faults),
                missed_deadlines=missed,
                rejected_inputs=rejected,
                setpoint_seq=sp_seq,
            )
        )

    def _telemetry(self, rec: TickRecord) -> None:
        st = self.loop.stats
        if (st.ticks - self.state_phase) % self.cfg.state_every:
            return
        self._state_seq += 1
        if len(self._states) >= STATE_QUEUE_LEN:
            self.state_dropped += 1  # the publisher fell behind: count, never wait
            return
        # the tick's figures as they are now; the publisher encodes them (off the loop)
        sp_seq = self._sp.seq
        self._states.append(
            (
                rec,
                self._state_seq,
                self.stamp_ns(),
                st.missed_deadlines,
                self.rejected_inputs,
                sp_seq if sp_seq > 0 else 0,
            )
        )
        if self.wake_state_thread:
            wake = self._state_wake
            if not wake.is_set():  # already set: the worker has not cleared it, so it drains
                wake.set()
        else:
            self.state_queued = True  # the host wakes its publisher once, after its write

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

    @property
    def flood_dropped(self) -> int:
        """Setpoints and commands dropped undecoded over the input budget."""
        return self._sp_budget.dropped + self._cmd_budget.dropped

    def _report_flood(self) -> None:
        """Once a second at most: one event with the inputs dropped over budget."""
        n = self.flood_dropped
        if n == self._flood_reported:
            return
        now = time.monotonic()
        if now - self._flood_report_t < 1.0:
            return
        self._flood_report_t = now
        new, self._flood_reported = n - self._flood_reported, n
        self.counters["flood_dropped"] = n
        self.emit(
            "rejected",
            f"input flood: {new} setpoints/commands over budget not decoded",
            "warning",
            {
                "input": "flood",
                "reason": f"more than {INPUTS_PER_TICK} per tick",
                "dropped": new,
                "dropped_total": n,
                "setpoints_total": self._sp_budget.dropped,
                "commands_total": self._cmd_budget.dropped,
            },
        )

    def _on_setpoint(self, sample: zenoh.Sample) -> None:
        if not self._sp_budget.take():
            # over budget: keep only the newest raw payload (decoded by the loop at its
            # next tick, so the latest still wins); the ones it replaces are counted
            with self._lock:
                self._sp_pending = sample
            return
        self._take_setpoint(str(sample.key_expr), sample.payload.to_bytes())

    def _decode_or_reject(self, kind: str, key: str, payload: bytes) -> Any:
        """The decoded message on ``key``, or None after a rejected-input event of ``kind``
        (a wire error's reason, or anything else a hostile payload might trigger)."""
        try:
            return wire.decode_for_key(key, payload)
        except wire.WireError as e:
            self._reject(kind, e.reason)
        except Exception as e:
            self._reject(kind, f"undecodable: {e!r}"[:300])
        return None

    def _take_setpoint(self, key: str, payload: bytes) -> None:
        msg = self._decode_or_reject("setpoint", key, payload)
        if msg is None:
            return
        self.accept_setpoint(msg.tension_n, msg.seq, msg.supervisor_id)

    def _on_batch(self, sample: zenoh.Sample) -> None:
        """This set's entry of its host's SetpointBatch (one-set agents only)."""
        msg = self._decode_or_reject("setpoint", str(sample.key_expr), sample.payload.to_bytes())
        if msg is None:
            return
        for sid, seq, t in zip(msg.set_ids, msg.seqs, msg.tension_n, strict=True):
            if sid == self.set_id:
                self.accept_setpoint(t, seq, msg.supervisor_id)

    def accept_setpoint(self, tension_n: float, seq: int, supervisor_id: str = "") -> bool:
        """Check one (already decoded) setpoint against its sender, this set's limits and
        sequence, and put it in the inbox for the next tick; shared by the per-set key and a
        host's batched setpoints. Returns whether it was accepted."""
        why = self.sender_refused(supervisor_id)
        if why is not None:
            self.counters["foreign_setpoints"] += 1
            self._reject(
                "setpoint",
                f"setpoint {why}",
                {"seq": seq, "supervisor_id": supervisor_id},
            )
            return False
        lo, hi = self.cfg.tension_min_n, self.cfg.tension_max_n
        if not lo <= tension_n <= hi:
            self._reject(
                "setpoint",
                f"tension_n {tension_n} outside this set's limits [{lo}, {hi}] N",
                {"seq": seq, "tension_n": tension_n},
            )
            return False
        with self._lock:
            if seq <= self._sp.seq:
                stale = True
            else:
                stale = False
                self._sp.tension_n = tension_n
                self._sp.seq = seq
                self._sp.rx_ns = self.clock.now_ns()
                self._sp.fresh = True
                self._sp.supervisor_id = supervisor_id
                self.counters["setpoints_accepted"] += 1
        if stale:
            self.counters["stale_setpoints"] += 1
            self._reject(
                "setpoint",
                f"seq {seq} not newer than {self._sp.seq} (dropped)",
                {"seq": seq, "stale": True},
            )
            return False
        if self.on_setpoint is not None:
            self.on_setpoint(self.set_id, seq)
        return True

    def _on_cmd(self, sample: zenoh.Sample) -> None:
        if not self._cmd_budget.take():
            return
        msg = self._decode_or_reject("command", str(sample.key_expr), sample.payload.to_bytes())
        if msg is None:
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
        sid = wire.supervisor_id_of(str(sample.key_expr))
        if sid is None:
            return
        alive = sample.kind == zenoh.SampleKind.PUT
        with self._lock:
            if alive:
                self._sups.add(sid)
            else:
                self._sups.discard(sid)
            if self._pinned is None or self._pinned == sid:
                # a (new) supervisor starts a new setpoint stream: forget the old one and
                # its seq here, in arrival order, so a setpoint sent right after the token
                # is kept. Another session's token changes nothing while one is pinned.
                self._sp = _SetpointInbox()
            self._sup_events.append((sid, alive))

    def sender_refused(self, supervisor_id: str) -> str | None:
        """Why a setpoint or command from ``supervisor_id`` is not accepted (None: it is):
        only a session holding a supervisor token, and while a set is energised only the
        one it pinned when armed."""
        if not self.cfg.watchdog.require_supervisor:
            return None
        pinned = self._pinned
        name = supervisor_id or "(unnamed)"
        if pinned is not None and supervisor_id != pinned:
            return f"from supervisor {name}, but this set follows {pinned or '(unnamed)'}"
        if supervisor_id not in self._sups:
            return f"from supervisor {name}, which holds no liveliness token"
        return None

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
        """The pinned supervisor's token lives (none pinned: any supervisor's)."""
        pinned = self._pinned
        if pinned is not None:
            return pinned in self._sups
        return bool(self._sups)

    @property
    def pinned_supervisor(self) -> str | None:
        return self._pinned

    def service(self, t_ns: int) -> None:
        """Apply queued inputs and the watchdog; called by the loop before each tick."""
        loop = self.loop
        if self._sp_pending is not None:  # a plain read (GIL); taken under the lock below
            with self._lock:
                pending, self._sp_pending = self._sp_pending, None
            if pending is not None:
                self.counters["setpoints_pending_decoded"] += 1
                # the newest of a flood: one decode per tick
                self._take_setpoint(str(pending.key_expr), pending.payload.to_bytes())
        # one lock per tick; the queues are only copied when something is in them
        with self._lock:
            if self._sup_events:
                sup_events = list(self._sup_events)
                self._sup_events.clear()
            else:
                sup_events = _NONE
            q = self._cmds
            if q:
                cmds = [q.popleft() for _ in range(min(CMDS_PER_TICK, len(q)))]
            else:
                cmds = _NONE
            sp = self._sp
            new_sp = sp.tension_n if sp.fresh else None
            sp.fresh = False
            sp_rx = sp.rx_ns
            sp_sup = sp.supervisor_id
        for sid, alive in sup_events:
            pinned = self._pinned
            d = {"supervisor_id": sid, "pinned": pinned or ""}
            if alive:
                self.emit("found", f"supervisor {sid or '(unnamed)'} present", "info", d)
            elif pinned is None or sid == pinned:
                loop.setpoint_n = None
                self.emit("lost", f"supervisor {sid or '(unnamed)'} liveliness lost", "warning", d)
                if sid == pinned and loop.lifecycle.energised:
                    loop.go_safe("supervisor_lost", "the pinned supervisor's liveliness lost")
            else:  # another session's token: recorded, but it changes nothing here
                self.emit("info", f"supervisor {sid or '(unnamed)'} token gone", "info", d)
        if (
            self.cfg.watchdog.require_supervisor
            and not self.supervisor_alive
            and loop.lifecycle.energised
        ):
            loop.go_safe("supervisor_lost", "no supervisor present")
        if new_sp is not None and (self._pinned is None or sp_sup == self._pinned):
            loop.setpoint_n = new_sp
        lc = loop.lifecycle
        if lc.mode is Mode.ACTIVE:
            ref = max(sp_rx, self._armed_at_ns)
            if t_ns - ref > self._timeout_ns():
                self._forget_setpoint()
                loop.go_safe(
                    "setpoint_stale",
                    f"no setpoint for more than {self.cfg.watchdog.setpoint_timeout_s:g} s",
                )
        mode = lc.mode
        if mode is Mode.SAFE or mode is Mode.FAULT:
            loop.setpoint_n = None
        for c in cmds:
            why = self.sender_refused(c.supervisor_id)
            if why is not None:
                # refused for its sender: counted as a rejected input, answered with a nack
                with self._lock:
                    self.rejected_inputs += 1
                    self.counters["rejected_command_sender"] += 1
                d = {
                    "cmd": c.cmd,
                    "seq": c.seq,
                    "mode": loop.mode.value,
                    "supervisor_id": c.supervisor_id,
                    "refused_sender": True,
                }
                self.emit("nack", f"{c.cmd} refused: command {why}", "warning", d)
                continue
            self._handle_command(c)
        if self._pinned is not None and not loop.lifecycle.energised:
            self._pinned = None  # disarmed, safe or faulted: any live supervisor may command
        self._service_identify()
        self._report_flood()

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
        if self.cfg.watchdog.require_supervisor and c.supervisor_id not in self._sups:
            return False, "cannot arm: no supervisor liveliness token", {}
        if self._fit_thread is not None:
            return False, "cannot arm: model fit in progress", {}
        last = loop.last
        if last is not None and not last.reading_ok:
            return False, f"cannot arm: DAQ reading faulty ({', '.join(last.faults)})", {}
        now = self.clock.now_ns()
        with self._lock:
            if self._sp.supervisor_id != c.supervisor_id:
                # a setpoint another session sent is not this one's to follow
                self._sp = _SetpointInbox()
                loop.setpoint_n = None
            elif now - self._sp.rx_ns > self._timeout_ns():
                self._sp = _SetpointInbox(seq=self._sp.seq)
                loop.setpoint_n = None
            elif self._sp.tension_n is not None:
                loop.setpoint_n = self._sp.tension_n
        tr = loop.request("arm", f"armed by command seq {c.seq}")
        if not tr.accepted:
            return False, f"cannot arm: {tr.reason}", {}
        self._armed_at_ns = now
        self._pinned = c.supervisor_id
        self.emit(
            "info",
            f"following supervisor {c.supervisor_id or '(unnamed)'}",
            "info",
            {"change": "pinned", "supervisor_id": c.supervisor_id},
        )
        return True, "armed", {"supervisor_id": c.supervisor_id}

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

    def reset_blockers(self) -> list[str]:
        """Why a latched safe/fault state may not be reset yet: its cause persists (a
        reading that still carries a plant or sensor fault, a wire estimate still hot)."""
        loop = self.loop
        out = []
        last = loop.last
        if last is not None:
            persisting = [f for f in last.faults if f not in CHANNEL_FAULTS]
            if persisting:
                out.append(f"the DAQ reading still reports {', '.join(sorted(set(persisting)))}")
        stage = getattr(loop.controller, "stage", None)
        lim = getattr(stage, "limits", None)
        t_c = getattr(stage, "temperature_c", math.nan)
        t_max = getattr(lim, "max_temperature_c", None)
        if t_max is not None and math.isfinite(t_c):
            from actuator_agent.control.output_stage import THERMAL_RESET_C

            failure = loop.lifecycle.last_failure
            hot = getattr(stage, "_tripped", False) or (
                failure is not None
                and "temperature" in failure.code
                and t_c > t_max - THERMAL_RESET_C
            )
            if hot:
                out.append(
                    f"the wire temperature estimate {t_c:.1f} C is not yet below "
                    f"{t_max - THERMAL_RESET_C:.1f} C"
                )
        return out

    def _cmd_reset(self, c: wire.Command) -> tuple[bool, str, dict]:
        loop = self.loop
        if loop.mode in (Mode.FAULT, Mode.SAFE):
            failure = loop.lifecycle.last_failure
            why = {
                "latched_by": failure.code if failure is not None else "estop",
                "latched_message": failure.message if failure is not None else "",
            }
            blockers = self.reset_blockers()
            if blockers:
                return (
                    False,
                    "reset refused, the cause persists: " + "; ".join(blockers),
                    {**why, "blockers": blockers},
                )
            ok, message, detail = self._do_reset(c)
            return ok, message, {**why, **detail}
        return self._do_reset(c)

    def _do_reset(self, c: wire.Command) -> tuple[bool, str, dict]:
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
            loosen = self.cfg.hard.violations(args["limits"])
            if loosen:
                return (
                    False,
                    "configure refused: it would loosen the hard limits ("
                    + "; ".join(loosen)
                    + f"); they come from {self.cfg.hard.source}",
                    {"hard_limits": self.cfg.hard.to_dict()},
                )
            new_cfg.limits = {**self.cfg.limits, **args["limits"]}
        try:
            new_cfg.validate("configure")
            ctrl, note = build_controller(new_cfg, self.model, self.period_s)
        except (ValueError, TypeError) as e:
            return False, f"configure rejected: {e}", {}
        old = _config_view(self.cfg, self.loop.controller)
        self.cfg = new_cfg
        _carry_thermal(ctrl, self.loop.controller)
        self.loop.controller = ctrl
        self.loop.request("configure", "reconfigured")
        new = _config_view(new_cfg, ctrl)
        changed = sorted(k for k in set(old) | set(new) if old.get(k) != new.get(k))
        self.emit(
            "info",
            f"configuration changed by command seq {c.seq}: {', '.join(changed) or 'nothing'}",
            "warning" if changed else "info",
            {"change": "configure", "seq": c.seq, "changed": changed, "old": old, "new": new},
        )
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
        if self.cfg.watchdog.require_supervisor and c.supervisor_id not in self._sups:
            return False, "cannot identify: no supervisor liveliness token", {}
        args = dict(c.args)
        apply = args.pop("apply", False)
        if not isinstance(apply, bool):
            return False, f"identify rejected: apply must be true or false, got {apply!r}", {}
        if self.cfg.resolved_model_dir() is None:
            return (
                False,
                "identify refused: no model directory (set model_dir or model in the agent "
                "file, or --model-dir)",
                {},
            )
        try:
            icfg = experiment_args(self.cfg.identify, args)
        except ValueError as e:
            return False, f"identify rejected: {e}", {}
        exp = DecayingSineExperiment(icfg, start_ns=self.clock.now_ns(), period_s=self.period_s)
        tr = loop.request("identify", f"identification started by command seq {c.seq}")
        if not tr.accepted:
            return False, tr.reason, {}
        self._experiment = exp
        self._identify_cfg = icfg
        self._identify_apply = apply
        self._pinned = c.supervisor_id
        loop.open_loop = exp
        return (
            True,
            f"identification started ({icfg.duration_s:g} s open loop)",
            {
                "duration_s": icfg.duration_s,
                "freq_hz": icfg.freq_hz,
                "model": icfg.model,
                "apply": apply,
            },
        )

    def _cmd_apply_model(self, c: wire.Command) -> tuple[bool, str, dict]:
        """Make the last identified (and validated) model the running one."""
        if c.args:
            return False, f"apply_model takes no args, got {sorted(c.args)}", {}
        cand = self._candidate
        if cand is None:
            return False, "no identified model waiting to be applied", {}
        if self.loop.lifecycle.energised:
            return False, "apply_model refused while energised: disarm first", {}
        model, path, verdict = cand
        if not verdict["ok"]:
            return False, f"model {path} failed validation: {verdict['reason']}", verdict
        self._apply_model(model, path, verdict)
        return True, f"model applied: {path}", {"model_file": path}

    def _apply_model(self, model: Any, path: str, verdict: dict) -> None:
        loop = self.loop
        old = self.model_path or ""
        ctrl, note = build_controller(self.cfg, model, self.period_s)
        _carry_thermal(ctrl, loop.controller)
        loop.controller = ctrl
        self.model, self.model_path = model, path
        self._candidate = None
        self.emit(
            "info",
            f"model applied: {path}",
            "info",
            {"change": "model", "old": old, "new": path, "note": note, **verdict},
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
            res = self._fit_result or (None, None, "fit produced nothing", {})
            model, path, message, verdict = res
            self._fit_result = None
            if model is None:
                self.emit("fault", f"identification failed: {message}", "error", {})
                return
            self._candidate = (model, path, verdict)
            self.emit(
                "info",
                f"model identified and stored: {message}; validation "
                + ("passed" if verdict["ok"] else f"failed: {verdict['reason']}"),
                "info" if verdict["ok"] else "warning",
                {"model_file": path or "", **verdict},
            )
            if self._identify_apply and verdict["ok"]:
                if loop.lifecycle.energised:
                    self.emit("info", "model not applied: the set is energised", "warning", {})
                else:
                    try:
                        self._apply_model(model, path, verdict)
                    except ValueError as e:
                        self.emit("fault", f"model not applied: {e}", "error", {})
            elif not self._identify_apply:
                self.emit(
                    "info",
                    "model stored, not applied (send apply_model, or identify with apply)",
                    "info",
                    {"model_file": path or ""},
                )

    def _start_fit(self, exp: Any) -> None:
        from actuator_agent import _jit
        from actuator_agent.runtime import fit_child

        # interpreted kernels track a set, but a fit needs compiled ones: a child does it
        fit = fit_child.fit_in_child if _jit.engine() == "python" else fit_child.fit_validate_save
        icfg = self._identify_cfg
        out_dir = self.cfg.resolved_model_dir()
        current = self.model
        max_nrmse = self.cfg.model_apply_max_nrmse
        prov = {
            "fleet": self.fleet,
            "set_id": self.set_id,
            "daq": self.cfg.daq.backend,
            "ao": self.cfg.daq.ao_channel,
            "ai": self.cfg.daq.ai_channel,
            "started_t_ns": exp.start_ns,
        }
        note = getattr(self.loop.controller, "thermal_note", "")
        if note:  # the run was protected by a conservative observer: the refusal says so
            prov["observer_note"] = note

        def work() -> None:
            try:
                self._fit_result = fit(exp, icfg, out_dir, prov, current, max_nrmse)
            except Exception as e:
                self._fit_result = (None, None, f"{e!r}"[:500], {})

        self.emit("info", f"identification run complete ({exp.n} samples): fitting", "info", {})
        self._fit_thread = threading.Thread(target=work, daemon=True)
        self._fit_thread.start()


def validate_model(model: Any, current: Any, exp: Any, max_nrmse: float) -> dict[str, Any]:
    """Check a fitted model against the set's recent data before it may run: the record
    of the identification run just made on this channel (it starts at rest, as a model's
    simulation does). It passes if its NRMSE there is at most ``max_nrmse`` and no worse
    than the running model's on the same data."""
    from actuator_agent.model.identify import records_nrmse
    from actuator_agent.model.records import Record

    t, u, y = exp.arrays()
    rec = Record.from_arrays(t, u, y, source="recent data (identification run)")
    e_new, _ = records_nrmse(model, [rec])
    out: dict[str, Any] = {"nrmse": float(e_new), "max_nrmse": max_nrmse, "samples": int(t.size)}
    e_cur = None
    if current is not None and hasattr(current, "simulate"):
        try:
            e_cur, _ = records_nrmse(current, [rec])
            out["current_nrmse"] = float(e_cur)
        except Exception as e:  # a current model that cannot run this data does not block
            out["current_error"] = f"{e!r}"[:200]
    if not math.isfinite(e_new) or e_new > max_nrmse:
        out.update(ok=False, reason=f"NRMSE {100 * e_new:.1f} % above {100 * max_nrmse:.1f} %")
    elif e_cur is not None and math.isfinite(e_cur) and e_new > e_cur:
        out.update(
            ok=False,
            reason=f"NRMSE {100 * e_new:.1f} % worse than the running model's {100 * e_cur:.1f} %",
        )
    else:
        out.update(ok=True, reason="")
    return out


def _config_view(cfg: AgentConfig, controller: Any) -> dict[str, Any]:
    """What ``configure`` can change, as the controller really runs it (for the old/new
    event): kind, gains and the effective output limits."""
    d: dict[str, Any] = {"controller": cfg.controller, "gains": dict(cfg.gains)}
    c = getattr(controller, "config", None)
    lim = getattr(c, "limits", None)
    if lim is not None and hasattr(lim, "to_dict"):
        d["limits"] = lim.to_dict()
    else:
        d["limits"] = dict(cfg.limits)
    return d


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
