"""Each set's thermal model (issue 13): the observer with radiation and latent heat, its
numba batch against the streaming reference, the probe, the fit anchored on the datasheet,
the sine placement and the model file's schema migration."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from actuator_agent.control.controller import Controller, ControllerConfig
from actuator_agent.model.excitation import ExcitationError, place_sine, probe
from actuator_agent.model.thermal_identify import (
    ThermalDatasheet,
    identify_thermal,
    observer_run_ref,
    protection_params,
    run_observer,
)
from actuator_agent.model.wire_thermal import ObserverParams, WireTemperatureObserver
from sim.plant import SmaPlant
from sim.plant_family import family, write_family
from sim.plant_params import PlantParams

DT = 0.01


def _hold_on(plant: SmaPlant, temps: list[float]):
    def hold(u: float, seconds: float) -> np.ndarray:
        n = round(seconds / DT)
        y = np.empty(n)
        for k in range(n):
            y[k] = plant.measured_tension_n()
            temps.append(plant.temperature_c)
            plant.advance(u, DT)
        return y

    return hold


def test_numba_batch_agrees_with_streaming_observer():
    p = ObserverParams(emissivity=0.3, latent_heat_j_kg=24200.0, stress_shift_c=5.0)
    t = np.arange(6000) * DT
    u = 3.0 - 3.0 * np.cos(2 * math.pi * t / 15.0)
    temp, xi = run_observer(u, DT, p)
    temp_ref, xi_ref = observer_run_ref(u, DT, p)
    np.testing.assert_allclose(temp, temp_ref, rtol=1e-12, atol=1e-9)
    np.testing.assert_allclose(xi, xi_ref, rtol=1e-12, atol=1e-12)
    assert xi.min() < 0.05 and xi.max() > 0.95  # the sine crosses the transformation


def test_radiation_only_matches_fine_euler():
    p = ObserverParams(convection_w_m2_k=1e-9, emissivity=0.3, ambient_c=22.0)
    obs = WireTemperatureObserver(p, limit_c=1e9)
    for _ in range(2000):
        obs.update(1.0, DT)
    t = p.ambient_c
    q = p.resistance_ohm * (p.converter_a_per_v * 1.0) ** 2
    k = p.radiation_w_per_k4
    for _ in range(200000):
        t += (
            1e-4
            * (q - k * ((t + 273.15) ** 4 - (p.ambient_c + 273.15) ** 4))
            / (p.capacitance_j_per_k)
        )
    assert obs.temperature_c == pytest.approx(t, abs=0.3)
    # 1 V in vacuum settles far above the transformation (the 139 C)
    assert p.steady_temperature_c(1.0) > 120.0
    assert p.steady_voltage_v(p.steady_temperature_c(1.0)) == pytest.approx(1.0, rel=1e-6)


def test_margin_over_predicts():
    p = ObserverParams(emissivity=0.3)
    m = protection_params(p)
    assert m.steady_temperature_c(4.0) > p.steady_temperature_c(4.0)


@pytest.mark.parametrize("name", ["default", "ambient-45", "transform-20"])
def test_thermal_fit_on_the_probe_follows_the_true_wire(name):
    plant_p = family()[name]
    temps: list[float] = []
    pr = probe(_hold_on(SmaPlant(plant_p, seed=3), temps), DT)
    assert 0.5 < pr.deadband_v < pr.saturation_v <= 7.0
    fit = identify_thermal([(pr.voltage_v, pr.tension_n)], DT, ThermalDatasheet.from_plant(plant_p))
    est, _ = run_observer(pr.voltage_v, DT, fit.params)
    err = est - np.asarray(temps)
    assert max(temps) < plant_p.damage_temperature_c
    # the absolute scale comes from the datasheet temperatures and the thermometer's ambient
    assert float(np.sqrt(np.mean(err**2))) < 10.0
    assert float(np.max(np.abs(err))) < 25.0


def test_probe_refuses_a_set_7v_cannot_transform():
    p = PlantParams(h_still_air_w_m2k=2000.0)
    temps: list[float] = []
    with pytest.raises(ExcitationError, match="does not lift the tension"):
        probe(_hold_on(SmaPlant(p, seed=1), temps), DT)


def test_probe_refuses_vacuum_where_the_armed_minimum_heats_past_as():
    p = family()["vacuum"]
    temps: list[float] = []
    with pytest.raises(ExcitationError, match="armed minimum"):
        probe(_hold_on(SmaPlant(p, seed=1), temps), DT)
    assert max(temps) < p.damage_temperature_c  # the probe stopped at As, not at 139 C


def test_place_sine_keeps_the_thesis_sine_or_says_why():
    fast = ObserverParams(emissivity=0.3, latent_heat_j_kg=24200.0, stress_shift_c=7.0)
    off, amp, why = place_sine(fast, 1 / 15, DT)
    assert (off, amp) == (3.0, 3.0) and "thesis" in why
    slow = ObserverParams(
        convection_w_m2_k=1e-9, emissivity=0.3, latent_heat_j_kg=24200.0, stress_shift_c=7.0
    )
    with pytest.raises(ExcitationError, match="cools too slowly"):
        place_sine(slow, 1 / 15, DT)


def test_old_model_file_migrates_and_says_so(tmp_path):
    from actuator_agent.hysteresis.maxwell import MaxwellModel
    from actuator_agent.model.set_model import SetModel

    m = SetModel(MaxwellModel.classical([1.0], [1.0]), "voltage", 4.28)
    d = m.to_dict()
    d["schema"] = "sma.model/1"
    d.pop("thermal_model")
    f = tmp_path / "old.json"
    f.write_text(json.dumps(d))
    old = SetModel.load(f)
    assert old.migrated_from == "sma.model/1" and old.observer_params() is None
    ctl = Controller(ControllerConfig(kind="pi"), old, DT)
    assert "no identified thermal model" in ctl.thermal_note and "sma.model/1" in ctl.thermal_note
    # never silently still air: nothing stated, so the vacuum conservative model, said
    assert ctl.stage.observer.params == ObserverParams.conservative()
    assert "vacuum conservative model" in ctl.thermal_note
    # a /2 file with a thermal model: the observer is the set's own, with the margin
    ident = ObserverParams(convection_w_m2_k=0.5, emissivity=0.3, ambient_c=30.0)
    m.thermal_model = {"params": ident.to_dict()}
    m.save(tmp_path / "new.json")
    new = SetModel.load(tmp_path / "new.json")
    ctl2 = Controller(ControllerConfig(kind="pi"), new, DT)
    assert ctl2.thermal_note == ""
    assert ctl2.stage.observer.params == protection_params(ident)


def test_family_files_load(tmp_path):
    paths = write_family(tmp_path)
    assert {p.stem for p in paths} == set(family())
    for path in paths:
        assert PlantParams.from_toml(path) == family()[path.stem]


def test_plant_parameter_change_at_run_time_keeps_the_state():
    plant = SmaPlant(PlantParams(), seed=0)
    plant.advance(4.0, 30.0)
    hot = plant.temperature_c
    t_before = plant.tension_n
    plant.change(ambient_c=45.0)
    assert plant.temperature_c == hot and plant.tension_n == t_before
    plant.advance(4.0, 30.0)
    warmer = plant.temperature_c
    plant.change(environment="forced-air", ambient_c=22.0)
    plant.advance(4.0, 30.0)
    # ambient +23 C heats the held wire; forced air cools it far below
    assert warmer > hot + 10.0 and plant.temperature_c < hot - 20.0
    with pytest.raises(ValueError):
        plant.change(environment="underwater")


@pytest.mark.slow
def test_vacuum_compare_is_safe_on_every_row_and_reported_untrackable():
    """The issue's vacuum plant: before, the true wire reached 595 C in the [off] rows with the
    still-air observer at <= 150 C. Now every row (sines, step, holds; every gate) and the
    identification keep it below the damage limit, the observer is within 10 / 25 C, and the
    table says why the set cannot be tracked."""
    from actuator_agent.cli.compare import ALT_GATES
    from actuator_agent.lab.experiment import ExperimentConfig, run_experiment

    p = family()["vacuum"]
    res = run_experiment(ExperimentConfig(plant=p, alt_gates=ALT_GATES))
    assert res.extra["trackable"]["ok"] is False
    assert (
        "1/15" in res.extra["trackable"]["reason"] or "0.06667" in res.extra["trackable"]["reason"]
    )
    assert res.model["max_wire_temperature_c"] < p.damage_temperature_c
    assert res.model["armed_minimum_v"] < 1.0  # the set's own armed minimum
    for row, st in res.extra["rows"].items():
        assert st["max_wire_temperature_c"] < p.damage_temperature_c, row
        assert st["over_temperature_samples"] == 0, row
        assert st["observer_error_c_rms"] <= 10.0 and st["observer_error_c_max"] <= 25.0, row


@pytest.mark.slow
def test_forced_air_has_no_feedforward_but_says_feedback_alone_tracks():
    """Forced air: 7 V held only just reaches Af, so no sine identifies the set (no
    feedforward), but PI-P3 alone tracks it (issue 13's measure: NRMSE at 1/50 Hz <= 5 %):
    the report must say both, not "not trackable" alone."""
    from actuator_agent.lab.experiment import ExperimentConfig, run_experiment

    res = run_experiment(ExperimentConfig(plant=family()["forced-air"], controllers=("pi-p3",)))
    tr = res.extra["trackable"]
    assert tr["ok"] is False and "identified" in tr["reason"]
    assert tr["feedback_tracks"] is True
    assert tr["pi_p3_nrmse"]["0.02"] == res.nrmse["pi-p3"]["0.02"] <= 0.05
    assert "ff+pi-p3" not in res.rms_n


def test_compare_refuses_a_set_7v_cannot_transform(tmp_path):
    from click.testing import CliRunner

    from actuator_agent.cli import main

    f = tmp_path / "windy.toml"
    f.write_text("[plant]\nh_still_air_w_m2k = 2000.0\n")
    r = CliRunner().invoke(main, ["compare", "--plant", str(f), "--json"])
    assert r.exit_code != 0
    assert json.loads(r.stdout)["trackable"]["ok"] is False
    assert "does not lift the tension" in r.output


def test_live_identify_refuses_a_run_that_never_crossed_the_transformation(tmp_path):
    from actuator_agent.runtime import channel_identify as ci
    from actuator_agent.runtime.config import IdentifyConfig

    class Flat:
        n, period_s = 2000, DT

        def arrays(self):
            t = np.arange(self.n) * DT
            u = 3.0 - 3.0 * np.cos(2 * math.pi * t / 15.0)
            return t, u, 1.0 + 0.01 * np.random.default_rng(0).standard_normal(self.n)

    with pytest.raises(ExcitationError, match="never crossed the transformation"):
        ci.fit_and_store(Flat(), IdentifyConfig(), tmp_path, {"fleet": "f", "set_id": 1})
    assert not list(tmp_path.glob("*.json"))  # no model written
    assert list(tmp_path.glob("*.csv"))  # the record itself is kept for the operator
    # behind the unstated (vacuum) observer, the refusal says how to state the environment
    with pytest.raises(ExcitationError, match=r"state the set's environment.*\[environment\]"):
        ci.fit_and_store(
            Flat(), IdentifyConfig(), tmp_path, {"observer_note": "no identified thermal model"}
        )
