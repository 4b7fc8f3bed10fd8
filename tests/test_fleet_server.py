"""``sma-sim fleet`` as a real process, driven over loopback zenoh by this test as a client.

The test plays the agents' side: it commands one set's AO (tagged with the fleet's output key,
as the agents do), reads every set's AI, sends bad, untagged, forged and replayed AO messages,
then stops commanding and checks the simulator's own AO watchdog.
"""

from __future__ import annotations

import json
import signal
import threading
import time

import pytest
from conftest import wait_for

from contract import ao_auth, wire
from contract.session import open_session

pytestmark = [pytest.mark.processes, pytest.mark.slow]

FLEET = "fleetsrv"
N = 8


def test_fleet_serves_channels_membrane_and_watchdog(procs, zenoh_router):
    ep = zenoh_router
    lock = threading.Lock()
    ai: dict[int, list[wire.DaqAi]] = {i: [] for i in range(N)}
    mem: list[wire.MembraneState] = []
    sim_events: list[wire.Event] = []
    key, _ = ao_auth.load_or_create(FLEET)  # the file the simulator reads (same directory)

    def signed(sid, seq, volts):
        t = time.time_ns()
        mac = ao_auth.ao_mac(key, FLEET, sid, seq, t, volts)
        return wire.DaqAo(set_id=sid, seq=seq, t_ns=t, voltage_v=volts, mac=mac)

    def on_ai(smp):
        m = wire.decode_for_key(str(smp.key_expr), smp.payload.to_bytes())
        with lock:
            ai[m.set_id].append((time.monotonic(), m))

    def on_mem(smp):
        mem.append(wire.decode_for_key(str(smp.key_expr), smp.payload.to_bytes()))

    with open_session([ep], mode="client") as s:
        s.declare_subscriber(f"sma/{FLEET}/set/*/daq/ai", on_ai)
        s.declare_subscriber(wire.membrane_state_key(FLEET), on_mem)
        s.declare_subscriber(
            wire.sim_event_key(FLEET),
            lambda smp: sim_events.append(
                wire.decode_for_key(str(smp.key_expr), smp.payload.to_bytes())
            ),
        )
        fleet = procs.start(
            "sma-sim", "fleet", "--fleet", FLEET, "--sets", str(N), "--connect", ep,
            "--mesh-div", "30", "--membrane-hz", "2", "--ao-timeout-s", "0.5", "--json",
            name="fleet",
        )  # fmt: skip
        wait_for(lambda: all(ai[i] for i in range(N)), 90, "AI from every set")
        pub = s.declare_publisher(wire.daq_ao_key(FLEET, 1))
        # bad AO: garbage, above the wire's 7 V, a set the fleet does not serve
        pub.put(b"\x00garbage")
        pub.put(b'{"schema":"sma.daq_ao/1","set_id":1,"seq":1,"t_ns":1,"voltage_v":9.0}')
        s.put(
            wire.daq_ao_key(FLEET, 50),
            wire.encode(wire.DaqAo(set_id=50, seq=1, t_ns=1, voltage_v=7.0)),
        )
        # someone without the key: untagged, and a tag made with another key, 7 V on set 2
        pub2 = s.declare_publisher(wire.daq_ao_key(FLEET, 2))
        other = bytes(32)
        for k in range(300):
            t = time.time_ns()
            pub2.put(wire.encode(wire.DaqAo(set_id=2, seq=k + 1, t_ns=t, voltage_v=7.0)))
            bad = ao_auth.ao_mac(other, FLEET, 2, k + 1, t, 7.0)
            pub2.put(wire.encode(wire.DaqAo(set_id=2, seq=k + 1, t_ns=t, voltage_v=7.0, mac=bad)))
            time.sleep(0.005)
        # drive set 1 at 6.5 V for 4 s at 100 Hz: one AI answers every AO
        with lock:
            n0 = len(ai[1])
        t0 = time.monotonic()
        seq = 0
        first_signed = last_signed = b""
        while time.monotonic() - t0 < 4.0:
            seq += 1
            m = signed(1, seq, 6.5)
            last_signed = wire.encode(m)
            first_signed = first_signed or last_signed
            pub.put(last_signed)
            time.sleep(0.01)
        pub.put(last_signed)  # a recorded command replayed: refused
        pub.put(first_signed)  # and one recorded 4 s ago: stale
        with lock:
            driven = [m for _, m in ai[1][n0:]]
            idle = [m for _, m in ai[5]]
            forged = [m for _, m in ai[2]]
        assert len(driven) >= 0.5 * seq  # AI follows the AO rate (load tolerant)
        first, last = driven[0], driven[-1]
        assert last.true_temperature_c > first.true_temperature_c + 30
        assert last.true_tension_n > first.true_tension_n + 1.0
        # the gauge volts carry the same tension through the default calibration
        assert (last.gauge_v - 0.25) * 2.0 == pytest.approx(last.true_tension_n, abs=0.2)
        assert idle[-1].true_temperature_c < 30.0  # an undriven set stays cold
        # 1.5 s of forged 7 V left set 2 as cold as an idle one (7 V heats > 30 C in 4 s)
        assert max(m.true_temperature_c for m in forged) < 30.0
        # stop commanding: the simulator's watchdog puts set 1 to 0 V, so it cools
        t_stop = time.monotonic()
        time.sleep(2.5)
        with lock:
            after = [(t, m) for t, m in ai[1] if t > t_stop + 1.0]
        assert after and after[-1][1].true_temperature_c < last.true_temperature_c - 10
        wait_for(lambda: len(mem) >= 1, 30, "a MembraneState")
        m = mem[-1]
        assert len(m.tensions_n) == N and 0.0 <= m.interior_wrinkled_fraction <= 1.0
        assert m.grid_n > 0 and len(m.stress_grid_pa) == m.grid_n**2
        assert procs.stop(fleet, signal.SIGTERM) == 0
    out = procs.log(fleet)
    counters = json.loads(next(ln for ln in out.splitlines() if ln.startswith("{")))
    assert counters["ao_invalid"] == 3 and counters["ao_timeouts"] >= 1
    assert counters["ao_ok"] >= seq * 0.9
    # accepted commands' age at arrival is measured (the refused stale one is not counted)
    assert 0.0 < counters["ao_age_ms_max"] < 2000.0
    assert len(counters["max_wire_temperature_c"]) == len(counters["over_temperature_s"]) > 0
    assert counters["ao_refused_unauthenticated"] == 300
    assert counters["ao_refused_bad_mac"] == 300
    assert counters["ao_refused_replayed"] == 1 and counters["ao_refused_stale"] == 1
    # visible: rate-limited rejected Events on the simulator's own channel, naming set 2
    ev2 = [e for e in sim_events if e.set_id == 2]
    assert ev2 and all(e.kind == "rejected" for e in ev2)
    assert sum(e.detail["refused"] for e in ev2) <= 600 and len(ev2) <= 4
    assert ev2[0].detail["voltage_v_max"] == 7.0
    ev1 = [e for e in sim_events if e.set_id == 1]
    reasons1: dict[str, int] = {}
    for e in ev1:  # one Event, or two when the plant's loop passed between the refusals
        for r, k in e.detail["reasons"].items():
            reasons1[r] = reasons1.get(r, 0) + k
    assert reasons1 == {"replayed": 1, "stale": 1} and len(ev1) <= 2, ev1


def test_fleet_cli_rejects_a_bad_disturbance() -> None:
    from click.testing import CliRunner

    from sim.cli_fleet import fleet

    r = CliRunner().invoke(
        fleet, ["--fleet", "x", "--connect", "tcp/127.0.0.1:1", "--disturbance", "volcano"]
    )
    assert r.exit_code != 0 and "--disturbance" in r.output and "Traceback" not in r.output


def test_membrane_duty_bound_is_validated() -> None:
    import pytest

    from sim.fleet_server import FleetServerConfig

    with pytest.raises(ValueError, match="membrane_max_duty"):
        FleetServerConfig(membrane_max_duty=0.0).validate()
