"""SupervisorClient send path: setpoints published over real zenoh (the encoder itself is
tested in test_wire_encode.py)."""

from __future__ import annotations

import math
import threading

import pytest
import zenoh
from conftest import wait_for

from contract import wire
from contract.session import ZenohSettings, make_config
from supervisor.client import SupervisorClient


def test_send_setpoint_arrives_decodable_and_in_sequence(zenoh_router):
    got: list[wire.Setpoint] = []
    lock = threading.Lock()

    def on_sample(s: zenoh.Sample) -> None:
        msg = wire.decode_for_key(str(s.key_expr), s.payload.to_bytes())
        with lock:
            got.append(msg)

    settings = ZenohSettings(mode="client", connect=[zenoh_router])
    with zenoh.open(make_config(ZenohSettings(mode="client", connect=[zenoh_router]))) as rx:
        sub = rx.declare_subscriber(wire.setpoint_key("sc", 2), on_sample)
        with SupervisorClient("sc", [1, 2], settings, hold_token=False) as c:
            # the subscription reaches the supervisor's publisher asynchronously
            wait_for(lambda: (c.send_setpoint(2, 3.0), len(got) > 0)[1], 10.0, "first setpoint")
            with lock:
                first = got[-1].seq
            seqs = [c.send_setpoint(2, 4.0 + 0.5 * k, plan_t_ns=k) for k in range(5)]
            assert seqs[0] > first
            assert seqs == list(range(seqs[0], seqs[0] + 5))  # per set, consecutive
            wait_for(lambda: got[-1].seq == seqs[-1], 10.0, "five setpoints")
            with pytest.raises(wire.WireError, match="tension_n"):
                c.send_setpoint(2, math.nan)
        sub.undeclare()
    with lock:
        tail = got[-5:]
    assert [m.seq for m in tail] == seqs
    assert [m.tension_n for m in tail] == [4.0, 4.5, 5.0, 5.5, 6.0]
    assert [m.plan_t_ns for m in tail] == [0, 1, 2, 3, 4]
    assert all(m.fleet == "sc" and m.set_id == 2 and m.t_ns > 0 for m in tail)
