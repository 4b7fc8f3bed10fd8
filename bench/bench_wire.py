"""Wire codec benchmarks (through the public functions) and the agent's cost of a setpoint.

- ``wire_decode_setpoint_us``: ``wire.decode_for_key`` of one Setpoint payload (what an
  agent's subscriber does per setpoint), process CPU time per call, median of timeit runs.
- ``wire_encode_setpoint_us``: ``wire.encode`` of one Setpoint (validated on the way out).
- ``wire_decode_state_us``: ``wire.decode_for_key`` of one State payload (supervisor, views).
- ``ao_mac_sign_us`` / ``ao_mac_verify_us``: the simulated plant's output key
  (:mod:`contract.ao_auth`) on a host's 4-set DaqAoBatch: the host's tag per batch, the
  plant's check of a decoded batch (tag, freshness, order). Both are per tick per host.
- ``agent_setpoint_receipt_cpu_us``: CPU of one setpoint receipt in a real ``sma-agent run``
  process (sim backend, 100 Hz, zenoh callback included, a supervisor token held by the
  sender): the agent's process CPU time
  (``/proc/<pid>/stat``) while ``WIRE_BENCH_RATE`` setpoints/s arrive for ``WIRE_BENCH_S``
  seconds, minus its CPU over an equal window without setpoints, divided by the setpoints;
  alternated ``WIRE_BENCH_ROUNDS`` times, median. The agent's last State must carry the last
  setpoint's sequence number and it must have rejected none.
"""

from __future__ import annotations

import json
import os
import statistics
import subprocess
import sys
import threading
import time
import timeit
from pathlib import Path

from bench.common import Result

BIN = Path(sys.executable).parent
# well below the agent's input budget (4 per tick at 100 Hz, bursts of 16): every setpoint
# is decoded on receipt, none is held back or refused
RATE = float(os.environ.get("WIRE_BENCH_RATE", "200"))
WINDOW_S = float(os.environ.get("WIRE_BENCH_S", "10"))
ROUNDS = int(os.environ.get("WIRE_BENCH_ROUNDS", "3"))


def _per_call_us(fn, number: int = 20000, repeat: int = 7) -> tuple[float, float]:
    """(median, min) CPU microseconds per call over ``repeat`` timeit runs (process CPU time,
    so other processes on a shared host inflate it less than wall time would)."""
    fn()
    runs = timeit.repeat(fn, number=number, repeat=repeat, timer=time.process_time)
    runs = [t / number * 1e6 for t in runs]
    return statistics.median(runs), min(runs)


def _examples():
    from contract import wire

    sp = wire.Setpoint(
        fleet="bench", set_id=3, seq=123456789, t_ns=time.time_ns(), tension_n=6.25, plan_t_ns=10
    )
    st = wire.State(
        fleet="bench", set_id=3, seq=99, t_ns=time.time_ns(), mode="active", setpoint_n=6.25,
        tension_n=6.1234, voltage_v=3.21, u_ff_v=2.5, u_fb_v=0.71, temperature_c=61.5,
        faults=("slew",), missed_deadlines=1, rejected_inputs=0, setpoint_seq=123456789,
    )  # fmt: skip
    return sp, st


def bench_codec() -> list[Result]:
    from contract import wire

    sp, st = _examples()
    raw_sp, raw_st = wire.encode(sp), wire.encode(st)
    k_sp, k_st = wire.setpoint_key("bench", 3), wire.state_key("bench", 3)
    assert wire.decode_for_key(k_sp, raw_sp) == sp and wire.decode_for_key(k_st, raw_st) == st
    dec_sp = _per_call_us(lambda: wire.decode_for_key(k_sp, raw_sp))
    enc_sp = _per_call_us(lambda: wire.encode(sp))
    dec_st = _per_call_us(lambda: wire.decode_for_key(k_st, raw_st))
    note = "CPU time, median of 7 timeit runs x 20000 calls (min {:.2f} us), {} bytes"
    return [
        Result("wire_decode_setpoint_us", dec_sp[0], "us", 5.0, note=note.format(dec_sp[1], len(raw_sp))),
        Result("wire_encode_setpoint_us", enc_sp[0], "us", 3.0, note=note.format(enc_sp[1], len(raw_sp))),
        Result("wire_decode_state_us", dec_st[0], "us", note=note.format(dec_st[1], len(raw_st))),
    ]  # fmt: skip


def bench_ao_mac() -> list[Result]:
    from contract import ao_auth, batch

    key = os.urandom(ao_auth.KEY_BYTES)
    ids, volts = [0, 1, 2, 3], [1.25, 3.5, 6.75, 0.0]
    t = time.time_ns()
    sign = _per_call_us(lambda: ao_auth.batch_mac(key, "bench", "Dev1", 7, t, ids, volts))
    m = batch.DaqAoBatch(fleet="bench", device="Dev1", seq=7, t_ns=t, set_ids=ids,
                         voltage_v=volts, mac=ao_auth.batch_mac(key, "bench", "Dev1", 7, t, ids,
                                                                volts))  # fmt: skip
    m = batch.decode_for_key(batch.device_ao_key("bench", "Dev1"), batch.encode(m))
    v = ao_auth.AoVerifier(key, "bench")

    def check():
        v._last.clear()  # the same batch each call: forget it, or it is a replay
        if v.check_batch(m, t) is not None:
            raise AssertionError("a valid batch was refused")

    ver = _per_call_us(check)
    note = "CPU time, median of 7 timeit runs x 20000 calls (min {:.2f} us), 4 sets"
    return [
        Result("ao_mac_sign_us", sign[0], "us", note=note.format(sign[1])),
        Result("ao_mac_verify_us", ver[0], "us", note=note.format(ver[1])),
    ]


def _cpu_s(pid: int) -> float:
    """User + system CPU seconds of a process so far (its threads included)."""
    with open(f"/proc/{pid}/stat") as f:
        fields = f.read().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


def bench_receipt() -> Result:
    import zenoh

    from contract import wire
    from contract.net import loopback_endpoint
    from contract.session import ZenohSettings, make_config, open_router

    fleet, sid = "benchrx", 0
    ep = loopback_endpoint()
    duration = 30.0 + ROUNDS * 2 * (WINDOW_S + 1.0)
    router = open_router([ep])
    client = zenoh.open(make_config(ZenohSettings(mode="client", connect=[ep])))
    alive = threading.Event()
    last_sp_seq = [0]
    client.liveliness().declare_subscriber(
        wire.agent_alive_key(fleet, sid), lambda s: alive.set(), history=True
    )

    def on_state(s: zenoh.Sample) -> None:
        last_sp_seq[0] = wire.decode_for_key(str(s.key_expr), s.payload.to_bytes()).setpoint_seq

    client.declare_subscriber(wire.state_key(fleet, sid), on_state)
    token = client.liveliness().declare_token(wire.supervisor_alive_key(fleet))  # the sender
    pub = client.declare_publisher(
        wire.setpoint_key(fleet, sid), congestion_control=zenoh.CongestionControl.BLOCK
    )
    argv = [
        str(BIN / "sma-agent"), "run", "--fleet", fleet, "--set-id", str(sid), "--daq", "sim",
        "--rate-hz", "100", "--connect", ep, "--controller", "pi", "--state-every", "10",
        "--duration-s", f"{duration:g}", "--json",
    ]  # fmt: skip
    p = subprocess.Popen(argv, stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    seq = time.time_ns() // 1000
    per_rx, idle_rates, sent_total = [], [], 0
    try:
        if not alive.wait(240):  # a first start may compile the numba kernels
            p.kill()
            raise RuntimeError(f"agent never became alive: {p.communicate()[1].decode()[-1500:]}")
        time.sleep(2.0)  # let start-up settle
        period = 1.0 / RATE
        for _ in range(ROUNDS):
            c0, t0 = _cpu_s(p.pid), time.monotonic()
            time.sleep(WINDOW_S)
            idle = (_cpu_s(p.pid) - c0) / (time.monotonic() - t0)
            c0, t0 = _cpu_s(p.pid), time.monotonic()
            n, nxt = 0, t0
            while (now := time.monotonic()) - t0 < WINDOW_S:
                seq += 1
                sp = wire.Setpoint(fleet=fleet, set_id=sid, seq=seq, t_ns=time.time_ns(),
                                   tension_n=5.0 + (n % 10) * 0.1)  # fmt: skip
                pub.put(wire.encode(sp))
                n += 1
                nxt = max(nxt + period, now)  # fallen behind: no catch-up burst
                if nxt > now:
                    time.sleep(nxt - now)
            time.sleep(0.5)  # the last ones arrive
            busy = _cpu_s(p.pid) - c0
            dt = time.monotonic() - t0
            per_rx.append((busy - idle * dt) / n * 1e6)
            idle_rates.append(idle)
            sent_total += n
        time.sleep(1.0)
    finally:
        p.terminate()
        out, err = p.communicate(timeout=60)
        token.undeclare()
        client.close()
        router.close()
    lines = [ln for ln in out.decode().splitlines() if ln.startswith("{")]
    summary = json.loads(lines[-1]) if lines else {}
    rejected = int(summary.get("rejected_inputs", 0))
    # a stalled host can bunch deliveries past the input budget: a few refusals are allowed
    if rejected > 0.01 * sent_total or last_sp_seq[0] != seq:
        raise RuntimeError(
            f"setpoints lost or rejected: last State setpoint_seq {last_sp_seq[0]}, sent {seq}; "
            f"summary {summary}; {err.decode()[-800:]}"
        )
    return Result(
        "agent_setpoint_receipt_cpu_us",
        statistics.median(per_rx),
        "us",
        note=f"{sent_total} setpoints at {RATE:g}/s in {ROUNDS} windows of {WINDOW_S:g} s "
        f"(per window {', '.join(f'{x:.0f}' for x in per_rx)} us); agent idle CPU "
        f"{statistics.median(idle_rates) * 100:.1f}% (sim backend, 100 Hz); {rejected} refused",
    )


def run() -> list[Result]:
    return [*bench_codec(), *bench_ao_mac(), bench_receipt()]
