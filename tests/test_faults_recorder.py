"""A hung recorder (SIGSTOP) must not disturb control: the router keeps forwarding the agents'
traffic (DAQ writes to the simulated plants, State to the supervisor) while the recorder's link
is congested, and the recorder goes on recording when it wakes up. (The router drops the hung
recorder's session after its 1 s lease, so the hang cannot hold a queue longer than that;
this guards the invariant, whatever the queue settings: it passed with State on DROP with a
1 ms or 50 ms wait and on BLOCK.)

All real processes on loopback: `sma-supervisor router`, `sma-sim fleet` (the plants behind the
zenoh-sim DAQ, so every DAQ read and write crosses the router), three agents publishing State
every tick (100 Hz), `sma-logs record`. The test client plays the supervisor.
"""

from __future__ import annotations

import itertools
import os
import signal
import threading
import time
from collections import defaultdict

import pytest
import zenoh
from conftest import free_port, wait_for
from fleet_helpers import wait_agents_live

from contract import wire
from contract.session import open_session
from logs.reader import iter_messages, summarize

pytestmark = [pytest.mark.slow, pytest.mark.processes]
FLEET = "hungrec"
SETS = (0, 1, 2)
HANG_S = 6.0
# bulk traffic the recorder also subscribes to, so its link really congests while it hangs
# (the kernel's loopback socket buffers alone absorb several MB): 8 kB at 400 Hz
FILLER_BYTES = 8192
FILLER_HZ = 400.0
# the agents' State stream seen by another subscriber may pause less than this while the
# recorder hangs: the zenoh-sim DAQ goes stale after 0.5 s (a router held up that long
# trips every set), so a longer pause is a failure whatever the host load
MAX_GAP_S = 0.5


def test_hung_recorder_does_not_disturb_control(procs, tmp_path) -> None:
    ep = f"tcp/127.0.0.1:{free_port()}"
    router = procs.start("sma-supervisor", "router", "--listen", ep, name="router")
    wait_for(lambda: "listening" in procs.log(router), 30, "router up")
    out = tmp_path / "rec.mcap"
    fleet = procs.start(
        "sma-sim", "fleet", "--fleet", FLEET, "--sets", "8", "--mesh-div", "20",
        "--connect", ep, name="fleet",
    )  # fmt: skip
    rec = procs.start("sma-logs", "record", "-o", str(out), "--fleet", FLEET, "--connect", ep,
                      "--no-models", name="rec")  # fmt: skip
    agents = [
        procs.start("sma-agent", "run", "--fleet", FLEET, "--set-id", str(i), "--daq",
                    "zenoh-sim", "--controller", "pi", "--connect", ep, "--state-every", "1",
                    name=f"agent{i}")
        for i in SETS
    ]  # fmt: skip
    arrivals: dict[int, list[tuple[float, str, tuple[str, ...]]]] = defaultdict(list)
    lock = threading.Lock()

    def on_state(smp: zenoh.Sample) -> None:
        t = time.monotonic()
        st = wire.decode("state", smp.payload.to_bytes())
        with lock:
            arrivals[st.set_id].append((t, st.mode, tuple(st.faults)))

    with open_session([ep]) as s:
        tok_sub = wait_agents_live(s, FLEET, len(SETS), procs, [fleet, rec, *agents])
        wait_for(lambda: "recording" in procs.log(rec), 30, "the recorder to subscribe")
        st_sub = s.declare_subscriber(f"sma/{FLEET}/set/*/state", on_state)
        events: list[str] = []
        ev_sub = s.declare_subscriber(
            f"sma/{FLEET}/set/*/event",
            lambda smp: events.append(smp.payload.to_bytes().decode()[:300]),
        )
        token = s.liveliness().declare_token(wire.supervisor_alive_key(FLEET))
        pubs = {i: s.declare_publisher(wire.setpoint_key(FLEET, i)) for i in SETS}
        seq = 0

        def mode(i: int) -> str | None:
            with lock:
                return arrivals[i][-1][1] if arrivals[i] else None

        def stream(duration_s: float, arm: bool) -> None:
            nonlocal seq
            t_end = time.monotonic() + duration_s
            while time.monotonic() < t_end:
                for i in SETS:
                    seq += 1
                    pubs[i].put(wire.encode(wire.Setpoint(
                        fleet=FLEET, set_id=i, seq=seq, t_ns=time.time_ns(), tension_n=4.0,
                    )))  # fmt: skip
                    if arm and mode(i) != "active":
                        seq += 1
                        s.put(wire.cmd_key(FLEET, i), wire.encode(wire.Command(
                            fleet=FLEET, set_id=i, seq=seq, t_ns=time.time_ns(), cmd="arm",
                        )))  # fmt: skip
                time.sleep(0.1)

        t_arm = time.monotonic()
        while not all(mode(i) == "active" for i in SETS):
            assert time.monotonic() - t_arm < 30, ({i: mode(i) for i in SETS}, events[-6:])
            stream(0.5, arm=True)
        stream(2.0, arm=False)
        filler_stop = threading.Event()

        def filler() -> None:
            pub = s.declare_publisher(
                f"sma/{FLEET}/bulk", congestion_control=zenoh.CongestionControl.DROP
            )
            blob = b"x" * FILLER_BYTES
            while not filler_stop.wait(1.0 / FILLER_HZ):
                pub.put(blob)
            pub.undeclare()

        t_stop = time.monotonic()
        os.kill(rec.pid, signal.SIGSTOP)
        fill = threading.Thread(target=filler, daemon=True)
        fill.start()
        try:
            stream(HANG_S, arm=False)
        finally:
            filler_stop.set()
            fill.join(timeout=5)
            os.kill(rec.pid, signal.SIGCONT)
        t_cont = time.monotonic()
        stream(3.0, arm=False)
        t_end = time.monotonic()
        st_sub.undeclare()
        ev_sub.undeclare()
        for a in agents:
            assert procs.stop(a, signal.SIGTERM, timeout_s=20) == 0, procs.log(a)
        token.undeclare()
        tok_sub.undeclare()
    time.sleep(0.5)
    assert procs.stop(rec, signal.SIGINT, timeout_s=30) == 0, procs.log(rec)
    procs.stop(fleet, signal.SIGTERM, timeout_s=20)

    for i in SETS:
        with lock:
            seen = [x for x in arrivals[i] if t_stop - 1.0 <= x[0] <= t_end]
        assert len(seen) > 100 * (t_end - t_stop) * 0.8, f"set {i}: {len(seen)} States"
        bad = [x for x in seen if x[1] != "active"]
        assert not bad, f"set {i} left active while the recorder hung: {bad[:3]}"
        gaps = [b[0] - a[0] for a, b in itertools.pairwise(seen)]
        assert max(gaps) < MAX_GAP_S, f"set {i}: State paused {max(gaps):.3f} s"
    # the recorder recorded after waking up, and its file is whole
    summary = summarize(out)
    assert summary.closed_cleanly and not summary.truncated
    t_cont_ns = time.time_ns() - int((time.monotonic() - t_cont) * 1e9)
    after = defaultdict(int)
    before = defaultdict(int)
    for m in iter_messages(out):
        if m.msg_type == "state":
            st = wire.decode_for_key(m.topic, m.data)
            (after if st.t_ns > t_cont_ns + 500_000_000 else before)[st.set_id] += 1
    assert all(after[i] > 100 for i in SETS), dict(after)
    print(f"FAULT recorder SIGSTOP {HANG_S:g} s: recorded before/after wake {dict(before)} "
          f"{dict(after)}")  # fmt: skip
