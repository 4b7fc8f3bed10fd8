"""The simulated SMA set behaves like the thesis' bench (bands) and obeys its physics."""

from __future__ import annotations

import itertools
import math

import numpy as np
import pytest

from sim import plant_kernel as pk
from sim.characterize import characterize
from sim.plant import OVER_TEMPERATURE, SmaPlant, run_openloop
from sim.plant_params import PlantParams


@pytest.fixture(scope="module")
def figures() -> dict:
    return characterize(PlantParams()).to_dict()


def test_heat_t90_band(figures: dict) -> None:
    assert 1.5 <= figures["heat_t90_s"] <= 3.5


def test_cool_t10_band(figures: dict) -> None:
    assert 6.0 <= figures["cool_t10_s"] <= 13.0


def test_lag_band(figures: dict) -> None:
    assert 1.3 <= figures["lag_s"] <= 3.5


def test_deadband_band(figures: dict) -> None:
    assert 0.5 <= figures["deadband_v"] <= 3.5


def test_loop_area_thinner_at_lower_frequency(figures: dict) -> None:
    la = figures["loop_area_ratio"]
    order = [la["1/15"], la["1/20"], la["1/25"], la["1/50"]]
    assert all(a > b for a, b in itertools.pairwise(order)), la
    assert la["1/50"] == min(la.values())
    assert la["1/50"] > 0.05  # still a loop, not a line


def test_tension_range_and_hot_wire(figures: dict) -> None:
    assert figures["tension_min_n"] == pytest.approx(PlantParams().pretension_n, abs=0.05)
    assert 6.0 < figures["tension_max_n"] < 2 * 5.4 + 0.5  # below the 172 MPa per-wire limit
    assert figures["max_temperature_c"] > 200.0  # 7 V held: about 260 C (prototype: 260 C)


def _ramp_loop(u_peak_v: float, ramp_s: float, rest_s: float = 60.0) -> dict:
    """Slow 0 -> u_peak -> 0 ramp (quasi-static), from rest."""
    period = 0.05
    n = round(ramp_s / period)
    u = np.concatenate(
        [
            np.linspace(0.0, u_peak_v, n),
            np.linspace(u_peak_v, 0.0, n),
            np.zeros(round(rest_s / period)),
        ]
    )
    r = run_openloop(u, period)
    r["n_ramp"] = int(np.argmax(r["temperature_c"]))  # heating / cooling split at the hottest
    return r


def test_minor_loop_inside_major_loop() -> None:
    ramp_s = 400.0  # thermal time constant ~3.4 s: quasi-static
    major = _ramp_loop(5.0, ramp_s)
    n = major["n_ramp"]
    t_up, f_up = major["temperature_c"][:n], major["true_tension_n"][:n]
    t_dn, f_dn = major["temperature_c"][n : 2 * n], major["true_tension_n"][n : 2 * n]
    rest, peak = f_up[0], f_up.max()
    assert peak - rest > 5.0
    # partial cycle: turn back where the major heating branch is a third of the way up (the
    # wire keeps heating for a moment after the turn, so it peaks near half way)
    k_half = int(np.argmax(f_up >= rest + 0.3 * (peak - rest)))
    u_half = major["voltage_v"][k_half]
    minor = _ramp_loop(u_half, ramp_s * u_half / 5.0)
    m = minor["n_ramp"]
    tm_up, fm_up = minor["temperature_c"][:m], minor["true_tension_n"][:m]
    tm_dn, fm_dn = minor["temperature_c"][m : 2 * m], minor["true_tension_n"][m : 2 * m]
    # the minor loop turns back well below the major loop's top
    assert fm_up.max() < rest + 0.8 * (peak - rest)
    assert fm_up.max() > rest + 0.25 * (peak - rest)
    # its cooling branch lies inside the major loop: between major heating and cooling branches
    t_grid = np.linspace(tm_dn.min() + 1.0, tm_dn.max() - 1.0, 50)
    f_minor_dn = np.interp(t_grid, tm_dn[::-1], fm_dn[::-1])
    f_major_up = np.interp(t_grid, t_up, f_up)
    f_major_dn = np.interp(t_grid, t_dn[::-1], f_dn[::-1])
    tol = 0.05
    assert np.all(f_minor_dn <= f_major_dn + tol)
    assert np.all(f_minor_dn >= f_major_up - tol)
    # and it is a loop, not a retrace: its cooling branch stays above its own heating branch
    f_minor_up = np.interp(t_grid, tm_up, fm_up)
    assert np.max(f_minor_dn - f_minor_up) > 0.2 * (peak - rest)
    # the minor loop closes: back at rest tension after cooling
    assert minor["true_tension_n"][-1] == pytest.approx(rest, abs=0.05)


def test_over_temperature_fault_holding_7v() -> None:
    plant = SmaPlant()
    plant.advance(3.0, 30.0)
    assert plant.faults == set()
    plant.advance(7.0, 30.0)
    assert plant.temperature_c > plant.params.damage_temperature_c
    assert OVER_TEMPERATURE in plant.faults
    assert plant.overtemperature_s > 10.0
    assert plant.max_temperature_c == pytest.approx(plant.temperature_c, abs=1.0)
    plant.advance(0.0, 30.0)
    assert plant.faults == set()
    # the physics is not clamped: a higher damage threshold only changes the report
    hot = SmaPlant(PlantParams(damage_temperature_c=900.0))
    hot.advance(7.0, 30.0)
    assert hot.faults == set()
    assert hot.temperature_c == pytest.approx(plant.max_temperature_c, abs=1.0)


def test_thermal_expansion_lowers_tension() -> None:
    # below the transformation (3 V: ~65 C) only thermal expansion acts
    p = SmaPlant()
    rest = p.tension_n
    p.advance(3.0, 30.0)
    assert p.martensite_fraction == 1.0
    assert p.tension_n < rest - 0.05
    q = SmaPlant(PlantParams(thermal_expansion_martensite_per_k=0.0))
    q.advance(3.0, 30.0)
    assert q.tension_n == pytest.approx(rest, abs=1e-9)


def test_heating_raises_tension_and_resistance() -> None:
    p = SmaPlant()
    rest = p.tension_n
    p.advance(6.0, 10.0)
    assert p.martensite_fraction < 0.05
    assert p.tension_n > rest + 5.0
    _r_m, r_a = p.params.wire_resistance_ohm
    assert p.state[pk.S_POWER_W] == pytest.approx((6.0 / 11.0) ** 2 * r_a, rel=0.05)


def test_energy_balance_adiabatic_with_latent_heat() -> None:
    """No losses: m c dT = sum(P dt) + m L dxi, exactly, across the transformation."""
    params = PlantParams(environment="vacuum", emissivity=0.0)
    p = pk.pack_params(params)
    s = pk.init_state(p)
    e_in = 0.0
    for _ in range(6000):
        pk.step_set(s, p, 4.0, 0.0, 1e-3)
        e_in += s[pk.S_POWER_W] * 1e-3
    assert s[pk.S_XI] < 0.5  # transformed
    mc = p[pk.P_MC_J_K]
    lhs = mc * (s[pk.S_TEMP_C] - params.ambient_c)
    rhs = e_in + mc * p[pk.P_LAMBDA_K] * (s[pk.S_XI] - 1.0)
    assert lhs == pytest.approx(rhs, rel=1e-9)


def test_steady_state_heat_balance() -> None:
    p = SmaPlant()
    p.advance(5.0, 60.0)
    pp = p.p
    t, t0 = p.temperature_c, p.params.ambient_c
    loss = pp[pk.P_HA_W_K] * (t - t0) + pp[pk.P_RAD_W_K4] * ((t + 273.15) ** 4 - (t0 + 273.15) ** 4)
    assert loss == pytest.approx(p.state[pk.S_POWER_W], rel=1e-4)


def test_environments_order() -> None:
    temps = {}
    for env in ("still-air", "forced-air", "vacuum"):
        p = SmaPlant(PlantParams(environment=env))
        p.advance(3.0, 20.0)
        temps[env] = p.temperature_c
    assert temps["forced-air"] < temps["still-air"] < temps["vacuum"]


def test_attachment_displacement_slackens() -> None:
    p = SmaPlant()
    rest = p.tension_n
    p.advance(0.0, 0.01, attach_disp_m=1e-4)
    assert p.tension_n < rest
    p.advance(0.0, 0.01, attach_disp_m=-1e-4)
    assert p.tension_n > rest
    p.advance(0.0, 0.01, attach_disp_m=1e-2)
    assert p.tension_n == 0.0


def test_advance_is_independent_of_controller_rate() -> None:
    a, b, c = SmaPlant(), SmaPlant(), SmaPlant()
    for _ in range(500):
        a.advance(5.0, 0.01)
    b.advance(5.0, 5.0)
    for _ in range(400):
        c.advance(5.0, 0.0125)  # not a multiple of the 1 ms step
    assert a.t_s == pytest.approx(5.0) and c.t_s == pytest.approx(5.0)
    np.testing.assert_array_equal(a.state, b.state)
    np.testing.assert_array_equal(a.state, c.state)


def test_advance_rejects_bad_duration_and_zeroes_nan_voltage() -> None:
    p = SmaPlant()
    with pytest.raises(ValueError, match="duration_s"):
        p.advance(1.0, -1.0)
    with pytest.raises(ValueError, match="duration_s"):
        p.advance(1.0, math.nan)
    q = SmaPlant()
    p.advance(math.nan, 1.0)
    q.advance(0.0, 1.0)
    np.testing.assert_array_equal(p.state, q.state)


def test_gauge_noise_quantisation_and_calibration() -> None:
    p = SmaPlant(seed=5)
    p.advance(6.0, 10.0)
    params = p.params
    v = np.array([p.gauge_v() for _ in range(5000)])
    lsb = 2 * params.adc_range_v / 2**params.adc_bits
    assert np.allclose(v / lsb, np.round(v / lsb), atol=1e-6)
    assert np.std(v) == pytest.approx(params.gauge_noise_v, rel=0.1)
    measured = (v.mean() - params.calib_offset_v) * params.calib_n_per_v
    assert measured == pytest.approx(p.tension_n, abs=3 * params.calib_n_per_v * lsb)
    # reset restarts the noise stream and the physics
    p.reset()
    first = p.gauge_v()
    p.reset()
    assert p.gauge_v() == first


def test_run_openloop_shapes_and_measurement() -> None:
    u = np.concatenate([np.zeros(100), np.full(900, 7.0)])
    r = run_openloop(u, 0.01, seed=2)
    assert set(r) == {"t_s", "voltage_v", "tension_n", "true_tension_n", "temperature_c"}
    assert all(len(v) == len(u) for v in r.values())
    err = r["tension_n"] - r["true_tension_n"]
    assert np.std(err) == pytest.approx(PlantParams().gauge_noise_v * 2.0, rel=0.15)
    assert abs(np.mean(err)) < 0.01
    with pytest.raises(ValueError, match="NaN"):
        run_openloop(np.array([1.0, math.nan]), 0.01)
    with pytest.raises(ValueError, match="period_s"):
        run_openloop(u, 0.0)
