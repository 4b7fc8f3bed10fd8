"""The console an operator reads: bursts folded, the status table at 80 columns, summary."""

from __future__ import annotations

import time
from pathlib import Path
from types import SimpleNamespace

import numpy as np
from rich.console import Console

from contract import wire
from logs.tracking import TrackingRms
from supervisor.console import BurstFolder, lag_text, summary_lines
from supervisor.fleet_view import SetStatus, render_table


def test_a_burst_of_down_back_hold_lines_is_one_line() -> None:
    out: list[str] = []
    f = BurstFolder(out.append, window_s=0.3)
    f("sets [0, 1, 2, 5] down: 0: mode safe (daq_stale); 1: mode safe (daq_stale); "
      "2: no state for 1.04 s; 5: mode safe (daq_stale)")  # fmt: skip
    f("holding every setpoint at plan time 11.7 s while sets [0, 1, 2, 5] are down")
    f("sets [7] down: 7: mode fault (sim_over_temperature)")
    f("sets [0, 1, 2, 5, 7] back in the plan")
    f("resuming at plan time 11.7 s after holding 0.6 s")
    assert out == []  # still in the burst
    time.sleep(0.6)
    assert len(out) == 1, out
    line = out[0]
    assert "5 sets down 0-2,5,7" in line and "daq_stale x3" in line and "no state x1" in line
    assert "5 back" in line and "held at plan time 11.7 s for 0.6 s" in line
    assert "[5 events]" in line
    f("phase 2 'sine-some' (sine) starts at plan time 35 s")  # other lines pass at once
    assert out[-1].startswith("phase 2")


def test_status_table_at_80_columns_shows_every_set_id() -> None:
    sts = []
    for sid in range(12):
        st = wire.State(
            fleet="demo", set_id=sid, seq=1, t_ns=1, mode="active", setpoint_n=4.0,
            tension_n=4.1, voltage_v=2.5, u_ff_v=2.0, u_fb_v=0.5, temperature_c=61.0,
            faults=["daq_stale"] if sid % 3 == 0 else [],
        )  # fmt: skip
        sts.append(SetStatus(sid, link="live", token=True, state=st, state_age_s=0.01))
    view = SimpleNamespace(fleet="demo", statuses=lambda: sts, membrane=None)
    con = Console(record=True, width=80)
    con.print(render_table(view))
    rows = [ln for ln in con.export_text().splitlines() if "live" in ln]
    assert len(rows) == 12
    for sid, ln in enumerate(rows):
        first = ln.strip(" │|┃").split("│")[0].split()
        assert first and first[0] == str(sid), ln
        assert len(ln) <= 80


def test_summary_says_completed_phase_rms_restarts_and_how_to_look(tmp_path) -> None:
    tr = TrackingRms()
    tr.start_phase("uniform-4", 0)
    tr.start_phase("step-6", 10)
    tr.end(20)
    tr.add(0, np.array([1, 2, 11]), np.array([0.1, 0.3, 0.2]), np.array([True, True, True]))
    tr.add(1, np.array([1, 12]), np.array([0.4, 0.1]), np.array([True, False]))
    res = SimpleNamespace(
        completed=True, reason="completed", exit_code=0, plan_t_s=110.0, wall_s=112.0,
        held_s=0.5, tracking=tr, events=["sets [1] down: 1: mode safe (daq_stale)", "x"],
    )  # fmt: skip
    mcap, rrd = tmp_path / "demo.mcap", tmp_path / "demo.rrd"
    lines = summary_lines(res, {7: 1}, mcap, rrd, tmp_path, {"lag_s": 0.2, "max_lag_s": 0.8})
    text = "\n".join(lines)
    assert "plan COMPLETED" in text and "set 7 x1" in text and "1 times sets went down" in text
    row = next(ln for ln in lines if ln.strip().startswith("uniform-4"))
    mean = (np.sqrt((0.01 + 0.09) / 2) + 0.4) / 2  # sets 0 and 1 (its inactive sample not)
    assert f"{mean:.3f}" in row and "0.400" in row and row.rstrip().endswith("1"), row
    assert f"sma-logs view --web {mcap}" in text and f"rerun {rrd}" in text
    assert "sma-logs report" in text and "active" in text
    assert "WARNING" in lag_text({"lag_s": 1.5, "warn_lag_s": 1.0})
    assert Path(tmp_path).exists()
