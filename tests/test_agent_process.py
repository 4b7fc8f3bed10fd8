"""A real agent process on the zenoh-sim backend against a real ``sma-sim fleet`` process,
commanded by a test supervisor process over loopback (one set of 8 driven: the others hold
only their pre-tension, so the film yields and about 4 N is the most this set reaches under
the thermal limit; the test asks for 3 N).

Shows: the tension follows the setpoint; malformed and out-of-range setpoints are rejected
with events while the loop keeps running; SIGKILL of the supervisor drives the agent's
output to 0 V within 1.5 s (measured on the AO channel the simulated fleet receives);
SIGTERM ends the agent at 0 V with exit code 0.
"""

from __future__ import annotations

import json
import os
import signal
import sys
import threading
import time

import pytest
from conftest import REPO, wait_for

from contract import wire
from contract.session import open_session

pytestmark = [pytest.mark.processes, pytest.mark.slow]

FLEET = "proctest"
SID = 2


class Observer:
    """The test's own zenoh session: records AO commands, states, events, liveliness."""

    def __init__(self, session):
        self.lock = threading.Lock()
        self.ao: list[tuple[float, float]] = []  # (monotonic rx, voltage)
        self.states: list[wire.State] = []
        self.events: list[wire.Event] = []
        self.ai = 0
        self.alive: list[str] = []
        s = session
        self.decl = [
            s.declare_subscriber(wire.daq_ao_key(FLEET, SID), self._on_ao),
            s.declare_subscriber(wire.daq_ai_key(FLEET, SID), self._on_ai),
            s.declare_subscriber(wire.state_key(FLEET, SID), self._on_state),
            s.declare_subscriber(wire.event_key(FLEET, SID), self._on_event),
            s.liveliness().declare_subscriber(
                wire.agent_alive_key(FLEET, SID),
                lambda smp: self.alive.append(str(smp.kind)),
                history=True,
            ),
        ]

    def _on_ao(self, smp):
        msg = wire.decode_for_key(str(smp.key_expr), smp.payload.to_bytes())
        with self.lock:
            self.ao.append((time.monotonic(), msg.voltage_v))

    def _on_ai(self, smp):
        self.ai += 1

    def _on_state(self, smp):
        self.states.append(wire.decode_for_key(str(smp.key_expr), smp.payload.to_bytes()))

    def _on_event(self, smp):
        self.events.append(wire.decode_for_key(str(smp.key_expr), smp.payload.to_bytes()))

    def tracking(self, target_n, tol_n, n):
        st = self.states[-n:]
        return len(st) == n and all(
            s.mode == "active" and abs(s.tension_n - target_n) < tol_n for s in st
        )


@pytest.mark.parametrize("kill", [signal.SIGKILL, signal.SIGSTOP], ids=["SIGKILL", "SIGSTOP"])
def test_agent_process_follows_rejects_and_goes_safe(procs, zenoh_router, tmp_path, kill):
    ep = zenoh_router
    with open_session([ep], mode="client") as s:
        obs = Observer(s)
        procs.start(
            "sma-sim",
            "fleet",
            "--fleet",
            FLEET,
            "--sets",
            "8",
            "--mesh-div",
            "40",
            "--connect",
            ep,
            "--membrane-hz",
            "0",
            "--seed",
            "1",
            name="fleet",
        )
        wait_for(lambda: obs.ai > 0, 60, "the simulated fleet serving AI")
        agent = procs.start(
            "sma-agent",
            "run",
            "--fleet",
            FLEET,
            "--set-id",
            str(SID),
            "--daq",
            "zenoh-sim",
            "--connect",
            ep,
            "--controller",
            "pi",
            "--model-dir",
            str(tmp_path),
            name="agent",
        )
        wait_for(lambda: "SampleKind.PUT" in obs.alive, 120, "agent liveliness token")
        sup = procs.start(
            sys.executable,
            str(REPO / "tests" / "agent_test_supervisor.py"),
            ep,
            FLEET,
            str(SID),
            "3.0",
            name="supervisor",
        )
        wait_for(lambda: obs.states and obs.states[-1].mode == "active", 30, "agent armed")
        wait_for(lambda: obs.tracking(3.0, 0.4, 100), 30, "tension following 3 N for 1 s")

        # bad setpoints from another publisher, while the loop runs
        pub = s.declare_publisher(wire.setpoint_key(FLEET, SID))
        base = {"schema": "sma.setpoint/1", "fleet": FLEET, "set_id": SID, "t_ns": 1}
        bad = [
            b"garbage \x00\xff",
            json.dumps({**base, "seq": 2**62, "tension_n": 60.0}).encode(),  # > set limit 15 N
            json.dumps({**base, "seq": 2**62, "tension_n": -1.0}).encode(),  # < wire minimum
            b'{"schema":"sma.setpoint/1","fleet":"proctest","set_id":2,"seq":1,"t_ns":1,"tension_n":Infinity}',
            json.dumps({**base, "set_id": 3, "seq": 2**62, "tension_n": 4.0}).encode(),  # wrong set
        ]
        n_events0 = sum(e.kind == "rejected" for e in obs.events)
        seq0 = obs.states[-1].seq
        for p in bad:
            pub.put(p)
        wait_for(
            lambda: sum(e.kind == "rejected" for e in obs.events) >= n_events0 + len(bad),
            10,
            "a rejected event per bad setpoint",
        )
        wait_for(lambda: obs.states[-1].rejected_inputs >= len(bad), 5, "rejections counted")
        # the loop kept running and following the real setpoint
        wait_for(lambda: obs.states[-1].seq > seq0 + 30, 10, "the loop still publishing")
        wait_for(lambda: obs.tracking(3.0, 0.4, 30), 20, "still following 3 N")

        # the supervisor dies (or hangs): the AO the fleet receives must reach 0 V within 1.5 s
        with obs.lock:
            n_ao = len(obs.ao)
        t_kill = time.monotonic()
        os.kill(sup.pid, kill)

        def zero_after_kill():
            with obs.lock:
                return next((t for t, v in obs.ao[n_ao:] if v == 0.0 and t >= t_kill), None)

        t_zero = wait_for(zero_after_kill, 3.0, f"0 V on the AO after the supervisor {kill.name}")
        latency_s = t_zero - t_kill
        print(f"\nsupervisor {kill.name} -> agent AO at 0 V: {1000 * latency_s:.1f} ms")
        (tmp_path / "latency.txt").write_text(f"{latency_s:.4f}\n")
        assert latency_s < 1.5
        time.sleep(0.5)
        with obs.lock:
            after = [v for t, v in obs.ao if t > t_zero]
        assert after and set(after) == {0.0}  # it stays at 0 V
        assert obs.states[-1].mode == "safe"
        codes = {e.detail.get("code") for e in obs.events if e.kind == "lifecycle"}
        # killed: the router drops its token at once; hung: the 1 s lease and the 1 s setpoint
        # timeout race, either may fire first
        if kill == signal.SIGKILL:
            assert "supervisor_lost" in codes
        else:
            assert codes & {"supervisor_lost", "setpoint_stale"}

        # SIGTERM: a clean exit at 0 V
        assert procs.stop(agent, signal.SIGTERM) == 0
        with obs.lock:
            assert obs.ao[-1][1] == 0.0
        assert "stopped at 0 V" in procs.log(agent)
