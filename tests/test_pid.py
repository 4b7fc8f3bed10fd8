"""PI / PI-P3 / PID law: terms, anti-windup on the output clamp, bumpless start."""

from __future__ import annotations

import math

import pytest

from actuator_agent.control.output_stage import OutputLimits, OutputStage
from actuator_agent.control.pid import Pid, PidGains

DT = 0.01


def test_proportional_integral_and_cubic_terms():
    pid = Pid(PidGains(kp_v_per_n=2.0, ki_v_per_ns=0.5, kt_v_per_n3=0.1), DT)
    u1 = pid.update(1.0, 0.0)
    assert u1 == pytest.approx(2.0 + 0.5 * DT + 0.1)
    u2 = pid.update(1.0, 0.0)
    assert u2 == pytest.approx(2.0 + 2 * 0.5 * DT + 0.1)
    # cubic term is odd
    pid.reset()
    assert pid.update(-2.0, 0.0) == pytest.approx(-4.0 - 0.5 * 2 * DT - 0.8)


def test_integral_converges_to_constant_error_ramp():
    pid = Pid(PidGains(ki_v_per_ns=1.0), DT)
    for _ in range(100):
        u = pid.update(0.5, 0.0)
    assert u == pytest.approx(0.5 * 100 * DT)


def test_bumpless_start_preset_and_no_derivative_kick():
    pid = Pid(PidGains(kp_v_per_n=1.0, ki_v_per_ns=1.0, kd_v_s_per_n=5.0), DT)
    pid.reset(u_fb_v=2.5)
    # zero error, first sample: no derivative (no previous measurement), integral preset
    assert pid.update(0.0, 3.0) == pytest.approx(2.5)
    # a setpoint step changes the error but not the measurement: no derivative kick
    u = pid.update(1.0, 3.0)
    assert u == pytest.approx(1.0 + 2.5 + DT)


def test_filtered_derivative_on_measurement():
    g = PidGains(kd_v_s_per_n=1.0, derivative_tau_s=0.05)
    pid = Pid(g, DT)
    pid.update(0.0, 0.0)
    outs = [pid.update(0.0, 0.01 * (k + 1)) for k in range(200)]  # y ramps at 1 N/s
    # steady derivative of a 1 N/s ramp: -Kd * 1 = -1 V, reached through the filter
    assert outs[-1] == pytest.approx(-1.0, rel=1e-3)
    assert abs(outs[0]) < 0.5  # filtered, not the raw difference


def _run_saturated(mode: str) -> tuple[float, list[float]]:
    """Drive a PI into the clamp for 5 s, then reverse the error; return integral + outputs."""
    pid = Pid(PidGains(kp_v_per_n=1.0, ki_v_per_ns=2.0, antiwindup=mode, tracking_tau_s=0.1), DT)
    stage = OutputStage(OutputLimits(max_temperature_c=None))
    for _ in range(500):
        u = pid.update(5.0, 0.0)
        v = stage.apply(u, True, DT)
        pid.unwind(u - v)
    integ = pid.integral_v
    outs = []
    for _ in range(100):
        u = pid.update(-0.5, 0.0)
        v = stage.apply(u, True, DT)
        pid.unwind(u - v)
        outs.append(v)
    return integ, outs


@pytest.mark.parametrize("mode", ["conditional", "back-calculation"])
def test_antiwindup_keeps_integral_bounded_and_recovers_fast(mode):
    integ, outs = _run_saturated(mode)
    # Kp e alone already saturates the 7 V clamp: without anti-windup the integral would be
    # 2 * 5 * 5 = 50 V; with it the integral stays at a few volts.
    assert integ < 7.0
    # after the error reverses, the output leaves the upper clamp within 0.5 s
    assert min(outs[:50]) < 7.0


def test_without_unwind_the_integral_winds_up():
    """The control experiment for the test above: no unwind -> integral hits its limit."""
    pid = Pid(PidGains(kp_v_per_n=1.0, ki_v_per_ns=2.0, integral_limit_v=1e3), DT)
    for _ in range(500):
        pid.update(5.0, 0.0)
    assert pid.integral_v == pytest.approx(50.0)


def test_error_clip_keeps_output_finite():
    pid = Pid(PidGains(kp_v_per_n=1.0, kt_v_per_n3=1.0), DT)
    assert math.isfinite(pid.update(1e300, 0.0))


def test_set_gains_is_bumpless():
    pid = Pid(PidGains(kp_v_per_n=1.0, ki_v_per_ns=1.0), DT)
    for _ in range(100):
        pid.update(1.0, 0.0)
    before = pid.integral_v
    pid.set_gains(PidGains(kp_v_per_n=1.0, ki_v_per_ns=10.0))
    assert pid.update(0.0, 0.0) == pytest.approx(before)


@pytest.mark.parametrize(
    "kw",
    [
        {"kp_v_per_n": -1.0},
        {"ki_v_per_ns": math.nan},
        {"kt_v_per_n3": math.inf},
        {"antiwindup": "none"},
        {"derivative_tau_s": 0.0},
    ],
)
def test_bad_gains_rejected_with_name(kw):
    with pytest.raises(ValueError, match=next(iter(kw))):
        PidGains(**kw)
