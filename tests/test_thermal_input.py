"""The temperature input on the set's identified thermal model (issue 13, sma.model/3): one
definition with the observer, its exact one-tick inverse, the lag kernel against its
reference, the model file and its migration, the identification on it."""

from __future__ import annotations

import dataclasses
import json

import numpy as np
import pytest

from actuator_agent.control.controller import Controller, ControllerConfig
from actuator_agent.control.feedforward import Feedforward
from actuator_agent.hysteresis.maxwell import MaxwellModel
from actuator_agent.hysteresis.thermal import ThermalParams
from actuator_agent.model.identify import IdentifyError, IdentifyOptions, identify
from actuator_agent.model.records import Record
from actuator_agent.model.set_model import SCHEMA, ModelFileError, SetModel
from actuator_agent.model.thermal_identify import protection_params, run_observer
from actuator_agent.model.thermal_input import (
    PhysicalThermal,
    PhysicalThermalFilter,
    lag1_run,
    lag1_run_ref,
    lag_decay,
)
from actuator_agent.model.wire_thermal import ObserverParams, WireTemperatureObserver

DT = 0.01
PARAMS = ObserverParams(emissivity=0.3, latent_heat_j_kg=24200.0, stress_shift_c=7.0)


def _u(n: int = 4000, seed: int = 0) -> np.ndarray:
    t = np.arange(n) * DT
    rng = np.random.default_rng(seed)
    return np.clip(3.0 + 2.5 * np.sin(2 * np.pi * t / 15.0) + 0.3 * rng.standard_normal(n), 0, 7)


def _model(lag_s: float = 2.0) -> SetModel:
    op = MaxwellModel.classical([0.05, 0.2, 0.1], [3.0, 6.0, 50.0])
    return SetModel(op, "temperature", None, PhysicalThermal(PARAMS, lag_s), 0.5)


def test_lag_kernel_matches_its_reference() -> None:
    temp, _ = run_observer(_u(), DT, PARAMS)
    a = lag_decay(2.0, DT)
    da = a * DT / 4.0
    x, g, xr, gr = (np.empty_like(temp) for _ in range(4))
    lag1_run(temp, a, 20.0, x, g, da)
    lag1_run_ref(temp, a, 20.0, xr, gr, da)
    np.testing.assert_allclose(x, xr, rtol=0, atol=1e-12)
    np.testing.assert_allclose(g, gr, rtol=0, atol=1e-12)


def test_voltage_for_v_is_the_exact_one_tick_inverse_clamped_and_cooling_limited() -> None:
    obs = WireTemperatureObserver(PARAMS, 1e9)
    worst = 0.0
    for u in _u(3000, seed=2):
        t0, xi0 = obs.temperature_c, obs.xi
        t1 = obs.update(float(u), DT)
        obs.temperature_c, obs.xi = t0, xi0
        worst = max(worst, abs(obs.voltage_for_v(t1, DT, 7.0) ** 2 - u * u))  # V^2: sqrt at 0
        obs.update(float(u), DT)
    assert worst < 1e-8
    hot = obs.temperature_c
    assert obs.voltage_for_v(hot + 1e4, DT, 7.0) == 7.0  # clamped
    assert obs.voltage_for_v(hot - 50.0, DT, 7.0) == 0.0  # cannot cool that fast
    assert obs.voltage_for_v(float("nan"), DT, 7.0) == 0.0


def test_feedforward_and_observer_run_one_definition() -> None:
    m = _model()
    u = _u(2000)
    ff = Feedforward(m, DT)
    ref = WireTemperatureObserver(m.observer_params(), 1e9)
    for v in u:
        ff.observe(float(v))
        ref.update(float(v), DT)
        assert ff.temperature_c == pytest.approx(ref.temperature_c, abs=1e-9)
    # the operator input is the same temperature through the identified lag (batch = stream)
    x_batch = m.operator_input(u, DT)
    assert ff.operator_input == pytest.approx(x_batch[-1], abs=1e-9)
    # and the output stage runs the same params with the stated margin
    ctl = Controller(ControllerConfig(kind="ff+pi"), m, DT)
    assert ctl.stage.observer.params == protection_params(m.observer_params())
    assert ctl.thermal_note == ""


def test_filter_inverse_brings_the_wire_to_the_lead_temperature() -> None:
    pt = PhysicalThermal(PARAMS, 1.5)
    f = PhysicalThermalFilter(pt, DT)
    for v in _u(500):
        f.step(float(v))
    a = f.a
    t_d = f.wire_temperature_c + 0.05  # the lead asks for a wire 0.05 C warmer this tick
    x_d = a * f._xd_prev + (1 - a) * t_d
    u = f.inverse_peek(x_d)
    assert 0.0 < u < 7.0
    obs = f.obs
    t0, xi0 = obs.temperature_c, obs.xi
    assert obs.update(u, DT) == pytest.approx(t_d, abs=1e-6)
    obs.temperature_c, obs.xi = t0, xi0


def test_jacobian_of_the_lag_matches_finite_differences() -> None:
    m = _model(2.0)
    u = _u(3000)
    _, jac = m.simulate_jac(u, DT)
    p = m.get_params()
    h = 1e-5
    m.set_params(np.r_[p[:-1], p[-1] + h])
    y1 = m.simulate(u, DT)
    m.set_params(np.r_[p[:-1], p[-1] - h])
    y0 = m.simulate(u, DT)
    m.set_params(p)
    np.testing.assert_allclose(jac[:, -1], (y1 - y0) / (2 * h), atol=1e-4)
    assert m.param_names()[-1] == "thermal_lag_s"


def test_model_file_roundtrip_and_migration(tmp_path) -> None:
    m = _model()
    f = tmp_path / "m.json"
    m.save(f)
    d = json.loads(f.read_text())
    assert d["schema"] == SCHEMA == "sma.model/3"
    assert d["thermal"] == {"model": "observer", "lag_s": 2.0}
    assert d["thermal_model"]["params"] == PARAMS.to_dict()
    m2 = SetModel.load(f)
    assert m2.is_physical and m2.thermal == m.thermal
    u = _u(1500)
    np.testing.assert_array_equal(m2.simulate(u, DT), m.simulate(u, DT))
    # one definition: a new thermal model moves the feedforward's estimate with it
    hot = dataclasses.replace(PARAMS, ambient_c=35.0)
    m2.thermal_model = {"params": hot.to_dict()}
    assert m2.thermal.params == hot and m2.observer_params() == hot
    with pytest.raises(ValueError, match="needs its thermal model"):
        m2.thermal_model = None
    # an sma.model/2 temperature file (the linear filter) still loads, and says so
    lin = SetModel(MaxwellModel.classical([0.1], [1.0]), "temperature", None, ThermalParams(), 0.0)
    old = lin.to_dict()
    old["schema"] = "sma.model/2"
    (tmp_path / "old.json").write_text(json.dumps(old))
    o = SetModel.load(tmp_path / "old.json")
    assert o.migrated_from == "sma.model/2" and not o.is_physical
    assert isinstance(Feedforward(o, DT)._thermal.params, ThermalParams)
    # the observer form is not an sma.model/2 thing, and needs its params
    d2 = dict(d, schema="sma.model/2")
    (tmp_path / "bad.json").write_text(json.dumps(d2))
    with pytest.raises(ModelFileError, match="needs schema"):
        SetModel.load(tmp_path / "bad.json")
    d3 = dict(d, thermal_model=None)
    (tmp_path / "bad3.json").write_text(json.dumps(d3))
    with pytest.raises(ModelFileError, match="needs 'thermal_model'"):
        SetModel.load(tmp_path / "bad3.json")


def test_identify_on_the_observer_recovers_a_physical_model() -> None:
    truth = _model(2.0)
    t = np.arange(9000) * DT
    u = np.clip(3.2 + 3.0 * np.sin(2 * np.pi * t / 15.0) * np.exp(-t / 60.0), 0, 7)
    rec = Record.from_arrays(t, u, truth.simulate(u, DT), source="synthetic")
    opts = IdentifyOptions(
        thermal_input="observer", observer=PARAMS, n_elements=3, hops=0, time_limit_s=30.0
    )
    res = identify([rec], "maxwell", "temperature", opts)
    assert res.model.is_physical and res.model.observer_params() == PARAMS
    assert res.fit_nrmse < 0.02
    assert 1.0 < res.model.thermal.lag_s < 4.0
    with pytest.raises(IdentifyError, match="needs the set's identified thermal model"):
        identify([rec], "maxwell", "temperature", dataclasses.replace(opts, observer=None))


def test_the_cli_option_offers_exactly_the_identifications_thermal_inputs() -> None:
    """``identify`` and ``compare`` share one ``--thermal-input`` option, whose choices mirror
    ``model.identify.THERMAL_INPUTS`` (the CLI module does not import scipy to read them)."""
    from actuator_agent.cli.compare import compare
    from actuator_agent.cli.identify import identify
    from actuator_agent.model.identify import THERMAL_INPUTS

    for cmd in (identify, compare):
        (opt,) = [p for p in cmd.params if p.name == "thermal_input"]
        assert tuple(opt.type.choices) == THERMAL_INPUTS and opt.default == "linear"
