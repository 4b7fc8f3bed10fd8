"""The control loop on simulated time: deadlines, jitter, telemetry isolation, DAQ faults."""

from __future__ import annotations

import pytest

from actuator_agent.clock import SimClock
from actuator_agent.control.controller import Controller, ControllerConfig
from actuator_agent.daq.base import DaqConfig
from actuator_agent.daq.sim import SimDaq
from actuator_agent.model.wire_thermal import StatedEnvironment
from actuator_agent.runtime.lifecycle import Mode
from actuator_agent.runtime.loop import ControlLoop, LoopConfig
from sim.plant_params import PlantParams


class LoggingSimDaq(SimDaq):
    """The real in-process simulated DAQ, remembering every voltage written."""

    def __init__(self, *a, **k):
        super().__init__(*a, **k)
        self.writes: list[float] = []

    def _write_raw(self, voltage_v):
        self.writes.append(voltage_v)
        super()._write_raw(voltage_v)


#: the in-process sim plant's stated environment (a set without a thermal model states it, as
#: an agent of a simulated set does; unstated, the vacuum model would derate it hard)
SIM_ENV = StatedEnvironment.of_simulated_plant(PlantParams(), "the built-in plant")


def _controller(period_s=0.01, kind="pi"):
    cfg = ControllerConfig(kind=kind, kp_v_per_n=0.8, ki_v_per_ns=0.5, environment=SIM_ENV)
    return Controller(cfg, None, period_s)


def _loop(rate_hz=100.0, controller=None, **kw):
    clk = SimClock()
    daq = LoggingSimDaq(DaqConfig(stuck_samples=50), clock=clk)
    daq.open()
    events = []
    loop = ControlLoop(
        daq,
        controller or _controller(1.0 / rate_hz),
        clk,
        LoopConfig(rate_hz=rate_hz),
        on_event=lambda *e: events.append(e),
        **kw,
    )
    loop.request("configure", "test")
    return loop, daq, clk, events


def test_closed_loop_tracks_and_stays_within_limits():
    loop, daq, _, _ = _loop()
    loop.request("arm")
    loop.setpoint_n = 6.0
    loop.run(lambda: False, max_ticks=4000)  # 40 s
    assert loop.mode is Mode.ACTIVE
    assert abs(daq.true_tension_n - 6.0) < 0.4
    assert all(0.0 <= v <= 7.0 for v in daq.writes)
    assert loop.stats.missed_deadlines == 0 and loop.stats.ticks == 4000


def test_not_energised_writes_only_zero():
    loop, daq, _, _ = _loop()
    loop.setpoint_n = 6.0  # a setpoint alone must not move anything
    loop.run(lambda: False, max_ticks=200)
    assert loop.mode is Mode.INACTIVE and set(daq.writes) == {0.0}
    loop.request("arm")
    loop.setpoint_n = None  # armed without a setpoint holds 0 V
    loop.run(lambda: False, max_ticks=50)
    assert set(daq.writes) == {0.0}


class SlowController:
    """Test double: a control step that takes ``cost_ns`` of (simulated) time."""

    def __init__(self, clk, cost_ns):
        self.clk, self.cost_ns = clk, cost_ns

    def reset(self):
        pass

    def held_for(self, actual_s, written_v=None):
        pass

    def update(self, sp, y, armed):
        self.clk.advance_ns(self.cost_ns)
        from actuator_agent.control.controller import ControlOutput

        return ControlOutput(2.0 if armed else 0.0, 0.0, 2.0, 25.0, ())


def test_missed_deadlines_are_counted_and_the_loop_realigns():
    loop, _daq, clk, _ = _loop()
    loop.controller = SlowController(clk, 25_000_000)  # 25 ms step at a 10 ms period
    t0 = clk.now_ns()
    loop.run(lambda: False, max_ticks=10)
    # each tick overruns its own slot and the next two: 2 missed per tick, no catch-up burst
    assert loop.stats.missed_deadlines == 20
    assert clk.now_ns() - t0 == pytest.approx(10 * 25_000_000 + 9 * 5_000_000, abs=1)


def test_no_missed_deadline_when_the_step_fits():
    loop, _, clk, _ = _loop()
    loop.controller = SlowController(clk, 9_000_000)
    loop.run(lambda: False, max_ticks=20)
    assert loop.stats.missed_deadlines == 0


class LateClock(SimClock):
    """Wakes up ``late_ns`` after every deadline, like a loaded OS scheduler."""

    def __init__(self, late_ns):
        super().__init__()
        self.late_ns = late_ns

    def sleep_until_ns(self, deadline_ns):
        if deadline_ns > self._t:
            self._t = deadline_ns + self.late_ns


def test_jitter_is_the_lateness_of_each_tick_start():
    clk = LateClock(137_000)
    daq = SimDaq(DaqConfig(), clock=clk)
    daq.open()
    loop = ControlLoop(daq, _controller(), clk, LoopConfig(rate_hz=100.0))
    loop.run(lambda: False, max_ticks=100)
    j = loop.stats.jitter_us()
    # the first tick starts on time; the others are 137 us late
    assert j["n"] == 100 and j["p99"] == pytest.approx(137.0) and j["max"] == pytest.approx(137.0)
    assert loop.stats.missed_deadlines == 0


def test_telemetry_failure_does_not_break_control():
    def bad_telemetry(rec):
        raise RuntimeError("network down")

    ref, ref_daq, _, _ = _loop()
    bad, bad_daq, _, _events = _loop(telemetry=bad_telemetry)
    bad.on_event = lambda *e: (_ for _ in ()).throw(OSError("event sink down"))
    for lp in (ref, bad):
        lp.request("arm")
        lp.setpoint_n = 5.0
        lp.run(lambda: False, max_ticks=500)
    assert bad.mode is Mode.ACTIVE and bad.stats.ticks == 500
    assert bad.stats.telemetry_failures >= 500
    assert bad_daq.writes == ref_daq.writes  # exactly the same commands


@pytest.mark.parametrize(
    ("fault", "code"),
    [
        ("read_error", "daq_read_error"),
        ("out_of_range", "sensor_out_of_range"),
        ("stuck", "sensor_stuck"),
    ],
)
def test_daq_fault_goes_safe_in_the_same_tick_with_an_event(fault, code):
    loop, daq, _, events = _loop()
    loop.request("arm")
    loop.setpoint_n = 6.0
    loop.run(lambda: False, max_ticks=300)
    assert daq.writes[-2] > 0.5  # really driving before the fault (the last is run()'s 0 V exit)
    daq.inject(fault)
    n_before = len(daq.writes)
    loop.run(lambda: False, max_ticks=100)
    assert loop.mode is Mode.SAFE
    after = daq.writes[n_before:]
    # the stuck detector needs stuck_samples identical reads; until then the value is the
    # last real one (not wrong); from the detection on, 0 V
    k = next(i for i, v in enumerate(after) if v == 0.0)
    assert all(v == 0.0 for v in after[k:])
    if fault != "stuck":
        assert k == 0  # the very tick that saw the bad reading wrote 0 V
    kinds = [e[0] for e in events]
    assert "fault" in kinds
    lc = [e for e in events if e[0] == "lifecycle" and e[3].get("to") == "safe"]
    assert lc and lc[-1][3]["code"] == code and lc[-1][3]["retryable"] is True
    # cleared: still safe and at 0 V until armed again
    daq.inject(None)
    loop.run(lambda: False, max_ticks=50)
    assert loop.mode is Mode.SAFE and set(daq.writes[-50:]) == {0.0}
    assert loop.request("arm").accepted


def test_plant_over_temperature_is_fatal():
    loop, daq, _, events = _loop()
    loop.request("arm")
    loop.setpoint_n = 6.0
    loop.run(lambda: False, max_ticks=10)
    daq.plant.state[:] = daq.plant.state  # keep the plant, but make it report damage
    daq.plant.params = daq.plant.params.replace(damage_temperature_c=0.0)
    loop.run(lambda: False, max_ticks=5)
    assert loop.mode is Mode.FAULT and set(daq.writes[-5:]) == {0.0}
    assert any(e[0] == "lifecycle" and e[3].get("code") == "sim_over_temperature" for e in events)
    assert not loop.request("arm").accepted


class FaultyController(SlowController):
    def __init__(self, clk, fault):
        super().__init__(clk, 0)
        self.fault = fault

    def update(self, sp, y, armed):
        from actuator_agent.control.controller import ControlOutput

        return ControlOutput(4.0 if armed else 0.0, 0.0, 0.0, 25.0, (self.fault,) if armed else ())


@pytest.mark.parametrize("fault", ["over_temperature", "bad_sensor", "internal_error"])
def test_controller_fault_goes_safe_without_writing_its_voltage(fault):
    loop, daq, clk, events = _loop()
    loop.controller = FaultyController(clk, fault)
    loop.request("arm")
    loop.setpoint_n = 6.0
    loop.run(lambda: False, max_ticks=20)
    assert loop.mode is Mode.SAFE and set(daq.writes) == {0.0}
    assert any(e[0] == "lifecycle" and e[3].get("code") == fault for e in events)


def test_hook_failure_while_energised_goes_safe():
    def hook(t_ns):
        raise KeyError("bug")

    loop, daq, _, _ = _loop(before_tick=hook)
    loop.request("arm")
    loop.setpoint_n = 6.0
    loop.run(lambda: False, max_ticks=5)
    assert loop.mode is Mode.SAFE and loop.stats.hook_failures == 5
    assert set(daq.writes) == {0.0}


class Ramp:
    """Test open-loop source: 0.5 V per tick up to 10 V requested (clamped), 30 ticks."""

    def __init__(self):
        self.k = 0
        self.rec = []

    def voltage_at(self, t_ns):
        self.k += 1
        return None if self.k > 30 else 0.5 * self.k

    def record(self, t_ns, v, reading):
        self.rec.append(v)


def test_identifying_plays_the_source_clamped_then_returns_inactive():
    loop, daq, _, _events = _loop()
    assert loop.request("identify").accepted
    src = Ramp()
    loop.open_loop = src
    loop.run(lambda: False, max_ticks=40)
    assert loop.mode is Mode.INACTIVE
    assert max(src.rec) == loop.config.identify_max_v
    assert daq.writes[:3] == [0.5, 1.0, 1.5]
    assert set(daq.writes[-9:]) == {0.0}


def test_stop_always_leaves_zero_volts():
    loop, daq, _, _ = _loop()
    loop.request("arm")
    loop.setpoint_n = 8.0
    loop.run(lambda: False, max_ticks=200)
    assert daq.writes[-1] == 0.0 and daq.last_voltage_v == 0.0


def test_late_ticks_reach_the_thermal_estimate():
    """The loop tells the controller how long each output was really held: ticks 40 ms apart
    (three of four deadlines missed) with a 10 ms controller period keep the wire below its
    damage threshold while the setpoint asks for more than the wire can give."""
    loop, daq, clk, _ = _loop(controller=_controller(0.01, kind="pi"))
    loop.request("arm")
    loop.setpoint_n = 14.0  # beyond reach: the output sits at the thermal ceiling
    damage = daq.plant.params.damage_temperature_c
    hottest = 0.0
    for _ in range(1500):  # 60 s
        loop.tick()
        clk.advance_ns(40_000_000)
        hottest = max(hottest, daq.plant.temperature_c)
    assert hottest < damage, hottest
    assert loop.controller.stage.temperature_c > 140.0  # it did run at the ceiling
    assert "sim_over_temperature" not in (loop.last.faults if loop.last else ())


def test_thermal_estimate_follows_what_the_loop_wrote_while_safe():
    """Ticks that skip the controller (safe on bad readings) write 0 V: the estimate cools
    with the wire instead of heating on at the last closed-loop output."""
    import math

    from actuator_agent.daq.base import DaqReading

    loop, daq, clk, _ = _loop(controller=_controller(0.01, kind="pi"))
    loop.request("arm")
    loop.setpoint_n = 9.0
    for _ in range(1000):
        loop.tick()
        clk.advance_ns(10_000_000)
    stage = loop.controller.stage
    hot = stage.temperature_c
    assert hot > 80.0 and stage.voltage_v > 2.0
    daq.read = lambda: DaqReading(clk.now_ns(), math.nan, math.nan, False, ("daq_stale",))
    for _ in range(1000):  # 10 s of bad readings, 0 V written
        loop.tick()
        clk.advance_ns(10_000_000)
    assert daq.writes[-1] == 0.0
    assert stage.temperature_c < hot - 40.0, (hot, stage.temperature_c)
    assert abs(stage.temperature_c - daq.plant.temperature_c) < 15.0
