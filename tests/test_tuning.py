"""Gain tuning for feedback alone under the command-noise bound (std of u <= 0.1 V)."""

from __future__ import annotations

import pytest

from actuator_agent.lab.closed_loop import StepSpec
from actuator_agent.lab.tuning import TuningConfig, check_noise, tune_feedback

# a reduced but representative set-up: the thesis range of the default plant, shorter runs
CFG = TuningConfig(
    lo_n=1.6,
    hi_n=8.0,
    step=StepSpec(up_at_s=2.0, down_at_s=20.0, duration_s=38.0),
    sine_periods=1.0,
    probe_settle_s=10.0,
    probe_window_s=10.0,
    max_evals=16,
)


@pytest.fixture(scope="module")
def tuned_pi():
    return tune_feedback("pi", CFG)


@pytest.mark.slow
def test_tuned_gains_respect_the_noise_bound_on_other_noise(tuned_pi):
    assert tuned_pi.best.feasible
    assert tuned_pi.best.noise_std_v <= 0.1 * CFG.margin
    for seed in (21, 22):
        assert check_noise("pi", tuned_pi.gains, CFG, seed) <= 0.1


@pytest.mark.slow
def test_tuning_beats_a_timid_controller(tuned_pi):
    """The search does something: the tuned cost is below the grid's most timid point."""
    timid = [e for e in tuned_pi.history if e.gains["kp_v_per_n"] == 1.0]
    assert timid and tuned_pi.best.cost < min(e.cost for e in timid)


@pytest.mark.slow
def test_without_the_bound_the_optimum_is_a_noisy_relay(tuned_pi):
    free = tune_feedback(
        "pi", TuningConfig(**{**CFG.__dict__, "noise_bound_v": None, "max_evals": 12})
    )
    # much higher proportional gain, and it turns gauge noise into command chatter
    assert free.gains["kp_v_per_n"] > 2.0 * tuned_pi.gains["kp_v_per_n"]
    assert free.best.noise_std_v > 0.1


@pytest.mark.slow
def test_p3_tuning_starts_from_pi_and_stays_feasible(tuned_pi):
    res = tune_feedback(
        "pi-p3", TuningConfig(**{**CFG.__dict__, "max_evals": 8}), start=tuned_pi.gains
    )
    assert res.best.feasible and "kt_v_per_n3" in res.gains
    assert res.best.cost <= tuned_pi.best.cost * 1.05


def test_bad_config_rejected():
    with pytest.raises(ValueError, match="lo_n"):
        TuningConfig(lo_n=5.0, hi_n=1.0)
    with pytest.raises(ValueError, match="kind"):
        tune_feedback("lqr", CFG)
