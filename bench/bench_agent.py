"""Agent runtime benchmarks: 1 kHz loop jitter, start-to-ready time, 20-agent fleet deadlines.

Every figure comes from real ``sma-agent run`` processes on loopback zenoh (a router hosted
in this process), so it includes imports, warm-up, the DAQ backend and telemetry.

- ``agent_1khz_jitter_p99_us``: one agent, sim backend, 1 kHz, wall clock, 10 s; p99 of the
  tick-start lateness the agent measures itself (its exit summary).
- ``agent_1khz_rt_jitter_p99_us``: the same with ``--realtime`` (SCHED_FIFO priority 10), what
  a deployment on a dedicated host would use.
- ``agent_start_ready_s``: process start to its liveliness token, warm numba cache (median
  of 5 starts, after one discarded start that warms the OS file cache).
- ``fleet_20x100hz_missed_deadline_pct``: 20 agents (zenoh-sim backend) at 100 Hz against
  ``sma-sim fleet`` for ``FLEET_S`` seconds, armed and following a supervisor's setpoint
  stream; missed deadlines over all ticks of all agents. State at 20 Hz (``--state-every 5``,
  the default fleet's ``state_rate_hz``) and ``--realtime`` (SCHED_FIFO, what a lab host
  that grants rtprio runs: fleet file ``realtime = true``; the note says how many agents were
  refused it and so ran with normal scheduling). ``fleet_20x100hz_normal_missed_deadline_pct``: the same
  without ``--realtime`` (a host that grants no rtprio); ``SMA_BENCH_FLEET_NORMAL=0`` skips it.
The fleet figures are named ``per_set_fleet_20x100hz_*`` (one agent process per set);
``bench_hosts.py`` owns ``fleet_20x100hz_*`` (the same fleet in host processes).
"""

from __future__ import annotations

import json
import os
import statistics
import subprocess
import sys
import threading
import time
from pathlib import Path

from bench.common import Result
from contract.net import loopback_endpoint

BIN = Path(sys.executable).parent
FLEET_S = float(os.environ.get("SMA_BENCH_FLEET_S", "60"))


def _router(ep: str):
    from contract.session import open_router

    return open_router([ep])


def _agent_argv(ep: str, fleet: str, sid: int, daq: str, rate_hz: float, *extra: str) -> list[str]:
    return [
        str(BIN / "sma-agent"),
        "run",
        "--fleet",
        fleet,
        "--set-id",
        str(sid),
        "--daq",
        daq,
        "--rate-hz",
        f"{rate_hz:g}",
        "--connect",
        ep,
        "--controller",
        "pi",
        *extra,
    ]


def _steal_ms() -> float | None:
    """Hypervisor steal time so far, all CPUs (ms; None off Linux): the time the host ran
    something else on our vCPUs, which no scheduling inside the VM can give back."""
    try:
        with open("/proc/stat") as f:
            fields = f.readline().split()
        return int(fields[8]) * 1000.0 / os.sysconf("SC_CLK_TCK")
    except (OSError, IndexError, ValueError):
        return None


def _summary(p: subprocess.Popen, timeout_s: float) -> dict:
    out, err = p.communicate(timeout=timeout_s)
    lines = [ln for ln in out.decode().splitlines() if ln.startswith("{")]
    if p.returncode != 0 or not lines:
        raise RuntimeError(f"agent exited {p.returncode}: {err.decode()[-2000:]}")
    return json.loads(lines[-1])


def bench_jitter(duration_s: float = 10.0, realtime: bool = False) -> Result:
    ep = loopback_endpoint()
    extra = ["--duration-s", str(duration_s), "--state-every", "10", "--json"]
    if realtime:
        extra.append("--realtime")
    with _router(ep):
        argv = _agent_argv(ep, "bench1k", 0, "sim", 1000.0, *extra)
        p = subprocess.Popen(argv, stdout=subprocess.PIPE, stderr=subprocess.PIPE)
        s = _summary(p, duration_s + 60)
    j = s["jitter_us"]
    return Result(
        "agent_1khz_rt_jitter_p99_us" if realtime else "agent_1khz_jitter_p99_us",
        j["p99"],
        "us",
        note=f"p50 {j['p50']:.0f} us, max {j['max']:.0f} us, {s['missed_deadlines']} missed of "
        f"{s['ticks']} ticks, sim backend, wall clock, "
        + ("--realtime (SCHED_FIFO 10)" if realtime else "normal scheduling"),
    )


def bench_start(n: int = 5) -> Result:
    import zenoh

    from contract import wire
    from contract.session import open_session

    ep = loopback_endpoint()
    times = []
    with _router(ep), open_session([ep], mode="client") as s:
        seen = threading.Event()
        s.liveliness().declare_subscriber(
            wire.agent_alive_key("benchstart", 0),
            lambda smp: seen.set() if smp.kind == zenoh.SampleKind.PUT else None,
        )
        for k in range(n + 1):
            seen.clear()
            t0 = time.monotonic()
            p = subprocess.Popen(
                _agent_argv(ep, "benchstart", 0, "sim", 100.0),
                stdout=subprocess.DEVNULL,
                stderr=subprocess.DEVNULL,
            )
            ok = seen.wait(60)
            dt = time.monotonic() - t0
            p.terminate()
            p.wait(20)
            if not ok:
                raise RuntimeError("agent never declared its liveliness token")
            if k:
                times.append(dt)
    return Result(
        "agent_start_ready_s",
        statistics.median(times),
        "s",
        note=f"process start -> liveliness token, warm cache, min {min(times):.2f} max {max(times):.2f} s",
    )


def bench_fleet(
    n_agents: int = 20,
    duration_s: float = FLEET_S,
    realtime: bool = True,
    state_every: int = 5,
    agent_args: tuple[str, ...] = (),
) -> Result:
    import signal

    from contract import wire
    from contract.session import open_session

    ep = loopback_endpoint()
    fleet = "benchfleet"
    procs: list[subprocess.Popen] = []
    with _router(ep), open_session([ep], mode="client") as s:
        alive: set[str] = set()
        s.liveliness().declare_subscriber(
            f"sma/{fleet}/alive/agent/*", lambda smp: alive.add(str(smp.key_expr)), history=True
        )
        token = s.liveliness().declare_token(wire.supervisor_alive_key(fleet))
        last_state: dict[int, tuple[int, int, str]] = {}  # set -> (seq, missed, mode)
        window = {"on": False, "active": 0, "total": 0}

        def on_state(smp):
            d = json.loads(smp.payload.to_bytes())
            last_state[d["set_id"]] = (d["seq"], d["missed_deadlines"], d["mode"])
            if window["on"]:
                window["total"] += 1
                window["active"] += d["mode"] == "active"

        s.declare_subscriber(f"sma/{fleet}/set/*/state", on_state)
        sp_pub = [s.declare_publisher(wire.setpoint_key(fleet, i)) for i in range(n_agents)]
        cmd_pub = [s.declare_publisher(wire.cmd_key(fleet, i)) for i in range(n_agents)]
        sim = subprocess.Popen(
            [str(BIN / "sma-sim"), "fleet", "--fleet", fleet, "--sets", str(n_agents),
             "--connect", ep, "--membrane-hz", "0.2", "--json"],
            stdout=subprocess.PIPE, stderr=subprocess.PIPE,
        )  # fmt: skip
        procs.append(sim)
        extra = ("--state-every", str(state_every), *(("--realtime",) if realtime else ()))
        extra += tuple(agent_args)
        agents = [
            subprocess.Popen(
                _agent_argv(ep, fleet, i, "zenoh-sim", 100.0, "--json", *extra),
                stdout=subprocess.PIPE,
                stderr=subprocess.PIPE,
            )
            for i in range(n_agents)
        ]
        procs += agents
        seq = time.time_ns() // 1000
        try:
            t0 = time.monotonic()
            while len(alive) < n_agents and time.monotonic() - t0 < 180:
                time.sleep(0.1)
            start_s = time.monotonic() - t0
            if len(alive) < n_agents:
                raise RuntimeError(f"only {len(alive)} of {n_agents} agents came up")
            armed_at = time.monotonic() + 1.0
            t_on = armed_at + 2.0  # measure from 2 s after arming
            t_end = t_on + duration_s
            armed = False
            next_arm = 0.0
            rearms = 0
            snap0 = None
            steal0 = steal1 = None
            while time.monotonic() < t_end:
                if snap0 is None and time.monotonic() >= t_on:
                    snap0 = dict(last_state)
                    steal0 = _steal_ms()
                    window["on"] = True
                seq += 1
                for i in range(n_agents):
                    sp = wire.Setpoint(fleet=fleet, set_id=i, seq=seq, t_ns=time.time_ns(),
                                       tension_n=3.0)  # fmt: skip
                    sp_pub[i].put(wire.encode(sp))
                now = time.monotonic()
                if now >= armed_at and now >= next_arm:
                    # arm every set not active (as a supervisor's re-arm policy would)
                    seq += 1
                    for i in range(n_agents):
                        if armed and last_state.get(i, (0, 0, ""))[2] == "active":
                            continue
                        c = wire.Command(fleet=fleet, set_id=i, seq=seq, t_ns=time.time_ns(),
                                         cmd="arm")  # fmt: skip
                        cmd_pub[i].put(wire.encode(c))
                        rearms += armed
                    armed = True
                    next_arm = now + 1.0
                time.sleep(0.1)
            snap1 = dict(last_state)
            steal1 = _steal_ms()
            window["on"] = False
            for p in agents:
                p.send_signal(signal.SIGTERM)
            summaries = [_summary(p, 60) for p in agents]
            token.undeclare()
        finally:
            for p in procs:
                if p.poll() is None:
                    p.terminate()
            for p in procs:
                try:
                    p.wait(10)
                except subprocess.TimeoutExpired:
                    p.kill()
    ids = sorted(set(snap0 or {}) & set(snap1))
    # State goes out every state_every-th tick, so seq counts ticks / state_every exactly
    ticks = sum(snap1[i][0] - snap0[i][0] for i in ids) * state_every
    missed = sum(snap1[i][1] - snap0[i][1] for i in ids)
    all_missed = sum(x["missed_deadlines"] for x in summaries)
    all_ticks = sum(x["ticks"] for x in summaries)
    p99 = max(x["jitter_us"]["p99"] for x in summaries)
    active_pct = 100.0 * window["active"] / max(window["total"], 1)
    fifo = sum(x.get("realtime") == "fifo" for x in summaries)
    sched = (
        f"--realtime: {fifo} of {len(summaries)} agents SCHED_FIFO"
        if realtime
        else "normal scheduling"
    )
    return Result(
        "per_set_fleet_20x100hz_missed_deadline_pct"
        if realtime
        else "per_set_fleet_20x100hz_normal_missed_deadline_pct",
        100.0 * missed / max(ticks, 1),
        "%",
        target=0.1,
        note=f"{missed} of {ticks} ticks in the {duration_s:g} s armed window ({len(ids)} agents "
        f"+ sma-sim fleet, 3 N, {sched}, State every {state_every} ticks); states active "
        f"{active_pct:.1f} %, {rearms} re-arms; whole runs "
        f"incl. start "
        f"{all_missed}/{all_ticks}; all up in {start_s:.1f} s; worst p99 jitter {p99:.0f} us"
        + (
            f"; host steal time in the window {steal1 - steal0:.0f} ms"
            if steal0 is not None and steal1 is not None
            else ""
        ),
    )


def run() -> list[Result]:
    out = [bench_start(), bench_jitter(), bench_jitter(realtime=True)]
    if os.environ.get("SMA_BENCH_SKIP_FLEET") != "1":
        try:
            import sim.fleet  # noqa: F401
        except ImportError:
            pass
        else:
            out.append(bench_fleet())
            if os.environ.get("SMA_BENCH_FLEET_NORMAL") != "0":
                out.append(bench_fleet(realtime=False))
    return out
