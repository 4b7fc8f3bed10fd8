"""Modified Maxwell slip model: kernels vs reference, thesis eq. 2.25-2.26, classical special case."""

from __future__ import annotations

import numpy as np
import pytest

from actuator_agent.hysteresis import maxwell_kernels as mk
from actuator_agent.hysteresis.base import HysteresisOperator
from actuator_agent.hysteresis.maxwell import MaxwellModel


def random_model(rng: np.random.Generator, n: int = 16, negative: bool = True) -> MaxwellModel:
    k_inc = rng.uniform(0.05, 2.0, n)
    k_dec = rng.uniform(0.05, 2.0, n)
    if negative:
        k_inc[rng.random(n) < 0.2] *= -0.5
        k_dec[rng.random(n) < 0.2] *= -0.5
    return MaxwellModel(k_inc, k_dec, rng.uniform(0.0, 2.0, n), -rng.uniform(0.0, 2.0, n))


def random_walk(rng: np.random.Generator, n: int = 3000, step: float = 0.3) -> np.ndarray:
    return np.cumsum(rng.normal(0.0, step, n))


def goldfarb_classical(x: np.ndarray, k: np.ndarray, f: np.ndarray) -> np.ndarray:
    """Goldfarb-Celanovic eq. 2.12 with block positions x_b (independent formulation)."""
    xb = np.zeros_like(k)
    xprev = 0.0
    out = np.empty_like(x)
    for t, xt in enumerate(x):
        sgn = np.sign(xt - xprev)
        for i in range(k.size):
            if abs(k[i] * (xt - xb[i])) >= f[i]:
                xb[i] = xt - f[i] / k[i] * sgn
        out[t] = float(np.sum(k * (xt - xb)))
        xprev = xt
    return out


def test_implements_protocol():
    assert isinstance(MaxwellModel.classical([1.0], [1.0]), HysteresisOperator)


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_kernel_matches_reference(seed):
    rng = np.random.default_rng(seed)
    m = random_model(rng)
    x = random_walk(rng)
    f1, x1 = m.force.copy(), m.xlast.copy()
    f2, x2 = m.force.copy(), m.xlast.copy()
    y1 = np.empty_like(x)
    y2 = np.empty_like(x)
    mk.maxwell_run(x, f1, x1, m.k_inc, m.k_dec, m.f_max, m.f_min, y1)
    mk.maxwell_run_ref(x, f2, x2, m.k_inc, m.k_dec, m.f_max, m.f_min, y2)
    np.testing.assert_allclose(y1, y2, rtol=0, atol=1e-12)
    np.testing.assert_allclose(f1, f2, rtol=0, atol=1e-12)
    assert x1[0] == x2[0]


def test_step_equals_run_and_state_is_shared():
    rng = np.random.default_rng(3)
    m = random_model(rng)
    x = random_walk(rng, 500)
    y_run = m.run(x[:250])
    y_step = np.array([m.step(v) for v in x[250:]])
    m.reset()
    y_all = m.run(x)
    np.testing.assert_allclose(np.concatenate([y_run, y_step]), y_all, atol=1e-12)


def test_element_forces_stay_within_bounds_with_negative_stiffness():
    rng = np.random.default_rng(4)
    m = random_model(rng)
    assert np.any(m.k_inc < 0) or np.any(m.k_dec < 0)
    for v in random_walk(rng, 2000, 1.0):
        m.step(v)
        assert np.all(m.force <= m.f_max) and np.all(m.force >= m.f_min)


def test_classical_special_case_matches_goldfarb_eq_2_12():
    rng = np.random.default_rng(5)
    k = rng.uniform(0.2, 2.0, 8)
    f = rng.uniform(0.1, 1.5, 8)
    x = random_walk(rng, 2000, 0.2)
    m = MaxwellModel.classical(k, f)
    np.testing.assert_allclose(m.run(x), goldfarb_classical(x, k, f), atol=1e-9)


def test_classical_loop_is_point_symmetric():
    """Symmetric bounds and one stiffness: the steady loop satisfies y_fall(x) = -y_rise(-x)."""
    m = MaxwellModel.classical([1.0, 0.5, 0.25], [0.2, 0.4, 0.6])
    a = 3.0
    up = np.linspace(-a, a, 61)
    dn = up[::-1]
    m.run(np.concatenate([np.linspace(0, a, 31), dn, up, dn]))  # settle onto the major loop
    y_up = m.run(up)
    y_dn = m.run(dn)
    np.testing.assert_allclose(y_dn, -y_up, atol=1e-12)


def test_modified_element_has_different_rising_and_falling_slopes():
    """Fig. 2.12 (b): one element, k_inc = 2, k_dec = 0.5, bounds +1 / -0.5."""
    m = MaxwellModel([2.0], [0.5], [1.0], [-0.5])
    y = m.run(np.array([0.1, 0.2, 0.3]))
    np.testing.assert_allclose(y, [0.2, 0.4, 0.6], atol=1e-12)
    y = m.run(np.array([1.0, 2.0]))  # saturates at f_max
    np.testing.assert_allclose(y, [1.0, 1.0])
    y = m.run(np.array([1.8, 1.6]))  # falling: slope k_dec
    np.testing.assert_allclose(y, [0.9, 0.8], atol=1e-12)
    y = m.run(np.array([-5.0]))  # saturates at the asymmetric f_min
    np.testing.assert_allclose(y, [-0.5])


def test_negative_stiffness_element_moves_against_the_input():
    m = MaxwellModel([-1.0], [-1.0], [2.0], [-1.0])
    np.testing.assert_allclose(m.run(np.array([0.5, 0.8, 3.0])), [-0.5, -0.8, -1.0], atol=1e-12)
    np.testing.assert_allclose(m.run(np.array([2.5, 0.0])), [-0.5, 2.0], atol=1e-12)


def test_two_group_layout_rising_and_falling_elements():
    m = MaxwellModel.two_group([1.0, 0.5], [1.0, 2.0], [0.0, 0.0], [0.8], [0.0], [-3.0])
    assert m.n == 3
    up, dn = m.active_groups()
    assert list(up) == [0, 1] and list(dn) == [2]
    m.run(np.linspace(0.0, 1.0, 11))
    rise_forces = m.force[:2].copy()
    np.testing.assert_allclose(m.force, [1.0, 0.5, 0.0], atol=1e-12)
    m.run(np.linspace(1.0, 0.0, 11))  # falling: only the falling group moves
    np.testing.assert_allclose(m.force[:2], rise_forces)
    np.testing.assert_allclose(m.force[2], -0.8, atol=1e-12)
    up, dn = m.active_groups()
    assert list(up) == [1] and list(dn) == [2]


def test_rate_independence_on_monotone_refinement():
    """Inserting intermediate points on monotone pieces does not change the output."""
    rng = np.random.default_rng(6)
    m = random_model(rng, 12)
    x = random_walk(rng, 400, 0.5)
    y = m.run(x)
    fine = np.concatenate(
        [np.linspace(a, b, 5, endpoint=False) for a, b in zip(np.r_[0.0, x[:-1]], x, strict=True)]
        + [x[-1:]]
    )
    m.reset()
    y_fine = m.run(fine)
    np.testing.assert_allclose(y_fine[5::5], y, atol=1e-9)


def test_reset_and_x_rest():
    m = MaxwellModel.classical([1.0], [10.0], x_rest=20.0)
    assert m.step(20.0) == 0.0
    assert m.step(21.0) == pytest.approx(1.0)
    m.reset()
    assert m.xlast[0] == 20.0 and m.output == 0.0


def test_params_roundtrip_and_bounds():
    rng = np.random.default_rng(7)
    m = random_model(rng, 5)
    p = m.get_params()
    lo, hi = m.param_bounds()
    assert p.shape == lo.shape == hi.shape == (20,)
    assert np.all(lo <= p) and np.all(p <= hi)
    m2 = MaxwellModel.classical(np.ones(5), np.ones(5))
    m2.set_params(p)
    x = random_walk(rng, 200)
    np.testing.assert_array_equal(m.run(x), m2.run(x))
    with pytest.raises(ValueError, match="expected 20"):
        m2.set_params(p[:-1])
    bad = p.copy()
    bad[10] = -1.0  # f_max < 0
    with pytest.raises(ValueError, match="f_min <= 0 <= f_max"):
        m2.set_params(bad)


def test_dict_roundtrip_and_bad_dicts():
    rng = np.random.default_rng(8)
    m = random_model(rng, 4)
    d = m.to_dict()
    assert d["kind"] == "maxwell" and d["schema_version"] == 1
    m2 = MaxwellModel.from_dict(d)
    np.testing.assert_array_equal(m2.get_params(), m.get_params())
    for key in ("k_inc", "k_dec", "f_max", "f_min"):
        bad = dict(d)
        del bad[key]
        with pytest.raises(ValueError, match=key):
            MaxwellModel.from_dict(bad)
    with pytest.raises(ValueError, match="NaN"):
        MaxwellModel.from_dict({**d, "k_inc": [float("nan")] * 4})
    with pytest.raises(ValueError, match="expected 4"):
        MaxwellModel.from_dict({**d, "f_min": [-1.0]})
    with pytest.raises(ValueError, match="schema_version"):
        MaxwellModel.from_dict({**d, "schema_version": 2})


def test_warmup_runs():
    mk.warmup()


def test_jacobian_kernel_matches_reference_and_finite_differences():
    rng = np.random.default_rng(9)
    m = random_model(rng, 6)
    x = random_walk(rng, 400, 0.4)
    gx = np.column_stack([np.sin(np.arange(400) / 7.0), np.cos(np.arange(400) / 5.0)])
    y, jac, dyds = m.run_jac(x, gx)
    m2 = m.copy()
    m2.reset()
    y2, jac2, dyds2 = np.empty(400), np.empty((400, 24)), np.empty((400, 2))
    mk.maxwell_run_jac_ref(
        x, gx, m2.force, m2.xlast, m.k_inc, m.k_dec, m.f_max, m.f_min, y2, jac2, dyds2
    )
    np.testing.assert_allclose(y, y2, atol=1e-12)
    np.testing.assert_allclose(jac, jac2, atol=1e-12)
    np.testing.assert_allclose(dyds, dyds2, atol=1e-12)
    m.reset()
    np.testing.assert_allclose(y, m.run(x), atol=1e-12)
    p = m.get_params()
    h = 1e-7
    for i in range(p.size):
        q = p.copy()
        q[i] += h
        m.set_params(q)
        fd = (m.run(x) - y) / h
        np.testing.assert_allclose(jac[:, i], fd, atol=1e-5)
    m.set_params(p)
    fd = (m.run(x + h * gx[:, 0]) - y) / h  # external parameter moving the input
    np.testing.assert_allclose(dyds[:, 0], fd, atol=1e-5)
