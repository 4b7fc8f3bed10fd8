"""Recording a real fleet run: `sma-sim fleet`, real agents and the recorder, all processes.

The test client plays the supervisor (liveliness token, setpoints, arm). Afterwards every
State stream in the file must be gap-free from its first to its last sequence number (nothing
the agents published while the recorder listened is missing), every setpoint the client sent
must be there exactly once, and the file must pass rerun's independent MCAP validator.
"""

from __future__ import annotations

import json
import signal
import subprocess
import time
from collections import defaultdict

import pytest
from conftest import BIN, wait_for
from fleet_helpers import wait_agents_live

from contract import wire
from contract.session import open_session
from logs.reader import iter_messages, summarize

FLEET = "recfleet"
SETS = (0, 1)


@pytest.mark.processes
@pytest.mark.slow
def test_real_fleet_recording_is_complete_and_valid(procs, zenoh_router, tmp_path) -> None:
    ep = zenoh_router
    out = tmp_path / "fleet.mcap"
    fleet = procs.start(
        "sma-sim", "fleet", "--fleet", FLEET, "--sets", "8", "--mesh-div", "20",
        "--connect", ep, name="fleet",
    )  # fmt: skip
    rec = procs.start("sma-logs", "record", "-o", str(out), "--fleet", FLEET, "--connect", ep,
                      name="rec")  # fmt: skip
    agents = [
        procs.start("sma-agent", "run", "--fleet", FLEET, "--set-id", str(i), "--daq",
                    "zenoh-sim", "--controller", "pi-p3", "--connect", ep, name=f"agent{i}")
        for i in SETS
    ]  # fmt: skip
    sent_setpoints = 0
    with open_session([ep]) as s:
        tok_sub = wait_agents_live(s, FLEET, len(SETS), procs, [fleet, rec, *agents])
        wait_for(lambda: "recording" in procs.log(rec), 30, "the recorder to subscribe")
        token = s.liveliness().declare_token(wire.supervisor_alive_key(FLEET))
        pubs = {i: s.declare_publisher(wire.setpoint_key(FLEET, i)) for i in SETS}
        mode_now: dict[int, str] = {}
        st_sub = s.declare_subscriber(
            f"sma/{FLEET}/set/*/state",
            lambda smp: mode_now.__setitem__(
                *(lambda st: (st.set_id, st.mode))(wire.decode("state", smp.payload.to_bytes()))
            ),
        )
        seq = 0
        t_end = time.monotonic() + 8.0
        next_arm = time.monotonic() + 0.3
        while time.monotonic() < t_end:
            for i in SETS:
                seq += 1
                pubs[i].put(wire.encode(wire.Setpoint(
                    fleet=FLEET, set_id=i, seq=seq, t_ns=time.time_ns(), tension_n=3.0,
                )))  # fmt: skip
                sent_setpoints += 1
            # arm (again) until active: the agent needs the token and a fresh setpoint first
            if time.monotonic() >= next_arm:
                next_arm = time.monotonic() + 0.5
                for i in SETS:
                    if mode_now.get(i) != "active":
                        seq += 1
                        s.put(wire.cmd_key(FLEET, i), wire.encode(wire.Command(
                            fleet=FLEET, set_id=i, seq=seq, t_ns=time.time_ns(), cmd="arm",
                        )))  # fmt: skip
            # a forged output command (no output key) for an idle set: the plant refuses it
            s.put(wire.daq_ao_key(FLEET, 5), wire.encode(wire.DaqAo(
                set_id=5, seq=seq, t_ns=time.time_ns(), voltage_v=7.0)))  # fmt: skip
            time.sleep(0.1)
        st_sub.undeclare()
        for a in agents:  # agents first, so the recorder hears their last words
            assert procs.stop(a, signal.SIGTERM, timeout_s=20) == 0, procs.log(a)
        token.undeclare()
        tok_sub.undeclare()
    time.sleep(0.5)
    assert procs.stop(rec, signal.SIGINT, timeout_s=30) == 0, procs.log(rec)
    procs.stop(fleet, signal.SIGTERM, timeout_s=20)

    summary = summarize(out)
    assert summary.closed_cleanly and not summary.truncated
    seqs: dict[str, list[int]] = defaultdict(list)
    modes: dict[int, set[str]] = defaultdict(set)
    n_setpoints = 0
    sim_events: list[wire.Event] = []
    for m in iter_messages(out):
        if m.msg_type == "state":
            st = wire.decode_for_key(m.topic, m.data)
            seqs[m.topic].append(st.seq)
            modes[st.set_id].add(st.mode)
        elif m.msg_type == "setpoint":
            n_setpoints += 1
        elif m.topic == wire.sim_event_key(FLEET):
            sim_events.append(wire.decode_for_key(m.topic, m.data))
    assert n_setpoints == sent_setpoints
    # the plant's refusals of the forged output commands are in the recording, on their own
    # channel, naming the set, the reason and the voltage asked
    assert sim_events and {e.set_id for e in sim_events} == {5}, sim_events
    assert all(e.kind == "rejected" and "unauthenticated" in e.detail["reasons"]
               for e in sim_events)  # fmt: skip
    assert sum(e.detail["refused"] for e in sim_events) >= 40  # ~70 sent, the last may wait
    assert max(e.detail["voltage_v_max"] for e in sim_events) == 7.0
    for i in SETS:
        got = seqs[wire.state_key(FLEET, i)]
        assert len(got) > 300, (i, len(got))  # ~100 Hz for several seconds
        assert got == list(range(got[0], got[0] + len(got))), f"set {i}: gaps in State seq"
        assert "active" in modes[i], modes[i]  # the run really drove the sets
    topics = {c.topic for c in summary.channels.values()}
    assert wire.daq_ai_key(FLEET, 0) in topics and wire.daq_ao_key(FLEET, 0) in topics
    chk = subprocess.run(
        [str(BIN / "rerun"), "mcap", "check", str(out)], capture_output=True, text=True,
        timeout=120,
    )  # fmt: skip
    assert chk.returncode == 0, chk.stdout + chk.stderr
    print("recorded:", json.dumps({k: len(v) for k, v in seqs.items()}))
