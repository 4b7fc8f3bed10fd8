"""Prandtl-Ishlinskii: play operator (eq. 2.8), kernels vs reference, analytic inverse."""

from __future__ import annotations

import itertools

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from actuator_agent.hysteresis import prandtl_ishlinskii as pim
from actuator_agent.hysteresis.base import HysteresisOperator
from actuator_agent.hysteresis.prandtl_ishlinskii import (
    PrandtlIshlinskiiInverse,
    PrandtlIshlinskiiModel,
    inverse_parameters,
)


def invertible_model(
    rng: np.random.Generator, n: int, x_rest: float = 0.0
) -> PrandtlIshlinskiiModel:
    """Random thresholds and weights with positive partial sums (some weights negative)."""
    r = np.concatenate([[0.0], np.sort(rng.uniform(0.01, 3.0, n - 1))])
    r = np.unique(r)
    w = rng.uniform(-0.3, 1.0, r.size)
    w[0] = rng.uniform(0.2, 1.0)
    p = np.cumsum(w)
    for i in range(1, w.size):  # keep every partial sum >= 0.05
        if p[i] < 0.05:
            w[i] += 0.05 - p[i]
            p = np.cumsum(w)
    return PrandtlIshlinskiiModel(r, w, x_rest=x_rest)


def test_implements_protocol():
    assert isinstance(PrandtlIshlinskiiModel([0.0], [1.0]), HysteresisOperator)


def test_single_play_follows_eq_2_8():
    m = PrandtlIshlinskiiModel([0.0, 1.0], [0.0, 1.0])
    x = np.array([0.5, 2.0, 1.5, 0.5, -1.0, 0.0])
    # f_r(v, w) = max(v - r, min(v + r, w)), w(0) from the virgin state 0
    np.testing.assert_allclose(m.run(x), [0.0, 1.0, 1.0, 1.0, 0.0, 0.0], atol=1e-12)


@pytest.mark.parametrize("seed", [0, 1])
def test_kernels_match_reference(seed):
    rng = np.random.default_rng(seed)
    m = invertible_model(rng, 16, x_rest=1.5)
    x = np.cumsum(rng.normal(0, 0.4, 2000))
    z1, z2 = m.z.copy(), m.z.copy()
    y1, y2 = np.empty_like(x), np.empty_like(x)
    pim.pi_run(x, z1, m.r, m.w, m.x_rest, y1)
    pim.pi_run_ref(x, z2, m.r, m.w, m.x_rest, y2)
    np.testing.assert_allclose(y1, y2, atol=1e-12)
    rp, wp = inverse_parameters(m.r, m.w)
    for y in rng.normal(0, 2, 300):
        a = pim.pi_inverse_step(z1, m.r, m.w, rp, wp, m.x_rest, float(y))
        b = pim.pi_inverse_step_ref(z2, m.r, m.w, rp, wp, m.x_rest, float(y))
        assert abs(a - b) <= 1e-12 * max(1.0, abs(a))
        np.testing.assert_allclose(z1, z2, atol=1e-12)


@settings(max_examples=60, deadline=None)
@given(seed=st.integers(0, 2**32 - 1), n=st.integers(1, 16), length=st.integers(1, 300))
def test_forward_of_inverse_reproduces_random_targets(seed, n, length):
    rng = np.random.default_rng(seed)
    m = invertible_model(rng, n, x_rest=float(rng.uniform(-5, 30)))
    y_d = np.cumsum(rng.normal(0, 0.5, length))
    inv = PrandtlIshlinskiiInverse(m)
    xs = []
    for y in y_d:
        r = inv.step(float(y))
        assert r.ok
        xs.append(r.x)
    m.reset()
    np.testing.assert_allclose(m.run(np.array(xs)), y_d, rtol=0, atol=1e-9)


def test_inverse_of_forward_recovers_input_and_batch_matches_stream():
    rng = np.random.default_rng(3)
    m = invertible_model(rng, 16)
    x = np.cumsum(rng.normal(0, 0.3, 1000))
    y = m.run(x)
    x_back = PrandtlIshlinskiiInverse(m).run(y)
    np.testing.assert_allclose(x_back, x, atol=1e-9)
    inv = PrandtlIshlinskiiInverse(m)
    np.testing.assert_allclose([inv.step(float(v)).x for v in y], x_back, atol=1e-12)


def test_inverse_parameters_formula():
    r, w = np.array([0.0, 1.0, 2.0]), np.array([1.0, 0.5, 0.5])
    rp, wp = inverse_parameters(r, w)
    np.testing.assert_allclose(rp, [0.0, 1.0, 1.0 * 2 + 0.5 * 1])
    np.testing.assert_allclose(wp, [1.0, 1 / 1.5 - 1.0, 1 / 2.0 - 1 / 1.5])


def test_non_invertible_weights_are_reported():
    m = PrandtlIshlinskiiModel([0.0, 1.0], [1.0, -1.5])  # P_1 = -0.5
    inv = PrandtlIshlinskiiInverse(m)
    r = inv.step(1.0)
    assert not r.ok and "singular" in r.reason
    assert not PrandtlIshlinskiiInverse(m).step(float("nan")).ok


def test_sync_aligns_with_applied_input():
    rng = np.random.default_rng(4)
    m = invertible_model(rng, 8)
    inv = PrandtlIshlinskiiInverse(m)
    applied = []
    for y in np.cumsum(rng.normal(0, 0.5, 200)):
        x = inv.step(float(y)).x + rng.normal(0, 0.1)
        inv.sync(x)
        applied.append(x)
    ref = m.copy()
    ref.reset()
    ref.run(np.array(applied))
    np.testing.assert_allclose(inv.model.z, ref.z, atol=1e-12)


def test_play_outputs_regression_matrix():
    rng = np.random.default_rng(5)
    m = invertible_model(rng, 6, x_rest=2.0)
    x = 2.0 + np.cumsum(rng.normal(0, 0.3, 300))
    np.testing.assert_allclose(m.play_outputs(x) @ m.w, m.run(x), atol=1e-12)


def test_rate_independence():
    m = PrandtlIshlinskiiModel.uniform(8, 4.0, weights=np.linspace(1.0, 0.2, 8))
    x = np.array([0.0, 3.0, 1.0, 2.5, -1.0])
    y = m.run(x)
    fine = np.concatenate(
        [np.linspace(a, b, 7, endpoint=False) for a, b in itertools.pairwise(x)] + [x[-1:]]
    )
    m.reset()
    np.testing.assert_allclose(m.run(fine)[::7], y, atol=1e-12)


def test_dict_params_and_validation():
    m = PrandtlIshlinskiiModel.uniform(4, 2.0, x_rest=20.0)
    m2 = PrandtlIshlinskiiModel.from_dict(m.to_dict())
    np.testing.assert_array_equal(m2.r, m.r)
    assert m2.x_rest == 20.0
    lo, _hi = m.param_bounds()
    assert lo[0] > 0 and lo.shape == (4,)
    m.set_params(np.array([1.0, 0.1, 0.2, 0.3]))
    np.testing.assert_array_equal(m.get_params(), [1.0, 0.1, 0.2, 0.3])
    with pytest.raises(ValueError, match="start at 0"):
        PrandtlIshlinskiiModel([0.5, 1.0], [1.0, 1.0])
    with pytest.raises(ValueError, match="weights"):
        PrandtlIshlinskiiModel.from_dict(
            {"kind": "prandtl-ishlinskii", "schema_version": 1, "thresholds": [0.0]}
        )
    with pytest.raises(ValueError, match="finite"):
        PrandtlIshlinskiiModel([0.0, 1.0], [1.0, float("nan")])


def test_warmup_runs():
    pim.warmup()


def test_jacobian_matches_finite_differences():
    rng = np.random.default_rng(6)
    m = invertible_model(rng, 6, x_rest=1.0)
    x = 1.0 + np.cumsum(rng.normal(0, 0.3, 300))
    gx = np.sin(np.arange(300) / 9.0)[:, None]
    y, jac, dyds = m.run_jac(x, gx)
    np.testing.assert_allclose(jac, m.play_outputs(x), atol=1e-12)
    h = 1e-7
    m.reset()
    fd = (m.run(x + h * gx[:, 0]) - y) / h
    np.testing.assert_allclose(dyds[:, 0], fd, atol=1e-5)
