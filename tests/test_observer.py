"""Wire-temperature observer (thesis eq. 2.1): exact discretisation, steady state, ceiling."""

from __future__ import annotations

import math

import numpy as np
import pytest

from actuator_agent.model.wire_thermal import ObserverParams, WireTemperatureObserver


def _euler(p: ObserverParams, u_v: float, duration_s: float, dt_s: float = 1e-5) -> float:
    """Reference: explicit Euler on C dT/dt = R I^2 - G (T - T_amb) with a tiny step."""
    t = p.ambient_c
    i = p.converter_a_per_v * u_v
    for _ in range(round(duration_s / dt_s)):
        t += (
            dt_s
            * (p.resistance_ohm * i * i - p.conductance_w_per_k * (t - p.ambient_c))
            / (p.capacitance_j_per_k)
        )
    return t


def test_default_physics_matches_design_numbers():
    p = ObserverParams()
    # DESIGN.md: thermal time constant about 3 s; holding 7 V heats to about 260 C
    assert 2.5 < p.time_constant_s < 4.5
    assert 200 < p.steady_temperature_c(7.0) < 300
    assert p.steady_temperature_c(1.0) < p.ambient_c + 10  # 1 V does nothing


def test_exact_update_matches_fine_euler_and_is_step_independent():
    p = ObserverParams()
    ref = _euler(p, 5.0, 2.0)
    for dt in (0.001, 0.01, 0.1, 0.5):
        obs = WireTemperatureObserver(p, limit_c=500.0)
        for _ in range(round(2.0 / dt)):
            obs.update(5.0, dt)
        assert obs.temperature_c == pytest.approx(ref, rel=1e-3)


def test_cools_back_to_ambient():
    p = ObserverParams()
    obs = WireTemperatureObserver(p, limit_c=500.0)
    obs.reset(150.0)
    for _ in range(6000):
        obs.update(0.0, 0.01)
    assert obs.temperature_c == pytest.approx(p.ambient_c, abs=0.01)


def test_ceiling_keeps_prediction_at_the_limit():
    p = ObserverParams()
    limit = 120.0
    obs = WireTemperatureObserver(p, limit_c=limit, horizon_s=0.5)
    # the ceiling at ambient is above 7 V-equivalent heating (it only acts near the limit)
    temps = []
    for _ in range(2000):
        v = min(7.0, obs.max_voltage_v())
        temps.append(obs.update(v, 0.01))
    assert max(temps) <= limit + 1e-6
    assert temps[-1] == pytest.approx(limit, abs=0.5)  # it does use the headroom
    # too hot already: the ceiling is zero (cut the current)
    obs.reset(limit + 30.0)
    assert obs.max_voltage_v() == 0.0


def test_from_thermal_duck_typed_time_constant():
    base = ObserverParams()
    p = ObserverParams.from_thermal({"tau_s": 2.0, "ambient_c": 25.0})
    assert p.time_constant_s == pytest.approx(2.0)
    assert p.ambient_c == 25.0
    assert p.capacitance_j_per_k == pytest.approx(base.capacitance_j_per_k)


@pytest.mark.parametrize("kw", [{"wire_length_m": 0.0}, {"ambient_c": math.nan}])
def test_bad_params_rejected(kw):
    with pytest.raises(ValueError, match=next(iter(kw))):
        ObserverParams(**kw)


def test_unknown_key_rejected():
    with pytest.raises(ValueError, match="bogus"):
        ObserverParams.from_dict({"bogus": 1.0})


def test_nan_voltage_and_bad_dt_do_not_poison_estimate():
    obs = WireTemperatureObserver(ObserverParams(), limit_c=200.0)
    obs.update(math.nan, 0.01)
    obs.update(3.0, math.nan)
    obs.update(3.0, -1.0)
    assert np.isfinite(obs.temperature_c)


def test_output_stage_keeps_the_simulated_wire_below_damage():
    """Holding 7 V burns the simulated wire (>200 C); the observer-derated stage does not."""
    from actuator_agent.control.output_stage import OutputLimits, OutputStage
    from sim.plant import SmaPlant

    def hold_7v(limits: OutputLimits) -> float:
        plant = SmaPlant()
        stage = OutputStage(limits)
        for _ in range(4000):  # 40 s at 100 Hz
            plant.advance(stage.apply(7.0, True, 0.01), 0.01)
        return plant.max_temperature_c

    damage = SmaPlant().params.damage_temperature_c
    assert hold_7v(OutputLimits(max_temperature_c=None)) > damage
    assert hold_7v(OutputLimits()) < damage - 20.0
