"""The recorder's light envelope check (msgspec): which payloads go to the typed channel."""

from __future__ import annotations

import json

from contract import wire
from logs.reader import summarize
from logs.recorder import Recorder, RecorderConfig


def test_envelope_check_cases(tmp_path) -> None:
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
    r.start()
    for d in typed + raw:
        r.enqueue(key, json.dumps(d).encode())
    for p in (b"[]", b'{"schema":"sma.state/1",', b"\xff", b""):
        r.enqueue(key, p)
    st = r.stop()
    assert (st.written, st.invalid) == (len(typed) + len(raw) + 4, len(raw) + 4)
    s = summarize(out)
    counts: dict[bool, int] = {}
    for c in s.channels.values():  # invalid payloads: one raw channel per (key, reason)
        counts[bool(c.raw)] = counts.get(bool(c.raw), 0) + c.count
    assert counts == {False: len(typed), True: len(raw) + 4}
