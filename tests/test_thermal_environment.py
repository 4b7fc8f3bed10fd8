"""The stated environment of a set without an identified thermal model (issue 13): its
conservative observer over-predicts the true wire on every family plant inside the
statement, the absent statement gives the vacuum model with an event, bad tables are
rejected with a clear error."""

from __future__ import annotations

import math

import pytest

from actuator_agent.model.thermal_identify import ThermalDatasheet
from actuator_agent.model.wire_thermal import (
    CONVECTION_CLASSES,
    ObserverParams,
    StatedEnvironment,
    WireTemperatureObserver,
)
from sim.plant import SmaPlant
from sim.plant_family import family

DT = 0.01
PROFILE = ((2.0, 20.0), (4.5, 20.0), (7.0, 15.0), (3.0, 20.0), (0.0, 20.0))


def _convection_class(plant) -> str:
    h = plant.h_w_m2k
    for name, (lo, hi) in CONVECTION_CLASSES.items():
        if lo <= h <= hi:
            return name
    raise AssertionError(f"no class holds h {h}")


@pytest.mark.parametrize("name", list(family()))
def test_stated_conservative_model_over_predicts_every_family_plant(name: str) -> None:
    plant_p = family()[name]
    env = StatedEnvironment.from_dict(
        {
            "convection": _convection_class(plant_p),
            "ambient_c": [plant_p.ambient_c - 5.0, plant_p.ambient_c + 3.0],
        }
    )
    obs = WireTemperatureObserver(env.conservative(ThermalDatasheet.from_plant(plant_p).base), 1e9)
    plant = SmaPlant(plant_p, seed=1)
    worst = math.inf
    for u, seconds in PROFILE:
        for _ in range(round(seconds / DT)):
            plant.advance(u, DT)
            est = obs.update(u, DT)
            worst = min(worst, est - plant.temperature_c)
    assert worst >= 0.0, f"{name}: the stated conservative model under-predicts by {-worst:.1f} C"


def test_absent_statement_runs_the_vacuum_model_with_an_event(tmp_path) -> None:
    from actuator_agent.control.controller import THERMAL_UNSTATED_NOTE
    from actuator_agent.runtime.config import load_agent_config
    from actuator_agent.runtime.node import build_controller

    f = tmp_path / "a.toml"  # real hardware: only the config states the environment
    f.write_text(
        'fleet = "demo"\nset_id = 0\ncontroller = "pi-p3"\n'
        '[daq]\nbackend = "nidaqmx"\nao_channel = "Dev1/ao0"\nai_channel = "Dev1/ai0"\n'
    )
    ctl, note = build_controller(load_agent_config(f), None, DT)
    assert ctl.stage.observer.params == ObserverParams.conservative()
    assert note.startswith(THERMAL_UNSTATED_NOTE.split("(")[0])
    assert "[environment]" in note
    f.write_text(
        'fleet = "demo"\nset_id = 0\ncontroller = "pi-p3"\n'
        '[environment]\nconvection = "still-air"\nambient_c = [15, 30]\n'
        '[daq]\nbackend = "nidaqmx"\n'
    )
    ctl, note = build_controller(load_agent_config(f), None, DT)
    p = ctl.stage.observer.params
    assert (p.convection_w_m2_k, p.ambient_c) == (CONVECTION_CLASSES["still-air"][0], 30.0)
    assert "stated environment still-air" in note


@pytest.mark.parametrize(
    ("table", "message"),
    [
        ('convection = "air"\nambient_c = [15, 30]', "unknown class(es) ['air']"),
        ('convection = "vacuum"', "missing 'ambient_c'"),
        ('convection = "vacuum"\nconvection_w_m2_k = [0, 1]\nambient_c = [0, 1]', "exactly one"),
        ("convection_w_m2_k = [50]\nambient_c = [0, 1]", "need [low, high]"),
        ('convection = "vacuum"\nambient_c = [30, 10]', "low <= high"),
        ('convection = "vacuum"\nambient_c = [0, 1]\nsun = 1', "unknown key(s) ['sun']"),
    ],
)
def test_bad_environment_tables_are_clear_errors(tmp_path, table: str, message: str) -> None:
    from actuator_agent.runtime.config import ConfigError, load_agent_config

    f = tmp_path / "a.toml"
    f.write_text(f'fleet = "demo"\nset_id = 0\n[environment]\n{table}\n')
    with pytest.raises(ConfigError) as e:
        load_agent_config(f)
    assert message in str(e.value) and "environment" in str(e.value) and str(f) in str(e.value)


def test_a_simulated_set_states_its_plant_environment(tmp_path) -> None:
    """The simulated DAQ's plant file is the set's local statement of where it runs; real
    hardware (nidaqmx) states nothing unless its config has an [environment] table."""
    from actuator_agent.runtime.config import load_agent_config
    from actuator_agent.runtime.node import build_controller, simulated_environment

    plant = tmp_path / "hot.toml"
    plant.write_text("[plant]\nambient_c = 40.0\nh_still_air_w_m2k = 120.0\n")
    f = tmp_path / "a.toml"
    f.write_text(
        f'fleet = "demo"\nset_id = 0\ncontroller = "pi-p3"\n[daq]\nbackend = "sim"\n'
        f'plant_file = "{plant}"\n'
    )
    cfg = load_agent_config(f)
    ctl, note = build_controller(cfg, None, DT)
    p = ctl.stage.observer.params
    # widened by twice the simulator's manufacturing spread (its sets differ by +-SPREAD)
    from sim.plant_params import SPREAD

    assert p.convection_w_m2_k == pytest.approx(120.0 * (1.0 - 4.0 * SPREAD))
    assert (p.ambient_c, p.emissivity) == (43.0, 0.1)
    assert "of the simulated set" in note and str(plant) in note
    cfg.daq.backend = "nidaqmx"
    assert simulated_environment(cfg) is None


def test_fleet_file_states_each_sets_environment(tmp_path) -> None:
    """A fleet file's `environment` per set reaches the set's agent file (the launcher) and
    its agent config; a bad one is a clear fleet-file error."""
    from conftest import launched_agent_config

    from supervisor.fleet_config import load_fleet

    head = 'fleet = "lab"\n[zenoh]\nconnect = ["tcp/127.0.0.1:7000"]\ninsecure = true\n'
    f = tmp_path / "fleet.toml"
    f.write_text(
        head + '[[set]]\nid = 4\ndaq = "nidaqmx"\nao = "Dev1/ao2"\nai = "Dev1/ai2"\n'
        'environment = { convection = ["vacuum", "still-air"], ambient_c = [-10, 35] }\n'
    )
    cfg = launched_agent_config(f, tmp_path)
    env = StatedEnvironment.from_dict(cfg.environment)
    assert env.convection_w_m2_k == (0.0, CONVECTION_CLASSES["still-air"][1])
    assert env.conservative().ambient_c == 35.0
    f.write_text(
        head + '[[set]]\nid = 4\ndaq = "nidaqmx"\nao = "Dev1/ao2"\nai = "Dev1/ai2"\n'
        'environment = { convection = "orbit", ambient_c = [0, 1] }\n'
    )
    with pytest.raises(Exception, match=r"environment.*unknown class\(es\) \['orbit'\]"):
        load_fleet(f)


def test_a_simulated_fleets_statement_covers_every_set_of_its_spread(tmp_path) -> None:
    """`sma-sim fleet` runs the built-in plant with each set's manufacturing spread
    (``with_spread``); an agent of such a set without a thermal model states the built-in
    plant's environment, widened: its observer must over-predict every one of those sets
    wherever protection acts (true wire above 100 C; the observer derates at 150 C; below,
    martensite's latent heat keeps a cooling wire a few C warmer than a model without it)."""
    from actuator_agent.runtime.config import load_agent_config
    from actuator_agent.runtime.node import build_controller
    from sim.plant_params import PlantParams

    f = tmp_path / "a.toml"
    f.write_text('fleet = "demo"\nset_id = 0\ncontroller = "pi-p3"\n[daq]\nbackend = "zenoh-sim"\n')
    ctl, note = build_controller(load_agent_config(f), None, DT)
    assert "of the simulated set" in note
    params = ctl.stage.observer.params
    worst = {}
    for i in range(20):
        plant = SmaPlant(PlantParams().with_spread(i), seed=i)
        obs = WireTemperatureObserver(params, 1e9)
        w = math.inf
        for u, seconds in PROFILE:
            for _ in range(round(seconds / DT)):
                plant.advance(u, DT)
                est = obs.update(u, DT)
                if plant.temperature_c > 100.0:
                    w = min(w, est - plant.temperature_c)
        assert w < math.inf, f"set {i}: the profile never heated the wire past 100 C"
        worst[i] = round(w, 1)
    under = {i: w for i, w in worst.items() if w < 0.0}
    assert not under, f"sets whose true wire the stated model under-predicts (C): {under}"
