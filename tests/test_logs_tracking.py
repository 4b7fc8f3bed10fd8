"""The RMS is defined once: the report and the supervisor's end-of-run table agree on every
set; phases missing from the events are inferred from the plan attachment and setpoints."""

from __future__ import annotations

import collections
import json
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest

from contract import wire
from logs import columns, synth
from logs.recorder import Recorder, RecorderConfig
from logs.report import build, seq_gaps
from logs.tracking import TrackingRms
from supervisor.runner import PlanRunner, SetStats

CFG = synth.SynthConfig(sets=3, duration_s=12, rate_hz=100, safe_set=1)


def _supervisor_side(run: Path, batch: int) -> dict[int, SetStats]:
    """What the runner computes: every State's raw bytes through its own drain code, phases
    registered at the t0_ns it publishes, in batches as a tick would see them."""
    ref = columns.decode_ref(run)
    tr = TrackingRms()
    for name, frac in synth.PHASES:
        tr.start_phase(name, CFG.t0_ns + int(frac * CFG.duration_s * 1e9))
    stub = SimpleNamespace(
        tracking=tr, _state_rx=collections.deque(), set_ids=list(range(CFG.sets))
    )
    stub.stats = {i: SetStats() for i in stub.set_ids}
    msgs = sorted(
        (m for v in ref.values() for m in v if isinstance(m, wire.State)), key=lambda m: m.t_ns
    )
    for i in range(0, len(msgs), batch):
        for m in msgs[i : i + batch]:
            stub._state_rx.append((m.set_id, wire.encode(m)))
        PlanRunner._drain_states(stub)
    PlanRunner._stats_from_tracking(stub)
    return stub.stats


@pytest.mark.parametrize("batch", [1, 37])
def test_report_and_supervisor_agree_on_every_sets_rms(tmp_path, batch) -> None:
    run = tmp_path / "run.mcap"
    synth.write_mcap(run, CFG)
    rep = build(columns.load(run))
    sup = _supervisor_side(run, batch)
    for sid in range(CFG.sets):
        s = rep["sets"][str(sid)]
        assert sup[sid].n > 100
        assert s["rms_error_n"] == pytest.approx(sup[sid].rms_n, rel=1e-12)
        for ph in s["phases"]:
            if ph["index"] >= 0:
                assert ph["rms_error_n"] == pytest.approx(
                    sup[sid].phase_rms_n(ph["phase"]), rel=1e-12
                )
    # the safe set's safe samples are not counted by either side
    assert sup[1].n < sup[0].n
    assert "active" in rep["rms_definition"]


def _state(sid: int, seq: int, t: int, sp: float, y: float) -> bytes:
    return wire.encode(
        wire.State(
            fleet="demo", set_id=sid, seq=seq, t_ns=t, mode="active", setpoint_n=sp,
            tension_n=y, voltage_v=2.0, u_ff_v=1.5, u_fb_v=0.5, temperature_c=40.0,
        )
    )  # fmt: skip


def test_lost_phase_event_is_inferred_from_plan_and_setpoints(tmp_path) -> None:
    plan = tmp_path / "demo.toml"
    plan.write_text(
        'name = "p"\n[[phase]]\nname = "a"\nduration_s = 10.0\n'
        '[[phase]]\nname = "b"\nduration_s = 10.0\n[[phase]]\nname = "c"\nduration_s = 20.0\n'
    )
    out = tmp_path / "run.mcap"
    rec = Recorder(RecorderConfig(output=out, attachments=[plan], query_models=False))
    rec.start()
    t0 = 1_700_000_000_000_000_000
    scale = 0.5  # the run's plan was scaled: 20 s instead of 40 s
    sev = wire.supervisor_event_key("demo")
    rec.enqueue(sev, wire.encode(wire.SupervisorEvent(
        fleet="demo", seq=1, t_ns=t0, kind="plan_start", message="start",
        detail={"duration_s": 40.0 * scale})))  # fmt: skip
    true_t0 = {0: t0, 1: t0 + int(10 * scale * 1e9), 2: t0 + int(20 * scale * 1e9)}
    for idx in (0, 2):  # phase 1's event was lost
        rec.enqueue(sev, wire.encode(wire.SupervisorEvent(
            fleet="demo", seq=2 + idx, t_ns=true_t0[idx], kind="phase", message="p",
            detail={"name": "abc"[idx], "index": idx, "t0_ns": true_t0[idx]})))  # fmt: skip
    for k in range(200):  # setpoints at 10 Hz carrying plan time
        t = t0 + k * 100_000_000
        rec.enqueue(wire.setpoint_key("demo", 0), wire.encode(wire.Setpoint(
            fleet="demo", set_id=0, seq=k + 1, t_ns=t, tension_n=4.0,
            plan_t_ns=k * 100_000_000)))  # fmt: skip
    for k in range(2000):
        t = t0 + k * 10_000_000
        rec.enqueue(wire.state_key("demo", 0), _state(0, k + 1, t, 4.0, 4.0 + 0.1 * (k % 3)))
    rec.stop()
    rep = build(columns.load(out))
    ph = [p for p in rep["fleet"]["phases"] if p["index"] >= 0]
    assert [p["phase"] for p in ph] == ["a", "b", "c"]
    assert [p["source"] for p in ph] == ["event", "inferred", "event"]
    assert ph[1]["t0_s"] == pytest.approx((true_t0[1] - t0) / 1e9, abs=0.11)
    assert any("'b'" in n and "inferred" in n for n in rep["phase_notes"])
    assert rep["events_lost"]["supervisor_events"] == 1  # seq 3 (phase 1) is missing
    assert rep["events_lost"]["state"] == 0


def test_seq_gaps_counts_missing_numbers_and_restarts() -> None:
    assert seq_gaps(np.array([1, 2, 3, 4])) == 0
    assert seq_gaps(np.array([1, 2, 5, 6])) == 2
    assert seq_gaps(np.array([1, 2, 3, 1, 2, 4])) == 1  # restarted sender, then one lost
    assert json.dumps(seq_gaps(np.array([7])))
