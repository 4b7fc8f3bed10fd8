"""SetModel: simulate through lag/thermal + operator, fit parameter vector, model files."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from actuator_agent.hysteresis.lag import LagPair
from actuator_agent.hysteresis.maxwell import MaxwellModel
from actuator_agent.hysteresis.prandtl_ishlinskii import PrandtlIshlinskiiModel
from actuator_agent.hysteresis.thermal import ThermalFilter, ThermalParams
from actuator_agent.model.set_model import SCHEMA, ModelFileError, SetModel

PERIOD = 0.01


def maxwell(n: int = 6, scale: float = 1.0) -> MaxwellModel:
    rng = np.random.default_rng(n)
    return MaxwellModel(
        scale * rng.uniform(0.2, 2, n), scale * rng.uniform(0.2, 2, n),
        rng.uniform(0.1, 1.5, n), -rng.uniform(0.1, 1.5, n),
    )  # fmt: skip


def sine_u(n: int = 4000) -> np.ndarray:
    t = np.arange(n) * PERIOD
    return 3.0 * np.sin(2 * math.pi * t / 15.0 - math.pi / 2) + 3.0


def voltage_model() -> SetModel:
    return SetModel(maxwell(), "voltage", 4.28, None, 1.5, {"data": ["a.csv"]}, {"nrmse": 0.01})


def thermal_model() -> SetModel:
    return SetModel(maxwell(scale=0.05), "temperature", None, ThermalParams(3.0, 5.0, 21.0), 0.5)


def test_voltage_simulate_equals_streaming_lag_then_operator():
    sm = voltage_model()
    u = sine_u()
    y = sm.simulate(u, PERIOD)
    lag = LagPair(4.28, PERIOD)
    op = sm.operator.copy()
    op.reset()
    ref = np.array([op.step(lag.lag(v)) for v in u]) + 1.5
    np.testing.assert_allclose(y, ref, atol=1e-12)
    np.testing.assert_array_equal(sm.simulate(u, PERIOD), y)  # from rest every time


def test_temperature_simulate_equals_streaming_thermal_then_operator():
    sm = thermal_model()
    assert sm.operator.x_rest == 21.0 and sm.rest_input == 21.0
    u = sine_u()
    y = sm.simulate(u, PERIOD)
    f = ThermalFilter(sm.thermal, PERIOD)
    op = sm.operator.copy()
    op.reset()
    ref = np.array([op.step(f.step(v)) for v in u]) + 0.5
    np.testing.assert_allclose(y, ref, atol=1e-12)
    assert y[0] == pytest.approx(0.5, abs=1e-3)  # starts at rest


def test_params_vector_layout_and_effect():
    for sm, tail in ((voltage_model(), 2), (thermal_model(), 3)):
        p = sm.get_params()
        lo, hi = sm.param_bounds()
        names = sm.param_names()
        assert p.shape == lo.shape == hi.shape and len(names) == p.size
        assert p.size == sm.operator.get_params().size + tail
        assert np.all(lo <= p) and np.all(p <= hi)
        u = sine_u(2000)
        y = sm.simulate(u, PERIOD)
        q = p.copy()
        q[-1] *= 1.5  # tau (voltage) or gain (temperature)
        sm.set_params(q)
        assert np.max(np.abs(sm.simulate(u, PERIOD) - y)) > 1e-3
        sm.set_params(p)
        np.testing.assert_allclose(sm.simulate(u, PERIOD), y, atol=1e-12)
        with pytest.raises(ValueError, match="parameters"):
            sm.set_params(p[:-1])


def test_save_load_roundtrip(tmp_path):
    u = sine_u(1500)
    for i, sm in enumerate((voltage_model(), thermal_model(),
                            SetModel(PrandtlIshlinskiiModel.uniform(8, 4.0), "voltage", 3.0))):  # fmt: skip
        path = tmp_path / f"m{i}.json"
        sm.save(path)
        d = json.loads(path.read_text())
        assert d["schema"] == SCHEMA == "sma.model/3"
        sm2 = SetModel.load(path)
        assert sm2.input_kind == sm.input_kind and sm2.provenance == sm.provenance
        assert sm2.fit == sm.fit
        np.testing.assert_array_equal(sm2.simulate(u, PERIOD), sm.simulate(u, PERIOD))


def _write(tmp_path, d, name="bad.json"):
    p = tmp_path / name
    p.write_text(d if isinstance(d, str) else json.dumps(d))
    return p


@pytest.mark.parametrize("key", ["schema", "operator", "input_kind", "y_offset_n", "lag_tau_s"])
def test_load_rejects_missing_keys(tmp_path, key):
    d = voltage_model().to_dict()
    del d[key]
    p = _write(tmp_path, d)
    with pytest.raises(ModelFileError) as e:
        SetModel.load(p)
    assert str(p) in str(e.value) and key in str(e.value)


def test_load_rejects_bad_content(tmp_path):
    good = voltage_model().to_dict()
    cases = {
        "schema": {**good, "schema": "sma.model/4"},
        "thermal_model": {**good, "thermal_model": {"params": {"emissivity": 2.0}}},
        "NaN": json.dumps(good).replace('"y_offset_n": 1.5', '"y_offset_n": NaN'),
        "Infinity": json.dumps(good).replace('"lag_tau_s": 4.28', '"lag_tau_s": Infinity'),
        "1e999": json.dumps(good).replace('"lag_tau_s": 4.28', '"lag_tau_s": 1e999'),
        "not valid JSON": "{nope",
        "JSON object": "[1, 2]",
        "unknown kind": {**good, "operator": {**good["operator"], "kind": "duhem"}},
        "k_inc": {**good, "operator": {k: v for k, v in good["operator"].items() if k != "k_inc"}},
        "thermal": {**thermal_model().to_dict(), "thermal": None},
        "input_kind": {**good, "input_kind": "current"},
    }
    for expect, d in cases.items():
        p = _write(tmp_path, d)
        with pytest.raises(ModelFileError) as e:
            SetModel.load(p)
        assert expect in str(e.value) and str(p) in str(e.value), (expect, str(e.value))
    with pytest.raises(ModelFileError, match="cannot read"):
        SetModel.load(tmp_path / "missing.json")


def test_bad_construction_and_input():
    with pytest.raises(ValueError, match="input_kind"):
        SetModel(maxwell(), "current")
    with pytest.raises(ValueError, match="thermal"):
        SetModel(maxwell(), "temperature", None, None)
    with pytest.raises(ValueError, match="lag_tau_s"):
        SetModel(maxwell(), "voltage", 0.0)
    sm = voltage_model()
    with pytest.raises(ValueError, match="index 3"):
        sm.simulate(np.array([0.0, 1.0, 2.0, np.nan]), PERIOD)
    with pytest.raises(ValueError, match="period_s"):
        sm.simulate(np.zeros(3), 0.0)


@pytest.mark.parametrize("which", ["voltage", "temperature", "pi"])
def test_simulate_jac_matches_finite_differences_with_decimation(which):
    sm = {
        "voltage": voltage_model,
        "temperature": thermal_model,
        "pi": lambda: SetModel(PrandtlIshlinskiiModel.uniform(6, 4.0), "voltage", 3.0, None, 0.2),
    }[which]()
    assert sm.supports_jacobian
    t = np.arange(3000) * PERIOD
    u = 3.0 * (1 - t / 40.0) * np.sin(2 * math.pi * t / 15.0 - math.pi / 2) + 3.0
    y, jac = sm.simulate_jac(u, PERIOD, decimate=3)
    np.testing.assert_allclose(y, sm.simulate(u, PERIOD, decimate=3), atol=1e-12)
    # decimation keeps the filter at full rate and feeds the operator every 3rd sample
    np.testing.assert_allclose(sm.simulate_jac(u, PERIOD)[0], sm.simulate(u, PERIOD), atol=1e-12)
    p = sm.get_params()
    assert jac.shape == (1000, p.size)
    for i in range(p.size):
        h = 1e-6 * max(1.0, abs(p[i]))
        q = p.copy()
        q[i] += h
        sm.set_params(q)
        yp = sm.simulate(u, PERIOD, decimate=3)
        q[i] -= 2 * h
        sm.set_params(q)
        ym = sm.simulate(u, PERIOD, decimate=3)
        # piecewise linear: where a breakpoint falls inside +-h, one one-sided slope matches
        fwd, bwd = (yp - y) / h, (y - ym) / h
        ok = (np.abs(jac[:, i] - fwd) <= 1e-4) | (np.abs(jac[:, i] - bwd) <= 1e-4)
        assert ok.all(), (sm.param_names()[i], np.nonzero(~ok)[0][:5])
        assert np.mean(np.abs(jac[:, i] - (yp - ym) / (2 * h)) > 1e-4) < 0.01
    sm.set_params(p)
    with pytest.raises(ValueError, match="decimate"):
        sm.simulate(u, PERIOD, decimate=0)
