"""The recorder's light envelope check (msgspec): which payloads go to the typed channel."""

from __future__ import annotations

import json

import pytest

from contract import wire
from logs.reader import summarize
from logs.recorder import Recorder, RecorderConfig


class _Payload:
    def __init__(self, data: bytes) -> None:
        self._data = data

    def to_bytes(self) -> bytes:
        return self._data


class _Stamp:
    def __init__(self, t_ns: int) -> None:
        self._t = t_ns

    def get_time_as_ntp64(self) -> _Stamp:
        return self

    def as_nanos(self) -> int:
        return self._t


class _Sample:
    """What the writer reads of a zenoh sample (``entered_ns``: its zenoh timestamp)."""

    def __init__(self, key: str, data: bytes, entered_ns: int | None = None) -> None:
        self.key_expr = key
        self.payload = _Payload(data)
        self.timestamp = None if entered_ns is None else _Stamp(entered_ns)


@pytest.mark.parametrize("path", ["enqueue", "zenoh batch"])
def test_envelope_check_cases(tmp_path, path: str) -> None:
    """The same verdicts through the queue (one message at a time) and through the batched
    zenoh path, whose fast path inlines the envelope check: every rejected payload follows
    a good one on the same key, so it meets the fast path first."""
    key = wire.state_key("demo", 1)
    good = json.loads(
        wire.encode(
            wire.State(
                fleet="demo",
                set_id=1,
                seq=3,
                t_ns=7,
                mode="active",
                setpoint_n=1.0,
                tension_n=1.0,
                voltage_v=1.0,
            )
        )
    )
    typed = [
        good,
        good | {"seq": "x"},  # a bad seq is the reader's business: written, counter used
        good | {"tension_n": 1e9},  # ranges are the reader's business too
    ]
    raw = [
        good | {"t_ns": 1.5},
        good | {"t_ns": True},
        good | {"t_ns": -1},
        good | {"t_ns": 2**63},
        good | {"set_id": 2},
        good | {"fleet": "other"},
        good | {"schema": "sma.state/2"},
        {k: v for k, v in good.items() if k != "schema"},
    ]
    out = tmp_path / "r.mcap"
    r = Recorder(RecorderConfig(output=out, query_models=False))
    payloads = [json.dumps(d).encode() for d in typed]
    for d in raw:
        payloads += [json.dumps(good).encode(), json.dumps(d).encode()]
    for p in (b"[]", b'{"schema":"sma.state/1",', b"\xff", b""):
        payloads += [json.dumps(good).encode(), p]
    if path == "enqueue":
        r.start()
        for p in payloads:
            r.enqueue(key, p)
    else:
        r._open_next()
        r._write_samples([_Sample(key, p) for p in payloads], skip_events=True)
    st = r.stop()
    typed = typed + [good] * (len(raw) + 4)
    assert (st.written, st.invalid) == (len(typed) + len(raw) + 4, len(raw) + 4)
    s = summarize(out)
    counts: dict[bool, int] = {}
    for c in s.channels.values():  # invalid payloads: one raw channel per (key, reason)
        counts[bool(c.raw)] = counts.get(bool(c.raw), 0) + c.count
    assert counts == {False: len(typed), True: len(raw) + 4}


def test_a_lagging_writer_skips_the_device_daq_streams_whatever_the_events_say(tmp_path) -> None:
    """Telemetry that entered zenoh 3 s ago puts the writer 3 s behind; the events written
    first (always fresh) do not hide it, so the device DAQ batch that follows is skipped and
    counted, while State and events are written. A bad batch is still checked in full."""
    import time

    r = Recorder(RecorderConfig(output=tmp_path / "d.mcap", query_models=False))
    r._open_next()
    now = time.time_ns()
    st = wire.State(fleet="demo", set_id=1, seq=1, t_ns=now, mode="active", setpoint_n=1.0,
                    tension_n=1.0, voltage_v=1.0)  # fmt: skip
    r._write_samples([_Sample(wire.state_key("demo", 1), wire.encode(st), now - 3_000_000_000)],
                     skip_events=True)  # fmt: skip
    assert r.stats.lag_s >= 2.9
    ev = wire.Event(fleet="demo", set_id=1, seq=1, t_ns=now, kind="info", message="x")
    r._write_samples([_Sample(wire.event_key("demo", 1), wire.encode(ev), now)], False,
                     measure_lag=False)  # fmt: skip
    assert r.stats.lag_s >= 2.9
    ai = wire.DaqAiBatch(fleet="demo", device="Dev1", seq=1, t_ns=now, set_ids=(1,),
                         gauge_v=(0.5,), true_tension_n=(1.0,), true_temperature_c=(30.0,),
                         faults=((),))  # fmt: skip
    key = wire.device_ai_key("demo", "Dev1")
    r._write_samples([_Sample(key, wire.encode(ai), now - 3_000_000_000)], skip_events=True)
    assert r.stats.decimated == 1 and r.stats.written == 2
    r.stats.lag_s = 0.0  # caught up: a batch with a value out of range goes to "invalid"
    bad = json.loads(wire.encode(ai)) | {"gauge_v": [1e9]}
    r._write_samples([_Sample(key, json.dumps(bad).encode(), time.time_ns())], skip_events=True)
    assert r.stats.invalid == 1 and r.stats.written == 3
    r.stop()
