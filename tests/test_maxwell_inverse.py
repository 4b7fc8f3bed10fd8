"""Inverse Maxwell (Fig. 3.6): exact round trip, saturation, singular case, sync, kernels."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from actuator_agent.hysteresis import maxwell_kernels as mk
from actuator_agent.hysteresis.maxwell import MaxwellModel
from actuator_agent.hysteresis.maxwell_inverse import MaxwellInverse


def positive_model(rng: np.random.Generator, n: int) -> MaxwellModel:
    return MaxwellModel(
        rng.uniform(0.05, 2.0, n),
        rng.uniform(0.05, 2.0, n),
        rng.uniform(0.01, 2.0, n),
        -rng.uniform(0.01, 2.0, n),
    )


@settings(max_examples=60, deadline=None)
@given(seed=st.integers(0, 2**32 - 1), n=st.integers(1, 16), length=st.integers(1, 300))
def test_forward_of_inverse_reproduces_random_admissible_targets(seed, n, length):
    """Any target inside [sum f_min, sum f_max] is reachable for positive stiffnesses."""
    rng = np.random.default_rng(seed)
    m = positive_model(rng, n)
    lo, hi = m.f_min.sum(), m.f_max.sum()
    y_d = rng.uniform(lo, hi, length)
    inv = MaxwellInverse(m)
    xs = []
    for y in y_d:
        r = inv.step(float(y))
        assert r.ok and r.reason == "", r
        xs.append(r.x)
    m.reset()
    np.testing.assert_allclose(m.run(np.array(xs)), y_d, rtol=0, atol=1e-9)


@settings(max_examples=40, deadline=None)
@given(seed=st.integers(0, 2**32 - 1))
def test_round_trip_with_negative_stiffness_on_model_generated_targets(seed):
    """Targets produced by the model itself; where the inverse says ok and exact, it is exact."""
    rng = np.random.default_rng(seed)
    n = 10
    k_inc = rng.uniform(0.1, 2.0, n)
    k_dec = rng.uniform(0.1, 2.0, n)
    k_inc[:2] = -0.1  # a few negative elements, net stiffness stays positive
    k_dec[:2] = -0.1
    m = MaxwellModel(k_inc, k_dec, rng.uniform(0.01, 2, n), -rng.uniform(0.01, 2, n))
    x = np.cumsum(rng.normal(0, 0.3, 400))
    y_d = m.run(x)
    inv = MaxwellInverse(m)
    xs = np.empty_like(y_d)
    exact = np.zeros(y_d.size, bool)
    for t, y in enumerate(y_d):
        r = inv.step(float(y))
        xs[t] = r.x
        exact[t] = r.ok and r.reason == ""
    m.reset()
    y_back = m.run(xs)
    np.testing.assert_allclose(y_back[exact], y_d[exact], atol=1e-9)
    assert exact.mean() > 0.5


def test_batch_inverse_matches_streaming_and_reference_solver():
    rng = np.random.default_rng(1)
    m = positive_model(rng, 16)
    y_d = rng.uniform(m.f_min.sum(), m.f_max.sum(), 500)
    x_batch, status = MaxwellInverse(m).run(y_d)
    assert np.all(status == mk.INV_OK)
    inv = MaxwellInverse(m)
    x_stream = np.array([inv.step(float(y)).x for y in y_d])
    np.testing.assert_allclose(x_batch, x_stream, atol=1e-12)
    # solver kernel vs plain-Python reference on many states
    inv = MaxwellInverse(m)
    for y in y_d[:200]:
        mm = inv.model
        o1, o2 = np.zeros(1), np.zeros(1)
        target = float(y + rng.normal(0, 3))
        s1 = mk.maxwell_inverse_solve(
            mm.force, mm.xlast, mm.k_inc, mm.k_dec, mm.f_max, mm.f_min, target, o1
        )
        s2 = mk.maxwell_inverse_solve_ref(
            mm.force, mm.xlast, mm.k_inc, mm.k_dec, mm.f_max, mm.f_min, target, o2
        )
        assert s1 == s2
        assert abs(o1[0] - o2[0]) <= 1e-12 * max(1.0, abs(o1[0]))
        inv.step(float(y))


def test_target_beyond_range_saturates_but_is_usable():
    m = MaxwellModel([1.0, 2.0], [1.0, 2.0], [1.0, 1.0], [-1.0, -1.0])
    inv = MaxwellInverse(m)
    r = inv.step(5.0)
    assert r.ok and r.reason.startswith("saturated")
    assert r.x == pytest.approx(1.0)  # element 0 saturates last, at x = 1
    assert inv.output == pytest.approx(2.0)


def _max_reachable(m: MaxwellModel, direction: float) -> float:
    best = -np.inf
    for dx in np.linspace(0.0, 20.0, 4001):
        mm = m.copy()
        best = max(best, direction * mm.step(float(m.xlast[0] + direction * dx)))
    return best


def test_singular_when_active_stiffness_sum_changes_sign():
    """k = (+2, -1): rising slope 1 until element 0 saturates at x = 0.5, then -1."""
    m = MaxwellModel([2.0, -1.0], [2.0, -1.0], [1.0, 5.0], [-1.0, -5.0])
    inv = MaxwellInverse(m)
    r = inv.step(0.8)
    assert not r.ok and r.reason.startswith("singular")
    assert r.x == pytest.approx(0.5)
    # it really is unreachable: no rising input gives 0.8 (max is 0.5)
    assert _max_reachable(m, +1.0) == pytest.approx(0.5, abs=1e-9)
    # reachable targets below the turning point still invert exactly
    inv.reset()
    r = inv.step(0.3)
    assert r.ok and r.reason == ""
    m.reset()
    assert m.step(r.x) == pytest.approx(0.3, abs=1e-12)


def test_singular_when_active_stiffness_sum_is_zero_from_the_start():
    m = MaxwellModel([1.0, -1.0], [1.0, -1.0], [5.0, 5.0], [-5.0, -5.0])
    r = MaxwellInverse(m).step(0.2)
    assert not r.ok and "singular" in r.reason


def test_non_finite_target_is_rejected_without_state_change():
    m = MaxwellModel.classical([1.0], [1.0])
    inv = MaxwellInverse(m)
    inv.step(0.5)
    for bad in (float("nan"), float("inf"), -float("inf")):
        r = inv.step(bad)
        assert not r.ok and r.x == pytest.approx(0.5)
    assert inv.output == pytest.approx(0.5)


def test_sync_replaces_tentative_step_with_applied_input():
    rng = np.random.default_rng(2)
    m = positive_model(rng, 8)
    inv = MaxwellInverse(m)
    applied = []
    for y in rng.uniform(m.f_min.sum(), m.f_max.sum(), 300):
        r = inv.step(float(y))
        x = r.x + rng.normal(0, 0.2)  # the applied input differs (clamp, feedback)
        inv.sync(x)
        applied.append(x)
    ref = m.copy()
    ref.reset()
    ref.run(np.array(applied))
    np.testing.assert_allclose(inv.model.force, ref.force, atol=1e-12)
    assert inv.x == pytest.approx(applied[-1])
    # sync without a pending step applies a new sample
    inv.sync(applied[-1] + 1.0)
    ref.step(applied[-1] + 1.0)
    np.testing.assert_allclose(inv.model.force, ref.force, atol=1e-12)


def test_inverse_does_not_touch_the_given_model():
    m = MaxwellModel.classical([1.0], [1.0])
    m.step(0.3)
    inv = MaxwellInverse(m)
    inv.step(-0.7)
    assert m.output == pytest.approx(0.3) and inv.x == pytest.approx(-0.7)
