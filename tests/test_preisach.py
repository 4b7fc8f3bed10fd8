"""Preisach operator: kernels vs references, staircase vs naive relay sum, Preisach properties."""

from __future__ import annotations

import json

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from actuator_agent.hysteresis import preisach_kernels as pk
from actuator_agent.hysteresis.base import HysteresisOperator
from actuator_agent.hysteresis.preisach import (
    PreisachInverse,
    PreisachModel,
    dat_amplitude_thesis,
    dat_cell_masses,
)

HYP = settings(max_examples=60, deadline=None)


def small_model(levels: int = 8) -> PreisachModel:
    # u in [0, levels] so that grid inputs are exact in binary floating point
    return PreisachModel(0.0, float(levels), levels, a=2.0, h=2.0, sigma1=0.3, sigma2=0.5, eta=1.3)


def thesis_like(levels: int = 40) -> PreisachModel:
    return PreisachModel(0.0, 7.0, levels, a=1.0, h=1.5, sigma1=0.6, sigma2=0.9, eta=1.2)


inputs = st.lists(st.floats(-1.0, 9.0, allow_nan=False), min_size=1, max_size=80)


def test_implements_protocol_and_cells():
    m = thesis_like(100)
    assert isinstance(m, HysteresisOperator)
    assert m.cells == 5050
    assert np.count_nonzero(np.triu(m.mu, 1)) == 0
    assert np.all(m.mu[np.tril_indices(100)] > 0)


def test_dat_weight_matches_formula():
    # eq. 2.23 at one off-diagonal cell centre, times the cell area
    L, lo, hi = 10, 0.0, 5.0
    a, h, s1, s2, eta, uc = 3.0, 1.2, 0.7, 0.4, 1.5, 2.5
    mu = dat_cell_masses(lo, hi, L, a, h, s1, s2, eta, uc)
    d = (hi - lo) / L
    al, be = lo + 6.5 * d, lo + 2.5 * d
    dens = a / (1 + (((al + be - 2 * uc) * s1) ** 2 + ((al - be - h) * s2) ** 2) ** eta)
    assert mu[6, 2] == pytest.approx(dens * d * d, rel=1e-14)
    assert dat_amplitude_thesis(0.5, 0.25) == pytest.approx(1 / (4 * np.pi * 0.125))


@HYP
@given(st.floats(0, 8), st.floats(0, 8))
def test_everett_kernel_matches_reference(x1, x2):
    m = small_model()
    a, b = max(x1, x2), min(x1, x2)
    e = pk.everett(a, b, m.S, m.RC, m.CC, m.mu, m.levels)
    assert e == pytest.approx(pk.everett_ref(a, b, m.mu), abs=1e-12)


@HYP
@given(inputs)
def test_staircase_kernel_matches_python_reference(u):
    m = small_model()
    u = np.array(u)
    y = m.run(u)
    y_ref, stack, _ = pk.staircase_run_ref(u, m.u_min, m.inv_d, m.mu)
    np.testing.assert_allclose(y, y_ref, rtol=0, atol=1e-12)
    assert m.stack_depth == len(stack)


@HYP
@given(st.lists(st.integers(0, 24), min_size=1, max_size=60), st.sampled_from([1, 3]))
def test_staircase_equals_naive_relay_sum_on_grid(idx, refine):
    """At inputs on the (refined) grid the continuous model equals eq. 2.21 exactly."""
    m = small_model()  # cell units == input units (d = 1)
    u = np.array(idx, dtype=float) / refine  # same float arithmetic as the relay thresholds
    u = np.minimum(u, 8.0)
    np.testing.assert_allclose(m.run(u), m.run_naive(u, refine=refine), rtol=0, atol=1e-12)


def test_staircase_equals_naive_long_random_grid_walk():
    m = PreisachModel(0.0, 20.0, 20, a=1.0, h=4.0, sigma1=0.2, sigma2=0.25, eta=1.2)
    rng = np.random.default_rng(3)
    u = np.clip(np.cumsum(rng.integers(-3, 4, 3000)), 0, 80) / 4.0
    np.testing.assert_allclose(m.run(u), m.run_naive(u, refine=4), rtol=0, atol=1e-12)


@HYP
@given(inputs)
def test_relay_kernel_matches_reference(u):
    m = small_model(5)
    alpha, beta, mass = pk.relay_grid(m.mu, 2)
    x = m.to_cells(np.array(u))
    out = np.empty(len(x))
    s1 = np.zeros_like(mass)
    pk.relay_run(x, alpha, beta, mass, s1, out)
    s2 = np.zeros_like(mass)
    ref = pk.relay_run_ref(x, alpha, beta, mass, s2)
    np.testing.assert_allclose(out, ref, rtol=0, atol=1e-12)
    np.testing.assert_array_equal(s1, s2)


@HYP
@given(inputs)
def test_step_equals_run(u):
    m = thesis_like()
    y_run = m.run(np.array(u))
    m.reset()
    y_step = [m.step(v) for v in u]
    np.testing.assert_allclose(y_step, y_run, rtol=0, atol=1e-12)


@HYP
@given(
    inputs,
    st.floats(0, 1),
    st.lists(st.floats(0, 1), min_size=0, max_size=30),
    st.floats(0, 1),
    st.lists(st.floats(0, 7), min_size=1, max_size=20),
)
def test_wiping_out_rising(history, frac_v, excursion, frac_v2, future):
    """H, up to v, any excursion inside [H[-1], v], then up to v2 >= v == H then up to v2."""
    m = thesis_like()
    a = float(np.clip(history[-1], 0.0, 7.0))
    v = a + frac_v * (7.0 - a)
    v2 = v + frac_v2 * (7.0 - v)
    e = [a + f * (v - a) for f in excursion]
    future = np.array(future)
    y1 = m.run(np.array([*history, v, *e, v2, *future]))
    m.reset()
    y2 = m.run(np.array([*history, v2, *future]))
    np.testing.assert_allclose(y1[-len(future) - 1 :], y2[-len(future) - 1 :], atol=1e-12)


@HYP
@given(
    inputs,
    st.floats(0, 1),
    st.lists(st.floats(0, 1), min_size=0, max_size=30),
    st.floats(0, 1),
    st.lists(st.floats(0, 7), min_size=1, max_size=20),
)
def test_wiping_out_falling(history, frac_v, excursion, frac_v2, future):
    """H, down to v, any excursion inside [v, H[-1]], then down to v2 <= v == H then down to v2."""
    m = thesis_like()
    a = float(np.clip(history[-1], 0.0, 7.0))
    v = a - frac_v * a
    v2 = v - frac_v2 * v
    e = [v + f * (a - v) for f in excursion]
    future = np.array(future)
    y1 = m.run(np.array([*history, v, *e, v2, *future]))
    m.reset()
    y2 = m.run(np.array([*history, v2, *future]))
    np.testing.assert_allclose(y1[-len(future) - 1 :], y2[-len(future) - 1 :], atol=1e-12)


@HYP
@given(inputs, inputs, st.floats(0.5, 3.0), st.floats(0.2, 3.0), st.integers(1, 4))
def test_minor_loops_are_congruent(h1, h2, u1, width, cycles):
    """Loops between the same extrema u1 < u2 after different histories differ by a constant."""
    m = thesis_like()
    u2 = min(u1 + width, 6.5)
    top = 7.0  # both histories end with a max above u2, then fall to u1
    ramp = np.concatenate([np.linspace(u1, u2, 25), np.linspace(u2, u1, 25)[1:]])
    osc = np.concatenate([ramp] * cycles)
    y1 = m.run(np.array([*h1, top, 0.5 * (top + u2), *osc]))[-len(osc) :]
    m.reset()
    y2 = m.run(np.array([*h2, top, u1 + 0.1 * width, *osc]))[-len(osc) :]
    np.testing.assert_allclose(y1 - y1[0], y2 - y2[0], atol=1e-11)


@HYP
@given(inputs, st.integers(2, 6))
def test_rate_independence(u, r):
    """Resampling the same input path (inserted points, repeated samples) changes nothing."""
    m = thesis_like()
    u = np.clip(np.array(u), 0.0, 7.0)
    y = m.run(u)
    fine = [u[0]]
    for k in range(1, len(u)):
        fine.extend(np.linspace(u[k - 1], u[k], r + 1)[1:])
    fine = np.repeat(np.array(fine), 2)  # held samples too (a slower clock)
    m.reset()
    y_fine = m.run(fine)
    np.testing.assert_allclose(y_fine[1::2][r::r], y[1:], atol=1e-12)
    assert y_fine[1] == pytest.approx(y[0], abs=1e-12)


def test_major_loop_shape_and_saturation():
    m = thesis_like(100)
    up = np.linspace(0, 7, 200)
    y_up = m.run(up)
    y_dn = m.run(up[::-1])
    assert np.all(np.diff(y_up) >= -1e-15) and np.all(np.diff(y_dn) <= 1e-15)
    assert y_up[-1] == pytest.approx(m.mu.sum(), rel=1e-12)  # positive saturation
    assert y_dn[-1] == pytest.approx(0.0, abs=1e-12)  # all relays off again
    # hysteresis: at mid input the rising branch is below the falling one
    assert y_up[100] < y_dn[::-1][100]
    assert m.stack_depth <= 2


def test_out_of_range_and_nan_inputs_are_clamped_or_held():
    m = thesis_like()
    assert m.run(np.array([-5.0]))[0] == pytest.approx(0.0)
    top = m.run(np.array([99.0]))[0]
    assert top == pytest.approx(m.mu.sum())
    y = m.run(np.array([3.0, np.nan, 3.0]))
    assert np.all(np.isfinite(y)) and y[1] == y[0] == y[2]


def test_params_roundtrip_and_json():
    m = thesis_like()
    m.run(np.array([5.0, 2.0, 4.0]))
    d = json.loads(json.dumps(m.to_dict()))
    m2 = PreisachModel.from_dict(d)
    assert m2.params == m.params and m2.levels == m.levels
    u = np.linspace(0, 7, 50)
    m.reset()
    np.testing.assert_array_equal(m.run(u), m2.run(u))
    p = m.get_params() * 1.1
    m.set_params(p)
    np.testing.assert_allclose(m.get_params(), p)
    lo, hi = m.param_bounds()
    assert lo.shape == hi.shape == p.shape and np.all(lo <= hi)
    with pytest.raises(ValueError, match="kind"):
        PreisachModel.from_dict({**d, "kind": "maxwell"})
    with pytest.raises(ValueError, match="missing key 'eta'"):
        PreisachModel.from_dict({k: v for k, v in d.items() if k != "eta"})
    with pytest.raises(ValueError, match="u_min < u_max"):
        PreisachModel(3.0, 3.0)


def test_copy_keeps_memory():
    m = thesis_like()
    m.run(np.array([6.0, 1.0, 5.0, 2.0]))
    c = m.copy()
    u = np.array([4.0, 3.0, 5.5, 0.5])
    np.testing.assert_array_equal(c.run(u), m.run(u))


# --- inverse -------------------------------------------------------------------------------


@HYP
@given(st.lists(st.floats(0.0, 7.0), min_size=1, max_size=60))
def test_inverse_reproduces_admissible_trajectories(u):
    """forward(inverse(y)) == y to 1e-9 for y made by the model itself (admissible)."""
    m = thesis_like(100)
    y_d = m.copy().run(np.array(u))
    inv = PreisachInverse(m)
    fwd = m.copy()
    for y in y_d:
        r = inv.step(float(y))
        assert r.ok, r
        assert fwd.step(r.x) == pytest.approx(y, abs=1e-9)


def test_inverse_out_of_range_and_singular():
    m = thesis_like()
    inv = PreisachInverse(m)
    top = m.mu.sum()
    r = inv.step(top + 1.0)
    assert r.ok and "saturated" in r.reason and "above" in r.reason and r.x == pytest.approx(7.0)
    r = inv.step(-1.0)
    assert r.ok and "saturated" in r.reason and "below" in r.reason and r.x == pytest.approx(0.0)
    assert not inv.step(float("nan")).ok
    flat = PreisachModel(0.0, 7.0, 20, a=0.0)
    r = PreisachInverse(flat).step(0.5)
    assert not r.ok and "singular" in r.reason


def test_inverse_sync_replaces_the_tentative_step():
    m = thesis_like()
    inv = PreisachInverse(m)
    fwd = m.copy()
    r = inv.step(0.5 * m.mu.sum())
    assert r.ok
    applied = min(r.x, 3.0)  # e.g. the output stage clamped it
    inv.sync(applied)
    fwd.step(applied)
    # from now on the inverse's memory is the forward model's memory
    for y in (0.2, 0.1, 0.4):
        r = inv.step(y * m.mu.sum())
        assert fwd.step(r.x) == pytest.approx(y * m.mu.sum(), abs=1e-9)
