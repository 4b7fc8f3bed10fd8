"""The output stage is the safety invariant: property tests on the stage itself.

Whatever the request (NaN, inf, huge, negative), arming pattern or tick length, the voltage
is finite, in [0, u_max], in [u_min, u_max] while armed (unless the thermal observer cuts
it to 0 V), 0 V when not armed, and moves at most slew * dt between armed ticks.
"""

from __future__ import annotations

import math

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from actuator_agent.control.controller import KINDS as CONTROLLER_KINDS
from actuator_agent.control.output_stage import (
    FAULT_BAD_COMMAND,
    FAULT_OVER_TEMPERATURE,
    FAULT_THERMAL_DERATE,
    HARD_MAX_V,
    THERMAL_RESET_C,
    THERMAL_TRIP_BAND_C,
    OutputLimits,
    OutputStage,
)
from actuator_agent.model.wire_thermal import ObserverParams

wild_floats = st.one_of(
    st.floats(allow_nan=True, allow_infinity=True),
    st.sampled_from([math.nan, math.inf, -math.inf, 1e308, -1e308, 0.0, 1.0, 7.0, 7.0001, -1.0]),
    st.floats(min_value=-20.0, max_value=20.0),
)
dts = st.one_of(
    st.sampled_from([0.001, 0.01, 0.1]),
    st.floats(min_value=0.0, max_value=1.0),
    st.sampled_from([math.nan, -0.01, math.inf, 0.0]),
)
limits_st = st.builds(
    OutputLimits,
    u_min_v=st.floats(min_value=0.0, max_value=3.0),
    u_max_v=st.floats(min_value=3.0, max_value=7.0),
    slew_v_per_s=st.floats(min_value=1.0, max_value=1e4),
    max_temperature_c=st.one_of(st.none(), st.floats(min_value=40.0, max_value=300.0)),
    thermal_horizon_s=st.floats(min_value=0.01, max_value=5.0),
    thermal_trip_s=st.one_of(st.none(), st.floats(min_value=0.01, max_value=30.0)),
)


def _check_tick(stage, lim, prev_v, prev_armed, u, armed, dt, v):
    assert isinstance(v, float) and math.isfinite(v)
    assert 0.0 <= v <= lim.u_max_v <= HARD_MAX_V
    if not armed:
        assert v == 0.0
        return
    if v == 0.0 and stage.faults and stage.faults[0] in (FAULT_BAD_COMMAND, FAULT_OVER_TEMPERATURE):
        return  # a bad request or a thermal cut: 0 V while armed
    if lim.u_min_v > 0.0:
        assert v > 0.0  # no other path gives 0 V while armed
    assert lim.u_min_v - 1e-12 <= v
    good_dt = dt == dt and 0.0 <= dt < math.inf
    step = lim.slew_v_per_s * (dt if good_dt else 0.0)
    base = max(prev_v, lim.u_min_v)
    # moving up is always slew limited; moving down may be faster only under the thermal cap
    assert v <= base + step + 1e-9
    if v < base - step - 1e-9:
        assert stage.faults and stage.faults[0] == "thermal_derate"


@settings(max_examples=200, deadline=None)
@given(
    lim=limits_st,
    ticks=st.lists(st.tuples(wild_floats, st.booleans(), dts), min_size=1, max_size=30),
)
def test_any_request_sequence_stays_within_limits(lim, ticks):
    stage = OutputStage(lim)
    prev_v, prev_armed = 0.0, False
    for u, armed, dt in ticks:
        v = stage.apply(u, armed, dt)
        _check_tick(stage, lim, prev_v, prev_armed, u, armed, dt, v)
        prev_v, prev_armed = v, armed


@settings(max_examples=100, deadline=None)
@given(u=wild_floats, dt=dts, armed=st.sampled_from([False, 0, None, "yes", 1.0]))
def test_anything_but_true_is_not_armed(u, dt, armed):
    stage = OutputStage(OutputLimits())
    assert stage.apply(u, armed, dt) == 0.0


def test_numpy_bool_true_arms():
    np = pytest.importorskip("numpy")
    stage = OutputStage(OutputLimits())
    assert stage.apply(3.0, np.bool_(True), 0.01) == pytest.approx(3.0)


def test_nan_request_while_armed_gives_zero_and_fault():
    stage = OutputStage(OutputLimits())
    stage.apply(4.0, True, 0.01)
    assert stage.apply(math.nan, True, 0.01) == 0.0
    assert stage.faults == (FAULT_BAD_COMMAND,)


def test_slew_limit_ramps_and_disarm_is_immediate():
    lim = OutputLimits(slew_v_per_s=100.0, max_temperature_c=None)
    stage = OutputStage(lim)
    vs = [stage.apply(7.0, True, 0.01) for _ in range(10)]
    assert vs[0] == pytest.approx(2.0)  # arming starts from u_min = 1 V
    assert vs[4] == pytest.approx(6.0)
    assert vs[-1] == 7.0
    assert stage.apply(7.0, False, 0.01) == 0.0


def test_over_temperature_estimate_cuts_the_current():
    """Holding 7 V would heat the wire to about 250 C; the observer caps it at the limit."""
    p = ObserverParams()
    assert p.steady_temperature_c(7.0) > 200.0
    lim = OutputLimits(max_temperature_c=120.0, thermal_trip_s=None)  # derate only
    stage = OutputStage(lim, p)
    vs, temps = [], []
    for _ in range(3000):
        vs.append(stage.apply(7.0, True, 0.01))
        temps.append(stage.temperature_c)
    assert max(temps) <= 120.0 + 1e-6
    assert vs[0] == 7.0 and vs[-1] < 6.0  # full power first, derated later
    # the derated voltage holds the estimate at the limit (steady state)
    assert p.steady_temperature_c(vs[-1]) == pytest.approx(120.0, abs=1.0)
    # a wire that is already too hot (e.g. estimate seeded hot) gets 0 V
    stage.observer.reset(200.0)
    assert stage.apply(7.0, True, 0.01) == 0.0
    assert stage.faults == (FAULT_OVER_TEMPERATURE,)


def test_estimate_held_at_the_limit_trips_to_zero_volts():
    """Derating first; after ``thermal_trip_s`` at the limit the stage cuts to 0 V with
    ``over_temperature`` (the loop's safe state), and a cooled wire may be energised again."""
    lim = OutputLimits(max_temperature_c=120.0, thermal_trip_s=2.0)
    stage = OutputStage(lim)
    dt = 0.01
    vs, temps, faults = [], [], []
    for _ in range(6000):
        vs.append(stage.apply(7.0, True, dt))
        temps.append(stage.temperature_c)
        faults.append(stage.faults)
    assert max(temps) <= 120.0 + 1e-6
    first_derate = faults.index((FAULT_THERMAL_DERATE,))
    first_trip = faults.index((FAULT_OVER_TEMPERATURE,))
    at_limit = next(k for k, t in enumerate(temps) if t >= 120.0 - THERMAL_TRIP_BAND_C)
    assert first_derate < first_trip
    # tripped once the estimate had sat in the band for the trip time (one tick of slack)
    assert (first_trip - at_limit) * dt == pytest.approx(2.0, abs=2 * dt)
    # latched at 0 V until the estimate has cooled THERMAL_RESET_C below the limit
    cooled = next(k for k in range(first_trip, len(temps)) if temps[k] < 120.0 - THERMAL_RESET_C)
    assert cooled > first_trip + 5
    assert all(v == 0.0 for v in vs[first_trip : cooled + 1])
    assert all(f == (FAULT_OVER_TEMPERATURE,) for f in faults[first_trip : cooled + 1])
    assert vs[cooled + 1] > 0.0  # then current may flow again (the loop has gone safe anyway)
    stage.reset()
    assert stage.apply(7.0, True, dt) == 7.0


def test_thermal_trip_disabled_without_observer():
    stage = OutputStage(OutputLimits(max_temperature_c=None, thermal_trip_s=1.0))
    assert all(stage.apply(7.0, True, 0.01) == 7.0 for _ in range(1000))


@pytest.mark.parametrize(
    "kw",
    [
        {"u_max_v": 8.0},
        {"thermal_trip_s": 0.0},
        {"thermal_trip_s": math.nan},
        {"u_min_v": 5.0, "u_max_v": 4.0},
        {"u_min_v": -0.5},
        {"slew_v_per_s": 0.0},
        {"u_max_v": math.nan},
        {"max_temperature_c": math.inf},
    ],
)
def test_bad_limits_rejected(kw):
    with pytest.raises(ValueError):
        OutputLimits(**kw)


# --------------------------------------------------------------------------------------------
# the same invariant seen through the whole controller (every kind, real models, wild input)


def _models():
    from actuator_agent.hysteresis.maxwell import MaxwellModel
    from actuator_agent.hysteresis.thermal import ThermalParams
    from actuator_agent.model.set_model import SetModel

    k = [0.5, 1.0, 2.0]
    f = [0.5, 1.5, 50.0]
    volt = SetModel(MaxwellModel.classical(k, f), "voltage", lag_tau_s=4.28, y_offset_n=1.0)
    temp = SetModel(
        MaxwellModel.classical([0.05, 0.1, 0.2], [0.5, 1.5, 50.0]),
        "temperature",
        lag_tau_s=None,
        thermal=ThermalParams(tau_s=3.0, gain_c_per_v2=5.0, ambient_c=20.0),
        y_offset_n=1.0,
    )
    return {"voltage": volt, "temperature": temp}


_MODELS = None


def _model(name):
    global _MODELS
    if _MODELS is None:
        _MODELS = _models()
    return _MODELS[name]


@settings(max_examples=40, deadline=None)
@given(
    kind=st.sampled_from(CONTROLLER_KINDS),  # every controller kind the agent accepts
    model=st.sampled_from(["voltage", "temperature"]),
    gains=st.tuples(*(st.floats(min_value=0.0, max_value=1e3) for _ in range(4))),
    ticks=st.lists(st.tuples(wild_floats, wild_floats, st.booleans()), min_size=1, max_size=40),
)
def test_controller_output_is_always_within_limits(kind, model, gains, ticks):
    from actuator_agent.control.controller import Controller, ControllerConfig

    lim = OutputLimits()
    cfg = ControllerConfig(
        kind=kind,
        kp_v_per_n=gains[0],
        ki_v_per_ns=gains[1],
        kd_v_s_per_n=gains[2],
        kt_v_per_n3=gains[3],
        limits=lim,
    )
    ctl = Controller(cfg, _model(model), 0.01)
    for sp, y, armed in ticks:
        out = ctl.update(sp, y, armed)
        v = out.voltage_v
        assert isinstance(v, float) and math.isfinite(v)
        assert 0.0 <= v <= lim.u_max_v
        if not armed:
            assert v == 0.0
        elif not (math.isfinite(y) and -10.0 <= y <= 100.0):
            assert v == 0.0 and "bad_sensor" in out.faults
        elif v != 0.0:
            assert lim.u_min_v <= v


@pytest.mark.parametrize("tick_s", [0.04, 0.25])
def test_late_ticks_count_in_the_thermal_estimate_and_keep_the_wire_below_damage(tick_s):
    """A starved loop (every tick ``tick_s`` late instead of 10 ms) holds each output longer
    than the period apply() assumes. held_for(actual) counts the difference, so the estimate
    follows the real wire and 7 V requested for a minute never takes the simulated wire past
    its damage threshold; counting only the nominal 10 ms per tick took it to ~247 C."""
    from sim.plant import SmaPlant
    from sim.plant_params import PlantParams

    params = PlantParams()
    results = {}
    for counted in (False, True):
        stage = OutputStage(OutputLimits())
        plant = SmaPlant(params, seed=0)
        t_max = 0.0
        for _ in range(int(60.0 / tick_s)):
            v = stage.apply(7.0, True, 0.01)
            plant.advance(v, tick_s)
            if counted:
                stage.held_for(tick_s)
            t_max = max(t_max, plant.temperature_c)
        results[counted] = t_max
    assert results[True] < params.damage_temperature_c, results
    assert results[False] > params.damage_temperature_c, results  # the bug this guards


def test_held_for_counts_only_what_apply_did_not():
    """held_for(dt) right after apply(dt) changes nothing; a longer hold advances the
    estimate exactly like one longer apply would (the observer is exact for held inputs)."""
    a, b = OutputStage(OutputLimits()), OutputStage(OutputLimits())
    for _ in range(200):
        a.apply(4.0, True, 0.01)
        b.apply(4.0, True, 0.01)
        b.held_for(0.01)
    assert b.temperature_c == pytest.approx(a.temperature_c, rel=1e-12)
    a.apply(4.0, True, 0.01)
    a.observer.update(a.voltage_v, 0.05)  # one 60 ms hold of the same output
    b.apply(4.0, True, 0.01)
    b.held_for(0.06)
    assert b.temperature_c == pytest.approx(a.temperature_c, rel=1e-12)
    for bad in (math.nan, -1.0, math.inf, 0.0):
        t = b.temperature_c
        b.held_for(bad)
        assert b.temperature_c == t


def test_held_for_uses_the_voltage_the_loop_wrote():
    hot = OutputStage(OutputLimits())
    for _ in range(500):
        hot.apply(5.0, True, 0.01)
        hot.held_for(0.01, hot.voltage_v)
    t_hot = hot.temperature_c
    hot.held_for(10.0, 0.0)  # the loop wrote 0 V for 10 s without calling apply
    assert hot.temperature_c < t_hot - 20.0
    cold = OutputStage(OutputLimits())
    cold.held_for(5.0, 7.0)  # identification drove 7 V open loop: the estimate heats
    assert cold.temperature_c > 100.0
    worst = OutputStage(OutputLimits())
    worst.held_for(5.0, math.nan)  # unknown: counted at u_max
    assert worst.temperature_c == pytest.approx(cold.temperature_c)
