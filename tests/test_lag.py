"""Thermal lag (s+1)/(tau s+1) and its lead inverse, Tustin-discretised: kernels, inversion, accuracy."""

from __future__ import annotations

import math

import numpy as np
import pytest

from actuator_agent.hysteresis import lag as lg
from actuator_agent.hysteresis.lag import LagPair, lag_batch, lag_coefficients


def test_dc_gain_is_one_and_poles_are_stable():
    for tau, period in [(4.28, 0.01), (4.28, 1.0), (0.3, 0.001), (50.0, 0.1)]:
        b0, b1, a1 = lag_coefficients(tau, period)
        assert (b0 + b1) / (1.0 + a1) == pytest.approx(1.0, abs=1e-12)
        assert abs(-a1) < 1.0  # lag pole
        assert abs(-b1 / b0) < 1.0  # lead pole (the lag's zero)


@pytest.mark.parametrize("bad", [(0.0, 0.01), (-1.0, 0.01), (1.0, 0.0), (float("nan"), 0.01)])
def test_bad_parameters_raise(bad):
    with pytest.raises(ValueError):
        lag_coefficients(*bad)


def test_kernels_match_reference():
    rng = np.random.default_rng(0)
    u = rng.uniform(0, 7, 5000)
    b0, b1, a1 = lag_coefficients(4.28, 0.01)
    x1, x2 = np.empty_like(u), np.empty_like(u)
    s1, s2 = np.array([0.3, 0.2]), np.array([0.3, 0.2])
    lg.lag_run(u, b0, b1, a1, s1, x1)
    lg.lag_run_ref(u, b0, b1, a1, s2, x2)
    np.testing.assert_allclose(x1, x2, atol=1e-12)
    np.testing.assert_allclose(s1, s2, atol=1e-12)
    v1, v2 = np.empty_like(u), np.empty_like(u)
    lg.lead_run(x1, b0, b1, a1, s1, v1)
    lg.lead_run_ref(x1, b0, b1, a1, s2, v2)
    np.testing.assert_allclose(v1, v2, atol=1e-12)


def test_lead_is_exact_inverse_of_lag_batch_and_streaming():
    rng = np.random.default_rng(1)
    u = rng.uniform(0, 7, 3000)
    x = LagPair(4.28, 0.01).run_lag(u)
    np.testing.assert_allclose(LagPair(4.28, 0.01).run_lead(x), u, atol=1e-9)
    p = LagPair(4.28, 0.01)
    np.testing.assert_allclose([p.lead(v) for v in x], u, atol=1e-9)
    p = LagPair(4.28, 0.01)
    np.testing.assert_allclose([p.lag(v) for v in u], x, atol=1e-12)
    # mixed: lead proposes, observe records what was applied; state stays the lag's
    p = LagPair(4.28, 0.01)
    applied = []
    for xd in x:
        ua = min(max(p.peek_lead(xd), 1.0), 6.0)
        p.observe(ua)
        applied.append(ua)
    assert p.x_prev == pytest.approx(lag_batch(np.array(applied), 4.28, 0.01)[-1], abs=1e-12)


def test_step_response_matches_continuous_system():
    """Step response of (s+1)/(tau s+1): 1 - (1 - 1/tau) exp(-t/tau)."""
    tau, period = 4.28, 0.01
    t = np.arange(1, 2001) * period
    x = lag_batch(np.ones(t.size), tau, period)
    exact = 1.0 - (1.0 - 1.0 / tau) * np.exp(-t / tau)
    assert np.max(np.abs(x[50:] - exact[50:])) < 2e-3


def test_frequency_response_matches_continuous_system():
    tau, period, f = 4.28, 0.01, 1.0 / 15.0
    t = np.arange(0, 300.0, period)
    u = np.sin(2 * math.pi * f * t)
    x = lag_batch(u, tau, period)
    w = 2 * math.pi * f
    h = (1j * w + 1) / (1j * tau * w + 1)
    exact = abs(h) * np.sin(w * t + np.angle(h))
    tail = t > 100.0  # the transient (tau = 4.28 s) has died out
    assert np.max(np.abs(x[tail] - exact[tail])) < 1e-3


def test_warmup_runs():
    lg.warmup()


def test_dtau_derivative_matches_finite_differences():
    u = np.random.default_rng(2).uniform(0, 7, 2000)
    tau, period, h = 4.28, 0.01, 1e-6
    b = lag_coefficients(tau, period)
    db = lg.lag_coefficients_dtau(tau, period)
    x, g = np.empty_like(u), np.empty_like(u)
    lg.lag_run_dtau(u, *b, *db, x, g)
    np.testing.assert_allclose(x, lag_batch(u, tau, period), atol=1e-12)
    fd = (lag_batch(u, tau + h, period) - lag_batch(u, tau - h, period)) / (2 * h)
    np.testing.assert_allclose(g, fd, atol=1e-7)
