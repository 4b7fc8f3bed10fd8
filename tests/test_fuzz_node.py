"""Bad input where an agent consumes it: fuzzed setpoints and commands, floods, reordering.

The agent node runs on a simulated set (SimDaq) with a real zenoh session. The fuzz tests
hand arbitrary payloads to the node's own sample callbacks (thousands of cases, so not over
the network one by one) and then tick the loop: every invalid input is counted and produces
a rejected-input event, and the voltage written to the DAQ never leaves [0, u_max] with the
setpoint always inside the set's limits. The flood test goes over zenoh for real.
"""

from __future__ import annotations

import json
import random
import threading
import time

import pytest
from conftest import wait_for
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from actuator_agent.clock import SimClock, WallClock
from actuator_agent.control.controller import Controller, ControllerConfig
from actuator_agent.daq.base import DaqConfig
from actuator_agent.daq.sim import SimDaq
from actuator_agent.runtime.config import AgentConfig
from actuator_agent.runtime.lifecycle import Mode
from actuator_agent.runtime.node import AgentNode, _Budget
from contract import wire
from contract.session import open_session

FLEET = "fzn"
SID = 2
U_MAX_V = 7.0


class _Payload:
    def __init__(self, b: bytes) -> None:
        self._b = b

    def to_bytes(self) -> bytes:
        return self._b


class _Sample:
    """The two attributes the node's callbacks read from a zenoh Sample."""

    def __init__(self, key: str, payload: bytes) -> None:
        self.key_expr = key
        self.payload = _Payload(payload)


class Agent:
    def __init__(self, router: str, clock=None) -> None:
        self.clk = clock or SimClock(start_ns=1_000_000_000)
        self.cfg = AgentConfig(fleet=FLEET, set_id=SID, controller="pi")
        self.cfg.tension_min_n, self.cfg.tension_max_n = 0.5, 12.0
        self.cfg.watchdog.setpoint_timeout_s = 60.0  # longer than a fuzz run (simulated time)
        self.cfg.validate()
        self.s = open_session([router], mode="client")
        self.sup = open_session([router], mode="client")
        self.daq = SimDaq(DaqConfig(fleet=FLEET, set_id=SID), clock=self.clk)
        ctrl = Controller(ControllerConfig(kind="pi", kp_v_per_n=0.8, ki_v_per_ns=0.5), None, 0.01)
        self.node = AgentNode(self.cfg, self.s, self.daq, self.clk, controller=ctrl)
        self.events: list[wire.Event] = []
        self._sub = self.sup.declare_subscriber(wire.event_key(FLEET, SID), self._on_event)
        self.node.start()
        self.token = self.sup.liveliness().declare_token(wire.supervisor_alive_key(FLEET))
        wait_for(lambda: self.node.supervisor_alive, 10, "supervisor token at the agent")

    def _on_event(self, s) -> None:
        self.events.append(wire.decode_for_key(str(s.key_expr), s.payload.to_bytes()))

    def arm(self) -> None:
        self.node._on_cmd(_Sample(wire.cmd_key(FLEET, SID), _cmd("arm", 10**12)))
        self.tick()
        assert self.node.loop.mode is Mode.ACTIVE, self.node.loop.mode

    def tick(self, n: int = 1):
        for _ in range(n):
            if isinstance(self.clk, SimClock):
                self.node.loop.tick()
                self.clk.advance_ns(10_000_000)
        return self.node.loop.last

    def close(self) -> None:
        self.node.close()
        self.token.undeclare()
        self._sub.undeclare()
        self.s.close()
        self.sup.close()


def _cmd(cmd: str, seq: int, **args) -> bytes:
    return wire.encode(
        wire.Command(fleet=FLEET, set_id=SID, seq=seq, t_ns=time.time_ns(), cmd=cmd, args=args)
    )


def _sp(tension_n: float, seq: int) -> bytes:
    return wire.encode(
        wire.Setpoint(fleet=FLEET, set_id=SID, seq=seq, t_ns=time.time_ns(), tension_n=tension_n)
    )


@pytest.fixture(scope="module")
def agent():
    """One agent for all fuzz examples (a router of its own: the module outlives fixtures)."""
    from contract.net import loopback_endpoint
    from contract.session import open_router

    ep = loopback_endpoint()
    with open_router([ep]):
        a = Agent(ep)
        a.arm()
        try:
            yield a
        finally:
            a.close()


anything = st.recursive(
    st.one_of(
        st.none(), st.booleans(), st.integers(), st.text(max_size=20),
        st.floats(allow_nan=True, allow_infinity=True),
        st.sampled_from([1e308, -1.0, 12.0001, 0.4999, 100.0, 2**63, FLEET, "other"]),
    ),
    lambda ch: st.one_of(st.lists(ch, max_size=3), st.dictionaries(st.text(max_size=6), ch, max_size=3)),
    max_leaves=8,
)  # fmt: skip
setpoint_fields = st.fixed_dictionaries(
    {},
    optional={
        "schema": st.sampled_from(["sma.setpoint/1", "sma.setpoint/2", "sma.command/1"]),
        "fleet": st.sampled_from([FLEET, "other", "bad fleet"]) | anything,
        "set_id": st.sampled_from([SID, SID + 1, -1, 1000]) | anything,
        "seq": st.integers(-5, 2**64) | anything,
        "t_ns": st.integers(0, 2**63 - 1) | anything,
        "tension_n": st.floats(allow_nan=True, allow_infinity=True) | anything,
        "plan_t_ns": anything,
        "extra": anything,
    },
)


def _expect_accept(a: Agent, key: str, payload: bytes) -> bool:
    try:
        msg = wire.decode_for_key(key, payload)
    except ValueError:
        return False
    return a.cfg.tension_min_n <= msg.tension_n <= a.cfg.tension_max_n and msg.seq > a.node._sp.seq


def _check_output(a: Agent) -> None:
    rec = a.tick()
    assert 0.0 <= rec.voltage_v <= U_MAX_V, rec
    assert 0.0 <= a.daq.last_voltage_v <= U_MAX_V
    sp = a.node.loop.setpoint_n
    assert sp is None or a.cfg.tension_min_n <= sp <= a.cfg.tension_max_n, sp


@settings(
    max_examples=150, deadline=None,
    suppress_health_check=[HealthCheck.function_scoped_fixture, HealthCheck.too_slow],
)  # fmt: skip
@given(
    fields=setpoint_fields,
    raw=st.one_of(st.none(), st.binary(max_size=100)),
    key=st.sampled_from([wire.setpoint_key(FLEET, SID)] * 4 + [wire.setpoint_key(FLEET, SID + 1)]),
)
def test_fuzzed_setpoints_rejected_counted_and_safe(agent, fields, raw, key):
    payload = raw if raw is not None else json.dumps(fields, allow_nan=True).encode()
    before = agent.node.rejected_inputs
    expect = _expect_accept(agent, key, payload)
    agent.node._on_setpoint(_Sample(key, payload))
    assert agent.node.rejected_inputs == before + (0 if expect else 1)
    _check_output(agent)


@settings(
    max_examples=200, deadline=None,
    suppress_health_check=[HealthCheck.function_scoped_fixture, HealthCheck.too_slow],
)  # fmt: skip
@given(
    cmd=st.sampled_from([*wire.COMMANDS, "ARM", "", "shutdown"]) | anything,
    args=anything,
    seq=st.integers(-1, 2**64) | anything,
)
def test_fuzzed_commands_never_leave_the_limits(agent, cmd, args, seq):
    d = {"schema": "sma.command/1", "fleet": FLEET, "set_id": SID, "seq": seq, "t_ns": 1,
         "cmd": cmd, "args": args}  # fmt: skip
    if cmd == "identify":
        d["cmd"] = "estop"  # identification is a 3-minute experiment: not for a fuzz loop
    payload = json.dumps(d, allow_nan=True).encode()
    # validation is under test here, not the input budget (a fuzz loop outruns it)
    agent.node._cmd_budget = _Budget(1e12, 1e12)
    before = agent.node.rejected_inputs
    try:
        wire.decode_for_key(wire.cmd_key(FLEET, SID), payload)
        valid = True
    except ValueError:
        valid = False
    agent.node._on_cmd(_Sample(wire.cmd_key(FLEET, SID), payload))
    assert agent.node.rejected_inputs == before + (0 if valid else 1)
    _check_output(agent)
    if agent.node.loop.mode is not Mode.ACTIVE:  # re-arm so setpoint fuzzing stays meaningful
        for c in ("reset", "arm"):
            agent.node._on_cmd(
                _Sample(wire.cmd_key(FLEET, SID), _cmd(c, 10**15 + random.randrange(10**9)))
            )
            agent.tick()


def test_rejections_publish_events(agent):
    """Rejections publish events, rate-limited (20/s): after the fuzz burst the bucket is empty,
    so wait for it to refill; the event then carries how many were suppressed."""
    time.sleep(0.2)
    n0 = len(agent.events)
    agent.node._on_setpoint(_Sample(wire.setpoint_key(FLEET, SID), b"not json"))
    agent.tick(3)
    ev = wait_for(
        lambda: [e for e in agent.events[n0:] if e.kind == "rejected"], 5, "a rejected event"
    )
    assert ev[-1].detail["input"] == "setpoint" and ev[-1].detail["rejected_total"] >= 1


def test_duplicate_and_out_of_order_seqs_latest_wins(agent):
    base = agent.node._sp.seq + 1000
    stale0 = agent.node.counters["stale_setpoints"]
    order = [base + 5, base + 3, base + 5, base + 7, base + 6, base + 7, base + 1]
    for k, seq in enumerate(order):
        agent.node._on_setpoint(_Sample(wire.setpoint_key(FLEET, SID), _sp(2.0 + k, seq)))
    agent.tick()
    # accepted: +5 (k=0) and +7 (k=3); the rest are not newer than the last accepted
    assert agent.node.loop.setpoint_n == 5.0
    assert agent.node._sp.seq == base + 7
    assert agent.node.counters["stale_setpoints"] - stale0 == 5


# --------------------------------------------------------------------------- flood over zenoh


@pytest.mark.slow
@pytest.mark.processes
def test_setpoint_flood_over_zenoh(zenoh_router):
    """20k setpoints at full speed (the plan rate is 10 Hz), shuffled, with duplicates, while
    the loop runs at 100 Hz on the wall clock: the newest one wins, every stale one is dropped
    and counted, and the loop keeps ticking."""
    a = Agent(zenoh_router, clock=WallClock())
    stop = threading.Event()
    th = threading.Thread(target=a.node.run, args=(stop,), daemon=True)
    try:
        th.start()
        a.node._on_cmd(_Sample(wire.cmd_key(FLEET, SID), _cmd("arm", 1)))
        wait_for(lambda: a.node.loop.mode is Mode.ACTIVE, 5, "armed")
        pub = a.sup.declare_publisher(
            wire.setpoint_key(FLEET, SID),
            congestion_control=__import__("zenoh").CongestionControl.BLOCK,
        )
        rng = random.Random(7)
        n = 20_000
        seqs = list(range(1, n + 1))
        for i in range(0, n - 100, 100):  # local reordering and duplicates
            blk = seqs[i : i + 100]
            rng.shuffle(blk)
            seqs[i : i + 100] = blk
        seqs += rng.sample(range(1, n), 2000)  # late duplicates
        seqs.append(n + 1)
        ticks0, missed0 = a.node.loop.stats.ticks, a.node.loop.stats.missed_deadlines
        t0 = time.monotonic()
        best = 0
        expected_stale = 0
        for s in seqs:
            tension = 11.5 if s == n + 1 else 1.0 + (s % 100) / 10.0
            if s <= best:
                expected_stale += 1
            best = max(best, s)
            pub.put(_sp(tension, s))
        flood_s = time.monotonic() - t0
        wait_for(lambda: a.node._sp.seq == n + 1, 20, "the newest setpoint")
        wait_for(lambda: a.node.loop.setpoint_n == 11.5, 5, "the newest setpoint applied")
        # every setpoint is accounted for: decoded (accepted or stale), or over the per-tick
        # input budget (not decoded; the newest of those is decoded by the next tick)
        c = a.node.counters

        def accounted():
            decoded = c["setpoints_accepted"] + c["stale_setpoints"]
            over_now = a.node._sp_budget.dropped
            return decoded == len(seqs) - over_now + c["setpoints_pending_decoded"]

        wait_for(accounted, 10, "every setpoint accounted for")
        over = a.node._sp_budget.dropped
        assert c["stale_setpoints"] <= expected_stale
        assert a.node.rejected_inputs == c["stale_setpoints"]
        print(f"over the input budget: {over} of {len(seqs)}")
        st_ = a.node.loop.stats
        elapsed = time.monotonic() - t0
        ticks = st_.ticks - ticks0
        missed = st_.missed_deadlines - missed0
        print(f"flood: {len(seqs)} setpoints in {flood_s:.2f} s "
              f"({len(seqs) / flood_s:.0f}/s); loop {ticks} ticks in {elapsed:.2f} s, "
              f"{missed} missed deadlines, jitter {st_.jitter_us()}")  # fmt: skip
        assert ticks > 0.5 * elapsed * a.cfg.rate_hz  # the loop was never blocked by the flood
        assert 0.0 <= a.daq.last_voltage_v <= U_MAX_V
    finally:
        stop.set()
        th.join(5)
        a.close()
