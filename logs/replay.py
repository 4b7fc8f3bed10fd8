"""Republish a recording to zenoh with its original timing (log_time), scaled by a rate.

Safety: the keys that drive hardware or agents (setpoint, cmd, daq/ao, daq/ai and their host
batches) are never
republished unless ``allow_commands`` is set, so replaying next to a live fleet cannot move an
actuator. ``prefix`` replaces the leading ``sma/<fleet>`` of every key; when it is itself
``sma/<name>`` the messages' ``fleet`` fields are rewritten so the replayed traffic stays valid
on the wire.
"""

from __future__ import annotations

import json
import time
from collections.abc import Callable
from dataclasses import dataclass, field

from contract import wire
from logs.reader import RawMessage

COMMAND_TOPICS = (
    "setpoint",
    "cmd",
    "daq/ao",
    "daq/ai",
    # host batches (contract.messages.SetpointBatch, DaqAoBatch, DaqAiBatch) drive agents too
    "host/setpoints",
    "device/daq/ao",
    "device/daq/ai",
)


@dataclass
class ReplayConfig:
    rate: float = 1.0
    start_s: float | None = None  # seconds from the recording's first message
    end_s: float | None = None
    keys: list[str] = field(default_factory=list)  # key expressions to keep (default all)
    loop: bool = False
    prefix: str | None = None
    allow_commands: bool = False
    max_loops: int | None = None

    def validate(self) -> None:
        if not (self.rate > 0 and self.rate < 1e6):
            raise ValueError(f"--rate must be > 0, got {self.rate}")
        if self.start_s is not None and self.end_s is not None and self.end_s <= self.start_s:
            raise ValueError(f"--end {self.end_s} must be after --start {self.start_s}")
        if self.prefix is not None and (
            not self.prefix or self.prefix.endswith("/") or "*" in self.prefix or "$" in self.prefix
        ):
            raise ValueError(f"--prefix {self.prefix!r} must be a key prefix like sma/replay")


def is_command_key(key: str) -> bool:
    try:
        return wire.parse_key(key).topic in COMMAND_TOPICS
    except ValueError:
        return False


def remap(key: str, payload: bytes, prefix: str) -> tuple[str, bytes]:
    """Replace ``sma/<fleet>`` by prefix; rewrite the fleet field if prefix is a fleet."""
    parts = key.split("/", 2)
    if len(parts) < 3 or parts[0] != "sma":
        return key, payload
    new_key = f"{prefix}/{parts[2]}"
    p = prefix.split("/")
    if len(p) == 2 and p[0] == "sma" and wire.FLEET_RE.match(p[1]):
        try:
            obj = json.loads(payload)
            if isinstance(obj, dict) and "fleet" in obj:
                obj["fleet"] = p[1]
                payload = json.dumps(obj, separators=(",", ":")).encode()
        except ValueError:
            pass
    return new_key, payload


def select(msgs: list[RawMessage], cfg: ReplayConfig) -> tuple[list[RawMessage], int]:
    """Messages to replay (time window, keys, command filter); returns (kept, blocked)."""
    import zenoh

    if not msgs:
        return [], 0
    t0 = min(m.log_time for m in msgs)
    lo = None if cfg.start_s is None else t0 + int(cfg.start_s * 1e9)
    hi = None if cfg.end_s is None else t0 + int(cfg.end_s * 1e9)
    exprs = [zenoh.KeyExpr(k) for k in cfg.keys]
    kept, blocked = [], 0
    memo: dict[str, bool] = {}
    for m in msgs:
        if (lo is not None and m.log_time < lo) or (hi is not None and m.log_time > hi):
            continue
        ok = memo.get(m.topic)
        if ok is None:
            try:
                ke = zenoh.KeyExpr(m.topic)
                ok = not exprs or any(e.intersects(ke) for e in exprs)
            except Exception:
                ok = False
            memo[m.topic] = ok
        if not ok:
            continue
        if not cfg.allow_commands and is_command_key(m.topic):
            blocked += 1
            continue
        kept.append(m)
    kept.sort(key=lambda m: m.log_time)
    return kept, blocked


@dataclass
class ReplayStats:
    published: int = 0
    blocked_commands: int = 0
    loops: int = 0
    max_lag_s: float = 0.0
    elapsed_s: float = 0.0


def replay(
    msgs: list[RawMessage],
    put: Callable[[str, bytes], None],
    cfg: ReplayConfig,
    should_stop: Callable[[], bool] = lambda: False,
) -> ReplayStats:
    """Publish ``msgs`` through ``put(key, payload)`` at their recorded pace / rate."""
    cfg.validate()
    kept, blocked = select(msgs, cfg)
    st = ReplayStats(blocked_commands=blocked)
    if not kept:
        return st
    prepared = []
    for m in kept:
        key, payload = (
            (m.topic, m.data) if cfg.prefix is None else remap(m.topic, m.data, cfg.prefix)
        )
        prepared.append((m.log_time, key, payload))
    t_first = prepared[0][0]
    span_s = (prepared[-1][0] - t_first) / 1e9 / cfg.rate
    start = time.perf_counter()
    while True:
        base = time.perf_counter()
        for t, key, payload in prepared:
            target = base + (t - t_first) / 1e9 / cfg.rate
            now = time.perf_counter()
            if target > now:
                time.sleep(target - now)
            else:
                st.max_lag_s = max(st.max_lag_s, now - target)
            put(key, payload)
            st.published += 1
            if should_stop():
                st.elapsed_s = time.perf_counter() - start
                return st
        st.loops += 1
        if not cfg.loop or (cfg.max_loops is not None and st.loops >= cfg.max_loops):
            break
        # keep the pace across loops: the next pass starts one mean interval later
        gap = span_s / max(len(prepared) - 1, 1)
        time.sleep(gap)
    st.elapsed_s = time.perf_counter() - start
    return st
