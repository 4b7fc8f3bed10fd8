"""The live streamer batches samples into rerun and swallows viewer failures."""

from __future__ import annotations

import warnings
from dataclasses import dataclass

import rerun as rr

from contract import wire
from logs import live
from logs import rerun_convert as rc


@dataclass
class _Payload:
    data: bytes

    def to_bytes(self) -> bytes:
        return self.data


@dataclass
class _Sample:
    key_expr: str
    payload: _Payload


def _states(n: int, sid: int = 2) -> list[_Sample]:
    out = []
    for i in range(n):
        m = wire.State(
            fleet="demo",
            set_id=sid,
            seq=i,
            t_ns=1_000_000_000 + i * 10_000_000,
            mode="active",
            setpoint_n=6.0,
            tension_n=5.0 + i * 0.01,
            voltage_v=2.0,
        )
        out.append(_Sample(wire.state_key("demo", sid), _Payload(wire.encode(m))))
    return out


def test_live_streams_batches_to_an_rrd(tmp_path) -> None:
    rec = rr.RecordingStream("live-test", recording_id="t")
    path = tmp_path / "live.rrd"
    rec.save(str(path))
    ls = live.LiveStreamer(rec, period_s=0.05)
    ls.start()
    for s in _states(150):
        ls.on_sample(s)
    ls.on_sample(_Sample(wire.state_key("demo", 2), _Payload(b"garbage")))
    st = ls.stop()
    rec.flush()
    rec.disconnect()
    assert st.received == 151 and st.invalid == 1 and st.viewer_errors == 0
    assert st.samples_sent == 150 * len(rc.STATE_SERIES)
    import rerun.chunk as chunk

    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        rows = sum(
            c.num_rows
            for c in chunk.RrdReader(str(path)).stream().to_chunks()
            if c.entity_path == "/sets/set_02/tension"
        )
    assert rows == 150 + 1  # the samples plus the static style row


def test_viewer_failures_are_counted_not_raised(monkeypatch) -> None:
    rec = rr.RecordingStream("live-test-fail", recording_id="f")

    def boom(*a, **k):
        raise ConnectionError("viewer went away")

    monkeypatch.setattr(rc, "send_state", boom)
    ls = live.LiveStreamer(rec, period_s=0.02)
    ls.start()
    for s in _states(10):
        ls.on_sample(s)
    st = ls.stop()
    assert st.viewer_errors >= 1 and "viewer went away" in st.last_error
