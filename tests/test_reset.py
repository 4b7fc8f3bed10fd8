"""``reset`` clears a latch only once its cause is gone (issue 16), in process: real zenoh
sessions through the test router, the loop ticked by hand (the Harness of test_node)."""

from __future__ import annotations

import dataclasses

from actuator_agent.runtime.lifecycle import Mode


def _forge(h, faults):
    """From now on every reading carries ``faults`` (a forged or real plant flag)."""
    real = h.daq.read

    def read():
        r = real()
        if not faults:
            return r
        return dataclasses.replace(r, ok=False, faults=tuple(r.faults) + tuple(faults))

    h.daq.read = read
    return lambda: setattr(h.daq, "read", real)


def test_reset_refused_while_the_cause_persists_then_clears(h):
    h.supervisor(True)
    h.setpoint(5.0)
    assert h.reply_to(h.command("arm")).kind == "ack"
    h.tick(20)
    undo = _forge(h, ["sim_over_temperature"])  # one forged reading latches a fault
    h.tick()
    assert h.node.loop.mode is Mode.FAULT and h.daq.last_voltage_v == 0.0
    ev = h.reply_to(h.command("reset"))
    assert ev.kind == "nack" and "cause persists" in ev.message
    assert "sim_over_temperature" in ev.message and ev.detail["latched_by"]
    assert h.node.loop.mode is Mode.FAULT
    undo()
    h.tick(2)
    ev = h.reply_to(h.command("reset"))
    assert ev.kind == "ack", ev.message
    assert ev.detail["latched_by"] == "sim_over_temperature"
    assert h.node.loop.mode in (Mode.UNCONFIGURED, Mode.INACTIVE)


def test_reset_after_estop_names_the_latch(h):
    h.supervisor(True)
    h.setpoint(5.0)
    assert h.reply_to(h.command("arm")).kind == "ack"
    assert h.reply_to(h.command("estop")).kind == "ack"
    ev = h.reply_to(h.command("reset"))
    assert ev.kind == "ack" and h.node.loop.mode is Mode.INACTIVE
    assert "latched_by" in ev.detail


def test_reset_refused_while_the_wire_estimate_is_hot(h):
    h.supervisor(True)
    stage = h.node.loop.controller.stage
    h.node.loop.go_safe("over_temperature", "test: estimate at the limit")
    stage.observer.reset(149.0)  # the estimate still within 10 C of its 150 C limit
    (why,) = h.node.reset_blockers()
    assert "temperature estimate 149.0 C" in why
    stage.observer.reset(60.0)  # cooled
    assert h.node.reset_blockers() == []
    ev = h.reply_to(h.command("reset"))
    assert ev.kind == "ack" and h.node.loop.mode is Mode.INACTIVE
    assert ev.detail["latched_by"] == "over_temperature"
