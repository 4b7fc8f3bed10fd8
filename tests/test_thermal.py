"""Wire temperature from the lumped heat equation (eq. 2.1, power ~ u^2) and its exact inverse."""

from __future__ import annotations

import math

import numpy as np
import pytest

from actuator_agent.hysteresis import thermal as th
from actuator_agent.hysteresis.thermal import ThermalFilter, ThermalParams

P = ThermalParams(tau_s=3.0, gain_c_per_v2=5.0, ambient_c=22.0)


def test_params_validation_and_dict():
    assert ThermalParams.from_dict(P.to_dict()) == P
    for bad in ({"tau_s": 0.0}, {"gain_c_per_v2": -1.0}, {"ambient_c": float("nan")}):
        with pytest.raises(ValueError):
            ThermalParams(**{**P.to_dict(), **bad})
    with pytest.raises(ValueError, match="gain_c_per_v2"):
        ThermalParams.from_dict({"tau_s": 1.0, "ambient_c": 20.0})


def test_kernels_match_reference():
    rng = np.random.default_rng(0)
    u = rng.uniform(0, 7, 4000)
    p = th.decay(P.tau_s, 0.01)
    t1, t2 = np.empty_like(u), np.empty_like(u)
    s1, s2 = np.array([40.0]), np.array([40.0])
    th.thermal_run(u, p, P.gain_c_per_v2, P.ambient_c, s1, t1)
    th.thermal_run_ref(u, p, P.gain_c_per_v2, P.ambient_c, s2, t2)
    np.testing.assert_allclose(t1, t2, atol=1e-12)
    td = 22.0 + np.cumsum(rng.normal(0, 0.5, 4000))
    v1, v2 = np.empty_like(td), np.empty_like(td)
    th.thermal_inverse_run(td, p, P.gain_c_per_v2, P.ambient_c, 7.0, s1, v1)
    th.thermal_inverse_run_ref(td, p, P.gain_c_per_v2, P.ambient_c, 7.0, s2, v2)
    np.testing.assert_allclose(v1, v2, atol=1e-12)
    np.testing.assert_allclose(s1, s2, atol=1e-12)


def test_exact_for_held_input_and_independent_of_period():
    """Constant u: T(t) = T_amb + g u^2 (1 - exp(-t/tau)) at every sample, for any period."""
    u = 4.0
    for period in (0.001, 0.01, 0.5):
        f = ThermalFilter(P, period)
        n = round(6.0 / period)
        temp = f.run(np.full(n, u))
        t = np.arange(1, n + 1) * period
        exact = P.ambient_c + P.gain_c_per_v2 * u * u * (1 - np.exp(-t / P.tau_s))
        np.testing.assert_allclose(temp, exact, atol=1e-9)
    # piecewise-constant input: coarse and fine sampling agree at common instants
    coarse = np.repeat([0.0, 6.0, 2.0, 5.0], 10)
    fine = np.repeat(coarse, 10)
    a = ThermalFilter(P, 0.1).run(coarse)
    b = ThermalFilter(P, 0.01).run(fine)[9::10]
    np.testing.assert_allclose(a, b, atol=1e-9)


def test_streaming_equals_batch():
    rng = np.random.default_rng(1)
    u = rng.uniform(0, 7, 500)
    f = ThermalFilter(P, 0.01)
    s = [f.step(v) for v in u]
    np.testing.assert_allclose(s, ThermalFilter(P, 0.01).run(u), atol=1e-12)


def test_inverse_reproduces_reachable_temperature_and_clamps():
    period = 0.01
    t = np.arange(0, 60, period)
    # stays above ambient and falls slower than convection can cool: reachable
    td = 32.0 + 50.0 * (1 - np.cos(2 * math.pi * t / 30.0)) / 2
    f = ThermalFilter(P, period)
    u = f.run_inverse(td)
    assert np.all((u >= 0.0) & (u <= 7.0))
    # the wire starts at ambient: the first samples heat at u_max, then it tracks exactly
    reached = ThermalFilter(P, period).run(u)
    assert u[0] == 7.0 and reached[0] < td[0]
    np.testing.assert_allclose(reached[20:], td[20:], atol=1e-9)
    # continuous-limit formula u = sqrt((T_d - T_amb + tau dT_d/dt) / g)
    dtd = np.gradient(td, period)
    u_cont = np.sqrt(np.maximum(0.0, (td - P.ambient_c + P.tau_s * dtd) / P.gain_c_per_v2))
    assert np.max(np.abs(u[20:-10] - u_cont[20:-10])) < 0.02
    # too hot -> u_max; falling faster than convection cools -> 0 V
    f = ThermalFilter(P, period)
    assert f.inverse_peek(1e4) == 7.0
    f.run(np.full(1000, 6.0))
    assert f.inverse_peek(P.ambient_c) == 0.0
    assert f.inverse_peek(float("nan")) == 0.0


def test_warmup_runs():
    th.warmup()


def test_sensitivities_match_finite_differences():
    u = np.random.default_rng(3).uniform(0, 7, 2000)
    period, h = 0.01, 1e-6
    p = th.decay(P.tau_s, period)
    temp, g_tau, g_gain = np.empty_like(u), np.empty_like(u), np.empty_like(u)
    th.thermal_run_sens(
        u, p, p * period / P.tau_s**2, P.gain_c_per_v2, P.ambient_c, temp, g_tau, g_gain
    )
    np.testing.assert_allclose(temp, ThermalFilter(P, period).run(u), atol=1e-12)

    def run(tau, gain):
        return ThermalFilter(ThermalParams(tau, gain, P.ambient_c), period).run(u)

    fd_tau = (run(P.tau_s + h, P.gain_c_per_v2) - run(P.tau_s - h, P.gain_c_per_v2)) / (2 * h)
    fd_gain = (run(P.tau_s, P.gain_c_per_v2 + h) - run(P.tau_s, P.gain_c_per_v2 - h)) / (2 * h)
    np.testing.assert_allclose(g_tau, fd_tau, atol=1e-5)
    np.testing.assert_allclose(g_gain, fd_gain, atol=1e-5)
