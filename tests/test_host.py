"""The host process's cycle, in process: real zenoh sessions through the test router.

One host runs several sets on the in-process sim device; the cycle is ticked by hand on a
simulated clock. Faults must stay per set: a bad sensor, a controller that raises or a
limit trip takes only that set safe (0 V on its channel) while the others stay active.
"""

from __future__ import annotations

import time

import pytest
from conftest import wait_for

from actuator_agent.clock import SimClock
from actuator_agent.daq.base import DaqConfig
from actuator_agent.daq.multi import SimMultiDaq
from actuator_agent.runtime.config import AgentConfig, ConfigError
from actuator_agent.runtime.host import Host, check_host_configs
from actuator_agent.runtime.lifecycle import Mode
from contract import batch, wire
from contract.session import open_session

FLEET = "hosttest"
IDS = (4, 7, 9)


class HostHarness:
    def __init__(self, router: str, ids=IDS, state_every: int = 1) -> None:
        self.clk = SimClock(start_ns=1_000_000_000)
        self.cfgs = []
        for sid in ids:
            c = AgentConfig(fleet=FLEET, set_id=sid, controller="pi", state_every=state_every)
            c.daq = DaqConfig(backend="sim", fleet=FLEET, set_id=sid, seed=sid)
            c.zenoh.connect = [router]
            c.validate()
            self.cfgs.append(c)
        self.host_s = open_session([router], mode="client")
        self.sup_s = open_session([router], mode="client")
        self.device = SimMultiDaq([c.daq for c in self.cfgs], clock=self.clk)
        self.host = Host("Dev1", self.cfgs, self.host_s, self.clk, device=self.device)
        self.events: list[wire.Event] = []
        self.sup_s.declare_subscriber(f"sma/{FLEET}/set/*/event", self._on_event)
        self.token = self.sup_s.liveliness().declare_token(wire.supervisor_alive_key(FLEET))
        self.seq = 100
        self.host.start()
        wait_for(lambda: all(n.supervisor_alive for n in self.host.nodes), 5, "supervisor seen")

    def _on_event(self, s) -> None:
        self.events.append(wire.decode_for_key(str(s.key_expr), s.payload.to_bytes()))

    def cycle(self, n: int = 1) -> None:
        for _ in range(n):
            self.host.cycle()
            self.clk.advance_ns(10_000_000)

    def setpoints(self, tension_n: float) -> None:
        """One batched setpoint message for every set of the host."""
        self.seq += 1
        ids = [c.set_id for c in self.cfgs]
        msg = batch.make(
            batch.SetpointBatch,
            fleet=FLEET,
            host="Dev1",
            seq=self.seq,
            t_ns=time.time_ns(),
            set_ids=ids,
            seqs=[self.seq] * len(ids),
            tension_n=[tension_n] * len(ids),
        )
        self.sup_s.put(batch.host_setpoints_key(FLEET, "Dev1"), batch.encode(msg))

    def command(self, sid: int, cmd: str) -> None:
        self.seq += 1
        m = wire.Command(fleet=FLEET, set_id=sid, seq=self.seq, t_ns=time.time_ns(), cmd=cmd)
        self.sup_s.put(wire.cmd_key(FLEET, sid), wire.encode(m))

    def send_until_seen(self, tension_n: float, ids=None) -> None:
        """Publish batches until the host has them (the host's subscriber may still be
        propagating through the router right after start)."""
        ids = ids or [c.set_id for c in self.cfgs]
        deadline = time.monotonic() + 10
        while time.monotonic() < deadline:
            self.setpoints(tension_n)
            time.sleep(0.05)
            if all(self.host.by_id[i]._sp.tension_n == tension_n for i in ids):
                return
        pytest.fail("batch not seen by the host")

    def arm_all(self, tension_n: float = 4.0) -> None:
        self.send_until_seen(tension_n)
        for sid in self.by_id():
            self.command(sid, "arm")
        wait_for(lambda: all(len(n._cmds) for n in self.host.nodes), 5, "commands queued")
        self.cycle(3)
        assert [n.loop.mode for n in self.host.nodes] == [Mode.ACTIVE] * len(self.cfgs)

    def by_id(self) -> dict:
        return self.host.by_id

    def close(self) -> None:
        self.host.close()
        self.token.undeclare()
        self.host_s.close()
        self.sup_s.close()


@pytest.fixture
def hh(zenoh_router):
    h = HostHarness(zenoh_router)
    yield h
    h.close()


def _volts(h: HostHarness) -> dict[int, float]:
    return {sid: float(h.device.last_v[i]) for i, sid in enumerate(h.device.set_ids)}


def test_one_read_and_one_write_per_cycle_and_batched_setpoints(hh):
    hh.arm_all(4.0)
    r0, w0 = hh.device.read_count, hh.device.write_count
    hh.cycle(50)
    assert hh.device.read_count - r0 == 50 and hh.device.write_count - w0 == 50
    assert hh.host.batches_received >= 1
    v = _volts(hh)
    assert all(1.0 <= x <= 7.0 for x in v.values()), v  # armed: inside [u_min, u_max]
    for n in hh.host.nodes:
        assert n.loop.setpoint_n == 4.0 and n.loop.stats.ticks >= 50


def test_sensor_fault_on_one_set_leaves_the_others_active(hh):
    hh.arm_all()
    hh.device.inject(1, "read_error")  # set 7
    hh.cycle(2)
    modes = {n.set_id: n.loop.mode for n in hh.host.nodes}
    assert modes == {4: Mode.ACTIVE, 7: Mode.SAFE, 9: Mode.ACTIVE}
    v = _volts(hh)
    assert v[7] == 0.0 and v[4] >= 1.0 and v[9] >= 1.0
    hh.send_until_seen(4.5, [4, 9])  # the others keep following their setpoints
    hh.cycle(5)
    assert hh.host.by_id[4].loop.setpoint_n == 4.5 and hh.host.by_id[7].loop.setpoint_n is None


def test_a_raising_controller_takes_only_its_set_safe(hh):
    hh.arm_all()
    bad = hh.host.by_id[9]

    class Boom:
        def __getattr__(self, item):
            return getattr(ctrl, item)

        def update(self, *a, **k):
            raise RuntimeError("model blew up")

    ctrl = bad.loop.controller
    bad.loop.controller = Boom()
    hh.cycle(3)
    assert bad.loop.mode is Mode.SAFE and hh.host.crashes >= 1
    assert hh.host.by_id[4].loop.mode is Mode.ACTIVE and hh.host.by_id[7].loop.mode is Mode.ACTIVE
    v = _volts(hh)
    assert v[9] == 0.0 and v[4] >= 1.0 and v[7] >= 1.0
    wait_for(
        lambda: any(
            e.set_id == 9 and e.kind == "lifecycle" and "model blew up" in e.message
            for e in hh.events
        ),
        5,
        "set 9's lifecycle event names the exception",
    )


def test_a_limit_trip_on_one_set_leaves_the_others(hh):
    hh.arm_all()
    # set 4's sensor reads implausibly high: out of range -> safe, only set 4
    hh.device.inject(0, "out_of_range")
    hh.cycle(2)
    assert hh.host.by_id[4].loop.mode is Mode.SAFE
    assert {hh.host.by_id[s].loop.mode for s in (7, 9)} == {Mode.ACTIVE}


def test_device_write_failure_takes_every_set_safe(hh):
    hh.arm_all()

    def broken(volts):
        raise OSError("device unplugged")

    hh.device._write_all_raw = broken
    hh.cycle(1)
    assert {n.loop.mode for n in hh.host.nodes} == {Mode.FAULT}
    assert hh.host.write_failures == 1


def test_setpoint_outside_one_sets_limits_is_rejected_for_that_set_only(hh):
    hh.host.by_id[7].cfg.tension_max_n = 5.0
    hh.send_until_seen(6.0, [4, 9])
    wait_for(lambda: hh.host.by_id[7].rejected_inputs >= 1, 5, "set 7 rejects")
    assert hh.host.by_id[7]._sp.tension_n is None


def test_host_configs_must_agree():
    a, b = AgentConfig(fleet="f", set_id=1), AgentConfig(fleet="f", set_id=2, rate_hz=200.0)
    with pytest.raises(ConfigError, match="rate_hz"):
        check_host_configs("Dev1", [a, b])
    with pytest.raises(ConfigError, match="repeat"):
        check_host_configs("Dev1", [a, AgentConfig(fleet="f", set_id=1)])
    with pytest.raises(ValueError, match="host name"):
        check_host_configs("Dev 1", [a])


def test_the_sets_state_turns_are_spread_over_the_cycles(zenoh_router):
    """Each set still sends State every ``state_every`` ticks, but not all in one cycle: a
    cycle encodes at most ceil(sets / state_every) of them (a 1 kHz host's State cycle
    otherwise costs every set's encode at once)."""
    ids = tuple(range(10, 18))
    h = HostHarness(zenoh_router, ids=ids, state_every=4)
    try:
        per_cycle = []
        for _ in range(40):
            before = sum(n._state_seq for n in h.host.nodes)
            h.cycle()
            per_cycle.append(sum(n._state_seq for n in h.host.nodes) - before)
        assert max(per_cycle) == 2 and sum(per_cycle) == len(ids) * 40 // 4
        assert all(n._state_seq == 10 for n in h.host.nodes)  # each set: 40 ticks / 4
        wait_for(lambda: all(n.state_published == 10 for n in h.host.nodes), 5, "State out")
    finally:
        h.close()


def test_one_publisher_sends_every_sets_state_and_the_cycle_wakes_no_thread(zenoh_router):
    """A host's sets have no State thread of their own: the cycle only queues each State
    (no Event.set per State on the cycle thread), the host's one publisher encodes and sends
    them, in order per set; a State that fails to encode is counted and the rest still go."""
    ids = (21, 22, 23)
    h = HostHarness(zenoh_router, ids=ids, state_every=2)
    got: dict[int, list[int]] = {i: [] for i in ids}
    sub = h.sup_s.declare_subscriber(
        f"sma/{FLEET}/set/*/state",
        lambda s: got[
            (m := wire.decode_for_key(str(s.key_expr), s.payload.to_bytes())).set_id
        ].append(m.seq),
    )
    try:
        assert all(n._state_thread is None for n in h.host.nodes)
        wakes = []
        for n in h.host.nodes:
            ev = n._state_wake
            n._state_wake = type("W", (), {"set": lambda s: wakes.append(1), "is_set": ev.is_set})()
        bad = h.host.nodes[1]
        real = bad._encode_state
        fails = iter([True])
        bad._encode_state = lambda item: (
            (_ for _ in ()).throw(ValueError("boom")) if next(fails, False) else real(item)
        )
        h.cycle(40)
        assert wakes == []
        wait_for(lambda: all(len(v) == 20 for i, v in got.items() if i != 22), 5, "State out")
        wait_for(lambda: len(got[22]) == 19, 5, "set 22's State out")
        assert bad.counters["state_encode_failures"] == 1
        for v in got.values():
            assert v == sorted(v)  # in order per set
        # the sets' jitter window is the host's cycle lateness
        assert all(n.loop.stats.lateness_of is h.host.stats for n in h.host.nodes)
    finally:
        sub.undeclare()
        h.close()
    assert h.host._pub_thread is None


def test_the_summary_has_the_cycle_wall_time(zenoh_router):
    """Host.run records each cycle's wall time (read, ticks, write) beside the start
    lateness, so a missed deadline can be told a late start or a long cycle."""
    h = HostHarness(zenoh_router, ids=(31, 32))
    try:
        import threading

        h.host.run(threading.Event(), max_cycles=25)
        c = h.host.summary()["cycle_us"]
        assert c["n"] == 25 and c["over_period_pct"] == 0.0  # SimClock: no time passes
    finally:
        h.close()


def test_a_batch_whose_body_names_another_host_or_fleet_is_refused(hh):
    """The batch callback takes the key from its subscription, not from the sample: a body
    that names another host or fleet on this host's key is still refused, every set keeps its
    setpoint and counts the rejected input."""
    hh.send_until_seen(4.0)
    before = hh.host.batches_rejected
    rejected0 = [n.rejected_inputs for n in hh.host.nodes]
    for host, fleet in (("Dev2", FLEET), ("Dev1", "otherfleet")):
        hh.seq += 1
        ids = [c.set_id for c in hh.cfgs]
        msg = batch.make(
            batch.SetpointBatch,
            fleet=fleet,
            host=host,
            seq=hh.seq,
            t_ns=time.time_ns(),
            set_ids=ids,
            seqs=[hh.seq] * len(ids),
            tension_n=[9.0] * len(ids),
        )
        hh.sup_s.put(batch.host_setpoints_key(FLEET, "Dev1"), batch.encode(msg))
    wait_for(lambda: hh.host.batches_rejected == before + 2, 5, "both batches refused")
    assert all(n._sp.tension_n == 4.0 for n in hh.host.nodes)
    assert all(n.rejected_inputs >= r + 2 for n, r in zip(hh.host.nodes, rejected0, strict=True))
