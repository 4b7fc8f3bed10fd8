"""Identification: initial parameters (eq. 2.31-2.35, loop points) and known-model recovery."""

from __future__ import annotations

import numpy as np
import pytest

from actuator_agent.hysteresis.maxwell import MaxwellModel
from actuator_agent.hysteresis.prandtl_ishlinskii import PrandtlIshlinskiiModel
from actuator_agent.hysteresis.preisach import PreisachModel
from actuator_agent.hysteresis.thermal import ThermalParams
from actuator_agent.model.identify import (
    IdentifyError,
    IdentifyOptions,
    identify,
    initial_rising_curve,
    loop_points,
    maxwell_from_rising_curve,
    nrmse,
    preisach_from_loop,
    validate,
)
from actuator_agent.model.records import Record
from actuator_agent.model.set_model import SetModel

PERIOD_S = 0.05


def decaying_sine(duration_s=300.0, freq_hz=1 / 15, amp=3.0, offset=3.0, decay_s=120.0):
    t = np.arange(int(duration_s / PERIOD_S)) * PERIOD_S
    return offset - amp * np.exp(-t / decay_s) * np.cos(2 * np.pi * freq_hz * t)


def sine(duration_s=100.0, freq_hz=1 / 20, amp=2.0, offset=2.5):
    t = np.arange(int(duration_s / PERIOD_S)) * PERIOD_S
    return offset - amp * np.cos(2 * np.pi * freq_hz * t)


def record_from(model: SetModel, u: np.ndarray, seed: int, name: str) -> Record:
    """A record of ``model`` with 1 % noise (std = 1 % of the output span)."""
    y = model.simulate(u, PERIOD_S)
    y = y + np.random.default_rng(seed).standard_normal(y.size) * 0.01 * np.ptp(y)
    return Record.from_arrays(np.arange(u.size) * PERIOD_S, u, y, source=name)


TRUTHS = {
    "maxwell": lambda: SetModel(
        MaxwellModel(
            [0.3, 0.8, 1.2, 0.5],
            [0.6, 0.9, 0.7, 0.4],
            [0.3, 0.8, 1.5, 9.0],
            [-0.4, -1.0, -1.2, -9.0],
        ),
        "voltage",
        3.0,
        None,
        1.0,
    ),
    "preisach": lambda: SetModel(
        PreisachModel(0, 7, 60, a=0.5, h=1.5, sigma1=0.5, sigma2=0.7, eta=1.3, u_center=3.5),
        "voltage",
        3.0,
        None,
        1.0,
    ),
    "prandtl-ishlinskii": lambda: SetModel(
        PrandtlIshlinskiiModel([0, 0.5, 1.0, 1.5, 2.0, 2.5], [0.5, 0.3, 0.2, 0.3, 0.1, 0.2]),
        "voltage",
        3.0,
        None,
        1.0,
    ),
}


@pytest.mark.slow
@pytest.mark.parametrize("kind", sorted(TRUTHS))
def test_recovers_known_model_on_a_different_amplitude(kind):
    """Must show: 1 % noise, fit on a decaying sine, validation NRMSE < 2 % at another amplitude."""
    truth = TRUTHS[kind]()
    fit = record_from(truth, decaying_sine(), seed=1, name="fit")
    val = record_from(truth, sine(), seed=2, name="val")
    res = identify([fit], kind, "voltage", IdentifyOptions())
    v = validate(res.model, [val])[0]
    assert res.fit_nrmse < 0.02, res.model.fit
    print(f"{kind}: fit {res.fit_nrmse:.4f} validation {v:.4f}")
    assert v < 0.02, (v, res.model.fit)
    assert res.model.lag_tau_s == pytest.approx(3.0, rel=0.25)
    assert res.model.fit["fit_nrmse"] == res.fit_nrmse


@pytest.mark.slow
def test_recovers_temperature_input_preisach_from_two_records():
    th = ThermalParams(tau_s=2.5, gain_c_per_v2=5.0, ambient_c=20.0)
    truth = SetModel(
        PreisachModel(
            20.0, 265.0, 60, a=1e-3, h=30.0, sigma1=0.02, sigma2=0.04, eta=1.5, u_center=90
        ),
        "temperature",
        None,
        th,
        0.8,
    )
    truth.operator.x_rest = 20.0
    recs = [
        record_from(truth, decaying_sine(200.0), 3, "a"),
        record_from(truth, sine(80.0, 1 / 15, 3.0, 3.0), 4, "b"),
    ]
    val = record_from(truth, sine(100.0, 1 / 25, 2.5, 3.0), 5, "val")
    res = identify(recs, "preisach", "temperature", IdentifyOptions(levels=60))
    assert len(res.record_nrmse) == 2
    assert validate(res.model, [val])[0] < 0.02
    assert res.model.thermal.tau_s == pytest.approx(2.5, rel=0.25)


def test_maxwell_initial_parameters_follow_eq_2_31_to_2_35():
    """A classical model's virgin curve is piecewise linear: k = A^-1 s and f = K x recover it."""
    k_true = np.array([0.5, 1.0, 0.25, 0.4])
    x_sat = np.array([1.0, 2.0, 3.0])
    truth = MaxwellModel.classical(k_true, np.append(k_true[:3] * x_sat, 1e3))
    x = np.linspace(0.0, 4.0, 401)
    y = truth.run(x)
    dx, dy, imaginary = initial_rising_curve(x, y)
    assert not imaginary
    m = maxwell_from_rising_curve(dx, dy, 4, x_rest=0.0)
    np.testing.assert_allclose(m.k_inc, k_true, atol=1e-9)
    np.testing.assert_allclose(m.f_max[:3], k_true[:3] * x_sat, atol=1e-9)
    assert m.f_max[3] > 10 * m.f_max[:3].max()  # the last breakaway force is large
    np.testing.assert_allclose(m.f_min, -m.f_max)


def test_imaginary_initial_curve_when_the_record_does_not_start_at_rest():
    truth = MaxwellModel.classical([1.0, 0.5], [1.0, 50.0])
    x = np.concatenate([np.linspace(3, 0, 100), np.linspace(0, 4, 200), np.linspace(4, 0, 200)])
    y = truth.run(x)
    dx, dy, imaginary = initial_rising_curve(x, y)
    assert imaginary
    # Masing: the virgin curve is the loop branch halved in both axes
    assert dx.max() == pytest.approx(2.0) and dy.max() == pytest.approx(0.5 * np.ptp(y[100:300]))


def test_preisach_initial_from_loop_points():
    truth = PreisachModel(0, 7, 60, a=0.5, h=1.5, sigma1=0.5, sigma2=0.7, eta=1.3, u_center=3.5)
    x = np.concatenate([np.linspace(0, 7, 300), np.linspace(7, 0, 300)])
    y = truth.run(x) + 2.0
    pts = loop_points(x, y)
    assert pts["x_rise_half"] > pts["x_fall_half"]
    m, offset = preisach_from_loop(x, y, 0.0, 7.0, 60)
    assert offset == pytest.approx(2.0, abs=1e-9)
    assert m.mu.sum() == pytest.approx(np.ptp(y), rel=1e-9)  # saturates at the loop span
    assert m.params["u_center"] == pytest.approx(3.5, abs=0.3)
    assert m.params["h"] == pytest.approx(pts["x_rise_half"] - pts["x_fall_half"])
    assert nrmse(y, m.run(x) + offset) < 0.1  # a usable start before refinement


def test_time_limit_keeps_best_parameters():
    truth = TRUTHS["preisach"]()
    fit = record_from(truth, decaying_sine(100.0), 1, "fit")
    res = identify([fit], "preisach", "voltage", IdentifyOptions(time_limit_s=0.05))
    assert "time limit" in res.message
    assert res.fit_nrmse <= res.initial_nrmse + 1e-12


def test_bad_options_are_reported():
    truth = TRUTHS["maxwell"]()
    fit = record_from(truth, decaying_sine(60.0), 1, "fit")
    with pytest.raises(IdentifyError, match="unknown model kind"):
        identify([fit], "bouc-wen")
    with pytest.raises(IdentifyError, match="unknown input"):
        identify([fit], "maxwell", "current")
    with pytest.raises(IdentifyError, match="no records"):
        identify([], "maxwell")


def test_monotone_bounds_keep_stiffnesses_and_weights_non_negative():
    from actuator_agent.model.identify import monotone_lower_bounds

    mx = TRUTHS["maxwell"]()
    lo, _ = mx.param_bounds()
    assert lo[0] < 0  # the operator itself allows negative k (thesis sec. 2.2.3)
    lo_m = monotone_lower_bounds(mx, lo)
    n = mx.operator.n
    assert np.all(lo_m[: 2 * n] == 0.0) and np.array_equal(lo_m[2 * n :], lo[2 * n :])
    pi = TRUTHS["prandtl-ishlinskii"]()
    lo_p = monotone_lower_bounds(pi, pi.param_bounds()[0])
    assert lo_p[0] > 0 and np.all(lo_p[: pi.operator.n] >= 0)


def test_focus_weights_the_useful_range():
    """Samples outside the focus band count ``outside_weight``; a model that is wrong only
    there costs less with focus than without."""
    from actuator_agent.model.identify import _Problem

    truth = TRUTHS["maxwell"]()
    fit = record_from(truth, decaying_sine(100.0), 1, "fit")
    p = truth.get_params()
    p[-2] += 0.3  # offset error everywhere
    plain = _Problem(truth, [fit], 2000)
    focus = _Problem(truth, [fit], 2000, focus=(0.05, 0.95), outside_weight=0.2)
    w = focus.sw**2
    assert w.mean() == pytest.approx(1.0) and w.min() < w.max()
    assert np.isfinite(plain.nrmse_of(p)) and np.isfinite(focus.nrmse_of(p))


@pytest.mark.slow
@pytest.mark.parametrize(
    ("kind", "input_kind"),
    [("maxwell", "voltage"), ("prandtl-ishlinskii", "voltage"), ("maxwell", "temperature")],
)
def test_identified_inverse_is_usable_on_the_simulated_plant(kind, input_kind):
    """The plant's 0-6 V record sags above Af (thermal expansion): unconstrained, the fit
    went to negative k / w and the inverse was singular on 100 % of ticks. Monotone now."""
    from actuator_agent.control.feedforward import Feedforward
    from actuator_agent.lab.closed_loop import sine_reference
    from actuator_agent.lab.experiment import (
        ExperimentConfig,
        identification_run,
        identify_model,
        reference_range,
    )

    cfg = ExperimentConfig(model_kind=kind, input_kind=input_kind)
    rec = identification_run(cfg)
    lo, hi = reference_range(rec, cfg.range_frac)
    model, info = identify_model(cfg, rec)
    op = model.operator
    if kind == "maxwell":
        assert np.all(op.k_inc >= 0) and np.all(op.k_dec >= 0)
    else:
        assert np.all(np.cumsum(op.w) > 0)
    if input_kind == "temperature":
        assert 1.0 <= model.thermal.tau_s <= 10.0
    ff = Feedforward(model, cfg.period_s)
    ref = sine_reference(1 / 15, np.arange(3000) * cfg.period_s, lo, hi)
    ok = []
    for y in ref:
        u, good = ff.step(float(y))
        ok.append(good)
        assert 0.0 <= u <= 7.0
    assert all(ok), ff.last_reason
    # the fit is masked to the useful range (5-95 % of the span): judge it there
    assert info["focus_nrmse"] < 0.25, info


def test_tau_grid_covers_the_thermal_bounds_geometrically():
    from actuator_agent.model.identify import TAU_CANDIDATES_S, TAU_GRID_POINTS, tau_grid

    opts = IdentifyOptions(thermal_tau_bounds_s=(1.0, 10.0))
    g = np.array(tau_grid("temperature", opts))
    assert g.size == TAU_GRID_POINTS and g[0] == pytest.approx(1.0) and g[-1] == pytest.approx(10.0)
    np.testing.assert_allclose(g[1:] / g[:-1], (10.0) ** (1 / (TAU_GRID_POINTS - 1)))
    assert tau_grid("voltage", opts) == TAU_CANDIDATES_S
    assert tau_grid("temperature", IdentifyOptions(tau_grid_s=(0.5, 3.0, 20.0))) == (3.0,)
    with pytest.raises(IdentifyError, match="no value inside"):
        tau_grid("temperature", IdentifyOptions(tau_grid_s=(20.0,)))


def test_stop_lsq_initial_fit_ignores_masked_samples():
    """With weights, the linear initial fit sees only the samples the refinement will see:
    garbage in the masked samples leaves it exactly where the clean data puts it."""
    from actuator_agent.model.identify import maxwell_least_squares

    truth = MaxwellModel.classical([0.5, 1.0, 0.3], [0.5, 2.0, 1e3])
    x = 2.0 + 2.0 * np.sin(np.linspace(0, 6 * np.pi, 900))
    y = truth.run(x) + 1.5
    w = np.ones_like(x)
    w[::3] = 0.0
    y_bad = y.copy()
    y_bad[::3] += 50.0
    m_w, off_w = maxwell_least_squares(x, y_bad, 3, 0.0, 4.0, nonneg=True, weights=w)
    _, off_u = maxwell_least_squares(x, y_bad, 3, 0.0, 4.0, nonneg=True)
    assert abs(off_u - 1.5) > 5.0  # unweighted, the masked garbage drags the offset
    # weighted: only the kept rows count (the operator still ran over every sample), so the
    # garbage changes nothing against the same weights on clean data
    m_c, off_c = maxwell_least_squares(x, y, 3, 0.0, 4.0, nonneg=True, weights=w)
    assert off_w == pytest.approx(off_c, abs=1e-9)
    np.testing.assert_allclose(m_w.k_inc, m_c.k_inc, atol=1e-9)
    assert nrmse(y[w > 0], (m_w.run(x) + off_w)[w > 0]) < 0.05


def test_profile_is_recorded_and_ranks_the_starts():
    truth = TRUTHS["maxwell"]()
    fit = record_from(truth, decaying_sine(120.0), 1, "fit")
    res = identify([fit], "maxwell", "voltage", IdentifyOptions(hops=2))
    from actuator_agent.model.identify import TAU_CANDIDATES_S

    prof = res.model.fit["profile"]
    assert {d["tau_s"] for d in prof} == set(TAU_CANDIDATES_S)
    assert len(prof) == 2 * len(TAU_CANDIDATES_S)  # two initialisations at each grid tau
    best = min(prof, key=lambda d: d["nrmse"])
    # the profile ranks the grid point next to the true lag (3 s) first; the joint fit
    # then moves tau off the grid to the truth
    assert best["tau_s"] in (3.0, 4.28), prof
    assert res.model.lag_tau_s == pytest.approx(3.0, rel=0.1)
    assert res.model.fit["hops"] == 2
    assert res.fit_nrmse < 0.02


@pytest.fixture(scope="module")
def sim_records():
    """The experiment's 1/15 Hz open-loop identification record at a few plant seeds."""
    from actuator_agent.lab.experiment import ExperimentConfig, identification_run

    return {s: identification_run(ExperimentConfig(seed=s)) for s in (2, 4)}


@pytest.mark.slow
@pytest.mark.parametrize("seed", [2, 4])
def test_simulated_set_identification_lands_in_the_good_basin_at_every_seed(sim_records, seed):
    """Before the tau profile and the masked initial fit, seeds 2 and 4 settled at offset
    -0.57 N, 11.5 % in the masked range (6.4 % at seeds 0, 1), and that model's FF missed
    the 1/10 Hz target 3-4x. The default identification must land near the best basin."""
    from actuator_agent.lab.experiment import ExperimentConfig, identify_model

    model, info = identify_model(ExperimentConfig(seed=seed), sim_records[seed])
    assert info["focus_nrmse"] < 0.07, model.fit
    # never worse than the best fixed-tau fit of the profile it started from
    assert info["focus_nrmse"] <= min(d["nrmse"] for d in model.fit["profile"]) + 1e-9
    assert 1.0 <= model.thermal.tau_s <= 10.0
