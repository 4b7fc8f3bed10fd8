"""Controller: FF gating (thesis 3.2), singular fallback, bad input, bang-bang, FF vs FB."""

from __future__ import annotations

import math

import pytest

from actuator_agent.control.controller import (
    FAULT_BAD_SENSOR,
    FAULT_BAD_SETPOINT,
    FAULT_FF_SINGULAR,
    KINDS,
    Controller,
    ControllerConfig,
)
from actuator_agent.control.output_stage import OutputLimits

DT = 0.01
NO_THERMAL = OutputLimits(max_temperature_c=None, slew_v_per_s=1e4)


class FakeFF:
    """Feedforward stand-in: returns a fixed u_ff, optionally reports a singular inverse."""

    def __init__(self, u_ff: float = 4.0, ok: bool = True) -> None:
        self.u_ff, self.ok = u_ff, ok
        self.observed: list[float] = []
        self.steps = 0

    def step(self, y_d: float) -> tuple[float, bool]:
        self.steps += 1
        return self.u_ff, self.ok

    def observe(self, u: float) -> None:
        self.observed.append(u)

    def reset(self) -> None:
        self.steps = 0


def _ctl(kind: str, ff: FakeFF | None = None, **kw) -> Controller:
    cfg = ControllerConfig(kind=kind, limits=NO_THERMAL, **kw)
    return Controller(cfg, None, DT, feedforward=ff)


def test_ff_gated_off_when_tension_above_setpoint():
    ff = FakeFF(4.0)
    c = _ctl("ff", ff)
    below = c.update(5.0, 4.0, True)
    assert below.u_ff_v == 4.0 and below.voltage_v == 4.0
    above = c.update(5.0, 6.0, True)
    assert above.u_ff_v == 0.0
    assert above.voltage_v == 1.0  # clamped to u_min: FF off, nothing else
    assert ff.steps == 2  # the inverse still advances (its state follows the reference)
    assert ff.observed == [4.0, 4.0]  # default: its state follows its own output


def test_ff_sync_applied_reports_the_real_voltage():
    ff = FakeFF(4.0)
    c = _ctl("ff+pi", ff, kp_v_per_n=1.0, ff_sync="applied")
    c.update(5.0, 4.0, True)
    c.update(5.0, 6.0, True)
    assert ff.observed == [5.0, 1.0]


def test_ff_gate_can_be_disabled():
    c = _ctl("ff", FakeFF(4.0), ff_gate=False)
    assert c.update(5.0, 6.0, True).u_ff_v == 4.0


def test_legacy_bool_gate_maps_to_hard_and_off():
    assert ControllerConfig(ff_gate=True).ff_gate == "hard"
    assert ControllerConfig(ff_gate=False).ff_gate == "off"
    with pytest.raises(ValueError, match="ff_gate"):
        ControllerConfig(ff_gate="soft")
    with pytest.raises(ValueError, match="ff_gate_band_n"):
        ControllerConfig(ff_gate="band", ff_gate_band_n=0.0)


def test_band_gate_switches_with_hysteresis():
    """Off only once y > sp + band, on again only once y <= sp: noise inside the band does
    not toggle it (the thesis' hard gate toggles on every crossing)."""
    c = _ctl("ff", FakeFF(4.0), ff_gate="band", ff_gate_band_n=0.1)
    seq = [(4.95, 4.0), (5.05, 4.0), (5.11, 0.0), (5.05, 0.0), (5.01, 0.0), (5.0, 4.0), (5.09, 4.0)]
    for y, want in seq:
        assert c.update(5.0, y, True).u_ff_v == want, y
    hard = _ctl("ff", FakeFF(4.0), ff_gate="hard")
    assert [hard.update(5.0, y, True).u_ff_v for y, _ in seq[:2]] == [4.0, 0.0]


def test_band_gate_starts_on_after_reset():
    c = _ctl("ff", FakeFF(4.0), ff_gate="band", ff_gate_band_n=0.1)
    assert c.update(5.0, 5.5, True).u_ff_v == 0.0
    c.reset()
    assert c.update(5.0, 5.05, True).u_ff_v == 4.0


def test_ramp_gate_fades_over_the_band():
    c = _ctl("ff", FakeFF(4.0), ff_gate="ramp", ff_gate_band_n=0.2)
    assert c.update(5.0, 4.9, True).u_ff_v == 4.0
    assert c.update(5.0, 5.0, True).u_ff_v == 4.0
    assert c.update(5.0, 5.1, True).u_ff_v == pytest.approx(2.0)
    assert c.update(5.0, 5.2, True).u_ff_v == 0.0
    assert c.update(5.0, 6.0, True).u_ff_v == 0.0


def test_default_gate_is_the_fade_gate_tied_to_the_gauge_noise():
    from actuator_agent.control.controller import fade_gate_for_noise

    cfg = ControllerConfig()
    assert cfg.ff_gate == "fade"
    # moving: 4 sigma wide, fully off 1 sigma above the setpoint; held: 3 sigma wide, off 6 sigma
    # above; sigma = the default set's 0.01 N
    assert cfg.ff_fade_width_n == pytest.approx(0.04)
    assert cfg.ff_fade_off_n == pytest.approx(0.01)
    assert cfg.ff_hold_width_n == pytest.approx(0.03)
    assert cfg.ff_hold_off_n == pytest.approx(0.06)
    assert fade_gate_for_noise(0.02) == pytest.approx(
        {
            "ff_fade_width_n": 0.08,
            "ff_fade_off_n": 0.02,
            "ff_hold_width_n": 0.06,
            "ff_hold_off_n": 0.12,
        }
    )
    for bad in (0.0, -1.0, math.nan, math.inf):
        with pytest.raises(ValueError, match="gauge_noise_n"):
            fade_gate_for_noise(bad)


def test_fade_gate_full_below_none_above_linear_between():
    """Moving mode (motion blend off): full FF at y <= sp + off - width, none at y >= sp +
    off, linear in between."""
    c = _ctl(
        "ff",
        FakeFF(4.0),
        ff_gate="fade",
        ff_fade_width_n=0.4,
        ff_fade_off_n=0.1,
        ff_motion_n_per_s=0.0,
    )
    for y, want in [
        (4.0, 4.0),
        (4.7, 4.0),  # sp + off - width
        (4.8, 3.0),
        (5.0, 1.0),  # at the setpoint: a quarter of the FF is left
        (5.1, 0.0),  # sp + off
        (6.0, 0.0),
    ]:
        assert c.update(5.0, y, True).u_ff_v == pytest.approx(want), y
    # it never adds effort: 0 <= u_ff_gated <= u_ff for any tension
    for y in (-5.0, 4.99, 5.0001, 50.0):
        assert 0.0 <= c.update(5.0, y, True).u_ff_v <= 4.0


def _ramp_setpoint(c: Controller, y_offset_n: float, rate_n_per_s: float, seconds: float):
    out = None
    for k in range(round(seconds / DT)):
        sp = 5.0 + rate_n_per_s * k * DT
        out = c.update(sp, sp + y_offset_n, True)
    return out


def test_fade_gate_held_setpoint_ignores_noise_moving_setpoint_fades():
    """On a held setpoint the gate stays fully open up to 3 sigma above it (gauge noise does
    not modulate the FF) and closes by 6 sigma; once the setpoint moves faster than
    ff_motion_n_per_s (low-passed over ff_motion_tau_s) the moving band applies."""
    sigma = 0.01
    c = _ctl("ff", FakeFF(4.0))  # defaults: sigma = 0.01 N
    held = _ramp_setpoint(c, 2 * sigma, 0.0, 1.0)
    assert held.u_ff_v == pytest.approx(4.0)  # 2 sigma above a held setpoint: full FF
    assert c.update(5.0, 5.0 + 4.5 * sigma, True).u_ff_v == pytest.approx(2.0)
    assert c.update(5.0, 5.0 + 6 * sigma, True).u_ff_v == 0.0
    c.reset()
    moving = _ramp_setpoint(c, 2 * sigma, 0.2, 30.0)  # 0.2 N/s for 30 s: motion saturated
    assert moving.u_ff_v == 0.0  # 2 sigma above a moving setpoint: off (moving off = 1 sigma)
    below = _ramp_setpoint(c, -sigma, 0.2, 1.0)
    assert below.u_ff_v == pytest.approx(4.0 * 2 / 4)  # halfway down the 4 sigma band
    # slow motion blends: 0.025 N/s is half of ff_motion_n_per_s
    c.reset()
    half = _ramp_setpoint(c, 2 * sigma, 0.025, 40.0)
    assert half.u_ff_v == pytest.approx(0.5 * 4.0, abs=0.05)
    # reset (and re-arming) forgets the motion: back to the held band
    c.reset()
    assert c.update(5.0, 5.0 + 2 * sigma, True).u_ff_v == pytest.approx(4.0)


def test_fade_gate_parameters_are_validated():
    for kw, key in [
        ({"ff_fade_width_n": 0.0}, "ff_fade_width_n"),
        ({"ff_fade_width_n": math.inf}, "ff_fade_width_n"),
        ({"ff_fade_width_n": True}, "ff_fade_width_n"),
        ({"ff_fade_off_n": -0.01}, "ff_fade_off_n"),
        ({"ff_fade_width_n": 0.04, "ff_fade_off_n": 0.05}, "ff_fade_off_n"),
        ({"ff_fade_off_n": math.nan}, "ff_fade_off_n"),
        ({"ff_hold_width_n": 0.0}, "ff_hold_width_n"),
        ({"ff_hold_off_n": -1.0}, "ff_hold_off_n"),
        ({"ff_motion_n_per_s": -0.1}, "ff_motion_n_per_s"),
        ({"ff_motion_n_per_s": math.inf}, "ff_motion_n_per_s"),
        ({"ff_motion_tau_s": 0.0}, "ff_motion_tau_s"),
        ({"ff_motion_tau_s": "5"}, "ff_motion_tau_s"),
    ]:
        with pytest.raises(ValueError, match=key):
            ControllerConfig(**kw)
    d = ControllerConfig(ff_fade_width_n=0.05, ff_fade_off_n=0.02).to_dict()
    back = ControllerConfig.from_dict(d)
    assert (back.ff_fade_width_n, back.ff_fade_off_n) == (0.05, 0.02)


def test_fade_gate_nan_tension_is_still_a_bad_sensor():
    c = _ctl("ff+pi-p3", FakeFF(4.0), kp_v_per_n=1.0, ki_v_per_ns=1.0)
    out = c.update(5.0, math.nan, True)
    assert out.voltage_v == 0.0 and FAULT_BAD_SENSOR in out.faults


def test_observer_keeps_the_physical_wire_for_a_fitted_thermal_model():
    """A temperature model's fitted tau (gain held nominal) must not rescale the observer's
    convection: with tau 9.4 s it predicted 150 C at 3 V and derated every tick. Without an
    identified thermal model the observer is the stated conservative one (issue 13: never
    silently still air), here the vacuum one since nothing is stated."""
    from actuator_agent.hysteresis.maxwell import MaxwellModel
    from actuator_agent.hysteresis.thermal import ThermalParams
    from actuator_agent.model.set_model import SetModel
    from actuator_agent.model.wire_thermal import ObserverParams

    sm = SetModel(MaxwellModel.classical([0.1], [1.0]), "temperature", None, ThermalParams(9.4))
    c = Controller(ControllerConfig(kind="ff+pi"), sm, DT)
    assert c.stage.observer.params == ObserverParams.conservative()
    assert "no stated environment" in c.thermal_note


def test_singular_inverse_falls_back_to_feedback():
    c = _ctl("ff+pi", FakeFF(4.0, ok=False), kp_v_per_n=1.0)
    out = c.update(5.0, 3.0, True)
    assert FAULT_FF_SINGULAR in out.faults
    assert out.u_ff_v == 0.0
    assert out.u_fb_v == pytest.approx(2.0)
    assert out.voltage_v == pytest.approx(2.0)


def test_nan_ff_is_treated_as_singular():
    c = _ctl("ff+pi", FakeFF(math.nan), kp_v_per_n=1.0)
    out = c.update(5.0, 3.0, True)
    assert FAULT_FF_SINGULAR in out.faults and math.isfinite(out.voltage_v)


def test_ff_plus_fb_sum():
    c = _ctl("ff+pi-p3", FakeFF(2.0), kp_v_per_n=1.0, kt_v_per_n3=0.5)
    out = c.update(5.0, 4.0, True)
    assert out.u_fb_v == pytest.approx(1.0 + 0.5)
    assert out.voltage_v == pytest.approx(3.5)


@pytest.mark.parametrize(
    "tension", [math.nan, math.inf, -math.inf, 1e9, -1e9, None, "3.0", True, float("nan")]
)
def test_bad_sensor_gives_zero_volts(tension):
    c = _ctl("ff+pi", FakeFF(3.0), kp_v_per_n=1.0)
    c.update(5.0, 3.0, True)
    out = c.update(5.0, tension, True)
    assert out.voltage_v == 0.0 and out.faults == (FAULT_BAD_SENSOR,)


@pytest.mark.parametrize("sp", [math.nan, math.inf, None, "5"])
def test_bad_setpoint_gives_zero_volts(sp):
    c = _ctl("pi", kp_v_per_n=1.0)
    out = c.update(sp, 3.0, True)
    assert out.voltage_v == 0.0 and out.faults == (FAULT_BAD_SETPOINT,)


def test_not_armed_is_zero_and_rearm_is_bumpless():
    c = _ctl("pi", kp_v_per_n=0.0, ki_v_per_ns=10.0)
    for _ in range(50):
        c.update(5.0, 4.0, True)
    assert c.pid.integral_v > 1.0
    assert c.update(5.0, 4.0, False).voltage_v == 0.0
    # re-arming starts the integral from zero, not from the old value
    out = c.update(5.0, 5.0, True)
    assert out.u_fb_v == pytest.approx(0.0)


def test_bang_bang_is_the_relay_floor():
    c = _ctl("bang-bang")
    assert c.update(5.0, 4.9, True).voltage_v == 7.0
    assert c.update(5.0, 5.1, True).voltage_v == 1.0


def test_ff_kind_without_model_is_a_config_error():
    with pytest.raises(ValueError, match="model"):
        Controller(ControllerConfig(kind="ff+pi"), None, DT)


def test_config_roundtrip_and_errors():
    cfg = ControllerConfig(kind="pi-p3", kp_v_per_n=2.0, kt_v_per_n3=0.3)
    assert ControllerConfig.from_dict(cfg.to_dict()) == cfg
    with pytest.raises(ValueError, match="kind"):
        ControllerConfig(kind="lqr")
    with pytest.raises(ValueError, match="bogus"):
        ControllerConfig.from_dict({"bogus": 1})
    with pytest.raises(ValueError, match="kp_v_per_n"):
        ControllerConfig.from_dict({"kp_v_per_n": "fast"})
    with pytest.raises(ValueError, match="kp_v_per_n"):
        ControllerConfig(kp_v_per_n=-1.0)


def test_terms_outside_kind_are_ignored():
    cfg = ControllerConfig(kind="pi", kt_v_per_n3=5.0, kd_v_s_per_n=5.0)
    g = cfg.pid_gains()
    assert g.kt_v_per_n3 == 0.0 and g.kd_v_s_per_n == 0.0
    assert ControllerConfig(kind="pid-p3", kt_v_per_n3=5.0).pid_gains().kt_v_per_n3 == 5.0


def test_every_kind_constructs():
    for kind in KINDS:
        c = _ctl(kind, FakeFF(3.0), kp_v_per_n=1.0)
        out = c.update(5.0, 4.0, True)
        assert 1.0 <= out.voltage_v <= 7.0


@pytest.mark.slow
def test_feedforward_improves_tracking_on_the_simulated_plant():
    """Identified model (the experiment's default), same PI gains, 1/15 Hz sine."""
    import numpy as np

    from actuator_agent.lab.closed_loop import rms, run_closed_loop, sine_reference
    from actuator_agent.lab.experiment import (
        ExperimentConfig,
        identification_run,
        identify_model,
        reference_range,
    )
    from sim.plant import SmaPlant

    cfg = ExperimentConfig()
    rec = identification_run(cfg)
    lo, hi = reference_range(rec, cfg.range_frac)
    model, _ = identify_model(cfg, rec)
    t = np.arange(3000) * DT
    ref = sine_reference(1 / 15, t, lo, hi)
    # the set's wire stated as the observer (the model has no identified thermal model, and
    # the vacuum fallback would derate both rows alike)
    from actuator_agent.model.wire_thermal import ObserverParams

    gains = {"kp_v_per_n": 7.5, "ki_v_per_ns": 6.8, "observer": ObserverParams(ambient_c=22.0)}
    err = {}
    for kind in ("pi", "ff+pi"):
        ctl = Controller(ControllerConfig(kind=kind, **gains), model, DT)
        r = run_closed_loop(ctl, SmaPlant(seed=4), ref)
        err[kind] = rms((r["true_tension_n"] - ref)[1500:])
        assert r["voltage_v"].max() <= 7.0
    assert err["ff+pi"] < 0.6 * err["pi"]


def test_rebuilt_controller_keeps_the_wire_temperature_estimate():
    """configure / identification build a new controller for the same wire: its estimate
    starts where the old one was, not at ambient."""
    old = Controller(ControllerConfig(kind="pi", kp_v_per_n=0.8, ki_v_per_ns=0.5), None, 0.01)
    for _ in range(2000):
        old.update(12.0, 1.0, True)
    assert old.stage.temperature_c > 120.0
    new = Controller(ControllerConfig(kind="pi-p3", kp_v_per_n=0.8, ki_v_per_ns=0.5), None, 0.01)
    assert new.stage.temperature_c == new.stage.observer.params.ambient_c  # a fresh estimate
    new.carry_thermal_state(old)
    assert new.stage.temperature_c == pytest.approx(old.stage.temperature_c)
