"""The thesis experiment (Table 3.1) on the default simulated set: the Must-show targets.

One default run (identify a Maxwell model on the estimated wire temperature from the 1/15 Hz
open-loop record, tune feedback alone under the noise bound, default fade gate, 36 runs) is
shared by every test here, with the FF rows also run with the thesis' hard gate (12 runs).
Every target of issue 4 is a plain assertion on the default; the thesis gate is kept as an
option and compared (it misses 1/50 Hz and chatters more: asserted as what was measured).
A second whole run at plant seed 4 checks the targets do not hang on a lucky identification.
"""

from __future__ import annotations

import json
import math

import pytest

from actuator_agent.lab.experiment import (
    COLUMNS,
    CONTROLLERS,
    FREQ_KEYS,
    ExperimentConfig,
    run_experiment,
)

pytestmark = pytest.mark.slow


@pytest.fixture(scope="module")
def res():
    return run_experiment(ExperimentConfig(alt_gates=("hard",)))


def _red(res, ff, fb, col):
    return res.reduction(ff, fb, col)


def test_table_shape_and_sanity(res):
    assert set(res.rms_n) == set(CONTROLLERS)
    for row in CONTROLLERS:
        assert list(res.rms_n[row]) == list(COLUMNS)
        for col in COLUMNS:
            v = res.rms_n[row][col]
            assert math.isfinite(v) and v > 0
            assert res.nrmse[row][col] == pytest.approx(v / res.tension_span_n)
    assert FREQ_KEYS == ("0.1", "0.0667", "0.05", "0.04", "0.02")
    assert 3.0 < res.tension_span_n < 12.0
    # the tuned gains are the feedback-alone ones, reused by the FF rows
    assert set(res.gains) == {"pi", "pi-p3"}
    for k in ("pi", "pi-p3"):
        assert res.tuning[k]["feasible"] and res.tuning[k]["noise_std_v"] <= 0.1
    # the observer kept every run below the wire's damage temperature
    assert max(res.extra["max_temperature_c"].values()) < 200.0
    # every row (sines, step and holds) and the identification: the true wire below the
    # damage limit, and the set's identified observer within 10 C RMS / 25 C of it
    for row, st in res.extra["rows"].items():
        assert st["over_temperature_samples"] == 0, row
        assert st["max_wire_temperature_c"] < 200.0, row
        assert st["observer_error_c_rms"] <= 10.0 and st["observer_error_c_max"] <= 25.0, row
        assert 0.0 < st["max_command_v"] <= 7.0
    assert res.model["max_wire_temperature_c"] < 200.0
    assert res.model["thermal"]["convection_w_m2_k"] == pytest.approx(80.0, rel=0.1)
    # the identified inverse was trusted on every tick (no singular fallback to FB alone)
    assert res.model["kind"] == "maxwell" and res.model["input_kind"] == "temperature"
    ff_faults = {k: v for k, v in res.extra["fault_ticks"].items() if k.startswith("ff+")}
    assert sum(ff_faults.values()) == 0, ff_faults


def test_feedforward_lowers_rms_by_half_at_1_15_hz(res):
    assert _red(res, "ff+pi-p3", "pi-p3", "0.0667") >= 0.50
    assert _red(res, "ff+pi", "pi", "0.0667") >= 0.50


@pytest.mark.parametrize("col", ["0.05", "0.04"])
def test_feedforward_lowers_rms_by_60_percent_at_1_20_and_1_25_hz(res, col):
    assert _red(res, "ff+pi-p3", "pi-p3", col) >= 0.60
    assert _red(res, "ff+pi", "pi", col) >= 0.60


def test_ff_pi_p3_nrmse_at_1_50_hz_within_one_percent(res):
    assert res.nrmse["ff+pi-p3"]["0.02"] <= 0.01


def test_feedforward_lowers_rms_by_60_percent_at_1_50_hz(res):
    assert _red(res, "ff+pi-p3", "pi-p3", "0.02") >= 0.60
    assert _red(res, "ff+pi", "pi", "0.02") >= 0.60


def test_default_gate_is_fade_and_chatters_less_than_the_thesis_gate(res):
    """The default (fade) gate meets the targets with less command chatter than the thesis'
    hard gate, which toggles u_ff on gauge noise; the hard gate stays available and is worse
    at 1/50 Hz on this plant (measured: -49 %, short of the 60 % target)."""
    assert res.extra["ff_gate"] == "fade"
    hard = res.extra["gates"]["hard"]
    ch = res.extra["chatter_v"]
    for row in ("ff+pi", "ff+pi-p3"):
        for col in FREQ_KEYS:
            assert ch[row][col] < ch[f"{row}[hard]"][col], (row, col)
        assert res.rms_n[row]["0.02"] < hard[row]["0.02"]


def test_default_gate_is_as_quiet_as_feedback_alone_on_a_held_setpoint(res):
    """On a constant setpoint the default gate does not turn gauge noise into command
    chatter (its held band starts 3 sigma above the setpoint): std(u) stays close to the
    feedback-alone rows, which the tuning held under the 0.1 V bound; the thesis gate's is
    several times larger."""
    hs = res.extra["hold_std_u_v"]
    for row, fb in (("ff+pi", "pi"), ("ff+pi-p3", "pi-p3")):
        assert hs[fb].keys() == hs[row].keys() and len(hs[row]) == 3
        for lv, std in hs[row].items():
            assert std <= 1.25 * hs[fb][lv], (row, lv, std, hs[fb][lv])
            assert hs[f"{row}[hard]"][lv] >= 5.0 * hs[fb][lv], (row, lv)
        for lv, e in res.extra["hold_rms_n"][row].items():
            assert e <= 1.25 * res.extra["hold_rms_n"][fb][lv], (row, lv)


def test_ff_pi_p3_within_1_3x_of_the_floor_at_1_10_hz(res):
    assert res.rms_n["ff+pi-p3"]["0.1"] <= 1.3 * res.rms_n["floor"]["0.1"]


def test_step_report_with_and_without_ff(res):
    for row in ("pi", "ff+pi", "pi-p3", "ff+pi-p3"):
        m = res.step[row]
        assert 0.0 <= m["overshoot_up_pct"] < 50.0
        assert 0.0 <= m["overshoot_down_pct"] < 50.0
        assert m["settling_up_s"] < 30.0 and m["settling_down_s"] < 30.0


def test_chatter_is_reported_per_row(res):
    """The command chatter (u minus its 0.5 s moving average) is in the report: the thesis
    gate's price is visible beside its RMS gain."""
    ch = res.extra["chatter_v"]
    assert set(CONTROLLERS) <= set(ch)
    for row in CONTROLLERS:
        assert all(math.isfinite(v) and v >= 0 for v in ch[row].values())
    assert ch["pi"]["0.0667"] < 0.5  # the tuning bound keeps FB alone quiet


def test_cli_json_has_exactly_the_contract_keys(res, monkeypatch):
    from click.testing import CliRunner

    import actuator_agent.lab.experiment as ex
    from actuator_agent.cli import main

    seen = {}

    def fake(cfg, *a, **k):
        seen["cfg"] = cfg
        return res

    monkeypatch.setattr(ex, "run_experiment", fake)
    out = CliRunner().invoke(main, ["compare", "--json"])
    assert out.exit_code == 0, out.output
    d = json.loads(out.output)
    assert set(d) == {"rms_n", "nrmse", "tension_span_n", "gains", "rows", "trackable"}
    assert d["trackable"] == {"ok": True, "reason": ""}
    for row in CONTROLLERS:
        assert {
            "max_command_v",
            "max_wire_temperature_c",
            "observer_error_c_rms",
            "observer_error_c_max",
            "over_temperature_samples",
            "derate_ticks",
            "cut_ticks",
            "ff_singular_ticks",
        } <= set(d["rows"][row])
    assert set(d["rms_n"]) == set(CONTROLLERS)
    assert set(d["rms_n"]["ff+pi-p3"]) == {*FREQ_KEYS, "step"}
    assert seen["cfg"].model_kind == ExperimentConfig().model_kind
    assert seen["cfg"].ff_gate == "fade" == ExperimentConfig().ff_gate
    assert seen["cfg"].ff_fade_width_n == pytest.approx(0.04)
    assert seen["cfg"].ff_fade_off_n == pytest.approx(0.01)
    table = CliRunner().invoke(main, ["compare", "--gate", "band", "--gate-band-n", "0.05"])
    assert table.exit_code == 0 and "ff+pi-p3" in table.output and "1/50 Hz" in table.output
    assert "command chatter" in table.output and "floor" in table.output.split("chatter")[1]
    assert seen["cfg"].ff_gate == "band" and seen["cfg"].ff_gate_band_n == 0.05
    hard = CliRunner().invoke(main, ["compare", "--gate", "hard", "--json"])
    assert hard.exit_code == 0 and seen["cfg"].ff_gate == "hard"
    clash = CliRunner().invoke(main, ["compare", "--no-gate", "--gate", "hard"])
    assert clash.exit_code == 2 and "Traceback" not in clash.output
    bad = CliRunner().invoke(main, ["compare", "--fade-width-n", "0.02", "--fade-off-n", "0.03"])
    assert bad.exit_code == 2 and "error:" in bad.output and "Traceback" not in bad.output


def test_cli_bad_plant_file_is_a_clean_error(tmp_path):
    from click.testing import CliRunner

    from actuator_agent.cli import main

    bad = tmp_path / "p.toml"
    bad.write_text("[plant]\nwire_length_m = -1\n")
    out = CliRunner().invoke(main, ["compare", "--plant", str(bad)])
    assert out.exit_code == 2 and "error:" in out.output and "Traceback" not in out.output


@pytest.fixture(scope="module")
def res_seed4():
    """The whole experiment at plant seed 4 (FF rows only with the default gate): the seed
    whose identification settled in the wrong basin before the tau profile (1/10 Hz 4.08x
    the floor, FF 0 V at the sine's bottom)."""
    return run_experiment(ExperimentConfig(seed=4))


@pytest.mark.parametrize(("ff", "fb"), [("ff+pi-p3", "pi-p3"), ("ff+pi", "pi")])
def test_table_3_1_targets_hold_at_a_second_plant_seed(res_seed4, ff, fb):
    r = res_seed4
    assert r.reduction(ff, fb, "0.0667") >= 0.50
    for col in ("0.05", "0.04", "0.02"):
        assert r.reduction(ff, fb, col) >= 0.60, col
    assert r.rms_n[ff]["0.1"] <= 1.3 * r.rms_n["floor"]["0.1"]
    assert r.nrmse[ff]["0.02"] <= 0.01
    assert r.model["focus_nrmse"] < 0.07, r.model
