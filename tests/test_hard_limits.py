"""Hard limits that live with the hardware (issue 16): a local file, configure only tightens,
the thermal ceiling on the identification output, models applied only after validation.

Real zenoh sessions through the test router; the loop is ticked by hand on a simulated clock
(the Harness of test_node), the plant is the in-process simulator (its truth is the judge).
"""

from __future__ import annotations

import numpy as np
import pytest
from test_node import Harness

from actuator_agent.runtime.config import (
    ConfigError,
    HardLimits,
    load_agent_config,
    load_hard_limits,
)
from actuator_agent.runtime.lifecycle import Mode
from actuator_agent.runtime.node import build_controller, validate_model


def _agent_file(tmp_path, extra: str = "", limits: str | None = None):
    p = tmp_path / "set_3.toml"
    p.write_text(
        'fleet = "hl"\nset_id = 3\ncontroller = "pi"\n'
        "tension_min_n = 0.0\ntension_max_n = 12.0\n" + extra
    )
    if limits is not None:
        p.with_suffix(".limits.toml").write_text(limits)
    return p


def test_limits_file_beside_the_config_is_read_and_bounds_the_config(tmp_path):
    p = _agent_file(
        tmp_path,
        "[limits]\nu_min_v = 1.0\nu_max_v = 7.0\nmax_temperature_c = 300.0\n",
        "u_max_v = 6.0\nu_min_armed_v = 1.0\nmax_temperature_c = 120.0\n"
        "tension_min_n = 0.0\ntension_max_n = 12.0\n",
    )
    cfg = load_agent_config(p)
    assert cfg.hard.source.endswith("set_3.limits.toml")
    assert cfg.hard.u_max_v == 6.0 and cfg.daq.u_max_v == 6.0  # the backend's clamp too
    ctrl, _ = build_controller(cfg, None, 0.01)
    lim = ctrl.config.limits
    # the agent file asked for 7 V and 300 C: the local hard limits win
    assert lim.u_max_v == 6.0 and lim.max_temperature_c == 120.0
    # a config whose tension range is wider than the hard limits is an error naming both
    p2 = _agent_file(tmp_path, "", "tension_max_n = 10.0\n")
    with pytest.raises(ConfigError, match="outside the hard limits"):
        load_agent_config(p2)
    bad = tmp_path / "bad.limits.toml"
    bad.write_text("u_max_v = 9.0\n")
    with pytest.raises(ConfigError, match="u_max_v"):
        load_hard_limits(bad)
    bad.write_text("max_voltage = 1.0\n")
    with pytest.raises(ConfigError, match="unknown key"):
        load_hard_limits(bad)


def test_without_a_file_the_config_own_limits_are_hard_and_the_observer_is_always_on(tmp_path):
    cfg = load_agent_config(_agent_file(tmp_path, "[limits]\nu_max_v = 6.5\n"))
    assert cfg.hard.u_max_v == 6.5 and cfg.hard.max_temperature_c == 150.0
    assert "no limits file" in cfg.hard.source
    h = HardLimits()
    out = h.clamp_output({"max_temperature_c": None, "u_min_v": 7.0, "u_max_v": 7.0})
    assert out["max_temperature_c"] == 150.0 and out["u_min_v"] == 1.0


def test_identify_without_a_model_dir_is_refused(h):
    h.supervisor(True)
    ev = h.reply_to(h.command("identify"))
    assert ev.kind == "nack" and "no model directory" in ev.message


def test_model_dir_is_beside_the_config_never_the_cwd(tmp_path, monkeypatch):
    cwd = tmp_path / "elsewhere"
    cwd.mkdir()
    monkeypatch.chdir(cwd)
    cfg = load_agent_config(_agent_file(tmp_path))
    assert cfg.resolved_model_dir() == tmp_path / "models"
    cfg.model = str(tmp_path / "m" / "set_3.json")
    assert cfg.resolved_model_dir() == tmp_path / "m"


@pytest.mark.parametrize(
    "limits",
    [
        {"max_temperature_c": 1e6},
        {"u_min_v": 7.0, "u_max_v": 7.0},
        {"u_max_v": 7.2},
        {"max_temperature_c": None},
    ],
)
def test_configure_cannot_loosen_the_hard_limits(h, limits):
    h.supervisor(True)
    before = h.node.loop.controller.config.limits
    ev = h.reply_to(h.command("configure", limits=limits))
    assert ev.kind == "nack" and "hard limits" in ev.message
    assert h.node.loop.controller.config.limits == before
    assert not any(e.detail.get("change") == "configure" for e in h.events)


def test_configure_tightening_is_an_event_with_old_and_new(h):
    h.supervisor(True)
    seq = h.command("configure", limits={"max_temperature_c": 120.0, "u_max_v": 6.0})
    assert h.reply_to(seq).kind == "ack"
    lim = h.node.loop.controller.config.limits
    assert lim.max_temperature_c == 120.0 and lim.u_max_v == 6.0
    (ev,) = [e for e in h.events if e.detail.get("change") == "configure"]
    assert ev.detail["seq"] == seq and "limits" in ev.detail["changed"]
    assert ev.detail["old"]["limits"]["max_temperature_c"] == 150.0
    assert ev.detail["new"]["limits"]["max_temperature_c"] == 120.0


@pytest.mark.slow
def test_identification_is_derated_by_the_thermal_observer(zenoh_router, tmp_path):
    """The hottest experiment the command allows (0..7 V, slow): the observer's ceiling cuts
    the open-loop output; the simulated wire stays below its damage temperature."""
    hh = Harness(zenoh_router, model_dir=str(tmp_path))
    try:
        hh.supervisor(True)
        seq = hh.command(
            "identify",
            freq_hz=0.02,
            duration_s=40.0,
            decay_s=1000.0,
            amplitude_v=3.5,
            offset_v=3.5,
        )
        assert hh.reply_to(seq).kind == "ack" and hh.node.loop.mode is Mode.IDENTIFYING
        true_c, est_c = [], []
        for _ in range(4000):
            hh.tick()
            true_c.append(hh.daq.temperature_c)
            est_c.append(hh.node.loop.controller.stage.temperature_c)
        damage = hh.daq.plant.params.damage_temperature_c
        assert max(est_c) <= 150.0 + 1.0, (max(true_c), max(est_c))
        assert max(true_c) < damage, (max(true_c), max(est_c))
        assert hh.node.loop.stats.open_loop_derated > 0  # the ceiling was in force
    finally:
        hh.close()


class _Exp:
    def __init__(self, t, u, y):
        self._a = (t, u, y)

    def arrays(self):
        return self._a


def test_validate_model_against_the_recent_data():
    from actuator_agent.model.identify import identify
    from actuator_agent.model.records import Record

    t = np.arange(3000) * 0.02
    u = 3.0 + 2.5 * np.exp(-t / 40) * np.sin(2 * np.pi * t / 15 - np.pi / 2)
    u = np.clip(u, 0.0, 7.0)
    from sim.plant import SmaPlant
    from sim.plant_params import PlantParams

    plant = SmaPlant(PlantParams(), seed=1)
    y = np.empty_like(u)
    for k, uk in enumerate(u):
        plant.advance(float(uk), 0.02)
        y[k] = plant.tension_n
    rec = Record.from_arrays(t, u, y, source="test")
    m = identify([rec], "maxwell").model
    good = validate_model(m, None, _Exp(t, u, y), 0.5)
    assert good["ok"] and good["nrmse"] < 0.5
    strict = validate_model(m, None, _Exp(t, u, y), good["nrmse"] / 2)
    assert not strict["ok"] and "above" in strict["reason"]
    # a candidate worse than the running model on the same data is refused
    y_bad = y + np.random.default_rng(0).normal(0.0, 0.5, y.size)
    worse = identify([Record.from_arrays(t, u, y_bad, source="noisy")], "maxwell").model
    v = validate_model(worse, m, _Exp(t, u, y), 1.0)
    if v["nrmse"] > v["current_nrmse"]:
        assert not v["ok"] and "worse" in v["reason"]
    else:
        assert v["ok"]
