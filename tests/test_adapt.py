"""Online adaptation (control/adapt.py): residual watch, bounded equivalent-ambient estimate,
feedforward fade with its events; an environment change in the middle of a closed-loop run
(lab/closed_loop.py ``changes=``); the plant change in the simulated fleet."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from actuator_agent.control.controller import Controller, ControllerConfig
from sim.cli_fleet import parse_plant_change
from sim.fleet import SimFleet
from sim.plant_params import PlantParams

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "scripts"))
import adapt_env_change as env  # noqa: E402

#: feedback gains of the default plant (what `sma-agent compare` tunes there)
GAINS = {
    "pi": {"kp_v_per_n": 7.573, "ki_v_per_ns": 6.863},
    "pi-p3": {"kp_v_per_n": 7.524, "ki_v_per_ns": 6.621, "kt_v_per_n3": 1.608},
}


@pytest.fixture(scope="module")
def default_model():
    cfg, model, lo, hi = env.identified(PlantParams())
    return cfg, model, lo, hi


def _ctl(model, adapt: bool) -> Controller:
    # gate off: only the adapter may withhold the FF here (the fade gate would on y > sp)
    cc = ControllerConfig(kind="ff+pi-p3", ff_adapt=adapt, ff_gate="off", **GAINS["pi-p3"])
    return Controller(cc, model, 0.01)


def test_adapt_config_validated():
    with pytest.raises(ValueError, match="ff_adapt"):
        ControllerConfig(ff_adapt="yes")
    with pytest.raises(ValueError, match="bound_n"):
        ControllerConfig(ff_adapt=True, ff_adapt_bound_n=0.0)
    assert ControllerConfig().ff_adapt is False  # the Table 3.1 figures are taken without it


def test_fade_restore_and_bounded_estimate(default_model):
    """A residual beyond the bound fades the FF out (event with the figures), the ambient
    estimate moves toward the residual's sign and stays in its range, the FF comes back once
    the residual is within half the bound."""
    _, model, lo, hi = default_model
    ctl = _ctl(model, True)
    ad = ctl.adapt
    assert ad is not None and ad.active
    sp = 0.5 * (lo + hi)
    for _ in range(100):  # in bounds: the FF's own prediction measured
        out = ctl.update(sp, ctl.ff.predicted_tension_n, True)
    assert ad.state == "ok" and ad.take_change() is None
    u_ff_full = out.u_ff_v
    assert u_ff_full > 0.5
    for _ in range(3000):  # 30 s: the wire pulls 1 N more than the model says (hotter)
        out = ctl.update(sp, ctl.ff.predicted_tension_n + 1.0, True)
    assert ad.state == "faded"
    ev = ad.take_change()
    assert ev is not None and ev["kind"] == "ff_faded" and ev["residual_n"] > ev["bound_n"]
    assert out.u_ff_v == 0.0  # feedback alone carries the set
    assert ad.ambient_c > ad.ambient0_c  # hotter wire than predicted: higher ambient
    assert ad.ambient_c <= ad.ambient0_c + ctl.config.ff_adapt_range_c
    for _ in range(3000):  # a long way: the estimate is clamped to its range
        ctl.update(sp, ctl.ff.predicted_tension_n + 1.0, True)
    assert ad.ambient_c == pytest.approx(ad.ambient0_c + ctl.config.ff_adapt_range_c)
    for _ in range(1500):  # the residual back in bounds
        out = ctl.update(sp, ctl.ff.predicted_tension_n, True)
    assert ad.state == "ok"
    ev = ad.take_change()
    assert ev is not None and ev["kind"] == "ff_restored"
    assert ad.ff_scale == 1.0 and out.u_ff_v > 0.0
    kinds = [e["kind"] for e in ad.history]
    assert kinds == ["ff_faded", "ff_restored"]
    ctl.reset()
    assert ad.ambient_c == ad.ambient0_c and ad.history == []


def test_no_adaptation_without_the_flag(default_model):
    _, model, lo, hi = default_model
    ctl = _ctl(model, False)
    assert ctl.adapt is None
    sp = 0.5 * (lo + hi)
    for _ in range(3000):
        out = ctl.update(sp, ctl.ff.predicted_tension_n + 1.0, True)
    assert out.u_ff_v > 0.0  # nothing fades without adaptation


@pytest.mark.parametrize("name", ["ambient_up", "ambient_down"])
def test_environment_change_mid_run(name):
    """Ambient 22 -> 40 C and back, in the middle of a 1/15 Hz run: FF+PI-P3 with adaptation
    never worse than PI-P3 alone by more than 5 % per cycle after the change; by the 5th cycle
    after it within 1.25x of a model freshly identified on the new plant; adaptation events
    produced. (The same bounds hold without adaptation: the README's adaptation table.)"""
    out = env.scenario(name, GAINS)
    nb = env.CYCLES_BEFORE
    pi, ad, fresh = out["pi-p3"], out["ff+pi-p3 adapt"], out["fresh"]
    fresh_rms = float(np.median(fresh[1:]))  # steady cycles of the fresh model
    for k in range(nb, len(ad)):
        assert ad[k] <= 1.05 * pi[k], (k, ad[k], pi[k])
    for k in range(nb + 4, len(ad)):
        assert ad[k] <= 1.25 * fresh_rms, (k, ad[k], fresh_rms)
    kinds = {e["kind"] for e in out["events"]}
    assert {"ff_faded", "ff_restored"} <= kinds


def test_forced_air_is_out_of_reach():
    """Still air -> forced air (280 W/m2K): the new set cannot be identified or tracked at
    all (7 V no longer swings the wire across its transformation); PI-P3 alone fails too."""
    with pytest.raises(RuntimeError, match="transformation"):
        env.identified(PlantParams(environment="forced-air"))


def test_parse_plant_change():
    assert parse_plant_change("t_s=60,ambient_c=40") == (60.0, {"ambient_c": 40.0})
    assert parse_plant_change("t_s=1, environment=forced-air") == (
        1.0,
        {"environment": "forced-air"},
    )
    for bad in ("ambient_c=40", "t_s=5", "t_s=x,ambient_c=1", "t_s=1,ambient_c", "t_s=-1,a=1"):
        with pytest.raises(ValueError, match="--plant-change"):
            parse_plant_change(bad)


def test_fleet_plant_change_at_run_time():
    """SimFleet.schedule_changes: at t_s the ambient steps for every set, the state is kept."""
    a = SimFleet(n_sets=4, membrane=False)
    b = SimFleet(n_sets=4, membrane=False)
    b.schedule_changes([(1.0, {"ambient_c": 40.0})])
    for _ in range(10):
        a.advance(np.zeros(4), 0.1)
        b.advance(np.zeros(4), 0.1)
    np.testing.assert_allclose(a.temperatures_c, b.temperatures_c)  # not yet
    for _ in range(100):
        a.advance(np.zeros(4), 0.1)
        b.advance(np.zeros(4), 0.1)
    assert np.all(b.temperatures_c > a.temperatures_c + 10.0)
    assert all(q.ambient_c == 40.0 for q in b.params)
    with pytest.raises((ValueError, TypeError)):
        b.schedule_changes([(2.0, {"no_such_field": 1.0})])


def test_cli_fleet_rejects_a_bad_plant_change():
    r = subprocess.run(
        [str(Path(sys.executable).with_name("sma-sim")), "fleet", "--fleet", "t", "--sets", "4",
         "--membrane-hz", "0", "--listen", "tcp/127.0.0.1:1", "--plant-change", "t_s=1"],
        capture_output=True, text=True, timeout=120, cwd=ROOT,
    )  # fmt: skip
    assert r.returncode != 0 and "--plant-change" in (r.stdout + r.stderr)


def test_loop_publishes_the_adaptation_events(default_model):
    """The agent's loop turns the adapter's transitions into events (kind info, detail.code
    ff_faded / ff_restored, with the residual figures): a step from rest to mid-range puts
    the measured tension far below the model's, then the loop catches up."""
    from actuator_agent.clock import SimClock
    from actuator_agent.daq.base import DaqConfig
    from actuator_agent.daq.sim import SimDaq
    from actuator_agent.runtime.loop import ControlLoop, LoopConfig

    _, model, lo, hi = default_model
    clk = SimClock()
    daq = SimDaq(DaqConfig(stuck_samples=50), clock=clk)
    daq.open()
    events = []
    ctl = Controller(
        ControllerConfig(kind="ff+pi-p3", ff_adapt=True, **GAINS["pi-p3"]), model, 0.01
    )
    loop = ControlLoop(
        daq, ctl, clk, LoopConfig(rate_hz=100.0), on_event=lambda *e: events.append(e)
    )
    loop.request("configure", "test")
    loop.request("arm")
    loop.setpoint_n = 0.5 * (lo + hi)
    loop.run(lambda: False, max_ticks=3000)
    codes = [d.get("code") for kind, _msg, _lvl, d in events if kind == "info"]
    assert "ff_faded" in codes and "ff_restored" in codes
    assert codes.index("ff_faded") < codes.index("ff_restored")
    faded = next(d for kind, _m, _l, d in events if kind == "info" and d.get("code") == "ff_faded")
    assert abs(faded["residual_n"]) > faded["bound_n"] and "ambient_est_c" in faded
