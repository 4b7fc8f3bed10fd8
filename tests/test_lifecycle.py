"""Lifecycle: the transitions table, estop latching, retryable vs fatal faults."""

from __future__ import annotations

import pytest

from actuator_agent.runtime.lifecycle import ALLOWED, ENERGISED, TRIGGERS, Failure, Lifecycle, Mode


def _at(mode: Mode) -> Lifecycle:
    lc = Lifecycle()
    path = {
        Mode.UNCONFIGURED: [],
        Mode.INACTIVE: ["configure"],
        Mode.ACTIVE: ["configure", "arm"],
        Mode.IDENTIFYING: ["configure", "identify"],
        Mode.SAFE: ["configure", "estop"],
    }
    if mode is Mode.FAULT:
        lc.request("fault", 0, failure=Failure("x", "boom", retryable=False))
        return lc
    for t in path[mode]:
        assert lc.request(t, 0).accepted
    assert lc.mode is mode
    return lc


def test_normal_path_and_events():
    lc = Lifecycle()
    assert lc.mode is Mode.UNCONFIGURED and not lc.energised
    tr = lc.request("configure", 1, "opened")
    assert tr.accepted and tr.changed and tr.from_mode is Mode.UNCONFIGURED
    assert lc.request("arm", 2).to_mode is Mode.ACTIVE and lc.energised
    assert lc.request("disarm", 3).to_mode is Mode.INACTIVE and not lc.energised


@pytest.mark.parametrize("mode", list(Mode))
@pytest.mark.parametrize("trigger", [t for t in TRIGGERS if t != "fault"])
def test_every_pair_follows_the_table(mode, trigger):
    lc = _at(mode)
    tr = lc.request(trigger, 5)
    expected = ALLOWED.get((mode, trigger))
    if mode is Mode.SAFE and trigger == "arm":
        expected = None  # latched by the estop that put us here
    if expected is None:
        assert not tr.accepted and lc.mode is mode and tr.reason
    else:
        assert tr.accepted and lc.mode is expected


def test_unconfigured_and_fault_cannot_energise():
    for mode in (Mode.UNCONFIGURED, Mode.FAULT):
        for trig in ("arm", "identify"):
            lc = _at(mode)
            assert not lc.request(trig, 0).accepted
            assert not lc.energised


def test_estop_latches_until_reset():
    lc = _at(Mode.ACTIVE)
    assert lc.request("estop", 1).to_mode is Mode.SAFE
    tr = lc.request("arm", 2)
    assert not tr.accepted and "reset" in tr.reason
    assert lc.request("reset", 3).to_mode is Mode.INACTIVE
    assert lc.request("arm", 4).accepted


def test_retryable_fault_goes_safe_and_may_rearm():
    lc = _at(Mode.ACTIVE)
    tr = lc.request("fault", 1, failure=Failure("supervisor_lost", "gone", retryable=True))
    assert tr.to_mode is Mode.SAFE and tr.failure.code == "supervisor_lost"
    assert lc.request("arm", 2).to_mode is Mode.ACTIVE


def test_fatal_fault_needs_reset_to_unconfigured():
    lc = _at(Mode.ACTIVE)
    tr = lc.request("fault", 1, failure=Failure("daq_gone", "channel lost", retryable=False))
    assert tr.to_mode is Mode.FAULT
    assert not lc.request("arm", 2).accepted
    assert not lc.request("configure", 2).accepted
    assert lc.request("reset", 3).to_mode is Mode.UNCONFIGURED
    assert lc.request("configure", 4).to_mode is Mode.INACTIVE


def test_fault_in_fault_stays_and_unknown_trigger_refused():
    lc = _at(Mode.FAULT)
    assert lc.request("fault", 1, failure=Failure("a", "b", retryable=True)).to_mode is Mode.FAULT
    tr = lc.request("launch", 2)
    assert not tr.accepted and "unknown" in tr.reason


def test_only_active_and_identifying_are_energised():
    assert frozenset({Mode.ACTIVE, Mode.IDENTIFYING}) == ENERGISED
