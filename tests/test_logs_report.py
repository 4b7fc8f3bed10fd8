"""Reports and CSV export from a synthetic run whose numbers are known independently."""

from __future__ import annotations

import csv
import itertools
import json
import math
from pathlib import Path

import numpy as np
import pytest
from click.testing import CliRunner

from contract import wire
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


# --- step analysis on slew-limited setpoints -------------------------------------------------
# The supervisor streams setpoints at its plan rate (10 Hz) after a slew limiter; State comes at
# 100 Hz and shows the latest setpoint, so one commanded step arrives as several jumps.

STATE_DT_NS = 10_000_000  # 100 Hz
PLAN_EVERY = 10  # a plan tick every 10 State samples (10 Hz)


def _stream(target: np.ndarray, slew_n_per_tick: float | None) -> np.ndarray:
    """The supervisor's setpoint per plan tick: ``target`` through a slew limiter."""
    out = np.empty_like(target)
    prev = float(target[0])
    for i, x in enumerate(target.tolist()):
        d = x - prev
        if slew_n_per_tick is not None:
            d = min(max(d, -slew_n_per_tick), slew_n_per_tick)
        prev += d
        out[i] = prev
    return out


def _held(stream: np.ndarray, every: int = PLAN_EVERY) -> tuple[np.ndarray, np.ndarray]:
    """(t_ns, setpoint as State shows it): each plan value held for ``every`` samples."""
    sp = np.repeat(stream, every)
    return np.arange(sp.size, dtype=np.int64) * STATE_DT_NS, sp


def _first_order(sp: np.ndarray, tau_s: float, y0: float) -> np.ndarray:
    """Exact samples of y' = (sp - y) / tau with sp held from each sample to the next."""
    a = math.exp(-STATE_DT_NS / 1e9 / tau_s)
    y = np.empty_like(sp)
    y[0] = y0
    for k in range(1, sp.size):
        y[k] = sp[k - 1] + (y[k - 1] - sp[k - 1]) * a
    return y


def _true_first_order_settle_s(t_ns, sp, y, tau_s, first, last, band_n) -> float:
    """Settling time from t_ns[first] of the continuous response after the last change."""
    return (t_ns[last] - t_ns[first]) / 1e9 + tau_s * math.log(abs(y[last] - sp[last]) / band_n)


NO_ENDS = np.array([0], np.int64)


def test_slewed_step_is_one_step_with_its_true_settling_time() -> None:
    from logs.report import steps_of

    cfg = ReportConfig()
    # 4 -> 6 N at plan tick 10 (t = 1 s), slewed at 5 N/s: 0.5 N per 0.1 s, four jumps
    target = np.where(np.arange(60) >= 10, 6.0, 4.0)
    t, sp = _held(_stream(target, 0.5))
    assert np.count_nonzero(np.abs(np.diff(sp)) >= cfg.step_min_n) == 4
    tau = 0.2
    y = _first_order(sp, tau, 4.0)
    (step,) = steps_of(t, sp, y, cfg, NO_ENDS)
    first, last = 100, 130
    assert (step["from_n"], step["to_n"]) == (4.0, 6.0)
    assert step["t_ns"] == t[first]
    assert step["rise_s"] == pytest.approx(0.3, abs=1e-9) and step["changes"] == 4
    assert step["overshoot_pct"] == pytest.approx(0.0, abs=1e-9)
    band = 0.05 * 2.0
    assert step["band_n"] == pytest.approx(band)
    true = _true_first_order_settle_s(t, sp, y, tau, first, last, band)
    assert 0.5 < true < 1.5
    # the report can only see samples: the first one at or after the true settling time
    assert 0.0 <= step["settling_time_s"] - true <= STATE_DT_NS / 1e9 + 1e-9


def test_state_stall_inside_a_slew_does_not_split_the_step() -> None:
    from logs.report import steps_of

    cfg = ReportConfig()
    target = np.where(np.arange(60) >= 10, 6.0, 4.0)
    t, sp = _held(_stream(target, 0.5))
    y = _first_order(sp, 0.2, 4.0)
    # no State sample for 0.35 s in the middle of the slew (t 1.12 .. 1.46 s)
    keep = (t < 1_120_000_000) | (t > 1_460_000_000)
    t, sp, y = t[keep], sp[keep], y[keep]
    (step,) = steps_of(t, sp, y, cfg, NO_ENDS)
    assert (t[1:] - t[:-1]).max() > cfg.merge_gap_s * 1e9
    assert (step["from_n"], step["to_n"]) == (4.0, 6.0)
    assert step["settling_time_s"] is not None


def test_sine_setpoint_has_no_steps() -> None:
    from logs.report import steps_of

    cfg = ReportConfig()
    ts = np.arange(100) * 0.1  # 10 s at 10 Hz: five periods
    t, sp = _held(_stream(6.0 + 2.5 * np.sin(2 * np.pi * 0.5 * ts), 0.6))
    assert np.abs(np.diff(sp)).max() >= cfg.step_min_n  # jumps the old analysis took for steps
    y = _first_order(sp, 0.1, 6.0)
    assert steps_of(t, sp, y, cfg, NO_ENDS) == []
    from logs.report import movements_of

    assert [m.kind for m in movements_of(t, sp, cfg, NO_ENDS)] == ["wave"]


def test_long_ramp_has_no_steps() -> None:
    from logs.report import steps_of

    cfg = ReportConfig()
    # 0.5 -> 8.5 N in 0.5 N jumps every 0.25 s: a 4 s ramp at 2 N/s
    stream = np.concatenate(([0.5] * 4, 0.5 + 0.5 * np.arange(1, 17), [8.5] * 8))
    t, sp = _held(stream, every=25)
    assert np.count_nonzero(np.abs(np.diff(sp)) >= cfg.step_min_n) == 16
    y = _first_order(sp, 0.2, 0.5)
    assert steps_of(t, sp, y, cfg, NO_ENDS) == []
    from logs.report import movements_of

    (m,) = movements_of(t, sp, cfg, NO_ENDS)
    assert m.kind == "ramp" and (m.from_n, m.to_n) == (0.5, 8.5)
    assert m.rise_s == pytest.approx(3.75)
    # the same ramp is a step when a longer rise is allowed
    (step,) = steps_of(t, sp, y, ReportConfig(step_max_rise_s=4.0), NO_ENDS)
    assert (step["from_n"], step["to_n"]) == (0.5, 8.5)


def test_unslewed_step_still_measured_against_the_analytic_response() -> None:
    from logs.report import steps_of

    cfg = ReportConfig()
    n, k0 = 600, 100
    t = np.arange(n, dtype=np.int64) * STATE_DT_NS
    sp = np.where(np.arange(n) >= k0, 6.0, 4.0)
    wn, zeta = 6.0, 0.5
    wd = wn * math.sqrt(1 - zeta * zeta)

    def resp(ts: np.ndarray) -> np.ndarray:  # second-order step response, 4 -> 6 N at ts = 0
        e = np.exp(-zeta * wn * ts)
        return 6.0 - 2.0 * e * (
            np.cos(wd * ts) + zeta / math.sqrt(1 - zeta * zeta) * np.sin(wd * ts)
        )

    ts = (t - t[k0]) / 1e9
    y = np.where(ts >= 0, resp(np.maximum(ts, 0.0)), 4.0)
    (step,) = steps_of(t, sp, y, cfg, NO_ENDS)
    assert (step["from_n"], step["to_n"]) == (4.0, 6.0) and step["rise_s"] == 0.0
    # analytic overshoot exp(-pi zeta / sqrt(1 - zeta^2)) = 16.3 %; samples may miss the peak
    os_true = 100 * math.exp(-math.pi * zeta / math.sqrt(1 - zeta * zeta))
    assert os_true - 0.5 < step["overshoot_pct"] <= os_true + 1e-9
    dense = np.arange(0, 5.0, 1e-5)
    out = np.flatnonzero(np.abs(resp(dense) - 6.0) > 0.1)
    true = dense[out[-1] + 1]
    assert 0.0 <= step["settling_time_s"] - true <= STATE_DT_NS / 1e9 + 1e-9


def _step_then_step() -> tuple[np.ndarray, np.ndarray, np.ndarray, float]:
    """4 -> 6 N slewed at t = 1 s, 6 -> 8 N slewed at t = 1.8 s (0.5 s after the first ended)."""
    ticks = np.arange(80)
    target = np.where(ticks >= 18, 8.0, np.where(ticks >= 10, 6.0, 4.0))
    t, sp = _held(_stream(target, 0.5))
    tau = 0.5
    return t, sp, _first_order(sp, tau, 4.0), tau


def test_step_before_settling_reports_never_then_the_next_step() -> None:
    from logs.report import steps_of

    cfg = ReportConfig()
    t, sp, y, tau = _step_then_step()
    a, b = steps_of(t, sp, y, cfg, NO_ENDS)
    assert (a["from_n"], a["to_n"], b["from_n"], b["to_n"]) == (4.0, 6.0, 6.0, 8.0)
    assert abs(y[179] - 6.0) > a["band_n"]  # truly not settled when the next step begins
    assert a["settling_time_s"] is None
    assert a["segment_s"] == pytest.approx(0.79)
    true = _true_first_order_settle_s(t, sp, y, tau, 180, 210, b["band_n"])
    assert 0.0 <= b["settling_time_s"] - true <= STATE_DT_NS / 1e9 + 1e-9


def test_movement_begun_while_inactive_is_not_a_step() -> None:
    from logs.report import movements_of, steps_of

    cfg = ReportConfig()
    # State shows 0 N (no setpoint yet), then 2 N while still inactive, active from sample 120
    n = 400
    t = np.arange(n, dtype=np.int64) * STATE_DT_NS
    sp = np.where(np.arange(n) >= 100, 2.0, 0.0)
    active = np.arange(n) >= 120
    y = _first_order(sp, 0.2, 0.0)
    assert len(steps_of(t, sp, y, cfg, NO_ENDS)) == 1  # what it would be if always active
    assert steps_of(t, sp, y, cfg, NO_ENDS, active) == []
    assert [m.kind for m in movements_of(t, sp, cfg, NO_ENDS, active)] == ["inactive"]


def test_phase_start_splits_movements() -> None:
    from logs.report import movements_of

    cfg = ReportConfig()
    target = np.where(np.arange(60) >= 10, 6.0, 4.0)
    t, sp = _held(_stream(target, 0.5))
    ms = movements_of(t, sp, cfg, np.array([0, 115], np.int64))  # a phase starts at 1.15 s
    assert [(m.from_n, m.to_n, m.stop) for m in ms] == [(4.0, 5.0, 115), (5.0, 6.0, 600)]


def _write_states(path: Path, series: dict[int, tuple[np.ndarray, np.ndarray, np.ndarray]]):
    from logs.recorder import Recorder, RecorderConfig

    rec = Recorder(RecorderConfig(output=path, query_models=False))
    rec._open_next()
    msgs = []
    for sid, (t, sp, y) in series.items():
        for i, (ti, s, yi) in enumerate(zip(t.tolist(), sp.tolist(), y.tolist(), strict=True)):
            st = wire.State(
                fleet="demo",
                set_id=sid,
                seq=i,
                t_ns=CFG.t0_ns + ti,
                mode="active",
                setpoint_n=s,
                tension_n=yi,
                voltage_v=3.0,
            )
            msgs.append((st.t_ns, wire.state_key("demo", sid), wire.encode(st)))
    for ti, key, pay in sorted(msgs):
        rec._write_one(ti, key, pay)
    rec._file.finish(None)


def test_cli_report_of_slewed_steps(tmp_path) -> None:
    target = np.where(np.arange(80) >= 10, 6.0, 4.0)
    t0, sp0 = _held(_stream(target, 0.5))
    t1, sp1, y1, _ = _step_then_step()
    p = tmp_path / "slewed.mcap"
    _write_states(p, {0: (t0, sp0, _first_order(sp0, 0.2, 4.0)), 1: (t1, sp1, y1)})
    r = CliRunner().invoke(cli, ["report", "--json", str(p)])
    assert r.exit_code == 0, r.output
    rep = json.loads(r.output)
    s0, s1 = rep["sets"]["0"], rep["sets"]["1"]
    assert len(s0["steps"]) == 1 and s0["movements"]["step"] == 1
    assert [x["settling_time_s"] is None for x in s1["steps"]] == [True, False]
    r = CliRunner().invoke(cli, ["report", str(p)])
    assert r.exit_code == 0, r.output
    rows = {
        c[0]: c
        for c in ([x.strip() for x in line.split("│")[1:-1]] for line in r.output.splitlines())
        if len(c) > 3 and c[0] in ("0", "1")
    }
    # set, RMS all, steps, max OS %, max settle s, ...
    assert rows["0"][2:4] == ["1", "0.0"]
    assert float(rows["0"][4]) == pytest.approx(s0["steps"][0]["settling_time_s"], abs=0.005)
    assert rows["1"][2] == "2" and rows["1"][4] == "never"


def test_cli_defaults_are_the_report_defaults() -> None:
    from logs.cli_report import report

    d = {o.name: o.default for o in report.params}
    c = ReportConfig()
    assert (d["step_min_n"], d["settle_pct"]) == (c.step_min_n, c.settle_pct)
    assert (d["merge_gap_s"], d["step_max_rise_s"]) == (c.merge_gap_s, c.step_max_rise_s)


def test_report_missed_deadlines_per_phase(run) -> None:
    """Each phase gets the growth of the sets' missed-deadline counters over its own samples
    (counted here from the recorded messages); the phases add up to the set's total."""
    r = CliRunner().invoke(cli, ["report", "--json", str(run)])
    assert r.exit_code == 0, r.output
    rep = json.loads(r.output)
    ref = columns.decode_ref(run)
    phase_t0 = [CFG.t0_ns + int(f * CFG.duration_s * 1e9) for _, f in synth.PHASES]
    fleet = [0] * len(phase_t0)
    for sid in range(3):
        msgs = sorted(ref[wire.state_key("demo", sid)], key=lambda m: m.t_ns)
        s = rep["sets"][str(sid)]
        for i, ph in enumerate(s["phases"]):
            hi = phase_t0[i + 1] if i + 1 < len(phase_t0) else 2**63 - 1
            want = sum(
                b.missed_deadlines - a.missed_deadlines
                for a, b in itertools.pairwise(msgs)
                if phase_t0[i] <= b.t_ns < hi
            )
            assert ph["missed_deadlines"] == want
            fleet[i] += want
        assert sum(p["missed_deadlines"] for p in s["phases"]) == s["missed_deadlines"]
    assert [p["missed_deadlines"] for p in rep["fleet"]["phases"]] == fleet
    assert sum(fleet) == 3  # set 1's three missed deadlines fall inside the plan
    r = CliRunner().invoke(cli, ["report", str(run)])
    assert "missed deadlines" in r.output


def test_plant_refusals_are_reported_and_viewed(tmp_path) -> None:
    """The simulated plant's own events (``sim/event``: no set id in the key) are counted in
    the report and drawn in the view, not dropped or fatal."""
    import rerun as rr

    from logs.recorder import Recorder, RecorderConfig
    from logs.rerun_convert import convert_low_rate

    p = tmp_path / "refused.mcap"
    rec = Recorder(RecorderConfig(output=p, query_models=False))
    rec._open_next()
    t, pays = synth.state_payloads(synth.SynthConfig(sets=1, duration_s=1), 0)
    for ti, pay in zip(t.tolist(), pays, strict=True):
        rec._write_one(ti, wire.state_key("demo", 0), pay)
    for k, n in enumerate((3, 5)):
        ev = wire.Event(
            fleet="demo", set_id=0, seq=k + 1, t_ns=int(t[0]) + k, kind="rejected",
            level="warning", message="simulated plant refused", detail={"refused": n},
        )  # fmt: skip
        rec._write_one(int(t[0]) + k, wire.sim_event_key("demo"), wire.encode(ev))
    rec._file.finish(None)
    loaded = columns.load(p)
    rep = build(loaded, ReportConfig())
    assert rep["fleet"]["plant_refused_outputs"] == 8
    assert rep["sets"]["0"]["rejected_events"] == 0  # not the agent's own rejections
    stream = rr.RecordingStream("refusals")
    stream.save(tmp_path / "v.rrd")
    counts = convert_low_rate(loaded, stream)
    assert counts["events"] == 2
    out = CliRunner().invoke(cli, ["report", str(p)])
    assert out.exit_code == 0 and "refused 8 output" in out.output, out.output
