"""Helpers for the fault, network-namespace and soak tests: small fleet files and plans, and an
observer that timestamps every agent's State on arrival (monotonic clock)."""

from __future__ import annotations

import threading
import time
from collections import defaultdict
from dataclasses import dataclass, field
from pathlib import Path

import zenoh
from conftest import poll_until

from contract import wire
from contract.session import ZenohSettings, make_config


def write_fleet(
    path: Path, fleet: str, ids: list[int], connect: list[str], *, daq: str = "sim",
    model: Path | None = None, controller: str = "pi", extra_set: str = "",
    host_of: dict[int, str] | None = None,
) -> Path:  # fmt: skip
    """A fleet file of simulated sets (in-process plants unless ``daq`` says otherwise);
    ``host_of``: an explicit host per set (``sma-agent host`` groups)."""
    lines = [
        f'fleet = "{fleet}"',
        "[zenoh]",
        f"connect = {list(connect)!r}".replace("'", '"'),
        'mode = "client"',
        "lease_ms = 1000",
        "insecure = true",
        "[supervisor]",
        'policy = "hold"',
        "lost_after_s = 1.0",
        "max_restarts = 5",
        "restart_backoff_s = 0.2",
        "[defaults]",
        f'daq = "{daq}"',
        f'controller = "{controller}"',
        "rate_hz = 100",
        "limits = { u_min_v = 1.0, u_max_v = 7.0, tension_min_n = 0.0, tension_max_n = 15.0 }",
    ]
    for i in ids:
        lines += ["[[set]]", f"id = {i}"]
        if model is not None:
            lines.append(f'model = "{model}"')
        if extra_set:
            lines.append(extra_set)
        if host_of and i in host_of:
            lines.append(f'host = "{host_of[i]}"')
    path.write_text("\n".join(lines) + "\n")
    return path


def write_plan(path: Path, n_sets: int, tension_n: float = 6.0, duration_s: float = 600.0) -> Path:
    path.write_text(
        f'name = "hold"\nrate_hz = 10\nsets = {n_sets}\ninitial_tension_n = {tension_n}\n'
        "[limits]\ntension_min_n = 0.5\ntension_max_n = 12.0\n"
        f'[[phase]]\nkind = "uniform"\nduration_s = {duration_s}\ntension_n = {tension_n}\n'
    )
    return path


def write_model(path: Path) -> Path:
    """A valid (not identified: arbitrary but plausible) voltage model file."""
    import numpy as np

    from actuator_agent.hysteresis.maxwell import MaxwellModel
    from actuator_agent.model.set_model import SetModel

    rng = np.random.default_rng(5)
    op = MaxwellModel(
        rng.uniform(0.2, 1.0, 6), rng.uniform(0.2, 1.0, 6), rng.uniform(0.1, 1.5, 6),
        -rng.uniform(0.1, 1.5, 6),
    )  # fmt: skip
    SetModel(op, "voltage", 4.28, None, 1.0, {"source": "fault test"}, {}).save(path)
    return path


@dataclass
class Sample:
    t: float  # monotonic s at arrival
    state: wire.State


@dataclass
class Observer:
    """Subscribes to every set's State and the agents' liveliness; thread-safe lookups."""

    fleet: str
    connect: list[str]
    settings: ZenohSettings | None = None
    states: dict[int, list[Sample]] = field(default_factory=lambda: defaultdict(list))
    alive: dict[int, list[tuple[float, bool]]] = field(default_factory=lambda: defaultdict(list))
    events: dict[int, list[tuple[float, wire.Event]]] = field(
        default_factory=lambda: defaultdict(list)
    )

    def __post_init__(self) -> None:
        self._lock = threading.Lock()
        s = self.settings or ZenohSettings(mode="client", connect=list(self.connect))
        self.session = zenoh.open(make_config(s))
        p = wire.fleet_prefix(self.fleet)
        self._subs = [
            self.session.declare_subscriber(f"{p}/set/*/state", self._on_state),
            self.session.declare_subscriber(f"{p}/set/*/event", self._on_event),
            self.session.liveliness().declare_subscriber(
                f"{p}/alive/agent/*", self._on_alive, history=True
            ),
        ]

    def _on_state(self, s) -> None:
        t = time.monotonic()
        try:
            st = wire.decode_for_key(str(s.key_expr), s.payload.to_bytes())
        except ValueError:
            return
        with self._lock:
            self.states[st.set_id].append(Sample(t, st))

    def _on_event(self, s) -> None:
        t = time.monotonic()
        try:
            ev = wire.decode_for_key(str(s.key_expr), s.payload.to_bytes())
        except ValueError:
            return
        with self._lock:
            self.events[ev.set_id].append((t, ev))

    def arm_acks(self, sid: int, t0: float) -> list[float]:
        """Agent timestamps (t_ns) of ``arm`` acknowledgements that arrived after ``t0``."""
        with self._lock:
            return [
                e.t_ns for t, e in self.events.get(sid, [])
                if t >= t0 and e.kind == "ack" and e.detail.get("cmd") == "arm"
            ]  # fmt: skip

    def _on_alive(self, s) -> None:
        info = wire.parse_key(str(s.key_expr))
        with self._lock:
            self.alive[info.set_id].append((time.monotonic(), s.kind == zenoh.SampleKind.PUT))

    def last(self, sid: int) -> wire.State | None:
        with self._lock:
            v = self.states.get(sid)
            return v[-1].state if v else None

    def since(self, sid: int, t0: float) -> list[Sample]:
        with self._lock:
            return [x for x in self.states.get(sid, []) if x.t >= t0]

    def first_zero_after(self, sid: int, t0: float) -> float | None:
        """Seconds from ``t0`` to the first State at 0 V that arrived after ``t0``."""
        for x in self.since(sid, t0):
            if x.state.voltage_v == 0.0:
                return x.t - t0
        return None

    def alive_change_after(self, sid: int, t0: float, up: bool) -> float | None:
        with self._lock:
            for t, a in self.alive.get(sid, []):
                if t >= t0 and a is up:
                    return t - t0
        return None

    def close(self) -> None:
        for s in self._subs:
            s.undeclare()
        self.session.close()


def wait(pred, timeout_s: float, what: str, poll_s: float = 0.02):
    """Like conftest.wait_for but importable from helpers (fails with AssertionError)."""
    v = poll_until(pred, timeout_s, poll_s)
    if not v:
        raise AssertionError(f"timed out after {timeout_s} s waiting for {what}")
    return v


def wait_agents_live(session, fleet: str, n: int, procs, watched: list) -> object:
    """Wait until ``n`` agent liveliness tokens of ``fleet`` are up, failing early (with the
    process's log) when one of the ``watched`` processes exits; returns the token subscriber
    (undeclare it when done)."""
    alive: dict[str, bool] = {}
    sub = session.liveliness().declare_subscriber(
        f"sma/{fleet}/alive/agent/*",
        lambda smp: alive.__setitem__(str(smp.key_expr), smp.kind == zenoh.SampleKind.PUT),
        history=True,
    )
    wait(
        lambda: sum(alive.values()) == n or any(p.poll() is not None for p in watched),
        120,
        "agents live",
    )
    for p in watched:
        assert p.poll() is None, procs.log(p)
    return sub
