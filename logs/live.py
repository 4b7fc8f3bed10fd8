"""Stream the running fleet to rerun: buffer decoded messages, send them every ~100 ms.

The zenoh callback only appends to a deque; a sender thread decodes, batches per set and calls
the same ``send_*`` functions as the file converter. Any exception from rerun (viewer gone,
sink closed) is caught and counted: the fleet never notices the viewer.
"""

from __future__ import annotations

import collections
import threading
import time
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import rerun as rr

from contract import wire
from logs import rerun_convert as rc

# the numeric State fields of the view (mode is sent as its index, see _flush)
_KINDS = {f.name: f.kind for f in wire.field_specs(wire.State)}
STATE_COLS = tuple(c for c in rc.STATE_FIELDS if _KINDS[c] in ("int", "float"))


@dataclass
class LiveStats:
    received: int = 0
    invalid: int = 0
    batches: int = 0
    samples_sent: int = 0
    viewer_errors: int = 0
    last_error: str = ""
    sets: set = field(default_factory=set)


class LiveStreamer:
    """Collect samples from zenoh and push them to a rerun RecordingStream in batches."""

    def __init__(self, rec: rr.RecordingStream, period_s: float = 0.1) -> None:
        self.rec = rec
        self.period_s = period_s
        self.stats = LiveStats()
        self._q: collections.deque = collections.deque()
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="rerun-live", daemon=True)
        self._styled: set[int] = set()
        self._scale = rc.MapScale()
        self._last_t: dict[int, int] = {}
        self._markers_styled = False

    def on_sample(self, sample: Any) -> None:
        self._q.append((str(sample.key_expr), sample.payload.to_bytes()))

    def start(self) -> None:
        self._thread.start()

    def stop(self) -> LiveStats:
        self._stop.set()
        self._thread.join()
        self._flush()
        return self.stats

    def _run(self) -> None:
        while not self._stop.wait(self.period_s):
            self._flush()

    def _flush(self) -> None:
        states: dict[int, list[wire.State]] = {}
        membrane: list[wire.MembraneState] = []
        events: dict[str, list[wire.Message]] = {}
        q = self._q
        while q:
            key, payload = q.popleft()
            self.stats.received += 1
            try:
                msg = wire.decode_for_key(key, payload)
            except (wire.WireError, ValueError):
                self.stats.invalid += 1
                continue
            if isinstance(msg, wire.State):
                states.setdefault(msg.set_id, []).append(msg)
            elif isinstance(msg, wire.MembraneState):
                membrane.append(msg)
            elif isinstance(msg, wire.Event):
                events.setdefault(f"events/set_{msg.set_id:02d}", []).append(msg)
            elif isinstance(msg, wire.SupervisorEvent):
                events.setdefault("events/supervisor", []).append(msg)
        if not (states or membrane or events):
            return
        try:
            if not self._markers_styled:
                rc.send_marker_styles(self.rec)
                self._markers_styled = True
            new = [s for s in states if s not in self._styled]
            if new:
                rc.send_series_styles(self.rec, new)
                self._styled.update(new)
            for sid, msgs in states.items():
                cols = {c: np.array([getattr(m, c) for m in msgs]) for c in STATE_COLS}
                cols["t_ns"] = cols["t_ns"].astype(np.int64)
                cols["mode"] = np.array([wire.MODES.index(m.mode) for m in msgs], np.float64)
                self.stats.samples_sent += rc.send_state(
                    self.rec, sid, cols, prev_t_ns=self._last_t.get(sid)
                )
                self._last_t[sid] = int(cols["t_ns"].max())
                self.stats.sets.add(sid)
            rc.send_membrane(self.rec, membrane, self._scale)
            for ent, msgs in events.items():
                rc.send_events(self.rec, ent, msgs)
            self.stats.batches += 1
        except Exception as e:  # the viewer is never allowed to disturb the fleet
            self.stats.viewer_errors += 1
            self.stats.last_error = f"{type(e).__name__}: {e}"


def run_live(
    session: Any,
    fleet: str,
    rec: rr.RecordingStream,
    stop: threading.Event,
    duration_s: float | None = None,
    period_s: float = 0.1,
) -> LiveStats:
    """Subscribe to the fleet and stream until ``stop`` is set (or duration elapses)."""
    ls = LiveStreamer(rec, period_s)
    ls.start()
    sub = session.declare_subscriber(wire.all_keys(fleet), ls.on_sample)
    t_end = None if duration_s is None else time.monotonic() + duration_s
    try:
        while not stop.is_set():
            if t_end is not None and time.monotonic() >= t_end:
                break
            stop.wait(0.1)
    finally:
        sub.undeclare()
    return ls.stop()
