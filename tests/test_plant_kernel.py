"""The numba plant kernel agrees with the independent plain-Python reference."""

from __future__ import annotations

import math

import numpy as np
import pytest

from sim import plant_kernel as pk
from sim.plant import steps_for_samples
from sim.plant_params import PlantParams
from sim.signals import decaying_sine


def _rich_input(period_s: float = 0.01) -> np.ndarray:
    """Decaying sine (minor loops), a 7 V overheat, a partial cycle, NaN / negative / >max."""
    t = np.arange(4000) * period_s
    u = decaying_sine(1 / 15, t, decay_s=20.0)
    u[1500:2000] = 7.0
    u[2000:2300] = 0.0
    u[2300:2600] = 4.0
    u[2600:2700] = -3.0
    u[2700:2710] = np.nan
    u[2710:2800] = 12.0
    return u


def _compare(params: PlantParams, disp_m: float = 0.0) -> None:
    p = pk.pack_params(params)
    u = _rich_input()
    steps = steps_for_samples(len(u), 0.01, params.dt_s)
    s_nb, s_ref = pk.init_state(p), pk.init_state(p)
    ten_nb, tmp_nb = np.zeros(len(u)), np.zeros(len(u))
    pk.run_open_loop_kernel(s_nb, p, u, steps, disp_m, ten_nb, tmp_nb)
    ten_ref, tmp_ref = pk.run_open_loop_ref(s_ref, p, u, steps, disp_m)
    assert np.max(np.abs(ten_nb - ten_ref)) <= 1e-12 * max(1.0, np.max(np.abs(ten_ref)))
    assert np.max(np.abs(tmp_nb - tmp_ref)) <= 1e-12 * max(1.0, np.max(np.abs(tmp_ref)))
    scale = np.maximum(1.0, np.abs(s_ref))
    assert np.all(np.abs(s_nb - s_ref) <= 1e-12 * scale)
    # the run really exercised the physics: transformation both ways
    assert np.ptp(ten_ref) > 3.0
    assert np.max(tmp_ref) > params.austenite_finish_c


@pytest.mark.parametrize("environment", ["still-air", "forced-air", "vacuum"])
def test_numba_matches_reference(environment: str) -> None:
    _compare(PlantParams(environment=environment))


def test_numba_matches_reference_with_spread_and_slack() -> None:
    _compare(PlantParams().with_spread(7))
    # attachment moved toward the set by 0.5 mm: part of the run has a slack wire
    _compare(PlantParams(), disp_m=0.5e-3)


def test_single_steps_match_with_varying_displacement() -> None:
    p = pk.pack_params(PlantParams())
    a, b = pk.init_state(p), pk.init_state(p)
    rng = np.random.default_rng(3)
    for k in range(20000):
        u = 6.0 if (k // 3000) % 2 == 0 else 0.5
        d = 2e-4 * math.sin(k * 1e-3) + 1e-5 * rng.standard_normal()
        pk.step_set(a, p, u, d, 1e-3)
        pk.step_set_ref(b, p, u, d, 1e-3)
        if k % 997 == 0:
            assert np.all(np.abs(a - b) <= 1e-12 * np.maximum(1.0, np.abs(b)))
    assert np.all(np.abs(a - b) <= 1e-12 * np.maximum(1.0, np.abs(b)))


def test_state_and_param_layout() -> None:
    s_idx = [v for k, v in vars(pk).items() if k.startswith("S_") and isinstance(v, int)]
    p_idx = [v for k, v in vars(pk).items() if k.startswith("P_") and isinstance(v, int)]
    assert sorted(s_idx) == list(range(pk.N_STATE))
    assert sorted(p_idx) == list(range(pk.N_PARAMS))
    p = pk.pack_params(PlantParams())
    assert p.shape == (pk.N_PARAMS,) and p.dtype == np.float64 and np.all(np.isfinite(p))
    s = pk.init_state(p)
    assert s.shape == (pk.N_STATE,)
    assert s[pk.S_XI] == 1.0
    assert s[pk.S_TENSION_N] == pytest.approx(PlantParams().pretension_n, rel=1e-12)


def test_gauge_volts_quantised_and_clipped() -> None:
    params = PlantParams()
    p = pk.pack_params(params)
    lsb = p[pk.P_ADC_LSB_V]
    v = pk.gauge_volts(5.0, 0.0, p)
    assert abs(v / lsb - round(v / lsb)) < 1e-9
    assert v == pytest.approx(params.calib_offset_v + 5.0 / params.calib_n_per_v, abs=lsb)
    assert pk.gauge_volts(1e6, 0.0, p) <= params.adc_range_v + lsb


def test_set_stiffness_is_the_series_spring() -> None:
    params = PlantParams()
    p = pk.pack_params(params)
    s = pk.init_state(p)
    k = pk.set_stiffness_n_per_m(s, p)
    # numerically: tension change for a small attachment displacement at fixed phase
    d = 1e-7
    s2 = s.copy()
    pk.step_set(s2, p, 0.0, d, 1e-9)
    assert (s[pk.S_TENSION_N] - s2[pk.S_TENSION_N]) / d == pytest.approx(k, rel=1e-3)
    assert 5e3 < k < 2e4
