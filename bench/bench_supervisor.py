"""Supervisor benchmarks: setpoint fan-out latency to 20 agent processes over loopback.

Per plan tick the supervisor publishes one Setpoint to each of 20 sets (reliable,
CongestionControl.BLOCK, express) through a Python-hosted router; 20 receiver processes (one
per set, client sessions like the agents) stamp each arrival with the shared wall clock.
``setpoint_fanout_p50_ms`` / ``_p99_ms``: publish -> receipt per message, over all 20
receivers. ``setpoint_fanout_last_of_20_*``: tick start -> the last of the 20 receipts (the
whole fan-out, which on 2 cores is dominated by waking 20 processes). Lost messages counted.
``setpoint_fanout_send_us_per_tick``: the supervisor's 20 ``send_setpoint`` calls (stamp,
encode, put) per tick; each message is stamped inside its own call, so a message's latency
does not include the earlier puts of its tick. ``setpoint_fanout_from_tick_p50_ms``: tick
start -> receipt per message, which does (it exposes a put that got slower while the
per-message figure got better, e.g. with the lowlatency transport, whose put writes the
socket synchronously).

Knobs (environment): ``SMA_BENCH_FANOUT_S`` run length; ``SMA_BENCH_FANOUT_ROUTER`` where the
router lives: ``inproc`` (a router session in the supervisor's process, the supervisor on its
own client session: what ``sma-supervisor run --with-router`` does), ``process`` (``sma-supervisor
router``) or ``self`` (the supervisor publishes through the router session: one hop less);
``SMA_BENCH_FANOUT_LOWLATENCY=1`` zenoh's lowlatency transport (QoS off) on every session of the
run. The defaults measure what the fleet runs today.

``fleet_20x100hz_missed_deadline_pct`` is engineer 6's (bench_agent.py) when it exists.
The figures are named ``per_set_setpoint_fanout_*``: one receiver process per set, the layout
before host processes. ``bench_hosts.py`` owns ``setpoint_fanout_*`` (20 sets in hosts).
"""

from __future__ import annotations

import contextlib
import os
import shutil
import signal
import socket
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from bench.common import Result
from contract.net import loopback_endpoint

N_AGENTS = 20
RATE_HZ = 50.0
DURATION_S = float(os.environ.get("SMA_BENCH_FANOUT_S", "20"))
ROUTER = os.environ.get("SMA_BENCH_FANOUT_ROUTER", "inproc")  # inproc | process | self
LOWLATENCY = os.environ.get("SMA_BENCH_FANOUT_LOWLATENCY", "0") == "1"
FLEET = "benchfan"
#: zenoh config for the lowlatency transport: no tx queue/batching (a put writes the socket
#: directly), hence no QoS priorities and no fragmentation (a message must fit one 64 KB batch);
#: both ends of a link must ask for it
LOWLATENCY_EXTRA: dict[str, object] = {
    "transport/unicast/lowlatency": True,
    "transport/unicast/qos/enabled": False,
}


@contextlib.contextmanager
def _router(ep: str, where: str, extra: dict[str, object]):
    """The router: hosted in this (the supervisor's) process, or its own process; yields the
    router's session when it is in this process ("self" publishes through it: one hop)."""
    if where in ("inproc", "self"):
        from supervisor.cli_fleet import hosted_router

        with hosted_router([ep], extra=extra) as rs:
            yield rs
        return
    if where != "process":
        raise ValueError(f"SMA_BENCH_FANOUT_ROUTER must be inproc, process or self, not {where!r}")
    if extra:
        raise ValueError("router=process runs `sma-supervisor router`, which has no lowlatency")
    p = subprocess.Popen(
        [str(Path(sys.executable).parent / "sma-supervisor"), "router", "--listen", ep],
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
        start_new_session=True,
    )
    try:
        host, port = ep.split("/")[1].rsplit(":", 1)
        deadline = time.monotonic() + 30
        while time.monotonic() < deadline:
            try:
                socket.create_connection((host, int(port)), timeout=0.2).close()
                break
            except OSError:
                time.sleep(0.1)
        yield None
    finally:
        p.send_signal(signal.SIGINT)
        try:
            p.wait(10)
        except subprocess.TimeoutExpired:
            os.killpg(p.pid, signal.SIGKILL)
            p.wait(5)


def fanout(
    n_agents: int = N_AGENTS,
    duration_s: float = DURATION_S,
    router: str = ROUTER,
    lowlatency: bool = LOWLATENCY,
) -> list[Result]:
    import json

    from contract.session import ZenohSettings
    from supervisor.client import SupervisorClient

    extra = dict(LOWLATENCY_EXTRA) if lowlatency else {}
    ep = loopback_endpoint()
    tmp = Path(tempfile.mkdtemp(prefix="sma-fanout-"))
    stop_file = tmp / "stop"
    procs: list[subprocess.Popen] = []
    tick_starts: dict[int, int] = {}
    send_us: list[float] = []
    try:
        with _router(ep, router, extra) as rsession:
            for i in range(n_agents):
                procs.append(
                    subprocess.Popen(
                        [
                            sys.executable,
                            "-m",
                            "bench.fanout_receiver",
                            ep,
                            FLEET,
                            str(i),
                            str(tmp / f"rx_{i}.csv"),
                            str(stop_file),
                            json.dumps(extra),
                        ],
                        stdout=subprocess.DEVNULL,
                        stderr=subprocess.DEVNULL,
                        start_new_session=True,
                    )
                )
            with SupervisorClient(
                FLEET,
                range(n_agents),
                ZenohSettings(mode="client", connect=[ep], extra=extra),
                hold_token=True,
                session=rsession if router == "self" else None,
            ) as c:
                # receivers publish no state (FleetView.wait_live would wait for it in vain);
                # their liveliness tokens say they are subscribed
                deadline = time.monotonic() + 60
                tok: list[int] = []
                while time.monotonic() < deadline:
                    with c.view._lock:
                        tok = [i for i, s in c.view._slots.items() if s.token]
                    if len(tok) == n_agents:
                        break
                    time.sleep(0.05)
                else:
                    missing = sorted(set(range(n_agents)) - set(tok))
                    raise RuntimeError(f"receivers not up: {missing}")
                time.sleep(1.0)  # let subscriptions propagate
                period = 1.0 / RATE_HZ
                n_ticks = int(duration_s * RATE_HZ)
                t_next = time.monotonic()
                for k in range(n_ticks):
                    t0 = time.time_ns()
                    p0 = time.perf_counter_ns()
                    for i in range(n_agents):
                        seq = c.send_setpoint(i, 5.0 + 0.001 * (k % 100), plan_t_ns=k)
                    send_us.append((time.perf_counter_ns() - p0) / 1e3)
                    tick_starts[seq] = t0  # seqs are equal across sets per tick
                    t_next += period
                    dt = t_next - time.monotonic()
                    if dt > 0:
                        time.sleep(dt)
                time.sleep(0.5)
            stop_file.write_text("stop")
            for p in procs:
                p.wait(timeout=20)
    finally:
        for p in procs:
            if p.poll() is None:
                os.killpg(p.pid, signal.SIGKILL)
                p.wait(timeout=5)
    last_rx: dict[int, int] = {}
    counts: dict[int, int] = {}
    per_msg = []
    from_tick = []
    for i in range(n_agents):
        f = tmp / f"rx_{i}.csv"
        rows = (
            np.loadtxt(f, delimiter=",", dtype=np.int64, ndmin=2)
            if f.stat().st_size
            else np.zeros((0, 3), dtype=np.int64)
        )
        for seq, t_ns, rx in rows:
            seq = int(seq)
            last_rx[seq] = max(last_rx.get(seq, 0), int(rx))
            counts[seq] = counts.get(seq, 0) + 1
            per_msg.append((rx - t_ns) / 1e6)
            if seq in tick_starts:
                from_tick.append((rx - tick_starts[seq]) / 1e6)
    complete = [s for s in tick_starts if counts.get(s, 0) == n_agents]
    shutil.rmtree(tmp, ignore_errors=True)
    lat = np.array([(last_rx[s] - tick_starts[s]) / 1e6 for s in complete])
    lost = sum(n_agents - counts.get(s, 0) for s in tick_starts)
    pm = np.asarray(per_msg)
    where = f"router {router}" + (", lowlatency" if lowlatency else "")
    note = (
        f"{len(tick_starts)} ticks x {n_agents} receiver processes at {RATE_HZ:g} Hz ({where}), "
        f"publish -> receipt per message; {lost} messages lost"
    )
    note_last = f"tick start -> the last of the {n_agents} receipts (the whole fan-out)"
    return [
        Result(
            "per_set_setpoint_fanout_p50_ms", float(np.percentile(pm, 50)), "ms", 1.0, "lower", note
        ),
        Result(
            "per_set_setpoint_fanout_p99_ms",
            float(np.percentile(pm, 99)),
            "ms",
            None,
            "lower",
            note,
        ),
        Result(
            "per_set_setpoint_fanout_last_of_20_p50_ms",
            float(np.percentile(lat, 50)),
            "ms",
            None,
            "lower",
            note_last,
        ),
        Result(
            "per_set_setpoint_fanout_last_of_20_p99_ms",
            float(np.percentile(lat, 99)),
            "ms",
            None,
            "lower",
            note_last,
        ),
        Result("per_set_setpoint_fanout_lost_messages", float(lost), "msgs", 0.0, "lower", note),
        Result(
            "per_set_setpoint_fanout_from_tick_p50_ms",
            float(np.percentile(from_tick, 50)),
            "ms",
            None,
            "lower",
            "tick start -> receipt per message (includes the wait behind the tick's earlier puts)",
        ),
        Result(
            "per_set_setpoint_fanout_send_us_per_tick",
            float(np.median(send_us)),
            "us",
            None,
            "lower",
            f"the supervisor's {n_agents} send_setpoint calls (stamp + encode + put), median",
        ),
    ]


def run() -> list[Result]:
    return fanout()
