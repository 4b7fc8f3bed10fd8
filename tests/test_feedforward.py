"""Feedforward u_ff = L^-1(H^-1(y_d)): exact on its own model, clamped, never raises, consistent."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from actuator_agent.control.feedforward import Feedforward
from actuator_agent.hysteresis.lag import LagPair
from actuator_agent.hysteresis.maxwell import MaxwellModel
from actuator_agent.hysteresis.maxwell_inverse import MaxwellInverse
from actuator_agent.hysteresis.prandtl_ishlinskii import PrandtlIshlinskiiModel
from actuator_agent.hysteresis.thermal import ThermalParams
from actuator_agent.model.set_model import SetModel

PERIOD = 0.01


def maxwell(scale: float = 1.0) -> MaxwellModel:
    rng = np.random.default_rng(0)
    n = 8
    return MaxwellModel(
        scale * rng.uniform(0.1, 1, n), scale * rng.uniform(0.1, 1, n),
        rng.uniform(0.05, 1, n), -rng.uniform(0.05, 1, n),
    )  # fmt: skip


def models() -> list[SetModel]:
    return [
        SetModel(maxwell(), "voltage", 4.28, None, 1.0),
        SetModel(maxwell(0.05), "temperature", None, ThermalParams(3.0, 2.0, 20.0), 1.0),
        SetModel(PrandtlIshlinskiiModel.uniform(8, 3.0, np.linspace(1, 0.2, 8)), "voltage", 4.28),
    ]


def sine_u(n: int = 3000, amp: float = 2.0) -> np.ndarray:
    t = np.arange(n) * PERIOD
    return amp * np.sin(2 * math.pi * t / 15.0 - math.pi / 2) + 3.0


@pytest.mark.parametrize("i", [0, 1, 2])
def test_feedforward_on_its_own_model_tracks_exactly(i):
    sm = models()[i]
    y_d = sm.simulate(sine_u(), PERIOD)  # reachable by construction
    ff = Feedforward(sm, PERIOD)
    u = np.empty_like(y_d)
    for t, y in enumerate(y_d):
        u[t], ok = ff.step(float(y))
        assert ok
        ff.observe(u[t])
    assert np.all((u >= 0.0) & (u <= 7.0))
    np.testing.assert_allclose(sm.simulate(u, PERIOD), y_d, atol=1e-9)
    assert ff.predicted_tension_n == pytest.approx(y_d[-1], abs=1e-9)


def test_inverse_order_matters_lead_after_hysteresis_inverse():
    """DESIGN.md: u_ff = L^-1(H^-1(y_d)); the reversed order H^-1(L^-1(y_d)) tracks worse."""
    sm = SetModel(maxwell(), "voltage", 4.28, None, 0.0)
    y_d = sm.simulate(sine_u(6000), PERIOD)
    ff = Feedforward(sm, PERIOD)
    u_good = np.array([ff.step(float(y))[0] for y in y_d])
    lead = LagPair(4.28, PERIOD)
    inv = MaxwellInverse(sm.operator)
    u_bad = np.clip([inv.step(lead.lead(float(y))).x for y in y_d], 0.0, 7.0)
    span = np.ptp(y_d)
    err_good = np.sqrt(np.mean((sm.simulate(u_good, PERIOD) - y_d) ** 2)) / span
    err_bad = np.sqrt(np.mean((sm.simulate(u_bad, PERIOD) - y_d) ** 2)) / span
    assert err_good < 1e-9
    assert err_bad > 0.01


def test_implicit_observe_equals_explicit_observe_of_u_ff():
    sm = models()[0]
    y_d = sm.simulate(sine_u(800), PERIOD)
    a, b = Feedforward(sm, PERIOD), Feedforward(sm, PERIOD)
    for y in y_d:
        ua, _ = a.step(float(y))
        ub, _ = b.step(float(y))
        b.observe(ub)
        assert ua == ub


@pytest.mark.parametrize("i", [0, 1])
def test_observe_keeps_state_equal_to_model_driven_by_applied_voltage(i):
    sm = models()[i]
    rng = np.random.default_rng(1)
    ff = Feedforward(sm, PERIOD)
    applied = []
    for y in rng.uniform(0.0, 4.0, 1500):
        u, _ = ff.step(float(y))
        ua = float(np.clip(u + rng.normal(0, 0.5), 1.0, 7.0))  # feedback, gating, output stage
        ff.observe(ua)
        applied.append(ua)
    y_applied = sm.simulate(np.array(applied), PERIOD)
    assert ff.predicted_tension_n == pytest.approx(y_applied[-1], abs=1e-9)


@settings(max_examples=50, deadline=None)
@given(st.lists(st.one_of(st.floats(allow_nan=True, allow_infinity=True),
                          st.floats(-20, 20)), min_size=1, max_size=60))  # fmt: skip
def test_never_raises_and_always_in_range(values):
    for sm in models()[:2]:
        ff = Feedforward(sm, PERIOD)
        for v in values:
            u, ok = ff.step(v)
            assert isinstance(u, float) and 0.0 <= u <= 7.0
            if not math.isfinite(v):
                assert (u, ok) == (0.0, False)


def test_unreachable_target_is_clamped_and_reset_restores():
    sm = models()[0]
    ff = Feedforward(sm, PERIOD)
    first = [ff.step(2.0) for _ in range(5)]
    u, ok = ff.step(1e6)
    assert u == 7.0 and ok  # saturated target: best effort, still usable
    u, ok = ff.step(-1e6)
    assert u == 0.0
    ff.reset()
    assert [ff.step(2.0) for _ in range(5)] == first


def test_singular_model_reports_not_ok():
    m = MaxwellModel([1.0, -1.0], [1.0, -1.0], [5.0, 5.0], [-5.0, -5.0])
    ff = Feedforward(SetModel(m, "voltage", 4.28), PERIOD)
    u, ok = ff.step(1.0)
    assert not ok and 0.0 <= u <= 7.0 and "singular" in ff.last_reason


def test_temperature_estimate_is_exposed():
    ff = Feedforward(models()[1], PERIOD)
    assert ff.temperature_c == 20.0
    for _ in range(200):
        ff.observe(7.0)
    assert ff.temperature_c > 20.0 and ff.operator_input == ff.temperature_c
    assert Feedforward(models()[0], PERIOD).temperature_c is None


def test_warmup_functions_run():
    from actuator_agent.control.feedforward import warmup as ff_warmup
    from actuator_agent.hysteresis.maxwell_inverse import warmup as inv_warmup
    from actuator_agent.model.set_model import warmup as model_warmup

    model_warmup()
    inv_warmup()
    ff_warmup()
