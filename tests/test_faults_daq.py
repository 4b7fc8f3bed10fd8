"""DAQ faults on the simulated backend, through the real agent node and loop.

An armed agent tracks 6 N on a simulated set; then the DAQ read fails, the gauge sticks, the
amplifier rails, or the wire-temperature estimate passes its limit. Each must end at 0 V in a
safe (or fault) mode with a fault event, and no tick after detection may write anything but
0 V. Detection is counted in ticks of the 100 Hz loop (simulated clock: deterministic).
"""

from __future__ import annotations

import time

import pytest
from conftest import wait_for

from actuator_agent.clock import SimClock
from actuator_agent.daq.base import DaqConfig
from actuator_agent.daq.sim import SimDaq
from actuator_agent.runtime.config import AgentConfig
from actuator_agent.runtime.lifecycle import Mode
from actuator_agent.runtime.node import AgentNode
from contract import wire
from contract.session import open_session

FLEET = "fzd"
SID = 1
PERIOD_NS = 10_000_000


class _S:
    def __init__(self, key: str, b: bytes) -> None:
        self.key_expr = key
        self.payload = type("P", (), {"to_bytes": lambda _self: b})()


def make_agent(router: str, limits: dict | None = None):
    clk = SimClock(start_ns=1_000_000_000)
    cfg = AgentConfig(fleet=FLEET, set_id=SID, controller="pi", limits=dict(limits or {}))
    cfg.watchdog.setpoint_timeout_s = 60.0
    cfg.validate()
    s = open_session([router], mode="client")
    daq = SimDaq(DaqConfig(fleet=FLEET, set_id=SID), clock=clk)
    node = AgentNode(cfg, s, daq, clk)
    events: list[wire.Event] = []
    sub = s.declare_subscriber(
        wire.event_key(FLEET, SID),
        lambda x: events.append(wire.decode_for_key(str(x.key_expr), x.payload.to_bytes())),
    )
    node.start()
    tok = s.liveliness().declare_token(wire.supervisor_alive_key(FLEET))
    wait_for(lambda: node.supervisor_alive, 10, "supervisor token")
    seq = [time.time_ns()]

    def put(kind: str, **kw):
        seq[0] += 1
        if kind == "sp":
            node._on_setpoint(_S(wire.setpoint_key(FLEET, SID), wire.encode(wire.Setpoint(
                fleet=FLEET, set_id=SID, seq=seq[0], t_ns=time.time_ns(), **kw))))  # fmt: skip
        else:
            node._on_cmd(_S(wire.cmd_key(FLEET, SID), wire.encode(wire.Command(
                fleet=FLEET, set_id=SID, seq=seq[0], t_ns=time.time_ns(), cmd=kind))))  # fmt: skip

    def tick(n=1):
        for _ in range(n):
            node.loop.tick()
            clk.advance_ns(PERIOD_NS)
        return node.loop.last

    def close():
        node.close()
        tok.undeclare()
        sub.undeclare()
        s.close()

    return node, daq, events, put, tick, close


@pytest.mark.parametrize("fault", ["read_error", "stuck", "out_of_range"])
def test_daq_fault_goes_safe_with_an_event(zenoh_router, fault):
    node, daq, events, put, tick, close = make_agent(zenoh_router)
    try:
        put("arm")
        tension = 6.0
        put("sp", tension_n=tension)
        tick()
        assert node.loop.mode is Mode.ACTIVE
        for _ in range(300):  # 3 s: tracking, energised
            put("sp", tension_n=tension)
            rec = tick()
        assert rec.voltage_v > 0.5 and rec.reading_ok
        daq.inject(fault)
        n_detect = None
        writes_after: list[float] = []
        for k in range(6000):  # up to 60 s of simulated time (over-temperature heats slowly)
            if k % 10 == 0:
                put("sp", tension_n=tension)
            rec = tick()
            if n_detect is not None:
                writes_after.append(daq.last_voltage_v)
            elif node.loop.mode in (Mode.SAFE, Mode.FAULT):
                n_detect = k + 1
                assert daq.last_voltage_v == 0.0
            if n_detect is not None and len(writes_after) >= 50:
                break
        assert n_detect is not None, f"{fault}: never went safe (last {rec})"
        assert all(v == 0.0 for v in writes_after), writes_after[:10]
        assert node.loop.setpoint_n is None
        print(f"{fault}: safe after {n_detect} ticks ({n_detect * PERIOD_NS / 1e6:.0f} ms), "
              f"mode {node.loop.mode.value}")  # fmt: skip
        # re-arming while the fault persists must not energise the set
        put("arm")
        tick(5)
        assert daq.last_voltage_v == 0.0
        wait_for(
            lambda: [e for e in events if e.kind == "fault" or "safe" in e.message.lower()],
            5,
            f"a fault event for {fault}",
        )
    finally:
        close()


def test_over_temperature_estimate_derates_then_goes_safe(zenoh_router):
    """An unreachable setpoint (12 N) with a low wire-temperature limit (45 C): the output
    stage first derates (the estimate never passes the limit, ``thermal_derate`` on the tick),
    then, after ``thermal_trip_s`` at the limit, the agent goes safe with an
    ``over_temperature`` fault event and writes nothing but 0 V from then on."""
    trip_s = 3.0
    _node, daq, events, put, tick, close = make_agent(
        zenoh_router, {"max_temperature_c": 45.0, "thermal_trip_s": trip_s}
    )
    try:
        put("arm")
        put("sp", tension_n=12.0)
        tick()
        t_max, derated_at, safe_at, v = 0.0, None, None, []
        for k in range(3000):  # 30 s simulated
            if k % 10 == 0:
                put("sp", tension_n=12.0)
            rec = tick()
            t_max = max(t_max, rec.temperature_c)
            v.append(daq.last_voltage_v)
            if derated_at is None and "thermal_derate" in rec.faults:
                derated_at = k
            if safe_at is None and _node.loop.mode in (Mode.SAFE, Mode.FAULT):
                safe_at = k
        assert derated_at is not None, "never derated"
        assert safe_at is not None, "derated for 30 s without going safe"
        assert t_max <= 45.0 + 1e-6, t_max
        assert all(0.0 <= x <= 7.0 for x in v)
        assert (safe_at - derated_at) * PERIOD_NS / 1e9 >= trip_s - 0.5
        assert set(v[safe_at:]) == {0.0}
        wait_for(
            lambda: [e for e in events if "over_temperature" in (e.message + str(e.detail))],
            5,
            "an over_temperature event",
        )
        print(f"over-temperature estimate: derating from tick {derated_at} "
              f"({derated_at * PERIOD_NS / 1e9:.2f} s), safe at tick {safe_at} "
              f"({safe_at * PERIOD_NS / 1e9:.2f} s), max estimate {t_max:.2f} C")  # fmt: skip
    finally:
        close()
