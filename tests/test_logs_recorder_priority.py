"""A lagging recorder loses telemetry (counted) but never events; models of late agents."""

from __future__ import annotations

import json
import time

from conftest import wait_for

from contract import wire
from contract.session import open_session
from logs import columns
from logs.reader import summarize
from logs.recorder import Recorder, RecorderConfig


def _state(sid: int, seq: int) -> bytes:
    return wire.encode(
        wire.State(
            fleet="demo", set_id=sid, seq=seq, t_ns=time.time_ns(), mode="active",
            setpoint_n=4.0, tension_n=4.0, voltage_v=2.0, u_ff_v=1.5, u_fb_v=0.5,
            temperature_c=40.0,
        )
    )  # fmt: skip


def _event(seq: int) -> bytes:
    return wire.encode(
        wire.Event(
            fleet="demo", set_id=0, seq=seq, t_ns=time.time_ns(), kind="info", message=f"e{seq}"
        )
    )  # fmt: skip


def test_stalled_writer_keeps_every_event_and_counts_the_lost_state(zenoh_router, tmp_path):
    out = tmp_path / "run.mcap"
    rec = Recorder(RecorderConfig(output=out, rx_capacity=100, query_models=False))
    with open_session([zenoh_router]) as rs, open_session([zenoh_router]) as ps:
        subs = rec.subscribe(rs)
        time.sleep(0.5)
        st = ps.declare_publisher(wire.state_key("demo", 0))
        ev = ps.declare_publisher(wire.event_key("demo", 0))
        n_state, n_ev = 3000, 60
        # the writer is not running yet: as far behind as a recorder can be
        for k in range(1, n_state + 1):
            st.put(_state(0, k))
            if k % 50 == 0:
                ev.put(_event(k // 50))
        wait_for(lambda: len(rec._event_handlers) and True, 1, "subscribed")
        time.sleep(1.0)
        rec.start()
        time.sleep(1.0)
        for s in subs:
            s.undeclare()
        stats = rec.stop()
    loaded = columns.load(out)
    events = [m for t in loaded.by_type("event") for m in t.messages]
    assert sorted(m.seq for m in events) == list(range(1, n_ev + 1))
    (tab,) = loaded.by_type("state")
    kept = len(tab)
    assert kept <= 200 < n_state  # the ring kept about its capacity
    seqs = sorted(tab.cols["seq"].tolist())
    assert stats.seq_gaps.get("state", 0) == seqs[-1] - seqs[0] + 1 - kept
    assert "event" not in stats.seq_gaps
    meta = summarize(out).recorder_stats()
    assert meta["seq_gaps"] == stats.seq_gaps and meta["max_lag_s"] >= 1.0


def test_models_of_agents_that_start_after_the_recorder_are_attached(zenoh_router, tmp_path):
    out = tmp_path / "run.mcap"
    rec = Recorder(RecorderConfig(output=out, model_period_s=0.3, model_timeout_s=0.3))
    import threading

    stop = threading.Event()
    with open_session([zenoh_router]) as rs, open_session([zenoh_router]) as ag:
        rec.start()
        t = threading.Thread(target=rec.watch_models, args=(rs, stop), daemon=True)
        t.start()
        time.sleep(0.8)  # no agent yet: nothing to attach
        model = {"v": 1}
        key = wire.model_key("demo", 3)
        q = ag.declare_queryable(key, lambda query: query.reply(key, str(model).encode()))
        wait_for(lambda: rec.stats.models >= 1, 5, "model attached")
        model["v"] = 2  # a restarted agent with a new model: attached again
        wait_for(lambda: rec.stats.models >= 2, 5, "changed model attached")
        stop.set()
        t.join(2)
        q.undeclare()
        rec.stop()
    names = [a.name for a in summarize(out).attachments]
    assert "models/set_3.json" in names and "models/set_3_r1.json" in names


def test_lag_is_the_writers_delay_not_the_messages_age(zenoh_router, tmp_path):
    """A State stamped 5 s ago (a sensor's acquisition latency) that the writer takes at
    once is no lag: the lag runs from the sample's zenoh timestamp (the router's). The same
    payload queued without a zenoh sample falls back to its t_ns."""
    out = tmp_path / "run.mcap"
    rec = Recorder(RecorderConfig(output=out, query_models=False))
    old = json.loads(_state(0, 1)) | {"t_ns": time.time_ns() - 5_000_000_000}
    with open_session([zenoh_router]) as rs, open_session([zenoh_router]) as ps:
        subs = rec.subscribe(rs)
        rec.start()
        time.sleep(0.5)
        pub = ps.declare_publisher(wire.state_key("demo", 0))
        for k in range(1, 21):
            pub.put(json.dumps(old | {"seq": k}).encode())
            time.sleep(0.01)
        wait_for(lambda: rec.stats.written >= 20, 10, "20 States written")
        for s in subs:
            s.undeclare()
        stats = rec.stop()
    assert stats.written == 20 and stats.max_lag_s < 1.0, stats.max_lag_s
    rec = Recorder(RecorderConfig(output=tmp_path / "q.mcap", query_models=False))
    rec.start()
    rec.enqueue(wire.state_key("demo", 0), json.dumps(old).encode())
    assert rec.stop().max_lag_s >= 4.9
