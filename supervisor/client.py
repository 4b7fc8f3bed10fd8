"""The supervisor's zenoh node: liveliness token, setpoints, commands, supervisor events.

Setpoints and commands go out reliably with ``CongestionControl.BLOCK`` (DROP loses messages
with 20 agents, DESIGN.md section 4) and ``express`` (no batching delay). Sequence numbers are
per set and consecutive; they start from the wall clock in microseconds so a restarted
supervisor never reuses a number an agent has already seen (agents drop stale sequence numbers).

Message timestamps (``t_ns``) are wall-clock nanoseconds (``time.time_ns()``), the clock every
process on the fleet shares; ages and deadlines inside the supervisor use the monotonic clock.

Setpoints are encoded by :func:`contract.wire.encode` (msgspec, validated): a setpoint with
NaN or an out-of-range tension raises :class:`~contract.wire.WireError` and is not sent.
"""

from __future__ import annotations

import secrets
import threading
import time
from collections.abc import Iterable, Mapping
from typing import Any

import zenoh

from contract import wire
from contract.session import ZenohSettings, make_config
from supervisor.fleet_view import Change, FleetView


def new_supervisor_id() -> str:
    """A fresh supervisor instance id (64 random bits, hex)."""
    return secrets.token_hex(8)


def live_supervisor_ids(session: zenoh.Session, fleet: str, timeout_s: float = 1.0) -> list[str]:
    """The instance ids of the supervisor tokens alive now ("" = the plain token)."""
    out = []
    for r in session.liveliness().get(wire.supervisor_alive_any(fleet), timeout=timeout_s):
        if r.ok is not None:
            sid = wire.supervisor_id_of(str(r.ok.key_expr))
            if sid is not None:
                out.append(sid)
    return sorted(set(out))


def now_ns() -> int:
    """Timestamp for wire messages (wall clock, shared by every process on the host)."""
    return time.time_ns()


class SupervisorClient:
    """One zenoh session for the supervisor side: publish, command, watch (``with`` it)."""

    def __init__(
        self,
        fleet: str,
        set_ids: Iterable[int],
        settings: ZenohSettings,
        *,
        hold_token: bool = True,
        lost_after_s: float = 1.0,
        announce_changes: bool = True,
        session: zenoh.Session | None = None,
        hosts: Mapping[str, Iterable[int]] | None = None,
        supervisor_id: str | None = None,
        router_session: zenoh.Session | None = None,
    ) -> None:
        self.fleet = wire.check_fleet(fleet)
        self.set_ids = sorted(set(set_ids))
        self._own_session = session is None
        self.session = session if session is not None else zenoh.open(make_config(settings))
        self._lock = threading.Lock()
        base = time.time_ns() // 1000
        self._sp_seq = dict.fromkeys(self.set_ids, base)
        self._cmd_seq = dict.fromkeys(self.set_ids, base)
        self._ev_seq = base
        self._announce = announce_changes
        # this session's instance id: in its token key and in every setpoint and command,
        # so an agent follows exactly the session that armed it. Without a token of its own
        # a client acts for an existing session (``supervisor_id``; "" = the plain token).
        if supervisor_id is None:
            supervisor_id = new_supervisor_id() if hold_token else ""
        if not wire.SUPERVISOR_ID_RE.match(supervisor_id):
            raise ValueError(f"invalid supervisor id {supervisor_id!r}")
        self.supervisor_id = supervisor_id
        self.token = (
            self.session.liveliness().declare_token(wire.supervisor_alive_key(fleet, supervisor_id))
            if hold_token
            else None
        )
        kw: dict[str, Any] = {
            "congestion_control": zenoh.CongestionControl.BLOCK,
            "reliability": zenoh.Reliability.RELIABLE,
            "express": True,
        }
        self._sp_pub = {
            i: self.session.declare_publisher(wire.setpoint_key(fleet, i), **kw)
            for i in self.set_ids
        }
        self._cmd_pub = {
            i: self.session.declare_publisher(
                wire.cmd_key(fleet, i), priority=zenoh.Priority.INTERACTIVE_HIGH, **kw
            )
            for i in self.set_ids
        }
        # events are never dropped (reliable, BLOCK) and go ahead of the agents' State
        self._ev_pub = self.session.declare_publisher(
            wire.supervisor_event_key(fleet), priority=zenoh.Priority.DATA_HIGH, **kw
        )
        # host processes: one SetpointBatch per host and plan tick (one zenoh callback in the
        # host instead of one per set); the per-set keys stay for single-set commands
        self.hosts = {h: [i for i in ids if i in self._sp_seq] for h, ids in (hosts or {}).items()}
        self.hosts = {h: ids for h, ids in self.hosts.items() if ids}
        self._host_of = {i: h for h, ids in self.hosts.items() for i in ids}
        # with the fleet's router in this process (``router_session``: demo, ``run
        # --with-router``) the batches leave from the router's own session: the put routes in
        # this thread straight into each host's link, instead of crossing a loopback link to
        # the router and waiting for the router's threads (which in this process also serve
        # every Python callback and can wait for the GIL). The ACL still applies on the way
        # out (each host's egress rule admits only its own batch key).
        self.router_session = router_session
        bsess = router_session if router_session is not None else self.session
        self._batch_pub = {
            h: bsess.declare_publisher(wire.host_setpoints_key(fleet, h), **kw) for h in self.hosts
        }
        self._batch_seq = base
        # before the view: its liveliness history callbacks may fire during its construction
        self._extra_listeners: list = []
        self.view = FleetView(
            self.session, fleet, self.set_ids, lost_after_s=lost_after_s, on_change=self._changed
        )

    # ------------------------------------------------------------------ lifecycle

    def __enter__(self) -> SupervisorClient:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def close(self) -> None:
        """Undeclare everything and close the session (agents see the token vanish)."""
        self.view.close()
        for p in [
            *self._sp_pub.values(),
            *self._cmd_pub.values(),
            *self._batch_pub.values(),
            self._ev_pub,
        ]:
            try:
                p.undeclare()
            except Exception:
                pass
        if self.token is not None:
            try:
                self.token.undeclare()
            except Exception:
                pass
            self.token = None
        if self._own_session:
            self.session.close()

    def add_change_listener(self, fn) -> None:
        """Also call ``fn(Change)`` on every lost/found transition."""
        self._extra_listeners.append(fn)

    def _changed(self, ch: Change) -> None:
        if self._announce:
            level = "warning" if ch.kind == "lost" else "info"
            self.event(
                ch.kind,
                f"set {ch.set_id} {ch.kind}: {ch.reason}",
                level=level,
                detail={"set_id": ch.set_id, "reason": ch.reason},
            )
        for fn in list(self._extra_listeners):
            fn(ch)

    # ------------------------------------------------------------------ publishing

    def _next(self, table: dict[int, int], set_id: int) -> int:
        with self._lock:
            table[set_id] += 1
            return table[set_id]

    def send_setpoint(self, set_id: int, tension_n: float, plan_t_ns: int = 0) -> int:
        """Publish one setpoint; returns its sequence number. ``t_ns`` is stamped before the
        encoding, so a receiver's ``rx - t_ns`` covers encode + put + delivery."""
        seq = self._next(self._sp_seq, set_id)
        msg = wire.Setpoint(
            fleet=self.fleet,
            set_id=set_id,
            seq=seq,
            t_ns=now_ns(),
            tension_n=float(tension_n),
            plan_t_ns=max(0, int(plan_t_ns)),
            supervisor_id=self.supervisor_id,
        )
        payload = wire.encode(msg)
        self._sp_pub[set_id].put(payload)
        return seq

    def send_setpoints(self, tensions_n: Mapping[int, float], plan_t_ns: int = 0) -> None:
        """Publish a setpoint to each set in the mapping (one plan tick): one SetpointBatch
        per host for sets that run in a host, a Setpoint per set for the others."""
        if not self.hosts:
            for sid, t in tensions_n.items():
                self.send_setpoint(sid, t, plan_t_ns)
            return
        groups: dict[str, list[tuple[int, float]]] = {}
        for sid, t in tensions_n.items():
            h = self._host_of.get(sid)
            if h is None:
                self.send_setpoint(sid, t, plan_t_ns)
            else:
                groups.setdefault(h, []).append((sid, t))
        for h, items in groups.items():
            self.send_batch(h, items, plan_t_ns)

    def send_batch(
        self, host: str, items: Iterable[tuple[int, float]], plan_t_ns: int = 0
    ) -> list[int]:
        """Publish one host's setpoints as one SetpointBatch; returns the per-set seqs."""
        items = list(items)
        ids = [sid for sid, _ in items]
        seqs = [self._next(self._sp_seq, sid) for sid in ids]
        with self._lock:
            self._batch_seq += 1
            bseq = self._batch_seq
        msg = wire.SetpointBatch(
            fleet=self.fleet,
            host=host,
            seq=bseq,
            t_ns=now_ns(),
            set_ids=ids,
            seqs=seqs,
            tension_n=[float(t) for _, t in items],
            plan_t_ns=max(0, int(plan_t_ns)),
            supervisor_id=self.supervisor_id,
        )
        self._batch_pub[host].put(wire.encode(msg))
        return seqs

    def command(self, set_id: int, cmd: str, args: dict | None = None) -> int:
        """Publish a Command; returns its sequence number (the agent acks with an Event)."""
        if cmd not in wire.COMMANDS:
            raise ValueError(f"unknown command {cmd!r} (one of {', '.join(wire.COMMANDS)})")
        seq = self._next(self._cmd_seq, set_id)
        msg = wire.Command(
            fleet=self.fleet,
            set_id=set_id,
            seq=seq,
            t_ns=now_ns(),
            cmd=cmd,
            args=dict(args or {}),
            supervisor_id=self.supervisor_id,
        )
        self._cmd_pub[set_id].put(wire.encode(msg))
        return seq

    def command_wait(
        self,
        set_ids: Iterable[int],
        cmd: str,
        args: dict | None = None,
        timeout_s: float = 2.0,
    ) -> dict[int, wire.Event | None]:
        """Send ``cmd`` to each set and wait for its ack/nack (None when none came in time)."""
        ids = list(set_ids)
        got: dict[int, wire.Event | None] = dict.fromkeys(ids)
        seqs: dict[int, int] = {}
        done = threading.Event()

        def listener(ev: wire.Event) -> None:
            if (
                ev.set_id in seqs
                and got.get(ev.set_id) is None
                and is_ack_for(ev, seqs[ev.set_id], cmd)
            ):
                got[ev.set_id] = ev
                if all(v is not None for v in got.values()):
                    done.set()

        self.view.add_event_listener(listener)
        try:
            for sid in ids:
                seqs[sid] = self.command(sid, cmd, args)
            done.wait(timeout_s)
        finally:
            self.view.remove_event_listener(listener)
        return got

    def event(
        self, kind: str, message: str, *, level: str = "info", detail: dict | None = None
    ) -> None:
        """Publish a SupervisorEvent (plan phases, lost/found sets, policy decisions)."""
        with self._lock:
            self._ev_seq += 1
            seq = self._ev_seq
        msg = wire.SupervisorEvent(
            fleet=self.fleet,
            seq=seq,
            t_ns=now_ns(),
            kind=kind[:64],
            message=message[:2000],
            level=level,
            detail=dict(detail or {}),
        )
        try:
            self._ev_pub.put(wire.encode(msg))
        except wire.WireError:
            # a detail that does not fit the contract must not stop the supervisor
            self._ev_pub.put(
                wire.encode(
                    wire.SupervisorEvent(
                        fleet=self.fleet,
                        seq=seq,
                        t_ns=msg.t_ns,
                        kind=msg.kind,
                        message=msg.message,
                        level=level,
                    )
                )
            )


def is_ack_for(ev: wire.Event, seq: int, cmd: str) -> bool:
    """Whether an agent Event acknowledges (ack or nack) the command with ``seq``."""
    if ev.kind not in ("ack", "nack"):
        return False
    d = ev.detail or {}
    for k in ("seq", "cmd_seq", "command_seq"):
        if k in d:
            return d[k] == seq
    return d.get("cmd", cmd) == cmd
