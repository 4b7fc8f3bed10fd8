"""Synthetic, contract-valid fleet traffic: for tests, benchmarks and the README screenshot.

A plan of three phases (uniform 6 N, a step to 8 N, a sine) drives 20 sets whose tension follows
the setpoint through a second-order response with a hysteretic feedforward voltage and a
proportional feedback part; the membrane reports a wrinkle map at 1 Hz. The numbers are only
plausible, not a plant model (sim/ has that); what matters is that every message is valid on
the wire and the counts are known. ``python -m logs.synth publish`` sends it over zenoh in real
time; :func:`write_mcap` writes a recording directly (fast templates, checked against
wire.encode by a test).
"""

from __future__ import annotations

import json
import math
import sys
import time
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

import click
import numpy as np

from contract import wire

PHASES = (("uniform-6", 0.0), ("step-8", 0.3), ("sine", 0.6))  # name, start as duration fraction

_STATE = (
    '{"schema":"sma.state/1","fleet":"%s","set_id":%d,"seq":%d,"t_ns":%d,"mode":"%s",'
    '"setpoint_n":%r,"tension_n":%r,"voltage_v":%r,"u_ff_v":%r,"u_fb_v":%r,'
    '"temperature_c":%r,"faults":%s,"missed_deadlines":%d,"rejected_inputs":%d,'
    '"setpoint_seq":%d}'
)


@dataclass
class SynthConfig:
    """Shape of the synthetic run."""

    fleet: str = "demo"
    sets: int = 20
    rate_hz: float = 100.0
    duration_s: float = 10.0
    membrane_hz: float = 1.0
    grid_n: int = 16
    t0_ns: int = 1_700_000_000_000_000_000
    seed: int = 0
    safe_set: int | None = 3  # this set drops to "safe" for 5 % of the run


def setpoints(cfg: SynthConfig, t_s: np.ndarray, set_id: int) -> np.ndarray:
    """The plan's setpoint (N) of one set at times t_s."""
    d = cfg.duration_s
    sp = np.full(t_s.shape, 6.0)
    sp[t_s >= PHASES[1][1] * d] = 8.0
    sine = t_s >= PHASES[2][1] * d
    sp[sine] = 6.0 + 2.0 * np.sin(2 * np.pi * 0.2 * t_s[sine] + 0.3 * set_id)
    return sp


def set_series(cfg: SynthConfig, set_id: int) -> dict[str, np.ndarray]:
    """All State columns of one set (vectorised)."""
    rng = np.random.default_rng(cfg.seed * 1000 + set_id)
    n = round(cfg.duration_s * cfg.rate_hz)
    dt = 1.0 / cfg.rate_hz
    t_s = np.arange(n) * dt
    sp = setpoints(cfg, t_s, set_id)
    # second-order response (wn 6 rad/s, zeta 0.5: ~16 % overshoot), semi-implicit Euler
    wn, zeta = 6.0 * (1 + 0.05 * set_id / max(cfg.sets, 1)), 0.5
    y = np.empty(n)
    v = 0.0
    yk = float(sp[0]) if n else 0.0
    for k in range(n):
        a = wn * wn * (sp[k] - yk) - 2 * zeta * wn * v
        v += a * dt
        yk += v * dt
        y[k] = yk
    y += rng.normal(0.0, 0.02, n)
    # hysteretic feedforward: a play operator of width 0.4 V on a linear map
    lin = 0.4 * sp + 0.5
    u_ff = np.empty(n)
    p = lin[0]
    for k in range(n):
        p = min(max(p, lin[k] - 0.2), lin[k] + 0.2)
        u_ff[k] = p
    u_fb = 0.3 * (sp - y)
    u = np.clip(u_ff + u_fb, 0.0, 7.0)
    temp = 25.0 + 12.0 * u
    mode = np.full(n, "active", dtype=object)
    if cfg.safe_set == set_id:
        a, b = int(0.45 * n), int(0.5 * n)
        mode[a:b] = "safe"
        u[a:b] = 0.0
    miss = (np.arange(n) // max(n // 3, 1)).astype(np.int64) * (set_id % 2)
    t_ns = cfg.t0_ns + np.round(t_s * 1e9).astype(np.int64)
    return {
        "t_ns": t_ns,
        "setpoint_n": sp,
        "tension_n": y,
        "voltage_v": u,
        "u_ff_v": u_ff,
        "u_fb_v": u_fb,
        "temperature_c": temp,
        "mode": mode,
        "missed_deadlines": miss,
    }


def state_payloads(cfg: SynthConfig, set_id: int) -> tuple[np.ndarray, list[bytes]]:
    """(t_ns, encoded State messages) of one set, formatted by template (fast)."""
    s = set_series(cfg, set_id)
    out = []
    f = cfg.fleet
    cols = zip(
        s["t_ns"].tolist(),
        s["mode"].tolist(),
        s["setpoint_n"].tolist(),
        s["tension_n"].tolist(),
        s["voltage_v"].tolist(),
        s["u_ff_v"].tolist(),
        s["u_fb_v"].tolist(),
        s["temperature_c"].tolist(),
        s["missed_deadlines"].tolist(),
        strict=True,
    )
    for seq, (t, m, sp, y, u, uf, ub, tc, md) in enumerate(cols):
        faults = '["over_temperature"]' if m == "safe" else "[]"
        out.append(
            (
                _STATE % (f, set_id, seq, t, m, sp, y, u, uf, ub, tc, faults, md, 0, seq // 10)
            ).encode()
        )
    return s["t_ns"], out


def membrane_messages(cfg: SynthConfig) -> Iterator[tuple[int, wire.MembraneState]]:
    """(t_ns, MembraneState) at membrane_hz: wrinkles shrink as the tensions settle."""
    n = int(cfg.duration_s * cfg.membrane_hz)
    g = cfg.grid_n
    yy, xx = np.mgrid[0:g, 0:g] / max(g - 1, 1)
    for k in range(n):
        t_s = k / cfg.membrane_hz
        frac = 0.4 * math.exp(-t_s / max(cfg.duration_s / 4, 1e-9)) + 0.02
        stress = 1e5 * (1 + 0.3 * np.cos(2 * np.pi * (xx + 0.1 * k)) * np.cos(2 * np.pi * yy))
        wr = (np.hypot(xx - 0.5, yy - 0.5) > 0.7 * (1 - frac)).astype(float) * frac
        yield (
            cfg.t0_ns + int(t_s * 1e9),
            wire.MembraneState(
                fleet=cfg.fleet,
                seq=k,
                t_ns=cfg.t0_ns + int(t_s * 1e9),
                tensions_n=[6.0] * cfg.sets,
                wrinkled_fraction=frac,
                interior_wrinkled_fraction=frac * 0.5,
                edge_wrinkled_fraction=min(1.0, frac * 1.5),
                interior_tension_cv=0.05,
                converged=True,
                passes=3,
                grid_n=g,
                stress_grid_pa=stress.ravel().tolist(),
                wrinkle_grid=wr.ravel().tolist(),
            ),
        )


def event_messages(cfg: SynthConfig) -> list[tuple[str, int, bytes]]:
    """Lifecycle events per set, a rejected setpoint, and the supervisor's phase events."""
    out = []
    for i in range(cfg.sets):
        ev = wire.Event(
            fleet=cfg.fleet,
            set_id=i,
            seq=0,
            t_ns=cfg.t0_ns,
            kind="lifecycle",
            message="inactive -> active",
            detail={"from": "inactive", "to": "active"},
        )
        out.append((wire.event_key(cfg.fleet, i), cfg.t0_ns, wire.encode(ev)))
    t = cfg.t0_ns + int(cfg.duration_s * 0.5e9)
    ev = wire.Event(
        fleet=cfg.fleet,
        set_id=0,
        seq=1,
        t_ns=t,
        kind="rejected",
        level="warning",
        message="setpoint 150 N above the limit 12 N",
        detail={"tension_n": 150.0},
    )
    out.append((wire.event_key(cfg.fleet, 0), t, wire.encode(ev)))
    for idx, (name, frac) in enumerate(PHASES):
        t = cfg.t0_ns + int(frac * cfg.duration_s * 1e9)
        se = wire.SupervisorEvent(
            fleet=cfg.fleet,
            seq=idx,
            t_ns=t,
            kind="phase",
            message=f"phase {idx} {name}",
            detail={"name": name, "index": idx, "t0": t},
        )
        out.append((wire.supervisor_event_key(cfg.fleet), t, wire.encode(se)))
    return out


def all_messages(cfg: SynthConfig) -> list[tuple[int, str, bytes]]:
    """Every message of the run as (t_ns, key, payload), sorted by time."""
    msgs: list[tuple[int, str, bytes]] = []
    for i in range(cfg.sets):
        t, pay = state_payloads(cfg, i)
        key = wire.state_key(cfg.fleet, i)
        msgs.extend(zip(t.tolist(), [key] * len(pay), pay, strict=True))
    mk = wire.membrane_state_key(cfg.fleet)
    msgs.extend((t, mk, wire.encode(m)) for t, m in membrane_messages(cfg))
    msgs.extend((t, k, p) for k, t, p in event_messages(cfg))
    msgs.sort(key=lambda m: m[0])
    return msgs


def write_mcap(path: str | Path, cfg: SynthConfig, chunk_size: int = 1 << 20) -> int:
    """Write the run as a recording (log_time = publish_time = t_ns); returns the count."""
    from logs.recorder import Recorder, RecorderConfig

    rec = Recorder(
        RecorderConfig(
            output=Path(path),
            fleet=cfg.fleet,
            query_models=False,
            chunk_size_bytes=chunk_size,
            flush_period_s=1.0,
        )
    )
    rec._open_next()  # write synchronously (no thread): same channel/schema layout
    n = 0
    for t, k, p in all_messages(cfg):
        rec._write_one(t, k, p)
        n += 1
    rec.stats.received = n
    assert rec._file is not None
    rec._file.finish(rec.stats)
    return n


# --------------------------------------------------------------------------- publisher


@click.group()
def main() -> None:
    """Synthetic fleet traffic over zenoh (test and benchmark helper)."""


@main.command()
@click.option("--connect", required=True)
@click.option("--fleet", default="demo")
@click.option("--sets", default=20, type=int)
@click.option("--rate-hz", default=100.0, type=float)
@click.option("--duration", "duration_s", default=2.0, type=float)
@click.option(
    "--burst",
    default=0,
    type=int,
    help="Instead of the paced run, publish this many State messages as fast as "
    "possible (reliable, CongestionControl.BLOCK).",
)
@click.option(
    "--burst-rate",
    default=0.0,
    type=float,
    help="With --burst: send at this many messages per second (in 1 ms slices) instead of "
    "as fast as possible.",
)
@click.option("--congestion", type=click.Choice(["drop", "block"]), default="block")
@click.option("--set-offset", default=0, type=int, help="First set id (for several publishers).")
@click.option("--wait-match", default=10.0, type=float, help="Wait up to S for a subscriber.")
def publish(
    connect, fleet, sets, rate_hz, duration_s, burst, burst_rate, congestion, set_offset, wait_match
) -> None:
    """Publish a synthetic run; prints a JSON line {published, per_key, elapsed_s} at the end."""
    import zenoh

    from contract.session import open_session

    cc = zenoh.CongestionControl.BLOCK if congestion == "block" else zenoh.CongestionControl.DROP
    cfg = SynthConfig(
        fleet=fleet,
        sets=sets + set_offset,
        rate_hz=rate_hz,
        duration_s=duration_s,
        t0_ns=time.time_ns(),
    )
    per_key: dict[str, int] = {}
    with open_session([connect], mode="client") as s:
        pubs: dict[str, zenoh.Publisher] = {}

        def pub(key: str) -> zenoh.Publisher:
            p = pubs.get(key)
            if p is None:
                p = pubs[key] = s.declare_publisher(key, congestion_control=cc)
            return p

        first = pub(wire.state_key(fleet, set_offset))
        deadline = time.monotonic() + wait_match
        while not first.matching_status.matching and time.monotonic() < deadline:
            time.sleep(0.01)
        if not first.matching_status.matching:
            print(json.dumps({"error": "no subscriber matched"}), flush=True)
            sys.exit(4)
        time.sleep(0.2)  # let the other keys' routes settle too
        t_start = time.perf_counter()
        if burst:
            key = wire.state_key(fleet, set_offset)
            p = pub(key)
            _, pay = state_payloads(
                SynthConfig(
                    fleet=fleet,
                    sets=set_offset + 1,
                    rate_hz=1000,
                    duration_s=min(burst, 20000) / 1000.0,
                ),
                set_offset,
            )
            m = len(pay)
            if burst_rate > 0:  # paced: every 1 ms slice sends what is due by its end
                sl = 0.001
                t0 = time.perf_counter()
                i = 0
                while i < burst:
                    due = min(burst, int((time.perf_counter() - t0 + sl) * burst_rate))
                    while i < due:
                        p.put(pay[i % m])
                        i += 1
                    nxt = t0 + (i + 1) / burst_rate - sl
                    wait = nxt - time.perf_counter()
                    if wait > 0:
                        time.sleep(wait)
            else:
                for i in range(burst):
                    p.put(pay[i % m])
            per_key[key] = burst
        else:
            series = []
            for i in range(set_offset, set_offset + sets):
                _, pay = state_payloads(cfg, i)
                series.append((wire.state_key(fleet, i), pay))
            side = [
                (t, k, p)
                for k, t, p in event_messages(cfg)
                if set_offset == 0
                or wire.parse_key(k).set_id in range(set_offset, set_offset + sets)
            ]
            if set_offset == 0:
                side += [
                    (t, wire.membrane_state_key(fleet), wire.encode(m))
                    for t, m in membrane_messages(cfg)
                ]
            side.sort(key=lambda x: x[0])
            n = len(series[0][1])
            si = 0
            t0 = time.perf_counter()
            for k in range(n):
                target = t0 + k / rate_hz
                now = time.perf_counter()
                if target > now:
                    time.sleep(target - now)
                t_tick = cfg.t0_ns + int(k / rate_hz * 1e9)
                while si < len(side) and side[si][0] <= t_tick:
                    _, key, payload = side[si]
                    pub(key).put(payload)
                    per_key[key] = per_key.get(key, 0) + 1
                    si += 1
                for key, pay in series:
                    pub(key).put(pay[k])
                for key, _ in series:
                    per_key[key] = per_key.get(key, 0) + 1
        elapsed = time.perf_counter() - t_start
        time.sleep(0.3)  # let the last samples leave before the session closes
    print(
        json.dumps({"published": sum(per_key.values()), "per_key": per_key, "elapsed_s": elapsed}),
        flush=True,
    )


if __name__ == "__main__":
    main()
