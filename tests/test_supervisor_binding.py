"""Commands bound to the supervisor session (issue 16), in process: two supervisor sessions
with their own instance ids and tokens, real zenoh through the test router, the loop
ticked by hand (the Harness of test_node)."""

from __future__ import annotations

import time

import pytest
from conftest import wait_for
from test_node import FLEET, SID, Harness

from actuator_agent.runtime.lifecycle import Mode
from contract import wire
from contract.session import open_session


class Sup:
    """A supervisor session: its token carries its instance id, so do its messages."""

    def __init__(self, h: Harness, sid: str, token: bool = True):
        self.h, self.id = h, sid
        self.s = open_session(h.cfg.zenoh.connect, mode="client")
        self.pub_sp = self.s.declare_publisher(wire.setpoint_key(FLEET, SID))
        self.pub_cmd = self.s.declare_publisher(wire.cmd_key(FLEET, SID))
        self.token = None
        if token:
            self.token = self.s.liveliness().declare_token(wire.supervisor_alive_key(FLEET, sid))
            wait_for(lambda: sid in h.node._sups, 5, f"token of {sid}")

    def setpoint(self, tension_n):
        self.h.seq += 1
        m = wire.Setpoint(fleet=FLEET, set_id=SID, seq=self.h.seq, t_ns=time.time_ns(),
                          tension_n=tension_n, supervisor_id=self.id)  # fmt: skip
        self.pub_sp.put(wire.encode(m))

    def command(self, cmd, **args):
        self.h.seq += 1
        m = wire.Command(fleet=FLEET, set_id=SID, seq=self.h.seq, t_ns=time.time_ns(), cmd=cmd,
                         args=args, supervisor_id=self.id)  # fmt: skip
        self.pub_cmd.put(wire.encode(m))
        return self.h.reply_to(self.h.seq)

    def drop_token(self):
        self.token.undeclare()
        self.token = None

    def close(self):
        if self.token is not None:
            self.token.undeclare()
        self.s.close()


@pytest.fixture
def h(zenoh_router):
    hh = Harness(zenoh_router)
    sups = []
    hh.sup = lambda sid, token=True: sups.append(Sup(hh, sid, token)) or sups[-1]
    try:
        yield hh
    finally:
        for s in sups:
            s.close()
        hh.close()


def test_armed_set_follows_only_the_session_that_armed_it(h):
    a, b = h.sup("aaaa0001"), h.sup("bbbb0002")
    a.setpoint(5.0)
    assert a.command("arm").kind == "ack" and h.node.pinned_supervisor == "aaaa0001"
    h.wait_applied(5.0)
    # a second supervisor session (or a stray replay carrying its id) changes nothing
    n0 = h.node.counters["foreign_setpoints"]
    b.setpoint(12.0)
    wait_for(lambda: h.node.counters["foreign_setpoints"] == n0 + 1, 5, "foreign setpoint")
    h.tick(5)
    assert h.node.loop.setpoint_n == 5.0
    for cmd, args in (("disarm", {}), ("estop", {}), ("configure", {"gains": {"kp_v_per_n": 9.0}}),
                      ("arm", {}), ("reset", {})):  # fmt: skip
        ev = b.command(cmd, **args)
        assert ev.kind == "nack" and ev.detail.get("refused_sender"), (cmd, ev.message)
        assert h.node.loop.mode is Mode.ACTIVE
    rej = wait_for(
        lambda: [e for e in h.events if e.kind == "rejected" and e.detail.get("supervisor_id")],
        5,
        "rejected event naming the sender",
    )
    assert rej[0].detail["supervisor_id"] == "bbbb0002"
    # the pinned session still commands it
    a.setpoint(6.0)
    h.wait_applied(6.0)


def test_pinned_supervisor_lost_goes_safe_whoever_else_holds_a_token(h):
    a, b = h.sup("aaaa0001"), h.sup("bbbb0002")
    a.setpoint(5.0)
    assert a.command("arm").kind == "ack"
    h.tick(10)
    assert h.node.loop.mode is Mode.ACTIVE and h.daq.last_voltage_v > 0.0
    a.drop_token()
    wait_for(lambda: "aaaa0001" not in h.node._sups, 5, "token gone")
    h.tick()
    assert h.node.loop.mode is Mode.SAFE and h.daq.last_voltage_v == 0.0
    assert "bbbb0002" in h.node._sups  # the other token lives on and hides nothing
    lost = wait_for(lambda: [e for e in h.events if e.kind == "lost"], 5, "lost event")
    assert lost[-1].detail["supervisor_id"] == "aaaa0001"
    # once the set is no longer energised the other live session may take it
    b.setpoint(4.0)
    assert b.command("arm").kind == "ack" and h.node.pinned_supervisor == "bbbb0002"


def test_commands_from_a_session_without_a_token_are_refused(h):
    h.sup("aaaa0001")
    ghost = h.sup("cccc0003", token=False)
    ev = ghost.command("arm")
    assert ev.kind == "nack" and "holds no liveliness token" in ev.message
    n0 = h.node.counters["foreign_setpoints"]
    ghost.setpoint(9.0)
    wait_for(lambda: h.node.counters["foreign_setpoints"] == n0 + 1, 5, "ghost setpoint")
    assert h.node.loop.mode is Mode.INACTIVE


def test_another_token_appearing_does_not_restart_the_seq_filter(h):
    """Before: any new supervisor token reset the seq filter (a replay after it was taken)."""
    a = h.sup("aaaa0001")
    a.setpoint(5.0)
    assert a.command("arm").kind == "ack"
    h.wait_applied(5.0)
    seq = h.node._sp.seq
    h.sup("bbbb0002")
    h.tick(3)
    assert h.node._sp.seq == seq and h.node.loop.setpoint_n == 5.0
