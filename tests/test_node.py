"""The agent's zenoh side, in process: real zenoh sessions through the test router.

The loop is ticked by hand on a simulated clock, so every assertion is about one tick.
"""

from __future__ import annotations

import json
import time

import pytest
from conftest import wait_for

from actuator_agent.clock import SimClock
from actuator_agent.control.controller import Controller, ControllerConfig
from actuator_agent.daq.base import DaqConfig
from actuator_agent.daq.sim import SimDaq
from actuator_agent.runtime.config import AgentConfig
from actuator_agent.runtime.lifecycle import Mode
from actuator_agent.runtime.node import AgentNode
from contract import wire
from contract.session import open_session

FLEET = "nodetest"
SID = 3


class Harness:
    def __init__(self, router: str, **cfg_kw):
        self.clk = SimClock(start_ns=1_000_000_000)
        self.cfg = AgentConfig(fleet=FLEET, set_id=SID, controller="pi", **cfg_kw)
        self.cfg.zenoh.connect = [router]
        self.cfg.validate()
        self.agent_s = open_session([router], mode="client")
        self.sup_s = open_session([router], mode="client")
        self.daq = SimDaq(DaqConfig(fleet=FLEET, set_id=SID), clock=self.clk)
        ctrl = Controller(ControllerConfig(kind="pi", kp_v_per_n=0.8, ki_v_per_ns=0.5), None, 0.01)
        self.node = AgentNode(self.cfg, self.agent_s, self.daq, self.clk, controller=ctrl)
        self.events: list[wire.Event] = []
        self.states: list[wire.State] = []
        self.sup_s.declare_subscriber(wire.event_key(FLEET, SID), self._on_event)
        self.sup_s.declare_subscriber(wire.state_key(FLEET, SID), self._on_state)
        self.pub_sp = self.sup_s.declare_publisher(wire.setpoint_key(FLEET, SID))
        self.pub_cmd = self.sup_s.declare_publisher(wire.cmd_key(FLEET, SID))
        self.token = None
        self.seq = 100
        self.node.start()

    def _on_event(self, s):
        self.events.append(wire.decode_for_key(str(s.key_expr), s.payload.to_bytes()))

    def _on_state(self, s):
        self.states.append(wire.decode_for_key(str(s.key_expr), s.payload.to_bytes()))

    def supervisor(self, present: bool):
        if present and self.token is None:
            self.token = self.sup_s.liveliness().declare_token(wire.supervisor_alive_key(FLEET))
            wait_for(lambda: self.node.supervisor_alive, 5, "supervisor token seen")
        elif not present and self.token is not None:
            self.token.undeclare()
            self.token = None
            wait_for(lambda: not self.node.supervisor_alive, 5, "supervisor token gone")

    def tick(self, n=1):
        for _ in range(n):
            self.node.loop.tick()
            self.clk.advance_ns(10_000_000)
        return self.node.loop.last

    def setpoint(self, tension_n, seq=None):
        if seq is None:
            self.seq += 1
            seq = self.seq
        msg = wire.Setpoint(
            fleet=FLEET, set_id=SID, seq=seq, t_ns=time.time_ns(), tension_n=tension_n
        )
        self.pub_sp.put(wire.encode(msg))
        return seq

    def command(self, cmd, **args):
        self.seq += 1
        msg = wire.Command(
            fleet=FLEET, set_id=SID, seq=self.seq, t_ns=time.time_ns(), cmd=cmd, args=args
        )
        self.pub_cmd.put(wire.encode(msg))
        return self.seq

    def reply_to(self, seq, timeout_s=5.0) -> wire.Event:
        def find():
            self.tick()
            for e in self.events:
                if e.kind in ("ack", "nack") and e.detail.get("seq") == seq:
                    return e
            return None

        return wait_for(find, timeout_s, f"ack/nack for seq {seq}")

    def wait_applied(self, tension_n):
        def ok():
            self.tick()
            return self.node.loop.setpoint_n == tension_n

        wait_for(ok, 5, f"setpoint {tension_n} applied")

    def close(self):
        self.node.close()
        if self.token is not None:
            self.token.undeclare()
        self.agent_s.close()
        self.sup_s.close()


def test_token_and_arm_and_follow(h):
    seen = []
    with open_session(h.cfg.zenoh.connect, mode="client") as s:
        s.liveliness().declare_subscriber(
            f"sma/{FLEET}/alive/agent/*", lambda smp: seen.append(str(smp.key_expr)), history=True
        )
        wait_for(lambda: wire.agent_alive_key(FLEET, SID) in seen, 5, "agent liveliness token")
    h.tick(3)
    assert h.node.loop.mode is Mode.INACTIVE
    assert h.reply_to(h.command("arm")).kind == "nack"  # no supervisor yet
    h.supervisor(True)
    h.setpoint(5.0)
    ev = h.reply_to(h.command("arm"))
    assert ev.kind == "ack" and h.node.loop.mode is Mode.ACTIVE
    h.wait_applied(5.0)
    last = h.tick(50)
    assert last.mode == "active" and last.voltage_v > 1.0
    wait_for(lambda: h.states and h.states[-1].mode == "active", 5, "state published")
    assert h.states[-1].setpoint_n == 5.0
    assert any(e.kind == "lifecycle" and e.detail.get("to") == "active" for e in h.events)


BAD_SETPOINTS = [
    b"\xff\xfe not utf8",
    b"{not json",
    b'{"schema":"sma.setpoint/1","fleet":"nodetest","set_id":3,"seq":999,"t_ns":1,"tension_n":NaN}',
    b'{"schema":"sma.setpoint/2","fleet":"nodetest","set_id":3,"seq":999,"t_ns":1,"tension_n":4}',
    b'{"schema":"sma.setpoint/1","fleet":"nodetest","set_id":4,"seq":999,"t_ns":1,"tension_n":4}',
    b'{"schema":"sma.setpoint/1","fleet":"other","set_id":3,"seq":999,"t_ns":1,"tension_n":4}',
    b'{"schema":"sma.setpoint/1","fleet":"nodetest","set_id":3,"seq":999,"t_ns":1,"tension_n":"4"}',
    b'{"schema":"sma.setpoint/1","fleet":"nodetest","set_id":3,"seq":999,"t_ns":1,"tension_n":1e308}',
    b'{"schema":"sma.setpoint/1","fleet":"nodetest","set_id":3,"seq":999,"t_ns":1}',
    b'{"schema":"sma.setpoint/1","fleet":"nodetest","set_id":3,"seq":999,"t_ns":1,"tension_n":4,"x":1}',
    b"[" * 100000,
    json.dumps(
        {
            "schema": "sma.setpoint/1",
            "fleet": "nodetest",
            "set_id": 3,
            "seq": 999,
            "t_ns": 1,
            "tension_n": 50.0,
        }
    ).encode(),  # wire-valid, above this set's 15 N
    json.dumps(
        {
            "schema": "sma.setpoint/1",
            "fleet": "nodetest",
            "set_id": 3,
            "seq": -1,
            "t_ns": 1,
            "tension_n": 4.0,
        }
    ).encode(),
]


def test_bad_setpoints_rejected_with_events_loop_keeps_running(h):
    h.supervisor(True)
    h.setpoint(6.0)
    assert h.reply_to(h.command("arm")).kind == "ack"
    h.wait_applied(6.0)
    for i, payload in enumerate(BAD_SETPOINTS):
        h.pub_sp.put(payload)
        wait_for(lambda i=i: h.node.rejected_inputs >= i + 1, 5, f"bad setpoint {i} rejected")
        last = h.tick()
        assert last.mode == "active" and h.node.loop.setpoint_n == 6.0
        assert 0.0 <= last.voltage_v <= 7.0
    assert h.node.rejected_inputs == len(BAD_SETPOINTS)
    rejected = lambda: [e for e in h.events if e.kind == "rejected"]  # noqa: E731
    wait_for(lambda: len(rejected()) == len(BAD_SETPOINTS), 5, "one rejected event each")
    reasons = " | ".join(e.message for e in rejected())
    assert "outside this set's limits" in reasons and "not JSON" in reasons
    assert "unsupported schema version" in reasons and "does not match key" in reasons
    # the agent still follows good setpoints afterwards
    h.setpoint(4.0)
    h.wait_applied(4.0)


def test_stale_duplicate_out_of_order_dropped_latest_wins(h):
    h.supervisor(True)
    s1 = h.setpoint(5.0)
    h.wait_applied(5.0)
    h.setpoint(7.0, seq=s1)  # duplicate seq
    h.setpoint(8.0, seq=s1 - 5)  # out of order
    wait_for(lambda: h.node.counters["stale_setpoints"] == 2, 5, "stale setpoints counted")
    h.tick(3)
    assert h.node.loop.setpoint_n == 5.0
    for k in range(50):  # a flood: only the newest counts
        h.setpoint(1.0 + 0.1 * k)
    # over the input budget only the newest is kept and decoded by the next tick
    wait_for(lambda: (h.tick(), h.node._sp.seq == h.seq)[1], 5, "flood received")
    assert h.node.loop.setpoint_n == pytest.approx(1.0 + 0.1 * 49)


def test_supervisor_lost_goes_safe_and_stays_disarmed(h):
    h.supervisor(True)
    h.setpoint(6.0)
    assert h.reply_to(h.command("arm")).kind == "ack"
    h.wait_applied(6.0)
    h.tick(50)  # 0.5 s: inside the 1 s setpoint timeout
    assert h.node.loop.mode is Mode.ACTIVE and h.daq.last_voltage_v > 0.5
    h.supervisor(False)
    last = h.tick()  # the very next tick
    assert last.mode == "safe" and last.voltage_v == 0.0 and h.daq.last_voltage_v == 0.0
    wait_for(lambda: any(e.kind == "lost" for e in h.events), 5, "lost event")
    # the supervisor comes back and streams setpoints again: still 0 V until armed
    h.supervisor(True)
    h.setpoint(6.5)
    wait_for(lambda: h.node._sp.tension_n == 6.5, 5, "setpoint received")
    for _ in range(50):
        assert h.tick().voltage_v == 0.0
    assert h.node.loop.mode is Mode.SAFE
    assert h.reply_to(h.command("arm")).kind == "ack"
    last = h.tick(20)
    assert last.mode == "active" and last.setpoint_n == 6.5


def test_setpoint_stream_stopping_goes_safe(h):
    h.supervisor(True)
    h.setpoint(6.0)
    assert h.reply_to(h.command("arm")).kind == "ack"
    h.wait_applied(6.0)
    h.tick(90)  # 0.9 s of simulated time without a new setpoint: still fine (timeout 1 s)
    assert h.node.loop.mode is Mode.ACTIVE
    h.tick(15)
    assert h.node.loop.mode is Mode.SAFE and h.daq.last_voltage_v == 0.0
    wait_for(
        lambda: any(e.detail.get("code") == "setpoint_stale" for e in h.events), 5, "stale event"
    )


def test_armed_without_setpoint_holds_zero_then_times_out(h):
    h.supervisor(True)
    assert h.reply_to(h.command("arm")).kind == "ack"
    for _ in range(50):
        assert h.tick().voltage_v == 0.0
    h.tick(60)
    assert h.node.loop.mode is Mode.SAFE


def test_commands_estop_reset_configure(h):
    h.supervisor(True)
    h.setpoint(6.0)
    assert h.reply_to(h.command("arm")).kind == "ack"
    assert h.reply_to(h.command("configure", gains={"kp_v_per_n": 1.0})).kind == "nack"
    ev = h.reply_to(h.command("estop"))
    assert ev.kind == "ack" and h.node.loop.mode is Mode.SAFE and h.daq.last_voltage_v == 0.0
    assert h.reply_to(h.command("arm")).kind == "nack"  # latched
    assert h.reply_to(h.command("reset")).kind == "ack" and h.node.loop.mode is Mode.INACTIVE
    bad = h.reply_to(h.command("configure", gains={"kp_v_per_n": "lots"}))
    assert bad.kind == "nack" and "kp_v_per_n" in bad.message
    assert h.reply_to(h.command("configure", nonsense=1)).kind == "nack"
    good = h.reply_to(h.command("configure", controller="pi-p3", gains={"kt_v_per_n3": 0.01}))
    assert good.kind == "ack" and h.node.loop.controller.config.kind == "pi-p3"
    assert h.reply_to(h.command("identify", freq_hz=-1.0)).kind == "nack"
    # an unknown command is not even a valid message: rejected, not acked
    n = h.node.rejected_inputs
    h.pub_cmd.put(
        b'{"schema":"sma.command/1","fleet":"nodetest","set_id":3,"seq":1,"t_ns":1,"cmd":"selfdestruct"}'
    )
    wait_for(lambda: h.node.rejected_inputs == n + 1, 5, "unknown command rejected")


def test_model_queryable_replies_with_its_concrete_key(h):
    with open_session(h.cfg.zenoh.connect, mode="client") as s:
        replies = list(s.get(f"sma/{FLEET}/set/*/model", timeout=2.0))
        assert len(replies) == 1 and replies[0].err is not None  # no model yet: an error reply
        h.node.model = type("M", (), {"to_dict": lambda self: {"schema": "sma.model/1", "x": 1}})()
        replies = list(s.get(f"sma/{FLEET}/set/*/model", timeout=2.0))
        (r,) = replies
        assert str(r.ok.key_expr) == wire.model_key(FLEET, SID)
        assert json.loads(r.ok.payload.to_bytes())["x"] == 1


@pytest.mark.slow
def test_identify_on_the_channel_stores_and_serves_the_model(zenoh_router, tmp_path):
    h = Harness(zenoh_router, model_dir=str(tmp_path))
    try:
        assert h.reply_to(h.command("identify")).kind == "nack"  # no supervisor
        h.supervisor(True)
        seq = h.command("identify", freq_hz=0.1, duration_s=60.0, decay_s=40.0)
        ev = h.reply_to(seq)
        assert ev.kind == "ack" and h.node.loop.mode is Mode.IDENTIFYING
        volts = []
        for _ in range(6100):  # 61 s of simulated time: the experiment plus a margin
            volts.append(h.tick().voltage_v)
        assert h.node.loop.mode is Mode.INACTIVE
        assert min(volts) >= 0.0 and max(volts) <= 6.0 + 1e-9 and max(volts) > 5.0
        ev = h.reply_to(h.command("arm"))
        assert ev.kind == "nack" and "fit in progress" in ev.message

        def stored():
            h.tick()
            return next((e for e in h.events if e.message.startswith("model identified")), None)

        ev = wait_for(stored, 120, "the fitted model")
        path = ev.detail["model_file"]
        with open(path) as fh:
            saved = json.load(fh)
        prov = saved["provenance"]
        assert prov["fleet"] == FLEET and prov["set_id"] == SID and prov["samples"] >= 5900
        assert len(prov["record_sha256"]) == 64 and prov["experiment"]["freq_hz"] == 0.1
        # stored with its validation, but not running: a model is applied only on request
        assert prov["validation"]["samples"] >= 5900 and "nrmse" in prov["validation"]
        assert h.node.model is None
        ev = h.reply_to(h.command("apply_model"))
        v = prov["validation"]
        assert v["ok"] == (v["nrmse"] <= h.cfg.model_apply_max_nrmse)
        if v["ok"]:
            assert ev.kind == "ack", ev.message
            assert h.node.model is not None and h.node.model.kind == "maxwell"
            with open_session(h.cfg.zenoh.connect, mode="client") as s:
                (r,) = list(s.get(wire.model_key(FLEET, SID), timeout=5.0))
                served = json.loads(r.ok.payload.to_bytes())
            assert served["provenance"]["record_sha256"] == prov["record_sha256"]
        else:  # a fit that fails validation can never be applied
            assert ev.kind == "nack" and "validation" in ev.message
            assert h.node.model is None
    finally:
        h.close()


@pytest.mark.slow
def test_identify_on_interpreted_kernels_fits_in_a_numba_child(zenoh_router, tmp_path, monkeypatch):
    """A host on the interpreted engine fits in a spawned child (which must choose numba
    itself, whatever the environment says): the model comes back, stored and validated."""
    from actuator_agent import _jit
    from actuator_agent.runtime import fit_child

    calls = []
    real = fit_child.fit_in_child

    def spy(*a):
        calls.append(1)
        return real(*a)

    monkeypatch.setattr(_jit, "engine", lambda: "python")
    monkeypatch.setattr(fit_child, "fit_in_child", spy)
    monkeypatch.setenv(_jit.ENV, "python")  # inherited by the child
    h = Harness(zenoh_router, model_dir=str(tmp_path))
    try:
        h.supervisor(True)
        seq = h.command("identify", freq_hz=0.1, duration_s=60.0, decay_s=40.0)
        assert h.reply_to(seq).kind == "ack"
        for _ in range(6100):
            h.tick()
        assert h.node.loop.mode is Mode.INACTIVE

        def stored():
            h.tick()
            return next((e for e in h.events if e.message.startswith("model identified")), None)

        ev = wait_for(stored, 180, "the fitted model from the child")
        assert calls == [1]
        with open(ev.detail["model_file"]) as fh:
            prov = json.load(fh)["provenance"]
        assert prov["set_id"] == SID and prov["samples"] >= 5900
        assert "nrmse" in prov["validation"]
        assert not any(e.message.startswith("identification failed") for e in h.events)
    finally:
        h.close()


def test_state_goes_out_through_the_publisher_thread_in_order(h):
    """State is queued by the loop and published (reliable, DROP on the wire) by its own thread: every
    tick's State arrives, in seq order, and nothing is counted as dropped."""
    h.tick(40)
    wait_for(lambda: len(h.states) >= 40, 5, "40 State messages")
    seqs = [s.seq for s in h.states]
    assert seqs == list(range(seqs[0], seqs[0] + len(seqs)))
    assert h.node.state_dropped == 0 and h.node.state_published >= 40


def test_state_queue_full_drops_and_counts_never_blocks(zenoh_router):
    """A publisher that cannot keep up never stalls the loop: beyond STATE_QUEUE_LEN queued
    messages the new State is dropped and counted."""
    from actuator_agent.runtime import node as node_mod

    clk = SimClock(start_ns=1_000_000_000)
    cfg = AgentConfig(fleet=FLEET, set_id=SID, controller="pi")
    cfg.zenoh.connect = [zenoh_router]
    with open_session([zenoh_router], mode="client") as s:
        daq = SimDaq(DaqConfig(fleet=FLEET, set_id=SID), clock=clk)
        ctrl = Controller(ControllerConfig(kind="pi", kp_v_per_n=0.8, ki_v_per_ns=0.5), None, 0.01)
        n = AgentNode(cfg, s, daq, clk, controller=ctrl)  # not started: nothing drains
        daq.open()
        extra = 25
        for _ in range(node_mod.STATE_QUEUE_LEN + extra):
            n.loop.tick()
            clk.advance_ns(10_000_000)
        assert n.state_dropped == extra and len(n._states) == node_mod.STATE_QUEUE_LEN
        n.close()
