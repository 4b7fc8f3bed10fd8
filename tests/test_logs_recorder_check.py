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


class _Sample:
    """What the writer reads of a zenoh sample."""

    def __init__(self, key: str, data: bytes) -> None:
        self.key_expr = key
        self.payload = _Payload(data)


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
