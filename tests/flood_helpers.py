"""A 10 kHz input flood from several processes (tests/test_hostile.py).

Encoding each message and sleeping between puts held the old publisher to 4.6-7.5 k/s. Here
the payloads are encoded before the start (a put is then the only work per message) and sent
in unpaced bursts every ``BURST_S``, from ``n_procs`` spawned processes (each with its own
zenoh session, ``rate_per_s / n_procs`` each); each reports what it sent.
"""

from __future__ import annotations

import multiprocessing as mp
import time
from typing import Any

BURST_S = 0.005  # one burst per 5 ms: 50 messages at 10 kHz, few wake-ups for the attacker


def _flood_proc(
    settings: Any,
    fleet: str,
    set_id: int,
    kind: str,
    seq0: int,
    n: int,
    rate_per_s: float,
    duration_s: float,
    go: Any,
    q: Any,
) -> None:
    import zenoh

    from contract import wire
    from contract.session import make_config

    t_ns = time.time_ns()
    if kind == "setpoint":
        key = wire.setpoint_key(fleet, set_id)
        payloads = [
            wire.encode(
                wire.Setpoint(fleet=fleet, set_id=set_id, seq=seq0 + k, t_ns=t_ns, tension_n=12.0)
            )
            for k in range(n)
        ]
    else:
        key = wire.cmd_key(fleet, set_id)
        payloads = [
            wire.encode(
                wire.Command(fleet=fleet, set_id=set_id, seq=seq0 + k, t_ns=t_ns, cmd="disarm")
            )
            for k in range(n)
        ]
    with zenoh.open(make_config(settings)) as s:
        pub = s.declare_publisher(key)
        pub.put(payloads[0])  # the route is up before the clock starts
        q.put(("ready", 0, 0.0))
        if not go.wait(120):
            q.put(("done", 0, 0.0))
            return
        t0 = time.monotonic()
        sent = 1
        while sent < n:
            el = time.monotonic() - t0
            if el >= duration_s:
                break
            due = min(n, int(el * rate_per_s) + 1)
            while sent < due:  # a burst, unpaced: what came due since the last one
                pub.put(payloads[sent])
                sent += 1
            time.sleep(BURST_S - (time.monotonic() - t0) % BURST_S)
        q.put(("done", sent - 1, time.monotonic() - t0))


class Flood:
    """``n_procs`` processes flooding one set's setpoint (or cmd) key at ``rate_per_s`` in all:
    ``start()`` (returns when every process is connected and has its payloads), ``go()``,
    ``wait()`` -> (messages sent, longest send window s)."""

    def __init__(
        self,
        settings: Any,
        fleet: str,
        set_id: int,
        *,
        kind: str = "setpoint",
        rate_per_s: float = 10_000.0,
        duration_s: float = 3.0,
        n_procs: int = 1,
        seq0: int = 2**62,
    ) -> None:
        ctx = mp.get_context("spawn")
        self.q = ctx.Queue()
        self._go = ctx.Event()
        per = rate_per_s / n_procs
        n = int(per * duration_s) + 2
        self.procs = [
            ctx.Process(
                target=_flood_proc,
                args=(
                    settings,
                    fleet,
                    set_id,
                    kind,
                    seq0 + 1 + p * (n + 10),
                    n,
                    per,
                    duration_s,
                    self._go,
                    self.q,
                ),
                daemon=True,
            )
            for p in range(n_procs)
        ]
        self.duration_s = duration_s

    def start(self, timeout_s: float = 90.0) -> None:
        for p in self.procs:
            p.start()
        for _ in self.procs:
            what, _, _ = self.q.get(timeout=timeout_s)
            assert what == "ready", what

    def go(self) -> None:
        self._go.set()

    def wait(self) -> tuple[int, float]:
        sent, longest, done = 0, 0.0, 0
        try:
            for _ in self.procs:
                _, n, dt = self.q.get(timeout=60 + self.duration_s)
                done += 1
                sent += n
                longest = max(longest, dt)
        finally:
            self.close()
        return sent, longest

    def close(self) -> None:
        self._go.set()
        for p in self.procs:
            if p.pid is None:
                continue
            p.join(timeout=5)
            if p.is_alive():
                p.kill()
                p.join(timeout=5)
