"""Reports and CSV export from a synthetic run whose numbers are known independently."""

from __future__ import annotations

import csv
import json
import math
from pathlib import Path

import numpy as np
import pytest
from click.testing import CliRunner

from actuator_agent import wire
from logs import columns, synth
from logs.cli import main as cli
from logs.report import ReportConfig, build

CFG = synth.SynthConfig(sets=3, duration_s=20, rate_hz=100, safe_set=1)


@pytest.fixture(scope="module")
def run(tmp_path_factory) -> Path:
    p = tmp_path_factory.mktemp("rep") / "run.mcap"
    synth.write_mcap(p, CFG)
    return p


def test_report_rms_per_phase_steps_safe_time_and_counters(run) -> None:
    r = CliRunner().invoke(cli, ["report", "--json", str(run)])
    assert r.exit_code == 0, r.output
    rep = json.loads(r.output)
    ref = columns.decode_ref(run)
    phase_t0 = [CFG.t0_ns + int(f * CFG.duration_s * 1e9) for _, f in synth.PHASES]
    assert [p["phase"] for p in rep["fleet"]["phases"]] == [n for n, _ in synth.PHASES]
    for sid in range(3):
        msgs = ref[wire.state_key("demo", sid)]
        s = rep["sets"][str(sid)]
        for i, ph in enumerate(s["phases"]):
            hi = phase_t0[i + 1] if i + 1 < len(phase_t0) else 2**63 - 1
            e = [
                m.tension_n - m.setpoint_n
                for m in msgs
                if phase_t0[i] <= m.t_ns < hi and m.mode == "active"
            ]
            assert ph["rms_error_n"] == pytest.approx(
                math.sqrt(sum(x * x for x in e) / len(e)), rel=1e-12
            )
        # one step 6 -> 8 N; the synthetic response is 2nd order with zeta 0.5: ~16 % overshoot
        (step,) = s["steps"]
        assert (step["from_n"], step["to_n"]) == (6.0, 8.0)
        assert 12.0 < step["overshoot_pct"] < 20.0
        assert 0.3 < step["settling_time_s"] < 3.0
        assert s["missed_deadlines"] == msgs[-1].missed_deadlines - msgs[0].missed_deadlines
        assert s["missed_deadlines"] == (3 if sid % 2 else 0)
    assert rep["sets"]["1"]["time_safe_s"] == pytest.approx(0.05 * CFG.duration_s, abs=0.02)
    assert rep["sets"]["0"]["time_safe_s"] == 0.0
    assert rep["sets"]["1"]["faults"] == ["over_temperature"]
    assert rep["sets"]["0"]["rejected_events"] == 1
    w = rep["fleet"]["wrinkles"]
    memb = ref[wire.membrane_state_key("demo")]
    assert w["samples"] == len(memb) and w["final"] == memb[-1].wrinkled_fraction
    assert w["max"] == max(m.wrinkled_fraction for m in memb)


def test_report_text_and_png(run, tmp_path) -> None:
    r = CliRunner().invoke(cli, ["report", str(run), "--png", str(tmp_path / "png")])
    assert r.exit_code == 0, r.output
    assert "Fleet per phase" in r.output and "step-8" in r.output
    pngs = sorted(p.name for p in (tmp_path / "png").glob("*.png"))
    assert pngs == [
        "fleet_rms.png",
        "set_00.png",
        "set_01.png",
        "set_02.png",
        "wrinkled_fraction.png",
    ]


def test_export_one_csv_per_set_with_the_recorded_values(run, tmp_path) -> None:
    r = CliRunner().invoke(cli, ["export", str(run), "--csv", str(tmp_path / "csv")])
    assert r.exit_code == 0, r.output
    ref = columns.decode_ref(run)
    for sid in range(3):
        with open(tmp_path / "csv" / f"set_{sid:02d}.csv") as f:
            rows = list(csv.DictReader(f))
        msgs = ref[wire.state_key("demo", sid)]
        assert len(rows) == len(msgs)
        assert [float(r["tension_n"]) for r in rows] == [m.tension_n for m in msgs]
        assert [int(r["t_ns"]) for r in rows] == [m.t_ns for m in msgs]
        assert [r["mode"] for r in rows] == [m.mode for m in msgs]


def test_report_without_phase_events_uses_one_phase(tmp_path) -> None:
    from logs.recorder import Recorder, RecorderConfig

    p = tmp_path / "nophase.mcap"
    rec = Recorder(RecorderConfig(output=p, query_models=False))
    rec._open_next()
    t, pays = synth.state_payloads(synth.SynthConfig(sets=1, duration_s=2), 0)
    for ti, pay in zip(t.tolist(), pays, strict=True):
        rec._write_one(ti, wire.state_key("demo", 0), pay)
    rec._file.finish(None)
    rep = build(columns.load(p), ReportConfig())
    (ph,) = rep["fleet"]["phases"]
    assert ph["phase"] == "all" and rep["sets"]["0"]["phases"][0]["samples"] == len(pays)
    dec = [wire.decode("state", x) for x in pays]
    e = np.array([m.tension_n - m.setpoint_n for m in dec])
    assert rep["sets"]["0"]["rms_error_n"] == pytest.approx(float(np.sqrt(np.mean(e * e))))
