"""What the supervisor knows about every set: liveliness token, latest state and its age, events.

A set is *lost* when its agent's liveliness token disappears (a killed agent: milliseconds) or
when its state stops arriving for ``lost_after_s`` (a hung agent, or one whose token outlives it
until the zenoh lease expires). A monitor thread re-evaluates every 50 ms, so a loss is reported
within about ``lost_after_s + 0.05`` s (1.05 s by default, inside the 1.5 s budget). States are
kept as raw bytes and decoded only when looked at, so 20 agents x 100 Hz cost the supervisor
almost nothing.
"""

from __future__ import annotations

import collections
import threading
import time
from collections.abc import Callable, Iterable
from dataclasses import dataclass, field

import zenoh

from contract import wire

# set lifecycle as seen from the supervisor
WAITING = "waiting"  # never seen yet
LIVE = "live"
LOST = "lost"


@dataclass
class SetStatus:
    """A snapshot of one set as the supervisor sees it."""

    set_id: int
    link: str = WAITING  # waiting | live | lost
    token: bool = False
    state: wire.State | None = None
    state_age_s: float | None = None
    last_event: wire.Event | None = None
    lost_reason: str = ""
    lost_count: int = 0
    found_count: int = 0
    bad_messages: int = 0

    @property
    def mode(self) -> str:
        return self.state.mode if self.state is not None else "-"

    @property
    def faults(self) -> tuple[str, ...]:
        return tuple(self.state.faults) if self.state is not None else ()


@dataclass
class Change:
    """A transition of one set's link: lost or found (``reason`` says why)."""

    set_id: int
    kind: str  # "lost" | "found"
    reason: str
    t_ns: int


@dataclass
class _Slot:
    token: bool = False
    token_since_ns: int = 0
    raw_state: bytes | None = None
    state_rx_ns: int = 0
    state_cache: tuple[bytes, wire.State] | None = None
    link: str = WAITING
    lost_reason: str = ""
    lost_count: int = 0
    found_count: int = 0
    bad: int = 0
    events: collections.deque = field(default_factory=lambda: collections.deque(maxlen=256))


class FleetView:
    """Subscribes to the fleet's tokens, states and events; reports lost/found transitions."""

    def __init__(
        self,
        session: zenoh.Session,
        fleet: str,
        set_ids: Iterable[int],
        *,
        lost_after_s: float = 1.0,
        on_change: Callable[[Change], None] | None = None,
        monitor_period_s: float = 0.05,
    ) -> None:
        self.fleet = wire.check_fleet(fleet)
        self.set_ids = sorted(set(set_ids))
        self.lost_after_ns = int(lost_after_s * 1e9)
        self.on_change = on_change
        self._lock = threading.Lock()
        self._slots = {i: _Slot() for i in self.set_ids}
        self._changes: collections.deque[Change] = collections.deque(maxlen=1024)
        self._event_listeners: list[Callable[[wire.Event], None]] = []
        # called with (set_id, raw State bytes) for every State received (keep them cheap)
        self._state_listeners: list[Callable[[int, bytes], None]] = []
        self.membrane: wire.MembraneState | None = None
        self.unknown_messages = 0
        self._subs = [
            session.liveliness().declare_subscriber(
                wire.all_agent_alive_keys(fleet), self._on_token, history=True
            ),
            session.declare_subscriber(wire.all_state_keys(fleet), self._on_state),
            session.declare_subscriber(wire.all_event_keys(fleet), self._on_event),
            session.declare_subscriber(wire.membrane_state_key(fleet), self._on_membrane),
        ]
        self._stop = threading.Event()
        self._period_s = monitor_period_s
        self._thread = threading.Thread(target=self._monitor, name="fleet-view", daemon=True)
        self._thread.start()

    # ------------------------------------------------------------------ zenoh callbacks

    def _slot_for(self, key: str) -> tuple[int, _Slot] | None:
        try:
            info = wire.parse_key(key)
        except ValueError:
            return None
        if info.fleet != self.fleet or info.set_id is None:
            return None
        slot = self._slots.get(info.set_id)
        return (info.set_id, slot) if slot is not None else None

    def _on_token(self, sample: zenoh.Sample) -> None:
        hit = self._slot_for(str(sample.key_expr))
        if hit is None:
            return
        _, slot = hit
        with self._lock:
            if sample.kind == zenoh.SampleKind.PUT:
                if not slot.token:
                    slot.token_since_ns = time.monotonic_ns()
                slot.token = True
            else:
                slot.token = False
        self.poll()

    def _on_state(self, sample: zenoh.Sample) -> None:
        hit = self._slot_for(str(sample.key_expr))
        if hit is None:
            self.unknown_messages += 1
            return
        sid, slot = hit
        raw = sample.payload.to_bytes()
        with self._lock:
            slot.raw_state = raw
            slot.state_rx_ns = time.monotonic_ns()
        for fn in self._state_listeners:
            fn(sid, raw)

    def _on_event(self, sample: zenoh.Sample) -> None:
        hit = self._slot_for(str(sample.key_expr))
        if hit is None:
            self.unknown_messages += 1
            return
        _, slot = hit
        try:
            ev = wire.decode_for_key(str(sample.key_expr), sample.payload.to_bytes())
        except wire.WireError:
            with self._lock:
                slot.bad += 1
            return
        assert isinstance(ev, wire.Event)
        with self._lock:
            slot.events.append((time.monotonic_ns(), ev))
            listeners = list(self._event_listeners)
        for fn in listeners:
            fn(ev)

    def _on_membrane(self, sample: zenoh.Sample) -> None:
        try:
            m = wire.decode("membrane_state", sample.payload.to_bytes())
        except wire.WireError:
            return
        self.membrane = m  # type: ignore[assignment]

    # ------------------------------------------------------------------ evaluation

    def add_event_listener(self, fn: Callable[[wire.Event], None]) -> None:
        with self._lock:
            self._event_listeners.append(fn)

    def add_state_listener(self, fn: Callable[[int, bytes], None]) -> None:
        """Call ``fn(set_id, raw)`` for every State received (on zenoh's thread: append to a
        queue, decode elsewhere)."""
        self._state_listeners = [*self._state_listeners, fn]

    def remove_event_listener(self, fn: Callable[[wire.Event], None]) -> None:
        with self._lock:
            if fn in self._event_listeners:
                self._event_listeners.remove(fn)

    def poll(self, now_ns: int | None = None) -> list[Change]:
        """Re-evaluate every set's link; returns (and queues, and calls back) the transitions."""
        now = time.monotonic_ns() if now_ns is None else now_ns
        out: list[Change] = []
        with self._lock:
            for sid, s in self._slots.items():
                fresh = s.raw_state is not None and now - s.state_rx_ns <= self.lost_after_ns
                fresh_since_token = fresh and s.state_rx_ns >= s.token_since_ns
                if s.link in (WAITING, LOST):
                    if s.token and fresh_since_token:
                        s.link = LIVE
                        s.found_count += 1
                        s.lost_reason = ""
                        out.append(Change(sid, "found", "token and state", time.time_ns()))
                elif s.link == LIVE:
                    reason = ""
                    if not s.token:
                        reason = "liveliness token lost"
                    elif not fresh:
                        age = (now - s.state_rx_ns) / 1e9
                        reason = f"no state for {age:.2f} s"
                    if reason:
                        s.link = LOST
                        s.lost_count += 1
                        s.lost_reason = reason
                        out.append(Change(sid, "lost", reason, time.time_ns()))
            self._changes.extend(out)
        if self.on_change is not None:
            for ch in out:
                self.on_change(ch)
        return out

    def _monitor(self) -> None:
        while not self._stop.wait(self._period_s):
            try:
                self.poll()
            except Exception:  # a callback error must not kill liveness tracking
                import traceback

                traceback.print_exc()

    def drain_changes(self) -> list[Change]:
        """Transitions since the last call (for callers that poll instead of a callback)."""
        with self._lock:
            out = list(self._changes)
            self._changes.clear()
        return out

    def status(self, set_id: int, now_ns: int | None = None) -> SetStatus:
        """Snapshot of one set (decodes its latest state if it changed)."""
        now = time.monotonic_ns() if now_ns is None else now_ns
        with self._lock:
            s = self._slots[set_id]
            raw, rx = s.raw_state, s.state_rx_ns
            cache = s.state_cache
            ev = s.events[-1][1] if s.events else None
            st = SetStatus(
                set_id=set_id,
                link=s.link,
                token=s.token,
                last_event=ev,
                lost_reason=s.lost_reason,
                lost_count=s.lost_count,
                found_count=s.found_count,
                bad_messages=s.bad,
            )
        if raw is not None:
            if cache is not None and cache[0] is raw:
                st.state = cache[1]
            else:
                try:
                    msg = wire.decode_for_key(wire.state_key(self.fleet, set_id), raw)
                    assert isinstance(msg, wire.State)
                    st.state = msg
                    with self._lock:
                        s.state_cache = (raw, msg)
                except wire.WireError:
                    with self._lock:
                        s.bad += 1
            st.state_age_s = (now - rx) / 1e9
        return st

    def statuses(self) -> list[SetStatus]:
        now = time.monotonic_ns()
        return [self.status(i, now) for i in self.set_ids]

    def live_sets(self) -> list[int]:
        with self._lock:
            return [i for i, s in self._slots.items() if s.link == LIVE]

    def lost_sets(self) -> list[int]:
        with self._lock:
            return [i for i, s in self._slots.items() if s.link == LOST]

    def events_since(self, set_id: int, t_mono_ns: int) -> list[wire.Event]:
        with self._lock:
            return [e for t, e in self._slots[set_id].events if t >= t_mono_ns]

    def wait_live(self, set_ids: Iterable[int], timeout_s: float) -> list[int]:
        """Wait until every set in ``set_ids`` is live; returns the ones still missing."""
        want = set(set_ids)
        deadline = time.monotonic() + timeout_s
        while True:
            self.poll()
            missing = sorted(want - set(self.live_sets()))
            if not missing or time.monotonic() >= deadline:
                return missing
            time.sleep(0.02)

    def close(self) -> None:
        self._stop.set()
        self._thread.join(timeout=2.0)
        for s in self._subs:
            try:
                s.undeclare()
            except Exception:
                pass
        self._subs = []


def render_table(view: FleetView, title: str = "", setpoints_n: dict[int, float] | None = None):
    """A rich table, one row per set: link, mode, setpoint, tension, error, voltage, faults."""
    from rich.table import Table

    t = Table(title=title or f"fleet {view.fleet}", expand=False, pad_edge=False)
    # every column keeps room for its values (at 80 columns rich shrank "set" to nothing);
    # only the notes give way, cut with an ellipsis
    for col, just, width in (
        ("set", "right", 3),
        ("link", "left", 7),
        ("mode", "left", 8),
        ("setpoint N", "right", 5),
        ("tension N", "right", 5),
        ("error N", "right", 5),
        ("voltage V", "right", 4),
        ("temp C", "right", 4),
        ("age s", "right", 4),
    ):
        t.add_column(col, justify=just, no_wrap=True, min_width=width)
    t.add_column("faults / last event", justify="left", no_wrap=True, overflow="ellipsis")
    for st in view.statuses():
        s = st.state
        sp = setpoints_n.get(st.set_id) if setpoints_n else (s.setpoint_n if s else None)
        link_style = {"live": "green", "lost": "bold red", "waiting": "yellow"}[st.link]
        note = ",".join(st.faults)
        if not note and st.last_event is not None and st.last_event.level in ("warning", "error"):
            note = st.last_event.message[:40]
        if st.link == LOST:
            note = (st.lost_reason + " " + note).strip()
        t.add_row(
            str(st.set_id),
            f"[{link_style}]{st.link}[/]",
            st.mode,
            "-" if sp is None else f"{sp:.2f}",
            "-" if s is None else f"{s.tension_n:.2f}",
            "-" if s is None or sp is None else f"{s.tension_n - sp:+.2f}",
            "-" if s is None else f"{s.voltage_v:.2f}",
            "-" if s is None else f"{s.temperature_c:.0f}",
            "-" if st.state_age_s is None else f"{st.state_age_s:.2f}",
            note,
        )
    m = view.membrane
    if m is not None:
        t.caption = (
            f"membrane: interior CV {100 * m.interior_tension_cv:.2f} %, interior wrinkled "
            f"{100 * m.interior_wrinkled_fraction:.1f} %, edge wrinkled "
            f"{100 * m.edge_wrinkled_fraction:.1f} %"
        )
    return t
