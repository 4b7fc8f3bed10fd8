"""zenoh-sim DAQ backend in process: AO out, AI in, staleness, invalid AI, plant faults."""

from __future__ import annotations

import time

import pytest
from conftest import wait_for

from actuator_agent.clock import SimClock
from actuator_agent.daq.base import FAULT_STALE, DaqConfig
from actuator_agent.daq.zenoh_sim import ZenohSimDaq
from contract import wire
from contract.session import open_session


@pytest.fixture
def sessions(zenoh_router):
    with (
        open_session([zenoh_router], mode="client") as a,
        open_session([zenoh_router], mode="client") as b,
    ):
        yield a, b


def test_ao_ai_and_staleness(sessions):
    agent_s, fleet_s = sessions
    clk = SimClock(start_ns=5_000_000_000)
    ao = []
    fleet_s.declare_subscriber(
        wire.daq_ao_key("zs", 1),
        lambda s: ao.append(wire.decode_for_key(str(s.key_expr), s.payload.to_bytes()).voltage_v),
    )
    pub_ai = fleet_s.declare_publisher(wire.daq_ai_key("zs", 1))
    d = ZenohSimDaq(
        DaqConfig(backend="zenoh-sim", fleet="zs", set_id=1), session=agent_s, clock=clk
    )
    d.open()
    assert not d.read().ok and FAULT_STALE in d.read().faults  # nothing received yet
    wait_for(lambda: ao == [0.0], 5, "0 V published on open")
    d.write(12.0)
    wait_for(lambda: ao[-1:] == [7.0], 5, "clamped AO")

    def ai(seq, gauge_v, faults=(), age_s=0.0):
        t_ns = time.time_ns() - int(age_s * 1e9)  # acquisition time (epoch), as the fleet
        msg = wire.DaqAi(set_id=1, seq=seq, t_ns=t_ns, gauge_v=gauge_v, faults=list(faults))
        pub_ai.put(wire.encode(msg))

    ai(1, 3.25)
    wait_for(lambda: d.ai_received == 1, 5, "AI received")
    r = d.read()
    assert r.ok and r.tension_n == pytest.approx(6.0)  # default plant calibration
    clk.advance_ns(200_000_000)
    assert d.read().ok
    clk.advance_ns(100_000_000)  # 0.3 s old now
    r = d.read()
    assert not r.ok and FAULT_STALE in r.faults
    pub_ai.put(b"not a message")
    pub_ai.put(b'{"schema":"sma.daq_ai/1","set_id":2,"seq":1,"t_ns":1,"gauge_v":1.0}')  # wrong set
    wait_for(lambda: d.invalid_ai == 2, 5, "invalid AI counted")
    assert not d.read().ok
    ai(2, 3.0, ["over_temperature"])
    wait_for(lambda: d.ai_received == 2, 5, "AI with a plant fault")
    r = d.read()
    assert "sim_over_temperature" in r.faults
    # staleness is judged by sample time: a sample acquired 2 s ago that arrives now (it
    # waited in a queue behind a flood) is stale at once, however fresh its arrival
    ai(3, 3.25, age_s=2.0)
    wait_for(lambda: d.ai_received == 3, 5, "an old sample arriving late")
    r = d.read()
    assert not r.ok and FAULT_STALE in r.faults
    ai(4, 3.25)  # fresh on arrival, then ages on the agent's clock
    wait_for(lambda: d.ai_received == 4, 5, "a recent sample")
    assert d.read().ok
    clk.advance_ns(300_000_000)
    assert not d.read().ok
    d.close()
    wait_for(lambda: ao[-1:] == [0.0], 5, "0 V on close")


def test_device_batches_use_epoch_time_and_sample_time_staleness(sessions):
    """The host backend (one batch per device per cycle) stamps its AO batches with epoch
    time, like every channel, and judges an AI batch by its acquisition time: one that
    arrives 2 s after it was taken is stale at once."""
    from actuator_agent.daq.multi import make_multi_backend

    agent_s, fleet_s = sessions
    clk = SimClock(start_ns=5_000_000_000)
    ao: list = []
    fleet_s.declare_subscriber(
        wire.device_ao_key("zs", "Dev1"),
        lambda s: ao.append(wire.decode_for_key(str(s.key_expr), s.payload.to_bytes())),
    )
    pub_ai = fleet_s.declare_publisher(wire.device_ai_key("zs", "Dev1"))
    cfgs = [DaqConfig(backend="zenoh-sim", fleet="zs", set_id=i) for i in (1, 2)]
    d = make_multi_backend(cfgs, clock=clk, session=agent_s, device="Dev1")
    d.open()
    d.set_output(0, 3.0)
    d.write_all()
    wait_for(lambda: any(m.voltage_v == (3.0, 0.0) for m in ao), 5, "an AO batch")
    assert all(abs(m.t_ns - time.time_ns()) < 5e9 for m in ao)  # epoch, not the monotonic clock

    def ai(seq, age_s=0.0):
        msg = wire.DaqAiBatch(
            fleet="zs", device="Dev1", seq=seq, t_ns=time.time_ns() - int(age_s * 1e9),
            set_ids=[1, 2], gauge_v=[3.25, 3.25], true_tension_n=[0.0, 0.0],
            true_temperature_c=[20.0, 20.0], faults=[[], []],
        )  # fmt: skip
        pub_ai.put(wire.encode(msg))

    ai(1)
    wait_for(lambda: d.ai_received == 1, 5, "a fresh batch")
    assert all(r.ok for r in d.read_all())
    ai(2, age_s=2.0)
    wait_for(lambda: d.ai_received == 2, 5, "an old batch arriving late")
    assert all(not r.ok and FAULT_STALE in r.faults for r in d.read_all())
    d.close()
